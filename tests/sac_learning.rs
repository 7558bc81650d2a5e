//! The SAC learner masters locomotion (goal reaching) in a small arena, and is deterministic.
//!
//! Setting, chosen so the test runs in well under two minutes on 2 cores in the test profile:
//! the `tool-use` arena without objects (locomotion task only: obs `(x, y, ẋ, ẏ)`, goal
//! `(x, y)`), interior `[-5, 5]²`, goals 1–4 from the centre, δ = 1 (the paper's), episodes cut
//! at 200 steps (T_T = 1600 in the paper), 2 × 64 hidden units (2 × 256 in Suppl. D), lr 10⁻³,
//! automatic entropy, reward scale 1 and one gradient step per env step (the paper: 200 steps
//! per 5 rollouts of 1600). Success (reaching δ) ends the episode as a terminal transition; the
//! time limit is a truncation and bootstraps.

use cwyc_core::replay::Transition;
use cwyc_core::{Entropy, ReplayBuffer, Rng, Sac, SacConfig, TaskLearner};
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
        let a = l.sac.act(&obs, &goal, !explore, &mut l.rng).unwrap();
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
        let w = cwyc_core::nn::export_vars(&l.sac.actor().vars()).unwrap();
        let c = cwyc_core::nn::export_vars(&l.sac.critic().vars()).unwrap();
        (w, c, l.sac.updates())
    };
    let (a, b) = (run(), run());
    assert!(a.2 > 0);
    assert_eq!(a, b);
}
