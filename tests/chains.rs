//! The task hierarchy in the real arena (Algorithm 1): with the crafted task graph B and goal
//! proposal G and the scripted low-level controller, every link of every controllable task's
//! chain hands over, so whatever a learning run fails at is learning, not mechanics. And no
//! task counts as solved in the first steps of its segment or because its goal already held.

use cwyc_core::experiment::ConfigLayers;
use cwyc_core::experiment::eval::{EvalOptions, EvalReport, evaluate_agent};
use cwyc_core::experiment::policy::PolicyKind;
use cwyc_core::experiment::world::build;
use cwyc_core::{ActRequest, Controller, RolloutSpec};
use cwyc_env::Arena;
use cwyc_env::ArenaExperiment as ExperimentConfig;
use cwyc_env::scripted::Scripted;

pub(crate) fn config(preset: &str, sets: &[&str]) -> ExperimentConfig {
    ConfigLayers {
        preset: Some(preset.into()),
        sets: sets.iter().map(|s| s.to_string()).collect(),
        ..ConfigLayers::default()
    }
    .resolve::<cwyc_env::ArenaConfig>()
    .unwrap()
}

fn scripted_eval(config: &ExperimentConfig, episodes: usize) -> EvalReport {
    let agent = build(config).unwrap();
    let opts = EvalOptions {
        episodes,
        deterministic: true,
        threads: 2,
        policy: PolicyKind::Scripted,
    };
    evaluate_agent(&agent, config, &opts).unwrap()
}

#[test]
fn crafted_chains_hand_over_at_every_link_with_scripted_control() {
    let report = scripted_eval(&config("crafted", &[]), 20);
    let expect: &[(&str, &[(&str, &str)])] = &[
        ("locomotion", &[]),
        ("tool", &[("locomotion", "tool")]),
        ("heavy", &[("locomotion", "tool"), ("tool", "heavy")]),
        ("unreliable", &[("locomotion", "unreliable")]),
    ];
    for &(task, links) in expect {
        let t = &report.tasks[task];
        assert_eq!(t.episodes, 20);
        // The 50 % object counts in its responsive episodes only.
        assert!(
            t.responsive_episodes >= 4,
            "{task}: {} responsive episodes",
            t.responsive_episodes
        );
        assert!(
            t.success_when_responsive >= 0.9,
            "{task} solved in {} of its responsive episodes: {t:#?}",
            t.success_when_responsive
        );
        let got: Vec<(&str, &str)> = t
            .links
            .iter()
            .map(|l| (l.from.as_str(), l.to.as_str()))
            .collect();
        assert_eq!(got, links, "{task}: the crafted chain");
        for l in &t.links {
            let rate = l.handed_over_when_responsive as f64 / l.reached_when_responsive as f64;
            assert!(
                rate >= 0.9,
                "{task}: link {}->{} handed over in {}/{} responsive episodes",
                l.from,
                l.to,
                l.handed_over_when_responsive,
                l.reached_when_responsive
            );
            // A hand-over takes a real approach, not a lucky first step.
            assert!(l.median_steps.unwrap() >= 20.0, "{task}: {l:?}");
            // The crafted subgoal is the next object's position, and reaching it (within
            // δ = 1 < the contact distance 1.1) means holding the object: the hand-over
            // delivers it on the agent (or the held tool), not beside it.
            assert_eq!(l.median_subgoal_error, Some(0.0), "{task}: {l:?}");
            let gap = l.median_gap_at_hand_over.unwrap();
            assert!(gap < 0.5, "{task}: {}->{} gap {gap}: {l:?}", l.from, l.to);
        }
    }
    for task in ["tool", "heavy"] {
        assert!(
            report.tasks[task].success >= 0.9,
            "{task}: {:?}",
            report.tasks[task]
        );
    }
    // The unresponsive 50 % object is a solid obstacle: its centre is 1.1 > δ from the agent
    // at contact, so the link to it never hands over and the task is never solved there.
    let u = &report.tasks["unreliable"];
    let l = &u.links[0];
    assert_eq!(l.handed_over - l.handed_over_when_responsive, 0, "{u:?}");
    // The random object cannot be controlled: solved only by chance.
    assert!(
        report.tasks["random"].success <= 0.25,
        "{:?}",
        report.tasks["random"]
    );
}

#[test]
fn with_held_objects_left_at_the_contact_offset_the_chains_do_not_hand_over() {
    // The geometry of the arena before possession pulled held objects onto the agent: an
    // anchor that (practically) never shrinks keeps a picked-up tool ≈ 1.1 from the agent,
    // beyond δ = 1, so "agent at the tool" is never reached and the tool is never solved
    // through its chain. This is the failure the test above guards against.
    let report = scripted_eval(
        &config("crafted", &["env.physics.pull_steps=1000000000"]),
        10,
    );
    let link = &report.tasks["tool"].links[0];
    assert!(
        (link.handed_over as f64) < 0.3 * link.reached as f64,
        "the loco->tool link handed over {}/{} times with held objects at the contact offset",
        link.handed_over,
        link.reached
    );
    assert!(report.tasks["tool"].success < 0.3 && report.tasks["heavy"].success < 0.3);
}

#[test]
fn no_task_is_solved_in_the_first_steps_of_its_segment() {
    // An untrained agent in the real arena: G's argmax of noise weights proposes subgoals of
    // order 1, near where the agent starts, and untrained policies move little. Under plain S2
    // these "succeed" at t = 0; under our rule no segment is solved in fewer than `hold_steps`
    // steps, and a segment whose subgoal was already within δ when it became active is solved
    // only after leaving the goal and coming back. With the default goal-space pairs the
    // untrained argmax rarely lands on the agent; with the paper's pairs over every coordinate
    // it does, so both are checked and the latter must exercise the rule.
    for (pairs, must_start_inside) in [("goal_spaces", false), ("all", true)] {
        let set = format!("agent.goal_proposal.pairs=\"{pairs}\"");
        let config = config("cwyc", &["env.episode_len=300", &set]);
        let agent = build(&config).unwrap();
        let hold = config.env.tasks.hold_steps as usize;
        assert!(hold >= 5, "the default hold is the original's 5 steps");
        let mut arena = Arena::new(config.env.clone()).unwrap();
        let (mut started_inside, mut segments) = (0, 0);
        for w in 0..40 {
            let (seed, mut rng) = agent.rollout_streams(0, w);
            let ep = agent
                .rollout(&mut arena, seed, &RolloutSpec::default(), &mut rng)
                .unwrap();
            let r = &ep.rollout;
            for m in 0..r.chain().len() {
                let seg = r.segment(m);
                if seg.is_empty() {
                    break;
                }
                segments += 1;
                let task = &agent.tasks()[r.chain()[m]];
                let goal = r.goal(seg.start);
                let inside = task.within(r.obs(seg.start), goal);
                started_inside += inside as usize;
                if let Some(t) = r.solved_at()[m] {
                    let len = t + 1 - seg.start;
                    assert!(
                        len >= hold,
                        "{pairs}: rollout {w}: segment {m} solved after {len} steps"
                    );
                    // Solved means the goal was out of reach at some step of the segment before.
                    let left =
                        !inside || (seg.start..=t).any(|s| !task.within(r.obs(s + 1), r.goal(s)));
                    assert!(
                        left,
                        "{pairs}: rollout {w}: segment {m} solved without reaching its goal"
                    );
                }
            }
        }
        eprintln!("{pairs}: {started_inside} of {segments} segments started inside their goal");
        assert!(segments >= 40);
        assert!(
            started_inside > 0 || !must_start_inside,
            "the untrained G never proposed a subgoal at the agent: the test would be vacuous"
        );
    }
}

#[test]
fn a_goal_satisfied_from_the_start_is_not_a_success() {
    // The scripted controller told to go where the agent already is stays there: under plain
    // S2 that is a success at t = 0, under ours never.
    let config = config("sac", &["env.episode_len=200"]);
    let agent = build(&config).unwrap();
    let mut arena = Arena::new(config.env.clone()).unwrap();
    let (seed, mut rng) = agent.rollout_streams(0, 0);
    let start = arena.reset(seed).unwrap()[..2].to_vec();
    let spec = RolloutSpec {
        final_task: Some(0),
        final_goal: Some(start),
        ..RolloutSpec::default()
    };
    let ep = agent
        .rollout_with(&Scripted, &mut arena, seed, &spec, &mut rng)
        .unwrap();
    assert!(!ep.rollout.final_success());
    assert_eq!(ep.rollout.len(), 200);
}

/// Low-level control that has learned each task only from the states a chain delivers: the
/// scripted controller for locomotion, and for an object's task only while that object is
/// held (otherwise it stays idle). Plugged into the rollout through the `Controller` seam.
struct OwnTaskOnly;

impl Controller<Arena> for OwnTaskOnly {
    fn act(
        &self,
        r: &ActRequest<'_, Arena>,
        rng: &mut cwyc_core::Rng,
    ) -> cwyc_core::Result<Vec<f32>> {
        if r.task == 0 || r.env.is_held(r.task - 1) {
            Scripted.act(r, rng)
        } else {
            Ok(vec![0.0, 0.0])
        }
    }
}

#[test]
fn learned_b_recovers_the_task_graph_from_real_rollouts() {
    // Paper Fig. 3b: with policies that can only do their own task once a chain has brought
    // them their object, B (S6–S7) learns start → locomotion → tool → heavy and locomotion →
    // 50 % object from real rollouts' outcomes and durations (crafted G gives the subgoals).
    let config = config("crafted", &["agent.planner.kind=\"learned\""]);
    let mut agent = build(&config).unwrap();
    let mut arena = Arena::new(config.env.clone()).unwrap();
    let names = agent.task_names();
    let idx = |n: &str| names.iter().position(|x| x == n).unwrap();
    let (loco, tool, heavy, unreliable) = (
        idx("locomotion"),
        idx("tool"),
        idx("heavy"),
        idx("unreliable"),
    );
    for e in 0..300u64 {
        let spec = RolloutSpec {
            final_task: Some((e % 4) as usize),
            ..RolloutSpec::default()
        };
        let mut rng = cwyc_core::Rng::seed_from_u64(e);
        let ep = agent
            .rollout_with(&OwnTaskOnly, &mut arena, 7_000 + e, &spec, &mut rng)
            .unwrap();
        agent.planner.observe(&ep.rollout).unwrap();
    }
    // b_row(i)[j]: the probability that j precedes i, index 0 = the start.
    let b = |task: usize, pred: Option<usize>| agent.planner.b_row(task)[pred.map_or(0, |p| p + 1)];
    for t in 0..names.len() {
        eprintln!(
            "B({}, [S, {names:?}]) = {:.3?}",
            names[t],
            agent.planner.b_row(t)
        );
    }
    for (edge, p) in [
        ("start → locomotion", b(loco, None)),
        ("tool → heavy", b(heavy, Some(tool))),
        ("locomotion → 50 % object", b(unreliable, Some(loco))),
    ] {
        assert!(p >= 0.8, "B({edge}) = {p:.3}");
    }
    // The tool is reached from locomotion, or by carrying the 50 % object to the tool (the
    // agent touches the tool on the way and picks it up: a real second route in this arena,
    // as in the original, which B finds as good in the responsive episodes). Nothing else.
    let via = b(tool, Some(loco)) + b(tool, Some(unreliable));
    assert!(
        via >= 0.9 && b(tool, Some(loco)) >= 0.3,
        "B(tool | locomotion) = {:.3}, B(tool | 50 % object) = {:.3}",
        b(tool, Some(loco)),
        b(tool, Some(unreliable))
    );
}
