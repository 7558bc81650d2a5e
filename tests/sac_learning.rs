//! The SAC learner masters locomotion (goal reaching) in a small arena, and is deterministic;
//! the default learner (Suppl. D settings) learns locomotion and the tool in the real arena,
//! trained as the training loop trains it.
//!
//! The small-arena test below:
//! Setting, chosen so the test runs in well under two minutes on 2 cores in the test profile:
//! the `tool-use` arena without objects (locomotion task only: obs `(x, y, ẋ, ẏ)`, goal
//! `(x, y)`), interior `[-5, 5]²`, goals 1–4 from the centre, δ = 1 (the paper's), episodes cut
//! at 200 steps (T_T = 1600 in the paper), 2 × 64 hidden units (2 × 256 in Suppl. D), lr 10⁻³,
//! automatic entropy, reward scale 1 and one gradient step per env step (the paper: 200 steps
//! per 5 rollouts of 1600). Success (reaching δ) ends the episode as a terminal transition; the
//! time limit is a truncation and bootstraps.

use cwyc_core::Agent;
use cwyc_core::replay::Transition;
use cwyc_core::{ActRequest, Controller, Learned, RolloutSpec};
use cwyc_core::{Entropy, ReplayBuffer, Rng, Sac, SacConfig, TaskLearner};
use cwyc_env::scripted::Scripted;
use cwyc_env::{Arena, ArenaConfig};

const EPISODE: usize = 200;

fn arena() -> Arena {
    let mut cfg = ArenaConfig::preset("tool-use").unwrap();
    cfg.objects.clear();
    cfg.half_size = 5.0;
    cfg.spawn.max_radius = 4.0;
    cfg.goals.min_radius = 1.0;
    cfg.goals.max_radius = 4.0;
    Arena::new(cfg).unwrap()
}

fn config() -> SacConfig {
    SacConfig {
        hidden: vec![64, 64],
        lr: 1e-3,
        reward_scale: 1.0,
        entropy: Entropy::Auto {
            target: None,
            initial_alpha: 0.1,
        },
        ..SacConfig::default()
    }
}

/// One episode of task 0 from `seed`; stores transitions if `learner_stores`. Returns
/// `(success, steps)`.
fn episode(arena: &mut Arena, l: &mut TaskLearner, seed: u64, explore: bool) -> (bool, usize) {
    let task = arena.tasks()[0].clone();
    let mut obs = arena.reset(seed).unwrap().to_vec();
    let goal = arena.goal(0).to_vec();
    for t in 0..EPISODE {
        let a = l.policy.act(&obs, &goal, !explore, &mut l.rng).unwrap();
        let next = arena.step(&a).unwrap().to_vec();
        let done = task.within(&next, &goal);
        if explore {
            l.replay
                .push(&Transition {
                    obs: &obs,
                    goal: &goal,
                    action: &a,
                    reward: task.reward(&next, &goal),
                    next_obs: &next,
                    terminal: done,
                    truncated: !done && t + 1 == EPISODE,
                })
                .unwrap();
        }
        if done {
            return (true, t + 1);
        }
        obs = next;
    }
    (false, EPISODE)
}

fn learner(seed: u64, obs_dim: usize) -> TaskLearner {
    let mut rng = Rng::seed_from_u64(seed);
    let sac = Sac::new(obs_dim, 2, 2, &config(), &mut rng, "locomotion").unwrap();
    TaskLearner::new(sac, ReplayBuffer::new(200_000, obs_dim, 2, 2).unwrap(), rng).unwrap()
}

fn success_rate(arena: &mut Arena, l: &mut TaskLearner, n: u64) -> f64 {
    let wins = (0..n)
        .filter(|k| episode(arena, l, 1_000_000 + k, false).0)
        .count();
    wins as f64 / n as f64
}

#[test]
fn sac_masters_locomotion_in_a_small_arena() {
    let mut arena = arena();
    assert_eq!(arena.tasks()[0].name, "locomotion");
    let mut l = learner(1, arena.obs_dim());
    let mut best = 0.0;
    let mut env_steps = 0;
    for ep in 0..300u64 {
        let (_, steps) = episode(&mut arena, &mut l, ep, true);
        env_steps += steps;
        l.train(steps).unwrap();
        if ep % 10 == 9 {
            let sr = success_rate(&mut arena, &mut l, 20);
            eprintln!("episode {ep}: env steps {env_steps}, greedy success {sr:.2}");
            if sr >= 0.9 {
                // Confirm on a larger held-out set.
                best = success_rate(&mut arena, &mut l, 50);
                eprintln!("held-out success over 50 episodes: {best:.2}");
                if best >= 0.9 {
                    break;
                }
            }
        }
    }
    assert!(best >= 0.9, "held-out success {best}");
}

#[test]
fn sac_training_is_deterministic_for_a_seed() {
    let run = || {
        let mut arena = arena();
        let mut l = learner(2, arena.obs_dim());
        for ep in 0..3 {
            let (_, steps) = episode(&mut arena, &mut l, ep, true);
            l.train(steps.min(50)).unwrap();
        }
        let w = cwyc_core::nn::export_vars(&l.sac().unwrap().actor().vars()).unwrap();
        let c = cwyc_core::nn::export_vars(&l.sac().unwrap().critic().vars()).unwrap();
        (w, c, l.policy.updates())
    };
    let (a, b) = (run(), run());
    assert!(a.2 > 0);
    assert_eq!(a, b);
}

/// The default learner in the real `tool-use` arena, trained by the training loop's own
/// machinery: a `crafted` agent (Fig. S2's B and G) with its default SAC settings (Suppl. D:
/// 2 × 256, lr 3·10⁻⁴, reward scale 5, batch 64, 200 gradient steps per cycle of 5 rollouts of
/// up to T_T = 1600 steps), `final_task` forced, low-level control from `controller`. Runs
/// cycles until the final task succeeded in ≥ `target` of the last 20 rollouts; returns the
/// cycle at which it did (or `None` after `budget` cycles).
fn cycles_to_learn(
    task: &str,
    controller: &dyn Fn(&Agent) -> Box<dyn Controller<Arena> + '_>,
    target: f64,
    budget: u64,
) -> Option<u64> {
    let config = crate::chains::config("crafted", &[]);
    let mut agent = cwyc_core::experiment::world::build(&config).unwrap();
    let mut arena = Arena::new(config.env.clone()).unwrap();
    let final_task = agent.task_names().iter().position(|n| n == task).unwrap();
    let spec = RolloutSpec {
        final_task: Some(final_task),
        ..RolloutSpec::default()
    };
    let mut outcomes = std::collections::VecDeque::new();
    let mut env_steps = 0;
    for cycle in 1..=budget {
        let mut episodes = Vec::new();
        {
            let c = controller(&agent);
            for w in 0..5 {
                let (seed, mut rng) = agent.rollout_streams(cycle, w);
                let ep = agent
                    .rollout_with(c.as_ref(), &mut arena, seed, &spec, &mut rng)
                    .unwrap();
                env_steps += ep.rollout.len();
                outcomes.push_back(ep.rollout.final_success());
                episodes.push(ep);
            }
        }
        while outcomes.len() > 20 {
            outcomes.pop_front();
        }
        agent.learn(&mut episodes, 2).unwrap();
        let rate = outcomes.iter().filter(|&&s| s).count() as f64 / outcomes.len() as f64;
        eprintln!(
            "{task}: cycle {cycle}, {env_steps} env steps, success over the last 20 {rate:.2}"
        );
        if outcomes.len() == 20 && rate >= target {
            return Some(cycle);
        }
    }
    None
}

/// Low-level control from the learners, except locomotion, which is scripted: the tool's
/// learner then starts from the states a working chain delivers (the agent at the tool).
struct ScriptedLocomotion<'a>(Learned<'a>);

impl Controller<Arena> for ScriptedLocomotion<'_> {
    fn act(&self, r: &ActRequest<'_, Arena>, rng: &mut Rng) -> cwyc_core::Result<Vec<f32>> {
        if r.task == 0 {
            Scripted.act(r, rng)
        } else {
            self.0.act(r, rng)
        }
    }
}

#[test]
fn default_sac_learns_locomotion_in_the_arena() {
    let cycle = cycles_to_learn(
        "locomotion",
        &|a: &Agent| Box::new(Learned(&a.learners)),
        0.9,
        BUDGET_CYCLES,
    );
    assert!(
        cycle.is_some(),
        "locomotion below 0.9 after {BUDGET_CYCLES} cycles"
    );
}

#[test]
fn default_sac_learns_the_tool_from_the_chains_start_states() {
    let cycle = cycles_to_learn(
        "tool",
        &|a: &Agent| Box::new(ScriptedLocomotion(Learned(&a.learners))),
        0.8,
        BUDGET_CYCLES,
    );
    assert!(
        cycle.is_some(),
        "tool below 0.8 after {BUDGET_CYCLES} cycles"
    );
}

/// Cycles of 5 rollouts allowed to each of the two tests above.
const BUDGET_CYCLES: u64 = 150;
