//! The hierarchy on worlds other than the arena (`tests/worlds`): surprise on the enabling
//! event, B's true edge, G's subgoals, hand-overs and competence.

mod worlds;

use cwyc_core::{Agent, AgentConfig, GoalLearner, SuccessTracker, TaskSpec};
use worlds::{PointMass, StickyKey, SurpriseScore, TestWorld};

fn small() -> AgentConfig {
    let mut c = AgentConfig {
        rollouts: 4,
        ..AgentConfig::default()
    };
    c.sac.hidden = vec![64, 64];
    c.sac.train_iterations = 40;
    c.sac.batch_size = 128;
    c
}

/// Knobs of the ignored diagnostics only (also `SEED`, `CYCLES`):
/// `SURPRISE=gaussian|robust|running`, `MIN_JUMP`, `BURN_IN`; `CRAFTED` (the true graph and
/// the ideal subgoals), `CRAFTED_B`, `CRAFTED_G` (one of them); `REWARD_SCALE`, `SAC_ITERS`,
/// `ALPHA`, `BUFFER` (SAC's replay capacity), `DISCOUNT`, `TLT` (time limit as terminal),
/// `DELTA_REWARD` (`sac.reward_unit = "delta"`);
/// `HANDOVER` prints where hand-overs left the agent and the success from there; `PROBE_STEPS`
/// the probe's episode length (default `T_T − 5`); `PROBE` prints the enabled learner's own success
/// from hand-over-like starts each window; `SMALL_FM` (a 32-wide forward model with 20 updates per cycle); `DUMP_FINAL` prints
/// the enabled task's final-task rollouts of the last 8 cycles, `DUMP` the flagged steps of the
/// last 8 cycles' rollouts (positions and distance of the first two objects).
fn knobs(mut c: AgentConfig, names: [&str; 2]) -> AgentConfig {
    let crafted = std::env::var("CRAFTED").is_ok();
    if crafted || std::env::var("CRAFTED_B").is_ok() {
        // The upper baseline: the true graph and (below) the ideal subgoals, so only the low
        // level learns; `CRAFTED_B` / `CRAFTED_G` give one of the two.
        c.planner = cwyc_core::PlannerConfig::Crafted(cwyc_core::planner::CraftedPlannerConfig {
            edges: vec![
                ["start".into(), names[0].into()],
                [names[0].into(), names[1].into()],
            ],
        });
    }
    if crafted || std::env::var("CRAFTED_G").is_ok() {
        c.goal_proposal = cwyc_core::GoalProposalConfig::Crafted(Default::default());
    }
    if let Ok(v) = std::env::var("REWARD_SCALE") {
        c.sac.reward_scale = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("SAC_ITERS") {
        c.sac.train_iterations = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("BUFFER") {
        c.sac.buffer_size = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("DISCOUNT") {
        c.sac.discount = v.parse().unwrap();
    }
    if std::env::var("DELTA_REWARD").is_ok() {
        c.sac.reward_unit = cwyc_core::sac::RewardUnit::Delta;
    }
    if std::env::var("TLT").is_ok() {
        c.sac.time_limit_as_terminal = true;
    }
    if let Ok(v) = std::env::var("ALPHA") {
        c.sac.entropy = cwyc_core::sac::Entropy::Fixed {
            alpha: v.parse().unwrap(),
        };
    }
    if std::env::var("SMALL_FM").is_ok() {
        c.forward_model.iterations = 20;
        c.forward_model.hidden = vec![32];
        if let cwyc_core::GoalProposalConfig::Learned(g) = &mut c.goal_proposal {
            g.iterations = 10;
        }
    }
    if let Ok(kind) = std::env::var("SURPRISE") {
        let min_jump = std::env::var("MIN_JUMP").map_or(0.01, |v| v.parse().unwrap());
        c.forward_model.surprise = match kind.as_str() {
            "running" => cwyc_core::SurpriseConfig::RunningError {
                sigmas: 5.0,
                burn_in_updates: std::env::var("BURN_IN").map_or(49, |v| v.parse().unwrap()),
            },
            "robust" => cwyc_core::SurpriseConfig::RobustDerivative {
                sigmas: 5.0,
                min_jump,
                burn_in_updates: 0,
            },
            "gaussian" => cwyc_core::SurpriseConfig::Derivative {
                sigmas: 5.0,
                min_jump,
                burn_in_updates: 0,
                short_rollouts: cwyc_core::ShortRollouts::Gaussian,
            },
            _ => cwyc_core::SurpriseConfig::default(),
        };
    }
    c
}

/// The hierarchy's signals over the last `every` cycles of a run.
#[derive(Debug, Default)]
struct Window {
    surprise: SurpriseScore,
    /// `B(enabled, enabler)`.
    b_edge: f64,
    /// G's subgoals for `enabler → enabled` within the enabler's δ of the ideal one.
    g_within_delta: f64,
    /// Rollouts with the enabled task as final task, and how many of them ran the enabler
    /// first and handed over.
    finals: usize,
    handed: usize,
    competence: Vec<f64>,
    /// Cycles and env steps at the window's end.
    cycles: u64,
    steps: u64,
}

/// A learner of the enabled task on its own from hand-over-like starts: the agent at 0.7·δ
/// from the enabled task's object, the episode less 5 steps. Success rate of its mode and
/// of its exploring policy over 50 fixed episodes (success as the agent's: reached, then held).
fn probe_enabled<W: TestWorld>(policy: &dyn GoalLearner, task: &TaskSpec) -> (f64, f64) {
    let mut rng = cwyc_core::Rng::derive(7, &[cwyc_core::rng::tag("probe")]);
    let mut wins = [0usize; 2];
    for (mode, wins) in [true, false].into_iter().zip(wins.iter_mut()) {
        for k in 0..50u64 {
            let mut env = W::make();
            env.reset(u64::MAX - k).unwrap();
            let a = k as f32 * 2.4;
            let r = 0.7 * task.delta;
            let mut obs = env
                .place_agent_at_object([r * a.cos(), r * a.sin()])
                .to_vec();
            let goal = env.goal(W::ENABLED).to_vec();
            let steps = std::env::var("PROBE_STEPS")
                .map_or(env.spec().episode_len - 5, |v| v.parse().unwrap());
            let mut tracker = SuccessTracker::begin(task, &obs, &goal);
            for _ in 0..steps {
                let action = policy.act(&obs, &goal, mode, &mut rng).unwrap();
                obs = env.step(&action).unwrap().to_vec();
                if tracker.update(task, &obs, &goal) {
                    *wins += 1;
                    break;
                }
            }
        }
    }
    (wins[0] as f64 / 50.0, wins[1] as f64 / 50.0)
}

/// Trains and prints the diagnostics every `every` cycles; returns the last window's.
/// With `until`, stops at the first window's end where the enabled task's competence is at
/// least that.
fn diagnose<W: TestWorld>(
    config: &AgentConfig,
    seed: u64,
    cycles: u64,
    every: u64,
    until: Option<f64>,
) -> (Window, Vec<Point>) {
    let mut last = Window::default();
    let mut trace = Vec::new();
    let env = W::make();
    let mut agent = Agent::new(config, env.spec(), seed).unwrap();
    let mut envs: Vec<W> = (0..config.rollouts).map(|_| W::make()).collect();
    let (mut steps, mut score) = (0u64, SurpriseScore::default());
    let (mut finals, mut handed, mut enabler_first) = (0usize, 0usize, 0usize);
    let mut progress = 0.0f64;
    let (mut handover_bins, mut handover_steps) = ([[0usize; 2]; 5], 0usize);
    let mut probes = Vec::new();
    for c in 0..cycles {
        let cycle = agent.cycle(&mut envs, c, None, 2).unwrap();
        steps += cycle.steps();
        trace.push(Point {
            cycles: c + 1,
            steps,
            enabled: agent.history.competences()[W::ENABLED],
        });
        for rec in &cycle.rollouts {
            let r = &rec.rollout;
            score.add::<W>(r, 2);
            if std::env::var("DUMP_FINAL").is_ok()
                && c + 8 >= cycles
                && r.final_task() == W::ENABLED
            {
                let g = &agent.tasks()[W::ENABLED].goal_space;
                let goal = r.goal(r.len() - 1).to_vec();
                let end = g.achieved(r.obs(r.len()));
                let d = end
                    .iter()
                    .zip(&goal)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f32>()
                    .sqrt();
                eprintln!(
                    "final {:?} solved {:?} len {} success {} events {:?} end-to-goal {d:.2}",
                    r.chain(),
                    r.solved_at(),
                    r.len(),
                    r.final_success(),
                    W::events(r)
                );
            }
            if std::env::var("DUMP").is_ok() && c + 8 >= cycles {
                let ev = W::events(r);
                let flags: Vec<usize> = (0..r.len())
                    .filter(|&t| r.surprise().get(t, W::ENABLED))
                    .collect();
                eprintln!(
                    "rollout chain {:?} len {} events {ev:?} flags {flags:?}",
                    r.chain(),
                    r.len()
                );
                for &t in &flags {
                    let (o, p) = (r.obs(t), r.obs(t + 1));
                    let d = ((o[0] - o[2]).powi(2) + (o[1] - o[3]).powi(2)).sqrt();
                    eprintln!(
                        "  t {t}: agent {:?} key {:?} -> key {:?} dist {d:.2} active {}",
                        &o[0..2],
                        &o[2..4],
                        &p[2..4],
                        r.active()[t]
                    );
                }
            }
            if r.final_task() == W::ENABLED {
                finals += 1;
                let chain = r.chain();
                if chain.len() >= 2 && chain[chain.len() - 2] == W::ENABLER {
                    enabler_first += 1;
                    if let Some(t) = r.solved_at()[chain.len() - 2] {
                        handed += 1;
                        // How far the enabled task's goal space got towards its goal after
                        // the hand-over: distance at the hand-over minus at the end.
                        let g = &agent.tasks()[W::ENABLED].goal_space;
                        let goal = r.goal(r.len() - 1).to_vec();
                        let dist = |o: &[f32]| {
                            g.achieved(o)
                                .iter()
                                .zip(&goal)
                                .map(|(a, b)| (a - b) * (a - b))
                                .sum::<f32>()
                                .sqrt()
                        };
                        progress += f64::from(dist(r.obs(t + 1)) - dist(r.obs(r.len())));
                        // Where the hand-over left the agent: its distance to the enabled
                        // task's object (coordinates 0–1 and 2–3), in units of that task's δ,
                        // and whether the enabled task then succeeded.
                        let o = r.obs(t + 1);
                        let d = ((o[0] - o[2]).powi(2) + (o[1] - o[3]).powi(2)).sqrt()
                            / agent.tasks()[W::ENABLED].delta;
                        let bin = ((d / 0.5) as usize).min(4);
                        handover_bins[bin][0] += 1;
                        handover_bins[bin][1] += usize::from(r.final_success());
                        handover_steps += t + 1;
                    }
                }
            }
            if probes.len() < 200 {
                probes.push(r.obs(0).to_vec());
            }
        }
        if (c + 1) % every == 0 {
            let b = agent.planner.b_row(W::ENABLED);
            let gap = agent
                .subgoal_gap(W::ENABLER, W::ENABLED, &probes)
                .unwrap()
                .map(|g| (g.mean_distance, g.within_delta));
            if std::env::var("PROBE").is_ok() {
                let (mode, explore) = probe_enabled::<W>(
                    agent.learners[W::ENABLED].policy.as_ref(),
                    &agent.tasks()[W::ENABLED],
                );
                let l = cycle.learn.sac[W::ENABLED];
                eprintln!(
                    "probe: the enabled task's learner from hand-over-like starts: mode {mode:.2} \
                     exploring {explore:.2} | replay {} | {l:?}",
                    agent.learners[W::ENABLED].replay.len()
                );
            }
            if std::env::var("HANDOVER").is_ok() {
                eprintln!(
                    "handover: agent–object distance in δ [0,.5) [.5,1) [1,1.5) [1.5,2) ≥2: \
                     (n, wins) {handover_bins:?} | mean step {:.1}",
                    handover_steps as f64 / handed.max(1) as f64
                );
            }
            (handover_bins, handover_steps) = ([[0usize; 2]; 5], 0);
            eprintln!(
                "cycle {:4} steps {:7} comp {:?} | surprise ev {} rec {:?} flags {} prec {:?} after {} | \
                 B[{}] {:?} | final {} via-enabler {} handed {} progress {:.3} | G gap {:?}",
                c + 1,
                steps,
                agent
                    .history
                    .competences()
                    .iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>(),
                score.events,
                score.recall().map(|v| (v * 100.0).round() / 100.0),
                score.flags,
                score.precision().map(|v| (v * 100.0).round() / 100.0),
                score.flags_after,
                W::ENABLED,
                b.iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>(),
                finals,
                enabler_first,
                handed,
                progress / handed.max(1) as f64,
                gap,
            );
            last = Window {
                surprise: score,
                b_edge: b[1 + W::ENABLER],
                g_within_delta: gap.map_or(0.0, |g| g.1),
                finals,
                handed,
                competence: agent.history.competences().to_vec(),
                cycles: c + 1,
                steps,
            };
            score = SurpriseScore::default();
            (finals, handed, enabler_first, progress) = (0, 0, 0, 0.0);
            if until.is_some_and(|u| last.competence[W::ENABLED] >= u) {
                break;
            }
        }
    }
    (last, trace)
}

/// The enabled task's competence after one cycle.
#[derive(Clone, Copy, Debug)]
struct Point {
    cycles: u64,
    steps: u64,
    enabled: f64,
}

/// The first point of `trace` at which the enabled task's competence is at least `level`,
/// and the lowest competence from `after` cycles past it to the end.
fn reached_and_held(trace: &[Point], level: f64, after: u64) -> Option<(Point, f64)> {
    let first = *trace.iter().find(|p| p.enabled >= level)?;
    let low = trace
        .iter()
        .filter(|p| p.cycles >= first.cycles + after)
        .map(|p| p.enabled)
        .fold(f64::INFINITY, f64::min);
    Some((first, low))
}

// Thresholds of the two learning tests, a margin under what seed 0 measured (their docs).
const PM_STEPS: u64 = 30_000;
const PM_HELD: f64 = 0.75;
const PM_RECALL: f64 = 0.25;
const PM_PRECISION: f64 = 0.55;
const PM_B: f64 = 0.8;
const SK_STEPS: u64 = 25_000;
const SK_HELD: f64 = 0.75;
const SK_RECALL: f64 = 0.65;
const SK_PRECISION: f64 = 0.85;
const SK_B: f64 = 0.8;
/// The point-mass world (`[−1, 1]²`, δ 0.15, 25-step episodes) with the defaults but the
/// reward scale in units of δ (`sac.reward_unit = "delta"`; with the paper's unit, the
/// default, push stays 0.46–0.74 over 1400 cycles of seed 0, `docs/results.md`): surprise
/// flags the box's first move, B and G learn the `reach → push` relation from it, nearly every
/// push attempt goes through reach and hands over, and the push is learned and held. Measured,
/// seed 0, 600 cycles (3.4·10⁴ env steps), 5 min on 2 busy cores: push ≥ 0.8 first at cycle 381
/// (2.4·10⁴ steps) and ≥ 0.82 from 100 cycles later to the end; over cycles 501–600 push 0.92,
/// reach 0.98, recall 0.33, precision 0.65, B(push ← reach) 0.87, G within δ 1.00, 188 of 200
/// push attempts handed over. Recall stays low by the world's nature: once the forward model
/// knows that a box within 0.15 follows the agent, its first move is predictable from the
/// state (`docs/results.md`).
#[test]
fn the_hierarchy_forms_and_the_push_is_learned_in_the_point_mass_world() {
    let mut c = small();
    c.sac.reward_unit = cwyc_core::sac::RewardUnit::Delta;
    let (w, trace) = diagnose::<PointMass>(&c, 0, 600, 100, None);
    let (recall, precision) = (
        w.surprise.recall().unwrap(),
        w.surprise.precision().unwrap(),
    );
    let held = reached_and_held(&trace, 0.8, 100);
    eprintln!("{w:?}\npush ≥ 0.8 first, lowest from 100 cycles later: {held:?}");
    let (first, low) = held.expect("push never reached 0.8");
    assert!(
        first.steps <= PM_STEPS,
        "push ≥ 0.8 only after {} env steps",
        first.steps
    );
    assert!(low >= PM_HELD, "push fell to {low} after reaching 0.8");
    assert!(w.competence[0] >= 0.8, "reach {:?}", w.competence);
    assert!(
        w.competence[1] >= 0.8,
        "push {:?} at cycle {} ({} env steps)",
        w.competence,
        w.cycles,
        w.steps
    );
    assert!(recall >= PM_RECALL, "recall {recall}");
    assert!(precision >= PM_PRECISION, "precision {precision}");
    assert!(w.b_edge >= PM_B, "B(push, reach) {}", w.b_edge);
    assert!(w.g_within_delta >= 0.9, "G within δ {}", w.g_within_delta);
    assert!(
        w.handed * 10 >= w.finals * 9,
        "{} of {} push attempts handed over",
        w.handed,
        w.finals
    );
}

/// The sticky-key world (`[0, 20]², δ 1, 40-step episodes): the whole hierarchy forms with
/// the defaults, and the key task is learned and held. Measured, seed 0, 600 cycles:
/// 3.9·10⁴ env steps: key ≥ 0.8 first at cycle 191 (1.7·10⁴ steps) and ≥ 0.84 from 100 cycles
/// later to the end; over cycles 501–600 key 0.92, agent 0.96, recall 0.76, precision 0.93,
/// B(key ← agent) 0.90, G within δ 1.00, 242 of 250 key attempts handed over.
#[test]
fn the_hierarchy_forms_and_the_key_is_learned_in_the_sticky_key_world() {
    let (w, trace) = diagnose::<StickyKey>(&small(), 0, 600, 100, None);
    let (recall, precision) = (
        w.surprise.recall().unwrap(),
        w.surprise.precision().unwrap(),
    );
    let held = reached_and_held(&trace, 0.8, 100);
    eprintln!("{w:?}\nkey ≥ 0.8 first, lowest from 100 cycles later: {held:?}");
    let (first, low) = held.expect("key never reached 0.8");
    assert!(
        first.steps <= SK_STEPS,
        "key ≥ 0.8 only after {} env steps",
        first.steps
    );
    assert!(low >= SK_HELD, "key fell to {low} after reaching 0.8");
    assert!(w.competence[0] >= 0.8, "agent {:?}", w.competence);
    assert!(
        w.competence[1] >= 0.8,
        "key {:?} at cycle {} ({} env steps)",
        w.competence,
        w.cycles,
        w.steps
    );
    assert!(recall >= SK_RECALL, "recall {recall}");
    assert!(precision >= SK_PRECISION, "precision {precision}");
    assert!(w.b_edge >= SK_B, "B(key, agent) {}", w.b_edge);
    assert!(w.g_within_delta >= 0.8, "G within δ {}", w.g_within_delta);
    assert!(
        w.handed * 4 >= w.finals * 3,
        "{} of {} key attempts handed over",
        w.handed,
        w.finals
    );
}

#[test]
#[ignore = "diagnostic: prints the hierarchy's signals over training"]
fn diagnose_point_mass() {
    let cycles = std::env::var("CYCLES").map_or(400, |v| v.parse().unwrap());
    let c = knobs(small(), ["reach", "push"]);
    let seed = std::env::var("SEED").map_or(0, |v| v.parse().unwrap());
    let (_, trace) = diagnose::<PointMass>(&c, seed, cycles, 25, None);
    eprintln!(
        "push ≥ 0.8 first, lowest after: {:?}",
        reached_and_held(&trace, 0.8, 0)
    );
}

#[test]
#[ignore = "diagnostic: prints the hierarchy's signals over training"]
fn diagnose_sticky_key() {
    let cycles = std::env::var("CYCLES").map_or(400, |v| v.parse().unwrap());
    let seed = std::env::var("SEED").map_or(0, |v| v.parse().unwrap());
    let (_, trace) =
        diagnose::<StickyKey>(&knobs(small(), ["agent", "key"]), seed, cycles, 25, None);
    eprintln!(
        "key ≥ 0.8 first, lowest after: {:?}",
        reached_and_held(&trace, 0.8, 0)
    );
}

/// The point-mass push learner alone, without the hierarchy: every episode starts with the
/// agent within the contact distance of the box (as a hand-over leaves it), and one SAC
/// learner of the `small()` shape learns to bring the box to its goal. Prints the success
/// rate (as the agent's: reached, then held; the episode ends there), that of the policy's
/// mode from hand-over-like starts (`probe_enabled`), and the box's mean gain towards its
/// goal per 100 episodes. Knobs: `SEED`, `EPISODES`, `REWARD_SCALE`, `ALPHA`, `SAC_ITERS`,
/// `HIDDEN`, `LR`, `DISCOUNT`, `AUTO_ALPHA`, `BUFFER`, `RANDOM` (uniform random actions, no learning: the floor), `JUNK=n` (the first `n`
/// episodes start from the reset's random state instead, as push attempts from the start do).
#[test]
#[ignore = "diagnostic: the point-mass push learner alone"]
fn diagnose_push_alone() {
    use cwyc_core::env::Environment;
    use cwyc_core::{ReplayBuffer, Rng, Sac, Transition};
    let var = |k: &str| std::env::var(k).ok();
    let seed: u64 = var("SEED").map_or(0, |v| v.parse().unwrap());
    let episodes: usize = var("EPISODES").map_or(3000, |v| v.parse().unwrap());
    // As the agent builds it (`SacConfig::for_task`): γ capped by the rollout length, the
    // reward scale in the configured unit (`DELTA_REWARD`: units of δ); `REWARD_SCALE` then
    // sets the learner's own scale.
    let mut base = small().sac;
    if var("DELTA_REWARD").is_some() {
        base.reward_unit = cwyc_core::sac::RewardUnit::Delta;
    }
    let mut cfg = base.for_task(PointMass::EPISODE, 0.15);
    if let Some(v) = var("REWARD_SCALE") {
        cfg.reward_scale = v.parse().unwrap();
    }
    if let Some(v) = var("SAC_ITERS") {
        cfg.train_iterations = v.parse().unwrap();
    }
    if let Some(v) = var("ALPHA") {
        cfg.entropy = cwyc_core::sac::Entropy::Fixed {
            alpha: v.parse().unwrap(),
        };
    }
    if let Some(v) = var("HIDDEN") {
        cfg.hidden = vec![v.parse().unwrap(); 2];
    }
    if let Some(v) = var("LR") {
        cfg.lr = v.parse().unwrap();
    }
    if var("AUTO_ALPHA").is_some() {
        cfg.entropy = cwyc_core::sac::Entropy::Auto {
            target: None,
            initial_alpha: 1.0,
        };
    }
    if let Some(v) = var("DISCOUNT") {
        cfg.discount = v.parse().unwrap();
    }
    if var("TLT").is_some() {
        cfg.time_limit_as_terminal = true;
    }
    let random = var("RANDOM").is_some();
    let junk: usize = var("JUNK").map_or(0, |v| v.parse().unwrap());
    let mut rng = Rng::derive(seed, &[cwyc_core::rng::tag("push-alone")]);
    let mut sac = Sac::new(4, 2, 2, &cfg, &mut rng, "push").unwrap();
    let capacity = var("BUFFER").map_or(1_000_000, |v| v.parse().unwrap());
    let mut replay = ReplayBuffer::new(capacity, 4, 2, 2).unwrap();
    let mut env = PointMass::make();
    let (mut wins, mut gain, mut last_losses) = (0usize, 0.0f64, None);
    for e in 0..episodes {
        env.reset(seed * 1_000_003 + e as u64).unwrap();
        let r = 0.1 * rng.uniform_range(0.0, 1.0).sqrt();
        let a = rng.uniform_range(0.0, std::f32::consts::TAU);
        if e >= junk {
            env.place_agent_at_object([r * a.cos(), r * a.sin()]);
        }
        let goal = env.goal(1).to_vec();
        let dist = |o: &[f32; 4]| ((o[2] - goal[0]).powi(2) + (o[3] - goal[1]).powi(2)).sqrt();
        let start = dist(&env.obs());
        let task = &env.spec().tasks[1].clone();
        // Success as the agent's: reached, then held (`SuccessTracker`); the episode ends
        // there, and the step is terminal.
        let mut tracker = SuccessTracker::begin(task, &env.obs(), &goal);
        let mut won = false;
        for t in 0..PointMass::EPISODE {
            let o = env.obs();
            let action = if random {
                vec![rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)]
            } else {
                sac.act(&o, &goal, false, &mut rng).unwrap()
            };
            env.step(&action).unwrap();
            let n = env.obs();
            won = tracker.update(task, &n, &goal);
            replay
                .push(&Transition {
                    obs: &o,
                    goal: &goal,
                    action: &action,
                    reward: task.reward(&n, &goal),
                    next_obs: &n,
                    terminal: won,
                    truncated: !won && t + 1 == PointMass::EPISODE,
                })
                .unwrap();
            if won {
                break;
            }
        }
        wins += usize::from(won);
        gain += f64::from(start - dist(&env.obs()));
        if !random && (e + 1) % 4 == 0 {
            for _ in 0..cfg.train_iterations {
                let b = replay.sample(cfg.batch_size, &mut rng).unwrap();
                last_losses = Some(sac.update(&b, &mut rng).unwrap());
            }
        }
        if (e + 1) % 100 == 0 {
            // The policy's mode from hand-over-like starts (not stored).
            let (mode, _) = probe_enabled::<PointMass>(&sac, &env.spec().tasks[1]);
            eprintln!(
                "episodes {:5} steps {:6} success {:.2} mode {:.2} gain {:.3} losses {:?}",
                e + 1,
                (e + 1) * PointMass::EPISODE,
                wins as f64 / 100.0,
                mode,
                gain / 100.0,
                last_losses
            );
            (wins, gain) = (0, 0.0);
        }
    }
}
