//! The arena (paper Sec. 3.1, Suppl. C): physics invariants over many seeded episodes,
//! solvability of every controllable task by a scripted controller, determinism and errors.

use cwyc_core::Rng;
use cwyc_env::scripted::scripted_action;
use cwyc_env::{Arena, ArenaConfig, ArenaError};

const TOOL: usize = 0;
const HEAVY: usize = 1;
const UNRELIABLE: usize = 2;
const RANDOM: usize = 3;

fn tool_use() -> Arena {
    Arena::from_preset("tool-use").unwrap()
}

/// A uniform random force held for 10 steps.
fn random_action(rng: &mut Rng, t: usize, a: &mut [f32; 2]) {
    if t.is_multiple_of(10) {
        *a = [rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)];
    }
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// FNV-1a over the bits of every observation of an episode.
fn episode_hash(arena: &mut Arena, seed: u64, steps: usize) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut mix = |x: f32| {
        for b in x.to_bits().to_le_bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for &x in arena.reset(seed).unwrap() {
        mix(x);
    }
    for t in 0..steps {
        // Scripted heavy-object play gives contacts, possession changes and joints.
        let a = if t < steps / 2 {
            scripted_action(arena, 2)
        } else {
            [(t as f32 * 0.1).sin(), (t as f32 * 0.07).cos()]
        };
        for &x in arena.step(&a).unwrap() {
            mix(x);
        }
    }
    h
}

#[test]
fn random_play_keeps_everything_inside_and_finite() {
    let mut arena = tool_use();
    let cfg = arena.config().clone();
    let mut rng = Rng::seed_from_u64(11);
    let mut a = [0.0; 2];
    for episode in 0..12 {
        arena.reset(episode).unwrap();
        for t in 0..1600 {
            random_action(&mut rng, t, &mut a);
            let obs = arena.step(&a).unwrap().to_vec();
            assert!(
                obs.iter().all(|x| x.is_finite()),
                "episode {episode} step {t}: {obs:?}"
            );
            let [ax, ay] = arena.agent_position();
            let lim = cfg.half_size - cfg.agent.radius + 0.02;
            assert!(
                ax.abs() <= lim && ay.abs() <= lim,
                "agent left the arena: {ax}, {ay}"
            );
            for (i, o) in cfg.objects.iter().enumerate() {
                let [x, y] = arena.object_position(i);
                let lim = cfg.half_size - o.half_size + 0.02;
                assert!(
                    x.abs() <= lim && y.abs() <= lim,
                    "{} left the arena: {x}, {y}",
                    o.name
                );
            }
        }
    }
}

#[test]
fn the_agent_cannot_pass_through_walls() {
    let mut arena = tool_use();
    let lim = arena.config().half_size - arena.config().agent.radius;
    for (k, dir) in [
        [1.0f32, 0.0],
        [-1.0, 0.0],
        [0.0, 1.0],
        [0.0, -1.0],
        [1.0, 1.0],
        [-1.0, -1.0],
    ]
    .iter()
    .enumerate()
    {
        arena.reset(100 + k as u64).unwrap();
        let mut max_reach = 0.0f32;
        for _ in 0..1600 {
            arena.step(dir).unwrap();
            let [x, y] = arena.agent_position();
            max_reach = max_reach.max(x.abs()).max(y.abs());
        }
        assert!(
            max_reach <= lim + 0.02,
            "pushing {dir:?}: reached {max_reach} (wall at {lim})"
        );
        assert!(
            max_reach >= lim - 0.6,
            "pushing {dir:?} never reached the wall ({max_reach}) — blocked by an object?"
        );
    }
}

#[test]
fn heavy_object_never_moves_unless_the_tool_is_held() {
    let mut arena = tool_use();
    let mut rng = Rng::seed_from_u64(5);
    let mut pushed = 0;
    for seed in 0..16u64 {
        arena.reset(seed).unwrap();
        let start = arena.object_position(HEAVY);
        let mut a = [0.0; 2];
        for t in 0..1600 {
            // First half: ram the heavy object at full force; second half: scripted heavy task.
            if t < 400 {
                let [hx, hy] = arena.object_position(HEAVY);
                let [ax, ay] = arena.agent_position();
                a = [(hx - ax).signum(), (hy - ay).signum()];
            } else if seed % 2 == 0 {
                a = scripted_action(&arena, 2);
            } else {
                random_action(&mut rng, t, &mut a);
            }
            arena.step(&a).unwrap();
            let tool_held = arena.is_held(TOOL);
            if !tool_held {
                assert_eq!(
                    arena.object_position(HEAVY),
                    start,
                    "seed {seed} step {t}: the heavy object moved without the tool"
                );
                assert!(!arena.is_held(HEAVY));
            }
            if t == 399 && !tool_held {
                let gap = dist(arena.agent_position(), start);
                pushed += (gap < 1.3) as usize;
            }
        }
    }
    assert!(
        pushed >= 8,
        "the agent should have been pressed against the heavy object in most episodes ({pushed})"
    );
}

/// Steps after attachment by which a held object must sit on the agent (the pull takes
/// `physics.pull_steps`; the joint's solver closes the rest within a step or two).
fn settle_steps(arena: &Arena) -> usize {
    arena.config().physics.pull_steps as usize + 3
}

#[test]
fn held_objects_are_carried_on_the_agent_within_half_delta() {
    // After a pickup ‖agent − tool‖ ≤ δ/2, so the subgoal "agent at the tool" that crafted and
    // learned G propose (S10) is reachable; with the tool held, ‖tool − heavy‖ ≤ δ/2 once the
    // heavy object is attached, so "tool at the heavy object" is reachable too. Checked on
    // every step of the scripted heavy task, walls and friction included.
    let mut arena = tool_use();
    let half_delta = arena.tasks()[0].delta / 2.0;
    let settle = settle_steps(&arena);
    let mut moved_heavy = 0;
    for seed in 0..8u64 {
        arena.reset(seed).unwrap();
        let heavy_start = arena.object_position(HEAVY);
        let (mut tool_at, mut heavy_at) = (None, None);
        let mut worst: f32 = 0.0;
        for t in 0..1600 {
            let a = scripted_action(&arena, 2);
            let obs = arena.step(&a).unwrap().to_vec();
            assert_eq!(
                obs[12] == 1.0,
                arena.is_held(TOOL),
                "the possession flag is the tool's held state"
            );
            if arena.is_held(TOOL) && tool_at.is_none() {
                tool_at = Some(t);
            }
            if arena.is_held(HEAVY) && heavy_at.is_none() {
                heavy_at = Some(t);
            }
            if let Some(t0) = tool_at
                && t >= t0 + settle
            {
                let d = dist(arena.agent_position(), arena.object_position(TOOL));
                worst = worst.max(d);
                assert!(
                    d <= half_delta,
                    "seed {seed} step {t}: held tool {d} from the agent (picked up at {t0})"
                );
            }
            if let Some(t0) = heavy_at
                && t >= t0 + settle
            {
                let d = dist(arena.object_position(TOOL), arena.object_position(HEAVY));
                assert!(
                    d <= half_delta,
                    "seed {seed} step {t}: heavy object {d} from the tool (attached at {t0})"
                );
            }
        }
        assert!(
            tool_at.is_some(),
            "seed {seed}: the tool was never picked up"
        );
        assert!(
            heavy_at.is_some(),
            "seed {seed}: the heavy object was never attached"
        );
        assert!(
            heavy_at > tool_at,
            "seed {seed}: the heavy object came before the tool"
        );
        let goal = arena.goal(2);
        let at_goal =
            dist(arena.object_position(HEAVY), [goal[0], goal[1]]) <= arena.tasks()[2].delta;
        moved_heavy += (at_goal && dist(arena.object_position(HEAVY), heavy_start) > 0.5) as usize;
        // The carried tool really sits on the agent, not at the 1.1 contact offset.
        assert!(
            worst < 0.2,
            "seed {seed}: the held tool drifted up to {worst}"
        );
    }
    assert_eq!(
        moved_heavy, 8,
        "with the tool held the heavy object must be carried to its goal"
    );
}

#[test]
fn a_pickup_pulls_the_object_in_over_pull_steps() {
    // The object is touched at the contact distance (radius + half side ≈ 1.1 > δ) and pulled
    // to the agent's centre over `pull_steps` steps by the joint, not teleported: its distance
    // shrinks step by step, it never overshoots far, and a held 50 % object (responsive) is
    // carried the same way.
    let mut arena = tool_use();
    let settle = settle_steps(&arena);
    for seed in 0..6u64 {
        arena.reset(seed).unwrap();
        let mut trace = Vec::new();
        for _ in 0..1600 {
            let a = scripted_action(&arena, 1);
            arena.step(&a).unwrap();
            if arena.is_held(TOOL) {
                trace.push(dist(arena.agent_position(), arena.object_position(TOOL)));
                if trace.len() > settle {
                    break;
                }
            }
        }
        assert!(trace.len() > settle, "seed {seed}: no pickup");
        assert!(
            trace[0] > 0.5,
            "seed {seed}: the tool jumped onto the agent at once: {trace:?}"
        );
        assert!(
            trace.windows(2).take(3).all(|w| w[1] < w[0]),
            "seed {seed}: the pull does not close the gap step by step: {trace:?}"
        );
        assert!(trace[settle] < 0.1, "seed {seed}: not pulled in: {trace:?}");
    }
    let mut carried = 0;
    for seed in 0..12u64 {
        arena.reset(seed).unwrap();
        if !arena.is_responsive(UNRELIABLE) {
            continue;
        }
        let mut held_for = 0;
        for _ in 0..1600 {
            let a = scripted_action(&arena, 3);
            arena.step(&a).unwrap();
            if arena.is_held(UNRELIABLE) {
                held_for += 1;
                if held_for > settle {
                    let d = dist(arena.agent_position(), arena.object_position(UNRELIABLE));
                    assert!(d < 0.2, "seed {seed}: held 50 % object {d} from the agent");
                }
            }
        }
        carried += (held_for > settle) as usize;
    }
    assert!(
        carried >= 3,
        "the responsive 50 % object was carried in {carried} episodes"
    );
}

#[test]
fn unreliable_object_responds_in_a_fraction_p_of_episodes() {
    let mut arena = tool_use();
    let p = 0.5;
    let n = 400;
    let responsive = (0..n).filter(|&s| {
        arena.reset(10_000 + s).unwrap();
        arena.is_responsive(UNRELIABLE)
    });
    let k = responsive.count() as f64;
    // Binomial(400, 0.5): sd 10; 4 sd bound.
    assert!(
        (k - p * n as f64).abs() <= 40.0,
        "{k} responsive out of {n}"
    );
    // Behaviour matches the draw: touched, it attaches iff responsive; unresponsive it never moves.
    let (mut attached, mut blocked) = (0, 0);
    for seed in 0..24u64 {
        arena.reset(seed).unwrap();
        let start = arena.object_position(UNRELIABLE);
        let flag_before = arena.obs()[14];
        assert_eq!(flag_before, 0.0, "nothing is held at reset");
        for _ in 0..1000 {
            let a = scripted_action(&arena, 3);
            arena.step(&a).unwrap();
        }
        if arena.is_responsive(UNRELIABLE) {
            assert!(
                arena.is_held(UNRELIABLE),
                "seed {seed}: a responsive object was not picked up"
            );
            attached += 1;
        } else {
            assert!(!arena.is_held(UNRELIABLE));
            assert_eq!(
                arena.object_position(UNRELIABLE),
                start,
                "seed {seed}: an unresponsive object moved"
            );
            assert!(
                dist(arena.agent_position(), start) < 1.4,
                "seed {seed}: the agent should be pressed against it"
            );
            blocked += 1;
        }
    }
    assert!(
        attached > 0 && blocked > 0,
        "{attached} attached, {blocked} blocked"
    );
}

#[test]
fn random_object_moves_by_itself_and_cannot_be_influenced() {
    let mut arena = tool_use();
    let record = |arena: &mut Arena, seed: u64, policy: &dyn Fn(&Arena, usize) -> [f32; 2]| {
        arena.reset(seed).unwrap();
        (0..1600)
            .map(|t| {
                let a = policy(arena, t);
                arena.step(&a).unwrap();
                arena.object_position(RANDOM)
            })
            .collect::<Vec<_>>()
    };
    for seed in 0..4u64 {
        let idle = record(&mut arena, seed, &|_, _| [0.0, 0.0]);
        let start = {
            arena.reset(seed).unwrap();
            arena.object_position(RANDOM)
        };
        let moved = idle.iter().map(|&p| dist(p, start)).fold(0.0f32, f32::max);
        assert!(
            moved > 0.3,
            "seed {seed}: the random object only moved {moved} with the agent idle"
        );
        // Chasing it (the scripted policy for the random task) or random play changes nothing.
        let chase = record(&mut arena, seed, &|a, _| scripted_action(a, 4));
        assert_eq!(
            idle, chase,
            "seed {seed}: the agent influenced the random object"
        );
        let mut rng = Rng::seed_from_u64(seed);
        let noisy = record(&mut arena, seed, &move |_, _| {
            [rng_like(seed, 1), rng_like(seed, 2)]
        });
        assert_eq!(idle, noisy);
        let _ = &mut rng;
        assert!(!arena.is_held(RANDOM));
    }
}

fn rng_like(seed: u64, k: u64) -> f32 {
    ((seed * 31 + k) % 7) as f32 / 3.5 - 1.0
}

#[test]
fn scripted_controller_solves_every_controllable_task() {
    let mut arena = tool_use();
    let n = 12u64;
    for task in 0..5 {
        let mut solved = 0;
        let mut responsive_episodes = 0;
        let mut chance = 0;
        for seed in 0..n {
            arena.reset(seed).unwrap();
            let spec = arena.tasks()[task].clone();
            let goal = arena.goal(task).to_vec();
            let responsive = arena.is_responsive(UNRELIABLE);
            responsive_episodes += responsive as usize;
            let mut ok = false;
            for _ in 0..arena.episode_len() {
                let a = scripted_action(&arena, task);
                if spec.within(arena.step(&a).unwrap(), &goal) {
                    ok = true;
                    break;
                }
            }
            solved += ok as usize;
            if task == 4 {
                // The same episode with the agent idle: chasing the random object must not help.
                arena.reset(seed).unwrap();
                chance += (0..arena.episode_len())
                    .any(|_| spec.within(arena.step(&[0.0, 0.0]).unwrap(), &goal))
                    as usize;
            }
            if task == 3 && !responsive {
                assert!(
                    !ok,
                    "seed {seed}: an unresponsive object was brought to its goal"
                );
            }
        }
        match task {
            0..=2 => assert_eq!(solved, n as usize, "task {task}"),
            3 => assert_eq!(
                solved, responsive_episodes,
                "the 50% object is solved exactly when responsive"
            ),
            _ => assert_eq!(
                solved, chance,
                "the random object reaches its goal only by chance"
            ),
        }
    }
}

#[test]
fn episodes_are_deterministic_across_runs_threads_and_history() {
    let mut a = tool_use();
    let h1 = episode_hash(&mut a, 7, 1600);
    assert_eq!(
        h1,
        episode_hash(&mut tool_use(), 7, 1600),
        "fresh env, same seed"
    );
    for s in 0..3 {
        episode_hash(&mut a, 100 + s, 1600);
    }
    assert_eq!(
        h1,
        episode_hash(&mut a, 7, 1600),
        "after three other episodes"
    );
    let other = std::thread::spawn(|| episode_hash(&mut tool_use(), 7, 1600))
        .join()
        .unwrap();
    assert_eq!(h1, other, "on another thread");
    assert_ne!(
        h1,
        episode_hash(&mut a, 8, 1600),
        "another seed gives another episode"
    );
}

#[test]
fn rejected_actions_leave_the_world_unchanged() {
    let mut a = tool_use();
    let mut b = tool_use();
    a.reset(3).unwrap();
    b.reset(3).unwrap();
    for t in 0..50 {
        let act = [1.0, -0.5];
        a.step(&act).unwrap();
        b.step(&act).unwrap();
        if t == 20 {
            assert!(matches!(
                b.step(&[f32::NAN, 0.0]),
                Err(ArenaError::NonFiniteAction { index: 0, .. })
            ));
            assert!(matches!(
                b.step(&[0.0, f32::INFINITY]),
                Err(ArenaError::NonFiniteAction { index: 1, .. })
            ));
            assert!(matches!(
                b.step(&[0.0]),
                Err(ArenaError::ActionLength {
                    expected: 2,
                    got: 1
                })
            ));
            assert!(matches!(
                b.step(&[0.0, 0.0, 0.0]),
                Err(ArenaError::ActionLength {
                    expected: 2,
                    got: 3
                })
            ));
            assert_eq!(a.obs(), b.obs());
            assert_eq!(a.steps(), b.steps());
        }
    }
    assert_eq!(
        a.obs(),
        b.obs(),
        "the trajectory continues as if nothing had been rejected"
    );
    let e = b.step(&[f32::NAN, 0.0]).unwrap_err().to_string();
    assert!(e.contains("not finite"), "{e}");
}

#[test]
fn actions_are_clipped_to_the_unit_box() {
    let mut a = tool_use();
    let mut b = tool_use();
    a.reset(9).unwrap();
    b.reset(9).unwrap();
    for _ in 0..30 {
        a.step(&[1.0, -1.0]).unwrap();
        b.step(&[50.0, -7.0]).unwrap();
    }
    assert_eq!(a.obs(), b.obs());
}

#[test]
fn ground_friction_stops_the_agent() {
    let mut arena = tool_use();
    arena.reset(1).unwrap();
    for _ in 0..40 {
        arena.step(&[1.0, 0.0]).unwrap();
    }
    let n = arena.config().objects.len();
    let v0 = arena.obs()[2 + 2 * n];
    assert!(v0 > 0.3, "the agent should be moving ({v0})");
    let mut stopped_after = None;
    for t in 0..400 {
        let v = arena.step(&[0.0, 0.0]).unwrap()[2 + 2 * n];
        if v == 0.0 {
            stopped_after = Some(t);
            break;
        }
    }
    let t = stopped_after.expect("friction must bring a coasting agent to rest");
    // Coulomb deceleration μg = 0.098 m/s² plus drag: from v0 it stops within v0/μg seconds.
    assert!(
        (t as f32) * 0.05 <= v0 / 0.098 + 0.1,
        "stopped after {t} steps from {v0}"
    );
    // Static friction: a force below μ m g does not move a body at rest.
    let before = arena.agent_position();
    for _ in 0..50 {
        arena.step(&[0.2, 0.0]).unwrap();
    }
    assert_eq!(
        arena.agent_position(),
        before,
        "0.2 N is below μ m g = 0.257 N"
    );
}

#[test]
fn coordinate_names_follow_the_paper_layout() {
    let arena = tool_use();
    let names: Vec<&str> = arena
        .coordinate_names()
        .iter()
        .map(|s| s.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "agent.x",
            "agent.y",
            "tool.x",
            "tool.y",
            "heavy.x",
            "heavy.y",
            "unreliable.x",
            "unreliable.y",
            "random.x",
            "random.y",
            "agent.vx",
            "agent.vy",
            "tool.held",
            "heavy.held",
            "unreliable.held",
            "random.held"
        ]
    );
    let tasks: Vec<&str> = arena.tasks().iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        tasks,
        ["locomotion", "tool", "heavy", "unreliable", "random"]
    );
    let d = Arena::from_preset("distractor").unwrap();
    assert_eq!(d.tasks().len(), 5);
    assert!(matches!(
        Arena::from_preset("nope"),
        Err(ArenaError::UnknownPreset { .. })
    ));
}

#[test]
fn goals_and_objects_fit_inside_the_walls() {
    let mut arena = tool_use();
    let cfg = arena.config().clone();
    for seed in 0..200 {
        arena.reset(seed).unwrap();
        for task in 0..arena.tasks().len() {
            let g = arena.goal(task);
            let half = if task == 0 {
                cfg.agent.radius
            } else {
                cfg.objects[task - 1].half_size
            };
            assert!(
                g[0].abs() + half <= cfg.half_size && g[1].abs() + half <= cfg.half_size,
                "goal {g:?}"
            );
            for i in 0..cfg.objects.len() {
                assert!(
                    dist([g[0], g[1]], arena.object_position(i)) >= cfg.goals.min_separation - 1e-4
                );
            }
        }
    }
}

#[test]
fn toml_arenas_are_validated() {
    let text = ArenaConfig::tool_use().to_toml_string();
    let cfg = ArenaConfig::from_toml_str(&text).unwrap();
    assert_eq!(cfg, ArenaConfig::tool_use());
    let custom = r#"
half_size = 6.0
[spawn]
min_radius = 3.0
max_radius = 5.0
[goals]
min_radius = 1.0
max_radius = 5.0
[[objects]]
name = "wall"
kind = "static"
position = [3.5, 0.0]
[[objects]]
name = "box"
kind = "tool"
"#;
    let mut arena = Arena::new(ArenaConfig::from_toml_str(custom).unwrap()).unwrap();
    assert_eq!(arena.coordinate_names().len(), 2 + 4 + 2 + 2);
    for _ in 0..100 {
        arena.step(&[1.0, 0.0]).unwrap();
    }
    assert_eq!(
        arena.object_position(0),
        [3.5, 0.0],
        "a static object never moves"
    );
    for (text, needle) in [
        ("unknown = 1", "unknown"),
        (
            "[[objects]]\nname = \"u\"\nkind = \"unreliable\"\np_responsive = -0.1",
            "p_responsive",
        ),
        (
            "[[objects]]\nname = \"s\"\nkind = \"static\"\nposition = [20.0, 0.0]",
            "outside the arena",
        ),
        (
            "[[objects]]\nname = \"s\"\nkind = \"static\"\nposition = [0.5, 0.0]",
            "start area",
        ),
    ] {
        let err = ArenaConfig::from_toml_str(text).unwrap_err().to_string();
        assert!(err.contains(needle), "`{err}` should name `{needle}`");
    }
}

/// `physics.held_mass_fraction`: with 1 the held tool and heavy object load the agent with
/// their mass and ground friction (it accelerates at a fraction of its free rate); with the
/// default 0.01 (close to the original, where held objects cost nothing) it accelerates
/// almost as when free.
#[test]
fn held_mass_fraction_sets_what_carrying_costs() {
    // Mean acceleration along x over 20 steps of full thrust towards the centre from rest: at
    // the start of the episode, and where the scripted heavy task is 8 steps after the heavy
    // object is attached (`None` if it never is).
    fn accelerations(fraction: f32, seed: u64) -> (f32, Option<f32>) {
        let mut cfg = tool_use().config().clone();
        cfg.physics.held_mass_fraction = fraction;
        let mut arena = Arena::new(cfg).unwrap();
        let dt = arena.config().physics.dt;
        let vx = 2 + 2 * 4; // velocity columns follow the positions and the 4 flags
        let push = |arena: &mut Arena| {
            // Coast to rest first (ground friction stops the agent), so that friction does not
            // help the thrust.
            for _ in 0..600 {
                let o = arena.step(&[0.0, 0.0]).unwrap();
                if o[vx].abs() + o[vx + 1].abs() < 1e-4 {
                    break;
                }
            }
            let x = arena.agent_position()[0];
            let dir = if x > 0.0 { -1.0 } else { 1.0 };
            let v0 = arena.step(&[0.0, 0.0]).unwrap()[vx];
            let mut v = v0;
            for _ in 0..20 {
                v = arena.step(&[dir, 0.0]).unwrap()[vx];
            }
            (v - v0) * dir / (20.0 * dt)
        };
        arena.reset(seed).unwrap();
        let free = push(&mut arena);
        arena.reset(seed).unwrap();
        let mut held_for = 0;
        for _ in 0..arena.episode_len() {
            let a = scripted_action(&arena, 2);
            arena.step(&a).unwrap();
            if arena.is_held(HEAVY) {
                held_for += 1;
                if held_for == 8 {
                    return (free, Some(push(&mut arena)));
                }
            }
        }
        (free, None)
    }
    let mut measured = 0;
    for seed in 0..6 {
        let (free, Some(loaded)) = accelerations(1.0, seed) else {
            continue;
        };
        let (free2, Some(light)) = accelerations(0.01, seed) else {
            panic!("seed {seed}: the heavy object was attached with the full mass only");
        };
        eprintln!("seed {seed}: free {free:.3} m/s², loaded {loaded:.3}, with 0.01 {light:.3}");
        assert_eq!(free, free2, "nothing is held at the start");
        assert!(free > 0.2, "seed {seed}: free {free}");
        assert!(
            loaded < 0.35 * free,
            "seed {seed}: loaded {loaded} free {free}"
        );
        assert!(light > 0.8 * free, "seed {seed}: light {light} free {free}");
        measured += 1;
    }
    assert!(
        measured >= 4,
        "the scripted heavy task attached the object in {measured} of 6"
    );
    let mut bad = tool_use().config().clone();
    bad.physics.held_mass_fraction = 0.0;
    let err = Arena::new(bad).err().unwrap().to_string();
    assert!(err.contains("physics.held_mass_fraction"), "{err}");
}
