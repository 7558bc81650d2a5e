//! The task selector Π driven by the outcomes of real rollouts.
//!
//! The fixture `fixtures/crafted-seed0-outcomes.csv` lists every rollout of a `crafted` run
//! (seed 0, 3·10⁶ env steps, `docs/results.md`): its chain and which links succeeded. In it,
//! locomotion is learned as the first subtask of almost every chain (it is the final task of
//! only a fifth of the rollouts), then the tool, then the heavy object; the random object never
//! succeeds. The history and the selector replay these outcomes in order with no surprise at
//! all, so whatever attention a task gets comes from its learning progress alone. The replay
//! does not let Π choose the final tasks (they are the recorded ones); it measures what Π makes
//! of a real learning history.

use cwyc_core::history::{History, HistoryConfig, ProgressFrom};
use cwyc_core::selector::{self, BanditConfig, LpScale, SelectorConfig, SelectorObservation};

const TASKS: [&str; 5] = ["locomotion", "tool", "heavy", "unreliable", "random"];
const LOCOMOTION: usize = 0;
const TOOL: usize = 1;
const RANDOM: usize = 4;

#[derive(Clone)]
struct Outcome {
    env_steps: u64,
    chain: Vec<usize>,
    solved: Vec<bool>,
}

fn outcomes() -> Vec<Outcome> {
    parse(include_str!("fixtures/crafted-seed0-outcomes.csv"))
}

/// Every rollout of the `cwyc` run of `docs/results.md` (seed 0, 3·10⁶ env steps): locomotion
/// learned by 1.5·10⁶, the tool oscillating between 0.4 and 0.8 from 1.5·10⁶ on, the heavy and
/// 50 % objects never solved.
fn cwyc_outcomes() -> Vec<Outcome> {
    parse(include_str!("fixtures/cwyc-seed0-outcomes.csv"))
}

fn parse(text: &str) -> Vec<Outcome> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let task = |n: &str| TASKS.iter().position(|t| *t == n).unwrap();
            Outcome {
                env_steps: f[0].parse().unwrap(),
                chain: f[1].split('>').map(task).collect(),
                solved: f[2].split('>').map(|s| s == "1").collect(),
            }
        })
        .collect()
}

/// Per rollout: Π's probabilities after it, and locomotion's subtask and final outcomes.
struct Replay {
    probs: Vec<Vec<f64>>,
    env_steps: Vec<u64>,
}

fn replay(from: ProgressFrom) -> Replay {
    let cfg = HistoryConfig {
        progress_from: from,
        ..HistoryConfig::default()
    };
    replay_with(&cfg, &BanditConfig::default())
}

/// Replays the fixture through a history and a bandit of these settings.
fn replay_with(cfg: &HistoryConfig, bandit: &BanditConfig) -> Replay {
    replay_outcomes(outcomes(), cfg, bandit)
}

/// Replays `outcomes` through a history and a bandit of these settings.
fn replay_outcomes(outcomes: Vec<Outcome>, cfg: &HistoryConfig, bandit: &BanditConfig) -> Replay {
    let mut history = History::new(cfg, TASKS.len()).unwrap();
    let mut selector =
        selector::build(&SelectorConfig::Bandit(bandit.clone()), TASKS.len()).unwrap();
    let none = [false; 5];
    let mut out = Replay {
        probs: Vec::new(),
        env_steps: Vec::new(),
    };
    for o in outcomes {
        // A link is attempted when every link before it handed over (as `Rollout::segment`).
        let last = o.chain.len() - 1;
        let entered = o.solved[..last].iter().take_while(|&&s| s).count() + 1;
        let mut subtasks = Vec::new();
        if history.counts_subtasks() {
            for m in 0..entered.min(last) {
                history.record_subtask(o.chain[m], o.solved[m]);
                subtasks.push(o.chain[m]);
            }
        }
        let final_success = entered > last && o.solved[last];
        history.record(o.chain[last], final_success);
        selector
            .observe(&SelectorObservation {
                task: o.chain[last],
                subtasks: &subtasks,
                progress: history.progresses(),
                surprised: &none,
            })
            .unwrap();
        out.probs.push(selector.probabilities());
        out.env_steps.push(o.env_steps);
    }
    out
}

/// Mean probability of `task` over the rollouts ending in `[lo, hi)` env steps.
fn mean_p(r: &Replay, task: usize, lo: u64, hi: u64) -> f64 {
    let sel: Vec<f64> = r
        .probs
        .iter()
        .zip(&r.env_steps)
        .filter(|(_, s)| (lo..hi).contains(*s))
        .map(|(p, _)| p[task])
        .collect();
    sel.iter().sum::<f64>() / sel.len() as f64
}

/// Env steps at which locomotion's success over its last 100 attempts (as any link) first
/// reaches `level`.
fn locomotion_reaches(level: f64) -> u64 {
    let mut window = std::collections::VecDeque::new();
    for o in outcomes() {
        if let Some(m) = o.chain.iter().position(|&t| t == LOCOMOTION)
            && o.solved[..m].iter().all(|&s| s)
        {
            window.push_back(o.solved[m]);
            if window.len() > 100 {
                window.pop_front();
            }
            let rate = window.iter().filter(|&&s| s).count() as f64 / window.len() as f64;
            if window.len() == 100 && rate >= level {
                return o.env_steps;
            }
        }
    }
    panic!("locomotion never reaches {level}");
}

/// First env steps at which `p(task) > level`.
fn first_above(r: &Replay, task: usize, level: f64) -> u64 {
    r.probs
        .iter()
        .zip(&r.env_steps)
        .find(|(p, _)| p[task] > level)
        .map_or(u64::MAX, |(_, &s)| s)
}

#[test]
fn a_task_learned_as_a_subtask_gets_attention_while_it_improves() {
    let all = replay(ProgressFrom::AllAttempts);
    let fin = replay(ProgressFrom::FinalTask);
    let (lo, hi) = (locomotion_reaches(0.2), locomotion_reaches(0.8));
    eprintln!("locomotion improves from 0.2 ({lo}) to 0.8 ({hi})");
    for (name, r) in [("all attempts", &all), ("final task", &fin)] {
        let mut a = 0;
        for b in [
            500_000, 1_000_000, 1_500_000, 2_000_000, 2_500_000, 3_100_000,
        ] {
            let p: Vec<String> = (0..5)
                .map(|t| format!("{} {:.2}", TASKS[t], mean_p(r, t, a, b)))
                .collect();
            eprintln!("{name}: {a}..{b}: {}", p.join(", "));
            a = b;
        }
        eprintln!(
            "{name}: p(locomotion) > 0.4 from {}",
            first_above(r, LOCOMOTION, 0.4)
        );
    }
    // Counting its attempts as a subtask, locomotion gets about half of the attention while it
    // improves (the paper's allocation plot peaks near 0.5), four times any other task's, and
    // earlier than from its final-task attempts alone.
    let learning = mean_p(&all, LOCOMOTION, lo, hi);
    let others = (1..5).map(|t| mean_p(&all, t, lo, hi)).fold(0.0, f64::max);
    assert!(
        learning > 0.45 && learning > 4.0 * others,
        "p(locomotion) while it improves: {learning:.3}, others up to {others:.3}"
    );
    let final_only = mean_p(&fin, LOCOMOTION, lo, hi);
    assert!(
        final_only < learning - 0.05,
        "final-task attempts only: {final_only:.3} against {learning:.3}"
    );
    let (early, late) = (
        first_above(&all, LOCOMOTION, 0.4),
        first_above(&fin, LOCOMOTION, 0.4),
    );
    assert!(
        early + 100_000 <= late,
        "p(locomotion) > 0.4 from {early} vs {late}"
    );
    // Once it is mastered, the tool improves (1.0·10⁶–1.5·10⁶) and takes over.
    let tool = mean_p(&all, TOOL, 1_000_000, 1_500_000);
    let loco_after = mean_p(&all, LOCOMOTION, 1_000_000, 1_500_000);
    assert!(
        tool > 0.4 && loco_after < 0.2,
        "tool {tool:.3}, locomotion {loco_after:.3}"
    );
    // The random object never succeeds: it keeps only the floor (`Q + 0.1`, ≈ 0.1–0.13).
    let random = mean_p(&all, RANDOM, 300_000, 3_100_000);
    assert!(random < 0.15, "p(random) {random:.3}");
}

/// Why the default learning progress is the shrunk windowed difference and not Suppl. G's
/// finite difference of S12: on the same real outcomes the finite difference rewards the
/// outcome noise of a task that never improves (the random object, solved by chance in 2 % of
/// its attempts), which then takes attention from the tasks being learned.
#[test]
fn finite_difference_rewards_noise() {
    let fd = HistoryConfig {
        progress_from: ProgressFrom::AllAttempts,
        ..HistoryConfig::paper(50)
    };
    for (name, outcomes, lo, hi) in [
        ("crafted", outcomes(), 1_000_000, 2_000_000),
        ("cwyc", cwyc_outcomes(), 500_000, 1_500_000),
    ] {
        let default = replay_outcomes(
            outcomes.clone(),
            &HistoryConfig::default(),
            &BanditConfig::default(),
        );
        let finite = replay_outcomes(outcomes, &fd, &BanditConfig::default());
        let (d, f) = (
            mean_p(&default, RANDOM, lo, hi),
            mean_p(&finite, RANDOM, lo, hi),
        );
        eprintln!("{name}: p(random) {lo}..{hi}: default {d:.3}, finite difference {f:.3}");
        assert!(
            f > d + 0.05,
            "{name}: default {d:.3}, finite difference {f:.3}"
        );
    }
}

/// The problem of our first `cwyc` run (`docs/results.md`), and why the default floor is the
/// original's: a task whose success oscillates (the tool, 0.4–0.8) keeps |ρ| > 0, and with the
/// scale-free floor `(1 − ε) Q/ΣQ + ε/K` it keeps nearly all of Π's attention while a task
/// that has made no progress yet (the heavy object, never solved) gets ε/K and never starts.
/// With the default `p ∝ Q + 0.1` on normalised progress, the heavy object keeps a share and
/// locomotion still gets the most while it is learned. Measured on that run's own outcomes,
/// without surprise.
#[test]
fn an_oscillating_task_does_not_starve_the_others() {
    const HEAVY: usize = 2;
    let scale_free = BanditConfig {
        lp_scale: LpScale::Absolute,
        additive_floor: 0.0,
        zero_below: 1e-6,
        ..BanditConfig::default()
    };
    let default = replay_outcomes(
        cwyc_outcomes(),
        &HistoryConfig::default(),
        &BanditConfig::default(),
    );
    let starving = replay_outcomes(cwyc_outcomes(), &HistoryConfig::default(), &scale_free);
    let (s_tool, s_heavy) = (
        mean_p(&starving, TOOL, 1_500_000, 3_100_000),
        mean_p(&starving, HEAVY, 1_500_000, 3_100_000),
    );
    let (d_loco, d_heavy) = (
        mean_p(&default, LOCOMOTION, 500_000, 1_500_000),
        mean_p(&default, HEAVY, 1_500_000, 3_100_000),
    );
    let d_others = (1..5)
        .map(|t| mean_p(&default, t, 500_000, 1_500_000))
        .fold(0.0, f64::max);
    eprintln!(
        "scale-free floor: p(tool) {s_tool:.3}, p(heavy) {s_heavy:.3}; default: p(heavy) \
         {d_heavy:.3}, p(locomotion) while it is learned {d_loco:.3} (others up to {d_others:.3})"
    );
    assert!(
        s_tool > 0.5 && s_heavy < 0.06,
        "scale-free: tool {s_tool:.3}, heavy {s_heavy:.3}"
    );
    assert!(
        d_heavy > 0.1 && d_loco > 0.35 && d_loco > d_others + 0.1,
        "default: heavy {d_heavy:.3}, locomotion {d_loco:.3}, others {d_others:.3}"
    );
}
