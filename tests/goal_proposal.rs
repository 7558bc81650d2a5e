//! Goal proposal G (Suppl. A.5–A.6, E, Eqs. S8–S10) driven by real arena rollouts of the
//! chain machinery: the positives are the states at real pickups and attachments (the
//! physics' possession events stand in for the forward model's surprise, which is measured on
//! its own) and at real hand-overs; the proposals are scored on states the arena produces,
//! against the ideal subgoal (agent at the tool; tool at the heavy object).

use cwyc_core::experiment::ConfigLayers;
use cwyc_core::goal_proposal::{
    GoalProposalConfig, LearnedGoalConfig, PairCoordinates, RandomGoalConfig, SwitchingState,
};
use cwyc_core::{ActRequest, Controller, RolloutSpec};
use cwyc_core::{Agent, experiment::SubgoalProbes};
use cwyc_core::{GoalProposal, GoalSpace, Rng, Rollout};
use cwyc_env::Arena;
use cwyc_env::scripted::Scripted;
use cwyc_env::scripted::scripted_action;

const LOCO: usize = 0;
const TOOL_TASK: usize = 1;
const HEAVY_TASK: usize = 2;
/// Object indices.
const TOOL: usize = 0;
const HEAVY: usize = 1;

/// One scripted episode of `task` on `seed`: every observation and the transition in which
/// the tool was picked up.
struct Played {
    obs: Vec<f32>,
    tool_at: Option<usize>,
}

fn play(arena: &mut Arena, seed: u64, task: usize, steps: usize) -> Played {
    let mut obs = arena.reset(seed).unwrap().to_vec();
    let mut tool_at = None;
    for t in 0..steps {
        let a = scripted_action(arena, task);
        obs.extend_from_slice(arena.step(&a).unwrap());
        if tool_at.is_none() && arena.is_held(TOOL) {
            tool_at = Some(t);
        }
    }
    Played { obs, tool_at }
}

/// A rollout of the real chain machinery: the crafted preset's B (locomotion → tool → heavy)
/// and G (subgoal = the next object's position), scripted low-level control, and as surprise
/// the physics' possession events (the transition in which an object's `held` flag flips is
/// surprising in that object's goal space). G's positives are then what Suppl. E labels in a
/// working chain: the state at the pickup or attachment (agent or tool touching the object,
/// 1.1–1.2 from its centre) and the switching state after a hand-over (the object pulled onto
/// the agent).
fn real_rollout(agent: &Agent, arena: &mut Arena, seed: u64) -> Rollout {
    let spec = RolloutSpec {
        final_task: Some(HEAVY_TASK),
        ..RolloutSpec::default()
    };
    let mut rng = Rng::seed_from_u64(seed);
    let mut r = agent
        .rollout_with(&Scripted, arena, seed, &spec, &mut rng)
        .unwrap()
        .rollout;
    possession_surprise(&mut r);
    r
}

/// Marks the transitions in which the tool's or the heavy object's `held` flag flips as
/// surprising in that object's goal space.
fn possession_surprise(r: &mut Rollout) {
    let n = r.obs_dim();
    let mut mask = r.surprise().clone();
    for t in 0..r.len() {
        for (object, task) in [(TOOL, TOOL_TASK), (HEAVY, HEAVY_TASK)] {
            let flag = 2 * 5 + 2 + object; // agent, 4 objects, agent velocity, then the flags
            let (before, after) = (
                r.observations()[t * n + flag],
                r.observations()[(t + 1) * n + flag],
            );
            if before == 0.0 && after == 1.0 {
                mask.set(t, task, true);
            }
        }
    }
    r.set_surprise(mask).unwrap();
}

/// The median (upper of the two middle values; NaN when empty).
fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f32::NAN)
}

fn dist(a: &[f32], b: &[f32]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// A fresh `crafted` agent (its B and G run the chains), an arena, the observation size and
/// the tasks' goal spaces.
fn crafted() -> (Agent, Arena, usize, Vec<GoalSpace>) {
    crafted_with(&[])
}

/// [`crafted`] with `--set` layers.
fn crafted_with(sets: &[&str]) -> (Agent, Arena, usize, Vec<GoalSpace>) {
    let config = ConfigLayers {
        preset: Some("crafted".into()),
        sets: sets.iter().map(|s| s.to_string()).collect(),
        ..ConfigLayers::default()
    }
    .resolve::<cwyc_env::ArenaConfig>()
    .unwrap();
    let agent = cwyc_core::experiment::world::build(&config).unwrap();
    let arena = Arena::new(config.env.clone()).unwrap();
    let n = arena.obs_dim();
    let spaces = arena.tasks().iter().map(|t| t.goal_space.clone()).collect();
    (agent, arena, n, spaces)
}

/// Trains G on real rollouts one at a time and returns, after each, its positives, the
/// fraction of `eval` states whose proposed subgoal is within δ of the ideal one, and the
/// median distance.
fn learn_curve(
    stage: usize,
    episodes: u64,
    eval: &[Vec<f32>],
    seed: u64,
) -> Vec<(usize, f64, f32)> {
    let (agent, mut arena, n, spaces) = crafted();
    let mut rng = Rng::seed_from_u64(seed);
    let cfg = GoalProposalConfig::Learned(LearnedGoalConfig::default());
    let mut g = GoalProposal::new(&cfg, n, spaces, &mut rng).unwrap();
    let (chain, pos, current, next) = if stage == LOCO {
        (vec![LOCO, TOOL_TASK], 0, LOCO, TOOL_TASK)
    } else {
        (vec![TOOL_TASK, HEAVY_TASK], 0, TOOL_TASK, HEAVY_TASK)
    };
    let mut curve = Vec::new();
    for e in 0..episodes {
        let r = real_rollout(&agent, &mut arena, 1000 * seed + e);
        assert_eq!(r.chain(), vec![LOCO, TOOL_TASK, HEAVY_TASK]);
        assert!(r.final_success(), "the crafted chain solves the heavy task");
        g.observe(&r, &mut rng).unwrap();
        g.update(rng.next_u64()).unwrap();
        let mut ok = 0;
        let mut d_all = Vec::new();
        for s in eval {
            let goal = g.propose(&chain, pos, s, &mut rng).unwrap();
            // Ideal: the agent at the tool (loco→tool); the tool at the heavy object.
            let ideal = if stage == LOCO { &s[2..4] } else { &s[4..6] };
            let d = dist(&goal, ideal);
            d_all.push(d);
            ok += (d <= 1.0) as usize;
        }
        curve.push((
            g.positives(current, next),
            ok as f64 / eval.len() as f64,
            median(d_all),
        ));
    }
    curve
}

/// States the arena produces where the relation matters: fresh starts (loco→tool), and states
/// right after the tool was pulled onto the agent (tool→heavy).
fn eval_states(stage: usize) -> Vec<Vec<f32>> {
    let mut arena = Arena::from_preset("tool-use").unwrap();
    let n = arena.obs_dim();
    (0..40u64)
        .map(|k| {
            let seed = 900_000 + k;
            if stage == LOCO {
                arena.reset(seed).unwrap().to_vec()
            } else {
                let p = play(&mut arena, seed, TOOL_TASK, 1600);
                let t = p.tool_at.expect("tool picked up") + 10;
                p.obs[t * n..(t + 1) * n].to_vec()
            }
        })
        .collect()
}

/// The positives after which G proposed the ideal subgoal within δ in ≥ 90 % of the states,
/// and whether it stayed there for every later rollout.
fn positives_needed(stage: usize, seed: u64) -> (Option<usize>, bool) {
    let eval = eval_states(stage);
    let curve = learn_curve(stage, 30, &eval, seed);
    for (positives, acc, median) in &curve {
        eprintln!(
            "stage {stage} seed {seed}: {positives} positives, {acc:.2} within δ, median distance {median:.2}"
        );
    }
    match curve.iter().position(|c| c.1 >= 0.9) {
        Some(k) => (Some(curve[k].0), curve[k..].iter().all(|c| c.1 >= 0.9)),
        None => (None, false),
    }
}

// Each real rollout gives each relation two positives (the touch and the hand-over), so 40
// positives are 20 rollouts; Suppl. E reports learning from ≲ 10–30.

#[test]
fn g_learns_loco_to_tool_from_real_pickups() {
    for seed in 0..2 {
        let (n, stays) = positives_needed(LOCO, seed);
        assert!(
            n.is_some_and(|n| n <= 40) && stays,
            "seed {seed}: G(loco→tool) did not propose the tool within δ in 90 % of start states \
             for good within 40 real positives ({n:?}, stays {stays})"
        );
    }
}

#[test]
fn g_learns_tool_to_heavy_from_real_attachments() {
    for seed in 0..2 {
        let (n, stays) = positives_needed(HEAVY_TASK, seed);
        assert!(
            n.is_some_and(|n| n <= 40) && stays,
            "seed {seed}: G(tool→heavy) did not propose the heavy object within δ in 90 % of \
             carrying states for good within 40 real positives ({n:?}, stays {stays})"
        );
    }
}

/// The logged measurement of G's error against its positives (`Agent::subgoal_gap`, the
/// `/goal_proposal/weights` fields): zero for the crafted G, which proposes the ideal subgoal;
/// far for a G that has learned nothing (its subgoal is the agent's own position); within δ
/// once G has learned loco→tool from real pickups; nothing for random goals.
#[test]
fn subgoal_gap_follows_what_g_has_learned() {
    let (mut agent, mut arena, n, spaces) = crafted();
    let probes = eval_states(LOCO);
    let crafted_gap = agent
        .subgoal_gap(LOCO, TOOL_TASK, &probes)
        .unwrap()
        .unwrap();
    assert_eq!(
        (crafted_gap.mean_distance, crafted_gap.within_delta),
        (0.0, 1.0)
    );
    assert!(agent.subgoal_gap(LOCO, TOOL_TASK, &[]).unwrap().is_none());

    let mut rng = Rng::seed_from_u64(0);
    let random = GoalProposalConfig::Random(RandomGoalConfig::default());
    agent.goals = GoalProposal::new(&random, n, spaces.clone(), &mut rng).unwrap();
    assert!(
        agent
            .subgoal_gap(LOCO, TOOL_TASK, &probes)
            .unwrap()
            .is_none()
    );

    let learned = GoalProposalConfig::Learned(LearnedGoalConfig::default());
    agent.goals = GoalProposal::new(&learned, n, spaces.clone(), &mut rng).unwrap();
    let fresh = agent
        .subgoal_gap(LOCO, TOOL_TASK, &probes)
        .unwrap()
        .unwrap();
    assert!(
        fresh.mean_distance > 2.0 && fresh.within_delta < 0.2,
        "an untrained G is far from the tool: {fresh:?}"
    );
    let (chainer, _, _, _) = crafted();
    let mut g = std::mem::replace(
        &mut agent.goals,
        GoalProposal::new(&random, n, spaces, &mut rng).unwrap(),
    );
    for e in 0..30u64 {
        let r = real_rollout(&chainer, &mut arena, 7_000 + e);
        g.observe(&r, &mut rng).unwrap();
        g.update(rng.next_u64()).unwrap();
    }
    agent.goals = g;
    let trained = agent
        .subgoal_gap(LOCO, TOOL_TASK, &probes)
        .unwrap()
        .unwrap();
    assert!(
        trained.within_delta >= 0.9 && trained.mean_distance < 1.0,
        "G trained on 30 real rollouts proposes the tool: {trained:?}"
    );
}

/// Where the logged G error is measured: loco → tool on start states (nothing held), tool →
/// heavy on the crafted chain's hand-over states (the tool just picked up, next to the agent),
/// a network no crafted chain uses on start states; the same states for the same seed.
#[test]
fn subgoal_probes_are_where_each_network_is_used() {
    let config = crate::chains::config("cwyc", &[]);
    let probes = SubgoalProbes::new(&config, 8).unwrap();
    let held = |s: &[f32], object: usize| s[2 * 5 + 2 + object] == 1.0;
    let starts = probes.for_pair(LOCO, TOOL_TASK);
    assert_eq!(starts.len(), 8);
    assert!(starts.iter().all(|s| !held(s, TOOL) && !held(s, HEAVY)));
    let handed = probes.for_pair(TOOL_TASK, HEAVY_TASK);
    assert_eq!(handed.len(), 8);
    for s in handed {
        assert!(held(s, TOOL) && !held(s, HEAVY), "{s:?}");
        assert!(
            dist(&s[0..2], &s[2..4]) < 1.5,
            "the tool is at the agent: {s:?}"
        );
    }
    assert_eq!(probes.for_pair(HEAVY_TASK, TOOL_TASK), starts);
    let again = SubgoalProbes::new(&config, 8).unwrap();
    assert_eq!(again.for_pair(TOOL_TASK, HEAVY_TASK), handed);
}

/// The pipeline of Fig. 2 on real rollouts: the forward model, trained on the chain's
/// rollouts as the loop trains it, labels them with surprise (S13–S14), and G(loco → tool)
/// learns from those positives and the hand-overs: it must propose the tool within δ in ≥ 90 %
/// of fresh start states within 40 positives and stay there. (With the paper's forward-model
/// training, lr 10⁻⁴ and 100 iterations per update, the model was still so poor that surprise
/// fired on the random and the locked heavy object as often as on the tool, and G lost the
/// relation after ≈ 50 positives.)
///
/// The arena carries held objects with their full mass here (`held_mass_fraction = 1`, the
/// default until `3bad55b`), the physics this fixture was measured on: 0.88 within δ at 29
/// positives, 1.00 from 32 on. With today's default 0.01 the same pipeline reaches 0.93 at 41
/// positives (1.00 from 44 on). Not because surprise misses pickups: it flags every own
/// pickup of the tool under both physics (`tests/surprise.rs`; what light carrying removes
/// are the tool's flags at the heavy object's attachment, which lie in the tool's segment and
/// are no loco → tool positives). Why the same number of positives teaches G more slowly
/// there is open (`docs/results.md`); the training runs measure G's error against its
/// positives directly (`subgoal_error` of the log).
#[test]
fn forward_model_surprise_and_hand_overs_teach_loco_to_tool() {
    use cwyc_core::{ForwardModel, ForwardModelConfig};
    let (agent, mut arena, n, spaces) = crafted_with(&["env.physics.held_mass_fraction=1.0"]);
    let mut rng = Rng::seed_from_u64(3);
    let mut fm = ForwardModel::new(
        &ForwardModelConfig::default(),
        n,
        2,
        spaces.clone(),
        &mut rng,
    )
    .unwrap();
    let cfg = GoalProposalConfig::Learned(LearnedGoalConfig::default());
    let mut g = GoalProposal::new(&cfg, n, spaces, &mut rng).unwrap();
    let eval = eval_states(LOCO);
    let mut counts = [0usize; 5];
    let mut reached: Option<usize> = None;
    for e in 0..30u64 {
        let mut r = real_rollout(&agent, &mut arena, 50_000 + e);
        let s = fm.surprise(&r).unwrap();
        for (k, c) in counts.iter_mut().enumerate() {
            *c += s.count(k);
        }
        r.set_surprise(s).unwrap();
        fm.observe(&r).unwrap();
        fm.update(&mut rng).unwrap();
        g.observe(&r, &mut rng).unwrap();
        g.update(rng.next_u64()).unwrap();
        let ok = eval
            .iter()
            .filter(|s| {
                dist(
                    &g.propose(&[LOCO, TOOL_TASK], 0, s, &mut rng).unwrap(),
                    &s[2..4],
                ) <= 1.0
            })
            .count();
        let last = ok as f64 / eval.len() as f64;
        let positives = g.positives(LOCO, TOOL_TASK);
        match (reached, last >= 0.9) {
            (None, true) => reached = Some(positives),
            (Some(n), false) => panic!("G(loco→tool) reached 0.9 at {n} positives, fell to {last}"),
            _ => {}
        }
        eprintln!(
            "rollout {e}: {} positives, {last:.2} within δ, surprise steps per task so far {counts:?}",
            g.positives(LOCO, TOOL_TASK)
        );
    }
    assert!(
        reached.is_some_and(|n| n <= 40),
        "G(loco→tool) within δ in ≥ 90 % of the start states after {reached:?} positives"
    );
    // Surprise stayed where the chain acts: the random object was flagged 7 times, all in the
    // first 4 rollouts (the counts are cumulative).
    assert!(counts[4] <= 10, "random object flagged {} times", counts[4]);
}

/// Scripted control with a tool learner that can carry the tool but fetch it only from
/// nearby: the tool task acts only while the tool is held or within `reach` of the agent, and
/// stands still otherwise. (Measured for the SAC tool learner of a `cwyc` run at 3·10⁶ steps:
/// its segment succeeded in 52 of 80 chains handed over 1.9 from the tool; the SAC baseline
/// never solved the tool from the start.)
struct NearbyToolLearner {
    reach: f32,
}

impl Controller<Arena> for NearbyToolLearner {
    fn act(&self, r: &ActRequest<'_, Arena>, rng: &mut Rng) -> cwyc_core::Result<Vec<f32>> {
        if r.task == TOOL_TASK && !r.env.is_held(TOOL) {
            let d = dist(&r.obs[0..2], &r.obs[2..4]);
            if d > self.reach {
                return Ok(vec![0.0, 0.0]);
            }
        }
        Scripted.act(r, rng)
    }
}

/// G driving its own chains (the loop of a `cwyc` run, with scripted control for the
/// learners): even episodes are locomotion toward a goal near the tool, approached from the
/// start at the centre as the arena's agent does, so the agent bumps into the tool on the way
/// (the surprise positives); odd episodes run `locomotion → tool → heavy` with G's subgoals and
/// the nearby-only tool learner, so a hand-over short of the tool succeeds only if it is close
/// enough (the switching positives). Returns, after each episode, the positives of
/// G(loco → tool), the median distance of its subgoal from the tool over fresh start states,
/// and the median distance between agent and tool at the last 5 hand-overs.
fn self_driven(cfg: LearnedGoalConfig, seed: u64, episodes: u64) -> Vec<(usize, f32, f32, f32)> {
    let (mut agent, mut arena, n, spaces) = crafted();
    let mut rng = Rng::seed_from_u64(seed);
    agent.goals =
        GoalProposal::new(&GoalProposalConfig::Learned(cfg), n, spaces, &mut rng).unwrap();
    let eval = eval_states(LOCO);
    let eval_heavy = eval_states(HEAVY_TASK);
    let controller = NearbyToolLearner { reach: 2.5 };
    let mut gaps = Vec::new();
    let mut curve = Vec::new();
    for e in 0..episodes {
        let env_seed = 70_000 + 1000 * seed + e;
        let spec = if e % 2 == 0 {
            let start = arena.reset(env_seed).unwrap().to_vec();
            let (ox, oy) = (rng.uniform_range(-1.5, 1.5), rng.uniform_range(-1.5, 1.5));
            RolloutSpec {
                final_task: Some(LOCO),
                final_goal: Some(vec![start[2] + ox, start[3] + oy]),
                ..RolloutSpec::default()
            }
        } else {
            RolloutSpec {
                final_task: Some(HEAVY_TASK),
                ..RolloutSpec::default()
            }
        };
        let mut r = agent
            .rollout_with(&controller, &mut arena, env_seed, &spec, &mut rng)
            .unwrap()
            .rollout;
        possession_surprise(&mut r);
        if r.chain().len() > 1
            && let Some(t) = r.solved_at()[0]
        {
            gaps.push(dist(&r.obs(t + 1)[0..2], &r.obs(t + 1)[2..4]));
        }
        agent.goals.observe(&r, &mut rng).unwrap();
        agent.goals.update(rng.next_u64()).unwrap();
        // Median distance of the subgoal at chain position `pos` from the ideal one (the
        // coordinates `ideal` of each state).
        let mut error = |states: &[Vec<f32>], pos: usize, ideal: std::ops::Range<usize>| {
            median(
                states
                    .iter()
                    .map(|s| {
                        let goal = agent
                            .goals
                            .propose(&[LOCO, TOOL_TASK, HEAVY_TASK], pos, s, &mut rng)
                            .unwrap();
                        dist(&goal, &s[ideal.clone()])
                    })
                    .collect(),
            )
        };
        let loco = error(&eval, 0, 2..4);
        let heavy = error(&eval_heavy, 1, 4..6);
        curve.push((
            agent.goals.positives(LOCO, TOOL_TASK),
            loco,
            median(gaps[gaps.len().saturating_sub(5)..].to_vec()),
            heavy,
        ));
    }
    curve
}

/// The feedback loop of a real run: with the paper's labels (the touch state and the
/// hand-over state) the touches, all on the centre side of the tool, teach a scale relation
/// whose subgoal lies short of the tool, locomotion hands over before the pickup and those
/// hand-overs become positives that keep it (measured in a `cwyc` run: subgoal 1.1–1.2 from
/// the tool, hand-over gap 1.9). With the defaults (`surprise_delay`, `first_response`,
/// goal-space pairs) the subgoal converges onto the tool and locomotion hands over with the
/// tool held. (The paper's G is printed beside it for comparison.)
#[test]
fn g_driving_its_own_chains_proposes_the_tool_itself() {
    let paper = LearnedGoalConfig {
        surprise_delay: 0,
        pairs: PairCoordinates::All,
        switching_state: SwitchingState::HandOver,
        pu_discard: 0.2,
        l1: 1e-5,
        iterations: 30,
        ..LearnedGoalConfig::default()
    };
    for seed in 0..2 {
        let mut last = Vec::new();
        for (name, cfg) in [
            ("paper", paper.clone()),
            ("default", LearnedGoalConfig::default()),
        ] {
            let curve = self_driven(cfg, seed, 80);
            for (e, (p, d, gap, h)) in curve.iter().enumerate() {
                eprintln!(
                    "{name} seed {seed} episode {e}: {p} positives, subgoal {d:.2} from the tool, hand-over gap {gap:.2}; tool→heavy subgoal {h:.2} from the heavy object"
                );
            }
            last.push(curve[70..].to_vec());
        }
        let tail = &last[1];
        assert!(
            tail.iter().all(|c| c.1 <= 0.5 && c.2 <= 0.5),
            "seed {seed}: G(loco→tool) subgoal or hand-overs not at the tool in the last 10 \
             episodes (positives, subgoal error, hand-over gap): {tail:?}"
        );
    }
}
