//! Tests of the relational goal-proposal networks (and of the checks and clamping of
//! [`GoalProposal`] around every kind).

use super::train::least_positive;
use super::*;
use crate::goal_proposal::{
    CraftedGoalConfig, GoalBounds, GoalProposal, GoalProposalConfig, GoalProposer,
    RandomGoalConfig, encode_state,
};
use crate::test_support::{chain_parts, goal_spaces, with_surprise};

const DELTA: f32 = 1.0;

/// A state the tool-use arena produces (`docs/arena.md`): the agent anywhere in the
/// interior (walls at ±10, radius 0.5), the four objects on the spawn ring of radius
/// 3.5–8 at least 2 apart, small velocities, no possession flags.
fn random_state(rng: &mut Rng) -> Vec<f32> {
    let mut s = vec![0.0f32; 16];
    s[0] = rng.uniform_range(-9.5, 9.5);
    s[1] = rng.uniform_range(-9.5, 9.5);
    let mut placed: Vec<(f32, f32)> = Vec::new();
    while placed.len() < 4 {
        let r = rng.uniform_range(3.5, 8.0);
        let phi = rng.uniform_range(0.0, std::f32::consts::TAU);
        let p = (r * phi.cos(), r * phi.sin());
        if placed
            .iter()
            .all(|q| ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt() >= 2.0)
        {
            placed.push(p);
        }
    }
    for (i, p) in placed.iter().enumerate() {
        s[2 + 2 * i] = p.0;
        s[3 + 2 * i] = p.1;
    }
    s[10] = 0.3 * rng.normal();
    s[11] = 0.3 * rng.normal();
    s
}

fn near(rng: &mut Rng, x: f32, r: f32) -> f32 {
    x + rng.uniform_range(-r, r)
}

/// A point at the contact distance from a box's centre: the agent ball (radius 0.5)
/// touching a square of half side 0.6 from a random side (1.1 face on, up to ≈ 1.2 near a
/// corner), which is where the arena's agent is when it picks an object up.
fn touching(rng: &mut Rng, x: f32, y: f32) -> (f32, f32) {
    let phi = rng.uniform_range(0.0, std::f32::consts::TAU);
    let d = rng.uniform_range(1.1, 1.2);
    (x + d * phi.cos(), y + d * phi.sin())
}

/// The stage of the synthetic problem.
#[derive(Clone, Copy)]
enum Stage {
    /// Locomotion; a contact with the tool (surprise in `tool`) ends the useful part.
    LocoTool,
    /// The agent carries the tool; a contact of the agent with the heavy object.
    ToolHeavy,
}

/// One rollout of 60 steps with static objects, in the arena's geometry. `LocoTool`:
/// chain [0], the agent wanders, and at step 40 it touches the tool (contact distance
/// 1.1–1.2 from the tool's centre, flag not yet set) and the tool is surprised; from then
/// on the tool is held at the agent. `ToolHeavy`: chain [1, 2], the agent holds the tool
/// (pulled onto the agent, so within a few cm of it, flag 1), and at step 40 agent and
/// tool touch the heavy object and the heavy object is surprised; from then on it is held
/// at the agent too.
fn rollout(stage: Stage, rng: &mut Rng) -> Rollout {
    let steps = 60;
    let base = random_state(rng);
    let mut obs = Vec::new();
    for t in 0..=steps {
        let mut s = base.clone();
        s[0] = rng.uniform_range(-9.5, 9.5);
        s[1] = rng.uniform_range(-9.5, 9.5);
        s[10] = 0.3 * rng.normal();
        s[11] = 0.3 * rng.normal();
        if t == 40 {
            let (tx, ty) = match stage {
                Stage::LocoTool => (s[2], s[3]),
                Stage::ToolHeavy => (s[4], s[5]),
            };
            (s[0], s[1]) = touching(rng, tx, ty);
        }
        if let Stage::ToolHeavy = stage {
            s[2] = near(rng, s[0], 0.02);
            s[3] = near(rng, s[1], 0.02);
            s[12] = 1.0;
        }
        // After the touch the object is held at the agent (the arena pulls it in within 5
        // steps), flag set.
        if t > 40 {
            let (ix, flag) = match stage {
                Stage::LocoTool => (2, 12),
                Stage::ToolHeavy => (4, 13),
            };
            s[ix] = near(rng, s[0], 0.02);
            s[ix + 1] = near(rng, s[1], 0.02);
            s[flag] = 1.0;
        }
        obs.extend_from_slice(&s);
    }
    let (chain, task, other) = match stage {
        Stage::LocoTool => (vec![0], 0, 1),
        Stage::ToolHeavy => (vec![1, 2], 1, 2),
    };
    let solved_at = vec![None; chain.len()];
    let r = with_surprise(
        chain_parts(&chain, solved_at, 16, obs, steps, 5),
        &[(40, other)],
    );
    assert!(r.active().iter().all(|&a| a == task));
    r
}

/// Fraction of fresh random states whose subgoal is within δ of the target; for
/// `ToolHeavy` also the argmax's agent must be there.
fn accuracy(g: &RelationalGoals, stage: Stage, rng: &mut Rng) -> f64 {
    let mut ok = 0;
    for _ in 0..100 {
        let mut s = random_state(rng);
        let (chain, pos, target, check_agent) = match stage {
            Stage::LocoTool => (vec![0, 1], 0, [s[2], s[3]], false),
            Stage::ToolHeavy => {
                s[2] = s[0];
                s[3] = s[1];
                s[12] = 1.0;
                (vec![0, 1, 2], 1, [s[4], s[5]], true)
            }
        };
        let goal = g.propose(&chain, pos, &s, rng).unwrap();
        let d = |x: f32, y: f32| ((x - target[0]).powi(2) + (y - target[1]).powi(2)).sqrt();
        let mut good = d(goal[0], goal[1]) <= DELTA;
        if check_agent {
            let full = g.argmax_state(&chain, pos, &s, rng).unwrap().unwrap();
            good &= d(full[0], full[1]) <= DELTA;
        }
        ok += usize::from(good);
    }
    ok as f64 / 100.0
}

/// Feeds rollouts one by one (one positive each), trains after each, and returns the
/// number of positives after which ≥ 95 % of fresh states got a subgoal within δ (and the
/// accuracy then), or `None` within `max` positives.
fn positives_needed(
    cfg: &LearnedGoalConfig,
    stage: Stage,
    seed: u64,
    max: usize,
) -> (Option<usize>, f64) {
    let mut rng = Rng::seed_from_u64(seed);
    let mut g = RelationalGoals::new(&cfg.clone(), 16, goal_spaces(), &mut rng).unwrap();
    let (c, n) = match stage {
        Stage::LocoTool => (0, 1),
        Stage::ToolHeavy => (1, 2),
    };
    let mut last = 0.0;
    for _ in 0..max {
        let r = rollout(stage, &mut rng);
        g.observe(&r, &mut rng).unwrap();
        g.update(rng.next_u64()).unwrap();
        last = accuracy(&g, stage, &mut rng);
        if last >= 0.95 {
            return (Some(g.positives(c, n)), last);
        }
    }
    (None, last)
}

#[test]
fn loco_to_tool_subgoal_is_the_tool_after_few_positives() {
    let cfg = LearnedGoalConfig::default();
    let mut needed = Vec::new();
    for seed in 0..3 {
        let (n, acc) = positives_needed(&cfg, Stage::LocoTool, seed, 30);
        eprintln!("loco→tool default seed {seed}: positives needed {n:?} (accuracy {acc})");
        needed.push(n.expect("not learned within 30 positives"));
    }
    assert!(needed.iter().all(|&n| n <= 30), "{needed:?}");
}

#[test]
fn tool_to_heavy_puts_agent_and_tool_at_the_heavy_object() {
    let cfg = LearnedGoalConfig::default();
    for seed in 0..2 {
        let (n, acc) = positives_needed(&cfg, Stage::ToolHeavy, seed, 30);
        eprintln!("tool→heavy default seed {seed}: positives needed {n:?} (accuracy {acc})");
        assert!(
            n.is_some_and(|n| n <= 30),
            "seed {seed}: {n:?}, accuracy {acc}"
        );
    }
}

/// The alternatives measured in `docs/components.md` also learn both relations.
#[test]
fn variants_learn_too() {
    let variants: Vec<(&str, LearnedGoalConfig)> = vec![
        (
            "normal init σ=0.01",
            LearnedGoalConfig {
                init: GoalInit::Normal { std: 0.01 },
                ..LearnedGoalConfig::default()
            },
        ),
        (
            "original (γ trainable, ½, lr 1e-4, 100 iters, reset < 20, no PU, first \
             positive, whole rollout, original free coordinates, no L1/L2, touch-state and \
             hand-over labels, all pairs)",
            LearnedGoalConfig {
                pairs: PairCoordinates::All,
                lr: 1e-4,
                iterations: 100,
                l1: 0.0,
                l2: 0.0,
                train_gamma: true,
                half: true,
                reset_below_positives: 20,
                pu_discard: 0.0,
                only_first_positive: true,
                negatives: NegativeSource::WholeRollout,
                free_coordinates: FreeCoordinates::Original,
                surprise_delay: 0,
                switching_state: SwitchingState::HandOver,
                ..LearnedGoalConfig::default()
            },
        ),
    ];
    for (name, cfg) in variants {
        // The original's small steps and its reset below 20 positives need more than 30
        // (one update per positive here; the original also trained in cycles without
        // new positives).
        let max = if cfg.reset_below_positives > 0 {
            80
        } else {
            30
        };
        for (st, stage) in [
            ("loco→tool", Stage::LocoTool),
            ("tool→heavy", Stage::ToolHeavy),
        ] {
            let (n, acc) = positives_needed(&cfg, stage, 10, max);
            eprintln!("variant {name}: {st}: positives needed {n:?} (accuracy {acc})");
            assert!(n.is_some(), "{name} {st}: accuracy {acc}");
        }
    }
}

fn rule_rollout() -> Rollout {
    // Chain [0, 1] over 20 steps: task 0 solved in step 9, task 1 in step 19; task 1's
    // coordinates are surprised in step 5 (while task 0 is active) and in step 13 (in its
    // own segment: task 1's learner getting hold of its object).
    let steps = 20;
    let obs = (0..=steps)
        .flat_map(|t| {
            let mut s = vec![0.0f32; 16];
            s[0] = t as f32;
            s
        })
        .collect();
    let parts = chain_parts(&[0, 1], vec![Some(9), Some(19)], 16, obs, 100, 5);
    with_surprise(parts, &[(5, 1), (13, 1)])
}

fn stored(g: &RelationalGoals, c: usize, n: usize) -> (Vec<f32>, Vec<f32>) {
    let net = g.net(c, n).unwrap();
    let col0 = |b: &RowBuffer| (0..b.len()).map(|i| b.row(i)[0]).collect();
    (col0(&net.positives), col0(&net.negatives))
}

#[test]
fn training_data_follows_suppl_e() {
    let mut rng = Rng::seed_from_u64(0);
    let mk = |cfg: LearnedGoalConfig, rng: &mut Rng| {
        let mut g = RelationalGoals::new(&cfg, 16, goal_spaces(), rng).unwrap();
        g.observe(&rule_rollout(), rng).unwrap();
        g
    };
    let paper = LearnedGoalConfig {
        surprise_delay: 0,
        switching_state: SwitchingState::HandOver,
        ..LearnedGoalConfig::default()
    };
    let g = mk(paper.clone(), &mut rng);
    // 0 → 1, paper: the surprise state s_5 and the switching state s_10 are positives; the
    // undetermined states after the first positive (s_6 … s_9) are discarded.
    let (pos, neg) = stored(&g, 0, 1);
    assert_eq!(pos, vec![5.0, 10.0]);
    assert_eq!(neg, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
    // Default: the surprise labels the state 5 steps on (s_10), the switch the state 5
    // steps after task 1's first surprise in its own segment (s_18); same negatives.
    let g = mk(LearnedGoalConfig::default(), &mut rng);
    let (pos, neg) = stored(&g, 0, 1);
    assert_eq!(pos, vec![10.0, 18.0]);
    assert_eq!(neg, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
    // 0 → 2: no positive, so every state of task 0 is undetermined.
    let (pos, neg) = stored(&g, 0, 2);
    assert!(pos.is_empty());
    assert_eq!(neg, (0..10).map(|t| t as f32).collect::<Vec<_>>());
    // 1 → 0: the states of task 1; 2 → 0: task 2 never ran.
    assert_eq!(stored(&g, 1, 0).1.len(), 10);
    assert_eq!(stored(&g, 2, 0).1.len(), 0);
    // The original's rules: first positive only, negatives from the whole rollout.
    let g = mk(
        LearnedGoalConfig {
            only_first_positive: true,
            negatives: NegativeSource::WholeRollout,
            ..paper
        },
        &mut rng,
    );
    let (pos, neg) = stored(&g, 0, 1);
    assert_eq!(pos, vec![5.0]);
    assert_eq!(neg.len(), 5);
    assert_eq!(stored(&g, 2, 0).1.len(), 20);
}

#[test]
fn pairs_relate_the_goal_spaces_and_old_configs_keep_their_behaviour() {
    let mut rng = Rng::seed_from_u64(0);
    let g =
        RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    // The 5 tasks' coordinates are the first 10 (positions); velocities and flags are in
    // no pair.
    let pairs = g.pairs();
    assert_eq!(pairs.len(), 45);
    assert!(pairs.iter().all(|&(k, l)| k < l && l < 10));
    assert_eq!(g.pair_weights(1, 2).unwrap().len(), 45);
    // The paper's S8: every pair of the 16 coordinates.
    let all = LearnedGoalConfig {
        pairs: PairCoordinates::All,
        ..LearnedGoalConfig::default()
    };
    let g = RelationalGoals::new(&all, 16, goal_spaces(), &mut rng).unwrap();
    assert_eq!(g.pairs().len(), 120);
    // A config that leaves fields out gets the defaults for them (what switching a layer to
    // `kind = "learned"` produces), not the paper's values.
    let partial: LearnedGoalConfig = serde_json::from_str(r#"{"lr": 0.002}"#).unwrap();
    assert_eq!(
        partial,
        LearnedGoalConfig {
            lr: 0.002,
            ..LearnedGoalConfig::default()
        }
    );
}

#[test]
fn pu_rule_drops_the_most_positive_like_candidates() {
    // 10 candidates, keep 8 (20 % discarded): the two highest G go.
    let scores = [0.1, 0.9, 0.2, 0.0, 0.95, 0.3, 0.1, 0.05, 0.4, 0.2];
    let mut kept = least_positive(&scores, 8);
    kept.sort_unstable();
    assert_eq!(kept, vec![0, 2, 3, 5, 6, 7, 8, 9]);
}

#[test]
fn reset_below_positives_reinitialises() {
    let mut rng = Rng::seed_from_u64(1);
    let cfg = LearnedGoalConfig {
        reset_below_positives: 20,
        init: GoalInit::Normal { std: 0.01 },
        ..LearnedGoalConfig::default()
    };
    let mut g = RelationalGoals::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
    let r = rollout(Stage::LocoTool, &mut rng);
    g.observe(&r, &mut rng).unwrap();
    let before = g.learned_state().unwrap().nets[1].clone().unwrap();
    assert!(before.needs_reset);
    g.update(rng.next_u64()).unwrap();
    let after = g.learned_state().unwrap().nets[1].clone().unwrap();
    assert!(!after.needs_reset);
    assert_eq!(after.positives, before.positives);
    // A fresh init plus one update's steps: the Adam step count restarted.
    let it = LearnedGoalConfig::default().iterations as u64;
    assert_eq!(after.adam.t, it);
    g.update(rng.next_u64()).unwrap();
    assert_eq!(
        g.learned_state().unwrap().nets[1].as_ref().unwrap().adam.t,
        2 * it
    );
}

#[test]
fn state_round_trips_and_continues_identically() {
    let mut rng = Rng::seed_from_u64(2);
    let mut a =
        RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    for _ in 0..3 {
        let r = rollout(Stage::LocoTool, &mut rng);
        a.observe(&r, &mut rng).unwrap();
        a.update(rng.next_u64()).unwrap();
    }
    // Built from the same settings (other initial draws), then restored.
    let mut b = RelationalGoals::new(
        &LearnedGoalConfig::default(),
        16,
        goal_spaces(),
        &mut Rng::seed_from_u64(99),
    )
    .unwrap();
    b.restore(&a.state().unwrap()).unwrap();
    assert_eq!(a.learned_state().unwrap(), b.learned_state().unwrap());
    assert_eq!(a.state().unwrap(), b.state().unwrap());
    let r = rollout(Stage::LocoTool, &mut rng);
    let mut rb = Rng::from_state(&rng.state());
    a.observe(&r, &mut rng).unwrap();
    b.observe(&r, &mut rb).unwrap();
    assert_eq!(
        a.update(rng.next_u64()).unwrap(),
        b.update(rb.next_u64()).unwrap()
    );
    assert_eq!(a.state().unwrap(), b.state().unwrap());
    let s = random_state(&mut rng);
    let mut rb = Rng::from_state(&rng.state());
    assert_eq!(
        a.propose(&[0, 1], 0, &s, &mut rng).unwrap(),
        b.propose(&[0, 1], 0, &s, &mut rb).unwrap()
    );
}

#[test]
fn nan_loss_is_an_error_naming_the_network() {
    let mut rng = Rng::seed_from_u64(3);
    let mut g =
        RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    let r = rollout(Stage::LocoTool, &mut rng);
    g.observe(&r, &mut rng).unwrap();
    let before = g.learned_state().unwrap();
    {
        let l = &mut g;
        l.nets[1].as_mut().unwrap().positives.data[0] = f32::NAN;
    }
    let err = g.update(rng.next_u64()).unwrap_err();
    assert!(matches!(err, Error::NonFiniteLoss { .. }), "{err}");
    assert!(err.to_string().contains("goal_proposal[0->1]"), "{err}");
    let after = g.learned_state().unwrap();
    assert_eq!(
        after.nets[1].as_ref().unwrap().w1,
        before.nets[1].as_ref().unwrap().w1
    );
}

#[test]
fn crafted_and_random_alternatives() {
    let mut rng = Rng::seed_from_u64(4);
    let cfg: GoalProposalConfig = serde_json::from_str(r#"{"kind":"crafted"}"#).unwrap();
    let g = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
    let s = random_state(&mut rng);
    assert_eq!(
        g.propose(&[0, 1, 2], 0, &s, &mut rng).unwrap(),
        vec![s[2], s[3]]
    );
    assert_eq!(
        g.propose(&[0, 1, 2], 1, &s, &mut rng).unwrap(),
        vec![s[4], s[5]]
    );
    assert!(g.propose(&[0, 1, 2], 2, &s, &mut rng).is_err());
    let cfg: GoalProposalConfig =
        serde_json::from_str(r#"{"kind":"random","low":-2,"high":3}"#).unwrap();
    let g = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
    for _ in 0..100 {
        let p = g.propose(&[0, 1], 0, &s, &mut rng).unwrap();
        assert!(p.iter().all(|x| (-2.0..3.0).contains(x)), "{p:?}");
    }
    assert!(serde_json::from_str::<GoalProposalConfig>(r#"{"kind":"crafted","a":1}"#).is_err());
    assert!(serde_json::from_str::<GoalProposalConfig>(r#"{"kind":"learned","gama":1}"#).is_err());
    let l: GoalProposalConfig =
        serde_json::from_str(r#"{"kind":"learned","init":{"kind":"normal","std":0.1}}"#).unwrap();
    assert!(matches!(
        l,
        GoalProposalConfig::Learned(LearnedGoalConfig {
            init: GoalInit::Normal { .. },
            ..
        })
    ));
}

#[test]
fn untrained_zero_noise_network_proposes_finite_points() {
    let mut rng = Rng::seed_from_u64(5);
    let g =
        RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    let s = random_state(&mut rng);
    let p = g.propose(&[0, 1], 0, &s, &mut rng).unwrap();
    assert!(p.iter().all(|x| x.is_finite()), "{p:?}");
    assert_eq!(g.value(0, 1, &s).unwrap(), Some(1.0));
}

/// A non-finite weight must be an error, not an endless SVD (nalgebra's `svd()` has no
/// iteration limit); corrupt buffers are errors, not panics. The test terminates because
/// the code rejects the input.
#[test]
fn corrupt_state_is_an_error_not_a_hang() {
    let mut rng = Rng::seed_from_u64(4);
    let mut g =
        RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    let r = rollout(Stage::LocoTool, &mut rng);
    g.observe(&r, &mut rng).unwrap();
    g.update(rng.next_u64()).unwrap();
    let good = g.learned_state().unwrap();
    let fresh = || {
        RelationalGoals::new(
            &LearnedGoalConfig::default(),
            16,
            goal_spaces(),
            &mut Rng::seed_from_u64(0),
        )
        .unwrap()
    };
    fresh().restore(&encode_state(&good).unwrap()).unwrap();
    let net = |s: &mut LearnedGoalsState| s.nets[1].as_mut().unwrap().clone();
    let mut corrupt = Vec::new();
    for v in [f32::NAN, f32::INFINITY] {
        let mut s = good.clone();
        s.nets[1].as_mut().unwrap().w1[0] = v;
        corrupt.push(s);
    }
    let mut s = good.clone();
    s.nets[1].as_mut().unwrap().beta = f32::NAN;
    corrupt.push(s);
    let mut s = good.clone();
    let mut n = net(&mut s);
    n.positives.width = 15;
    s.nets[1] = Some(n);
    corrupt.push(s);
    let mut s = good.clone();
    let mut n = net(&mut s);
    n.negatives.next = n.negatives.capacity;
    s.nets[1] = Some(n);
    corrupt.push(s);
    let mut s = good.clone();
    let mut n = net(&mut s);
    n.positives.data.push(0.0);
    s.nets[1] = Some(n);
    corrupt.push(s);
    let mut s = good.clone();
    let mut n = net(&mut s);
    n.negatives.capacity = 1;
    s.nets[1] = Some(n);
    corrupt.push(s);
    for s in corrupt {
        let mut target = fresh();
        let untouched = target.learned_state().unwrap();
        let err = target.restore(&encode_state(&s).unwrap()).err();
        assert_eq!(target.learned_state().unwrap(), untouched);
        match err {
            Some(Error::State { component, .. }) => {
                assert_eq!(component, "goal_proposal[0->1]")
            }
            other => panic!("corrupt state gave {other:?}"),
        }
    }
    // A network that diverged in memory: propose reports it instead of looping.
    {
        let l = &mut g;
        let net = l.nets[1].as_mut().unwrap();
        let bad = net.w1.as_tensor().affine(0.0, f64::NAN).unwrap();
        net.w1.set(&bad).unwrap();
        net.refresh_host().unwrap();
    }
    let err = g
        .propose(&[0, 1], 0, &random_state(&mut rng), &mut rng)
        .unwrap_err()
        .to_string();
    assert!(err.contains("goal_proposal[0->1]"), "{err}");
}

/// `propose` leaves a subgoal outside the arena when the network's offsets say so;
/// `propose_within` clamps it, for every kind.
#[test]
fn goal_bounds_clamp_subgoals() {
    let mut rng = Rng::seed_from_u64(6);
    let (lo, hi) = (vec![-9.0f32; 16], vec![9.0f32; 16]);
    let bounds = GoalBounds::new(lo.clone(), hi.clone()).unwrap();
    // Learned: only the pair (agent.x, tool.x) with agent.x − 20 = 0, i.e. s*_agent.x = 20.
    let mut g =
        RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    {
        let l = &mut g;
        let p = l.pairs.iter().position(|&pr| pr == (0, 2)).unwrap();
        let net = l.nets[1].as_mut().unwrap();
        for (var, value) in [(&net.w1, 1.0f32), (&net.w3, -20.0)] {
            let mut v = vec![0.0f32; var.elem_count()];
            v[p] = value;
            var.set(&Tensor::from_vec(v, var.shape(), var.device()).unwrap())
                .unwrap();
        }
        net.refresh_host().unwrap();
    }
    let g = GoalProposal::from_impl(Box::new(g)).unwrap();
    let s = random_state(&mut rng);
    let free = g
        .propose(&[0, 1], 0, &s, &mut Rng::seed_from_u64(1))
        .unwrap();
    assert!((free[0] - 20.0).abs() < 1e-3, "{free:?}");
    let held = g
        .propose_within(&[0, 1], 0, &s, &bounds, &mut Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(held[0], 9.0);
    assert_eq!(held[1], free[1].clamp(-9.0, 9.0));

    // Random kind: every coordinate inside a narrower box.
    let cfg = GoalProposalConfig::Random(RandomGoalConfig::default());
    let r = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
    let narrow = GoalBounds::new(vec![-3.0; 16], vec![3.0; 16]).unwrap();
    let mut at_edge = 0;
    for _ in 0..50 {
        let goal = r.propose_within(&[0, 1], 0, &s, &narrow, &mut rng).unwrap();
        assert!(goal.iter().all(|v| (-3.0..=3.0).contains(v)), "{goal:?}");
        at_edge += goal.iter().filter(|v| v.abs() == 3.0).count();
    }
    assert!(at_edge > 0);

    // Crafted kind: the tool at x = 15 (outside) gives the agent the goal x = 15. The goal
    // lives in the current task's space (agent.x), so only that coordinate's bound applies.
    let mut s2 = s.clone();
    s2[2] = 15.0;
    let c = GoalProposal::new(
        &GoalProposalConfig::Crafted(CraftedGoalConfig {}),
        16,
        goal_spaces(),
        &mut rng,
    )
    .unwrap();
    let mut b = GoalBounds::new(vec![f32::NEG_INFINITY; 16], vec![f32::INFINITY; 16]).unwrap();
    let mut x = |b: &GoalBounds| c.propose_within(&[0, 1], 0, &s2, b, &mut rng).unwrap()[0];
    assert_eq!(x(&b), 15.0);
    b.upper[2] = 9.0;
    assert_eq!(x(&b), 15.0);
    b.upper[0] = 9.0;
    assert_eq!(x(&b), 9.0);

    assert!(GoalBounds::new(vec![1.0], vec![0.0]).is_err());
    assert!(GoalBounds::new(vec![f32::NAN], vec![0.0]).is_err());
    assert!(GoalBounds::new(vec![0.0; 2], vec![1.0; 3]).is_err());
    let short = GoalBounds::new(vec![0.0; 15], vec![1.0; 15]).unwrap();
    assert!(g.propose_within(&[0, 1], 0, &s, &short, &mut rng).is_err());
    // Stored bounds are checked as they are read, so proposing need not check them again.
    let ok: GoalBounds = serde_json::from_str(r#"{"lower": [0.0], "upper": [1.0]}"#).unwrap();
    assert_eq!(ok, GoalBounds::new(vec![0.0], vec![1.0]).unwrap());
    for bad in [
        r#"{"lower": [1.0], "upper": [0.0]}"#,
        r#"{"lower": [0.0, 0.0], "upper": [1.0]}"#,
    ] {
        let e = serde_json::from_str::<GoalBounds>(bad).unwrap_err();
        assert!(e.to_string().contains("goal_bounds"), "{bad}: {e}");
    }
}

/// Once the negative buffer is full, random replacement keeps negatives of old rollouts
/// (original `SimpleBuffer`); FIFO keeps only the latest.
#[test]
fn full_negative_buffer_replaces_at_random() {
    let survivors = |replacement: Replacement| {
        let cfg = LearnedGoalConfig {
            negative_capacity: 100,
            negative_replacement: replacement,
            ..LearnedGoalConfig::default()
        };
        let mut rng = Rng::seed_from_u64(9);
        let mut g = RelationalGoals::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
        let first = rollout(Stage::LocoTool, &mut rng);
        g.observe(&first, &mut rng).unwrap();
        for _ in 0..4 {
            let r = rollout(Stage::LocoTool, &mut rng);
            g.observe(&r, &mut rng).unwrap();
        }
        let l = &g;
        let neg = &l.net(0, 1).unwrap().negatives;
        assert_eq!(neg.len(), 100);
        neg.validate(16, 100).unwrap();
        let old = (0..first.len() + 1)
            .map(|t| first.obs(t))
            .collect::<Vec<_>>();
        (0..neg.len())
            .filter(|&i| old.contains(&neg.row(i)))
            .count()
    };
    let (random, fifo) = (survivors(Replacement::Random), survivors(Replacement::Fifo));
    eprintln!("negatives of the first of 5 rollouts kept: random {random}, fifo {fifo}");
    assert_eq!(fifo, 0);
    assert!(random >= 5, "random replacement kept {random}");
}

/// Each network trains on its own stream `Rng::derive(base, &[c, n])`: training
/// `(1, 2)` alone gives exactly what the full `update` gave it, although `(0, 1)` was
/// trained before it there (with one shared stream it would see other batches).
#[test]
fn each_network_trains_on_its_own_stream() {
    let build = || {
        let mut rng = Rng::seed_from_u64(7);
        let mut g =
            RelationalGoals::new(&LearnedGoalConfig::default(), 16, goal_spaces(), &mut rng)
                .unwrap();
        for stage in [Stage::LocoTool, Stage::ToolHeavy] {
            let r = rollout(stage, &mut rng);
            g.observe(&r, &mut rng).unwrap();
        }
        g
    };
    let mut all = build();
    let trained = all.update(123).unwrap();
    let nets: Vec<(usize, usize)> = trained.iter().map(|l| (l.current, l.next)).collect();
    assert!(nets.contains(&(0, 1)) && nets.contains(&(1, 2)), "{nets:?}");
    let mut alone = build();
    {
        let l = &mut alone;
        l.train_net(1, 2, &mut Rng::derive(123, &[1, 2])).unwrap();
    }
    let w = |g: &RelationalGoals| {
        let n = g.learned_state().unwrap().nets[7].clone().unwrap();
        (n.w1, n.w2, n.w3)
    };
    assert_eq!(w(&all), w(&alone));
    // The host cache used by `propose` follows the trained weights.
    let l = &all;
    let net = l.net(1, 2).unwrap();
    assert_eq!(net.host[0], w(&all).0);
}
