use super::reference::hcat;
use super::*;
use crate::nn::export_vars;
use crate::replay::{ReplayBuffer, Transition};
use crate::task_learner::TaskLearner;
use candle_core::Var;

fn tiny_config() -> SacConfig {
    SacConfig {
        hidden: vec![6],
        batch_size: 5,
        reward_scale: 1.0,
        entropy: Entropy::Auto {
            target: None,
            initial_alpha: 0.3,
        },
        ..SacConfig::default()
    }
}

fn tiny_batch(rng: &mut Rng, n: usize) -> Batch {
    let mut v = |k: usize, s: f32| (0..k).map(|_| s * rng.normal()).collect::<Vec<f32>>();
    Batch {
        size: n,
        obs: v(2 * n, 1.0),
        goal: v(n, 1.0),
        action: v(n, 0.5).iter().map(|x| x.tanh()).collect(),
        reward: v(n, 1.0),
        next_obs: v(2 * n, 1.0),
        terminal: (0..n).map(|i| (i % 3 == 0) as u8 as f32).collect(),
        truncated: (0..n).map(|i| (i % 2 == 0) as u8 as f32).collect(),
    }
}

/// Central finite differences of `loss` w.r.t. every element of `vars`, compared with the
/// autograd gradient `grad(var)`.
fn check_gradients(
    vars: &[Var],
    grads: &candle_core::backprop::GradStore,
    loss: &dyn Fn() -> f64,
) -> usize {
    let h = 1e-3f32;
    let mut checked = 0;
    for var in vars {
        let g = grads
            .get(var)
            .expect("gradient present")
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let base = var
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for i in 0..base.len() {
            let mut p = base.clone();
            p[i] = base[i] + h;
            var.set(&Tensor::from_slice(&p, var.shape(), &Device::Cpu).unwrap())
                .unwrap();
            let up = loss();
            p[i] = base[i] - h;
            var.set(&Tensor::from_slice(&p, var.shape(), &Device::Cpu).unwrap())
                .unwrap();
            let down = loss();
            let fd = (up - down) / (2.0 * h as f64);
            let ad = g[i] as f64;
            assert!(
                (fd - ad).abs() <= 2e-3 + 2e-2 * ad.abs().max(fd.abs()),
                "param {:?}[{i}]: autograd {ad} vs finite difference {fd}",
                var.dims()
            );
            checked += 1;
        }
        var.set(&Tensor::from_slice(&base, var.shape(), &Device::Cpu).unwrap())
            .unwrap();
    }
    checked
}

fn noise(rng: &mut Rng, n: usize, a: usize) -> Tensor {
    let mut v = vec![0.0; n * a];
    rng.fill_normal(&mut v);
    Tensor::from_slice(&v, (n, a), &Device::Cpu).unwrap()
}

#[test]
fn critic_gradient_matches_finite_differences() {
    let mut rng = Rng::seed_from_u64(21);
    let sac = Sac::new(2, 1, 1, &tiny_config(), &mut rng, "fd").unwrap();
    let b = tiny_batch(&mut rng, 5);
    let eps = noise(&mut rng, 5, 1);
    let (loss, _) = sac.critic_loss(&b, &eps).unwrap();
    let grads = loss.backward().unwrap();
    let f = || {
        sac.critic_loss(&b, &eps)
            .unwrap()
            .0
            .to_scalar::<f32>()
            .unwrap() as f64
    };
    let n = check_gradients(&sac.critic.vars(), &grads, &f);
    assert_eq!(n, 2 * (4 * 6 + 6 + 6 + 1));
    // The target (and the policy inside it) carries no gradient.
    for v in sac.actor.vars() {
        assert!(grads.get(&v).is_none());
    }
}

#[test]
fn actor_gradient_matches_finite_differences_through_frozen_critics() {
    for actor_critic in [ActorCritic::Min, ActorCritic::Q1] {
        let cfg = SacConfig {
            actor_critic,
            ..tiny_config()
        };
        let mut rng = Rng::seed_from_u64(22);
        let sac = Sac::new(2, 1, 1, &cfg, &mut rng, "fd").unwrap();
        let b = tiny_batch(&mut rng, 5);
        let mut x = Vec::new();
        hcat(&b.obs, 2, &b.goal, 1, 5, &mut x);
        let s = Tensor::from_slice(&x, (5, 3), &Device::Cpu).unwrap();
        let eps = noise(&mut rng, 5, 1);
        let (loss, _) = sac.actor_loss(&s, &eps).unwrap();
        let grads = loss.backward().unwrap();
        let f = || {
            sac.actor_loss(&s, &eps)
                .unwrap()
                .0
                .to_scalar::<f32>()
                .unwrap() as f64
        };
        let n = check_gradients(&sac.actor.vars(), &grads, &f);
        assert_eq!(n, 3 * 6 + 6 + 2 * (6 + 1));
        // The frozen critics get no weight gradient at all.
        for v in sac.critic.vars() {
            assert!(grads.get(&v).is_none());
        }
    }
}

/// A batch with `od`-wide observations, `gd`-wide goals and `ad`-wide actions.
fn wide_batch(rng: &mut Rng, n: usize, od: usize, gd: usize, ad: usize) -> Batch {
    let mut v = |k: usize, s: f32| (0..k).map(|_| s * rng.normal()).collect::<Vec<f32>>();
    Batch {
        size: n,
        obs: v(od * n, 1.0),
        goal: v(gd * n, 1.0),
        action: v(ad * n, 0.5).iter().map(|x| x.tanh()).collect(),
        reward: v(n, 1.0),
        next_obs: v(od * n, 1.0),
        terminal: (0..n).map(|i| (i % 3 == 0) as u8 as f32).collect(),
        truncated: (0..n).map(|i| (i % 2 == 0) as u8 as f32).collect(),
    }
}

/// The flat autograd gradient of `vars` (in order), as the hand-written step lays it out.
fn flat_grads(vars: &[Var], grads: &candle_core::backprop::GradStore) -> Vec<f32> {
    vars.iter()
        .flat_map(|v| {
            grads
                .get(v)
                .expect("gradient present")
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect()
}

fn assert_close(what: &str, ours: &[f32], reference: &[f32]) {
    assert_eq!(ours.len(), reference.len(), "{what}: lengths");
    let scale = reference.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    assert!(scale > 0.0, "{what}: all-zero reference gradient");
    for (i, (a, b)) in ours.iter().zip(reference).enumerate() {
        assert!(
            (a - b).abs() <= 1e-5 * scale + 1e-4 * b.abs(),
            "{what}[{i}]: hand-written {a} vs autograd {b} (scale {scale})"
        );
    }
}

/// Runs the hand-written critic and actor halves of a step on `b` with the noise `eps` and
/// compares losses and gradients with candle's autograd graph; returns the rows on which `Q₁`
/// and `Q₂` were the smaller twin in the actor step (ties count for both).
fn assert_step_matches_candle(
    sac: &mut Sac,
    b: &Batch,
    eps: &[f32],
    (od, gd, ad): (usize, usize, usize),
    what: &str,
) -> (Vec<usize>, Vec<usize>) {
    let n = b.size;
    let dev = Device::Cpu;
    let eps_next = Tensor::from_slice(&eps[..n * ad], (n, ad), &dev).unwrap();
    let eps_pi = Tensor::from_slice(&eps[n * ad..], (n, ad), &dev).unwrap();
    let (closs, q1) = sac.critic_loss(b, &eps_next).unwrap();
    let cg = flat_grads(&sac.critic.vars(), &closs.backward().unwrap());
    let mut x = Vec::new();
    hcat(&b.obs, od, &b.goal, gd, n, &mut x);
    let s = Tensor::from_slice(&x, (n, od + gd), &dev).unwrap();
    let (aloss, logp) = sac.actor_loss(&s, &eps_pi).unwrap();
    let ag = flat_grads(&sac.actor.vars(), &aloss.backward().unwrap());
    // Which twin is smaller on each row of the actor step (candle's graph, same inputs).
    let (a_pi, _) = sac.actor.sample(&s, &eps_pi, Mode::Train).unwrap();
    let qin = Tensor::cat(&[&s, &a_pi], 1).unwrap();
    let q = |k| {
        let t = sac.critic.forward(k, &qin, Mode::Frozen).unwrap();
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    let (qa, qb) = (q(0), q(1));
    let split = (
        (0..n).filter(|&r| qa[r] <= qb[r]).collect(),
        (0..n).filter(|&r| qb[r] <= qa[r]).collect(),
    );

    sac.work.noise_mut(n).copy_from_slice(eps);
    let k = sac.step_consts();
    let pp = fused::Params::of_vars(sac.actor_opt.vars()).unwrap();
    let qp = fused::Params::of_vars(sac.critic_opt.vars()).unwrap();
    let tp = fused::Params::of_tensors(sac.target.params.iter()).unwrap();
    let c = sac.work.critic_step(&pp, &qp, &tp, b, od, &k);
    let a = sac.work.actor_step(&pp, &qp, &k);

    let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap();
    let mean = |t: &Tensor| scalar(&t.mean_all().unwrap());
    assert!(
        (c.loss - scalar(&closs)).abs() < 1e-5 * (1.0 + c.loss.abs()),
        "{what}"
    );
    assert!((c.q_mean - mean(&q1)).abs() < 1e-5, "{what}");
    assert!(
        (a.loss - scalar(&aloss)).abs() < 1e-5 * (1.0 + a.loss.abs()),
        "{what}"
    );
    assert!((a.mean_logp - mean(&logp)).abs() < 1e-5, "{what}");
    assert_close(&format!("critic {what}"), &sac.work.g_critic, &cg);
    assert_close(&format!("actor {what}"), &sac.work.g_actor, &ag);
    split
}

/// The hand-written step (`sac::fused`) has the losses and gradients of the candle-autograd
/// graph (itself checked against finite differences above), on tiny networks with one and two
/// hidden layers and two action dimensions, for every option that changes the maths: twin-min
/// or `Q₁` actor loss, fixed or automatic temperature, bootstrapping through truncation or not.
#[test]
fn hand_written_gradients_match_candle_autograd() {
    let (mut cases, mut mixed) = (0, 0);
    for hidden in [vec![6], vec![5, 4]] {
        for actor_critic in [ActorCritic::Min, ActorCritic::Q1] {
            for (entropy, time_limit_as_terminal) in [
                (Entropy::Fixed { alpha: 0.7 }, false),
                (
                    Entropy::Auto {
                        target: None,
                        initial_alpha: 0.3,
                    },
                    true,
                ),
            ] {
                let cfg = SacConfig {
                    hidden: hidden.clone(),
                    actor_critic,
                    entropy,
                    time_limit_as_terminal,
                    reward_scale: 2.0,
                    ..tiny_config()
                };
                let (od, gd, ad, n) = (3, 2, 2, 7);
                let mut rng = Rng::seed_from_u64(31 + cases);
                let mut sac = Sac::new(od, gd, ad, &cfg, &mut rng, "grad").unwrap();
                // Targets different from the online critics, so that a mix-up would show.
                for t in &sac.target.params {
                    t.inplace_op2(&t.affine(0.0, 0.05).unwrap(), &ops::Polyak(0.3))
                        .unwrap();
                }
                let b = wide_batch(&mut rng, n, od, gd, ad);
                let mut eps = vec![0.0f32; 2 * n * ad];
                rng.fill_normal(&mut eps);
                let what = format!("{hidden:?} {actor_critic:?} {entropy:?}");
                let split = assert_step_matches_candle(&mut sac, &b, &eps, (od, gd, ad), &what);
                if actor_critic == ActorCritic::Min && !split.0.is_empty() && !split.1.is_empty() {
                    mixed += 1;
                }
                cases += 1;
            }
        }
    }
    assert_eq!(cases, 8);
    // In some twin-min case each twin is the smaller one on some rows, so the actor step's
    // backward passes through both twins, on different rows, are compared.
    assert!(mixed > 0);
}

/// The actor step back-propagates through each twin only on the rows where it is the smaller
/// one: still candle's gradient when one twin is smaller on every row (the other gets no rows)
/// and when the twins are equal (every row a tie, half the gradient through each), on a batch
/// of seven rows and on a batch of one.
#[test]
fn actor_gradient_through_one_or_tied_twins_matches_candle_autograd() {
    let (od, gd, ad) = (3, 2, 2);
    let cases = [7, 1]
        .into_iter()
        .flat_map(|n| [(0.0f32, (n, n)), (10.0, (n, 0)), (-10.0, (0, n))].map(|c| (n, c)));
    for (n, (offset, expected)) in cases {
        let cfg = SacConfig {
            hidden: vec![5, 4],
            ..tiny_config()
        };
        let mut rng = Rng::seed_from_u64(41);
        let mut sac = Sac::new(od, gd, ad, &cfg, &mut rng, "twins").unwrap();
        // Q₂ := Q₁, its output bias moved by `offset`.
        let vars = sac.critic.vars();
        let half = vars.len() / 2;
        for k in 0..half {
            let v = vars[k].as_tensor();
            let v = if k == half - 1 {
                v.affine(1.0, offset as f64).unwrap()
            } else {
                v.copy().unwrap()
            };
            vars[half + k].set(&v).unwrap();
        }
        let b = wide_batch(&mut rng, n, od, gd, ad);
        let mut eps = vec![0.0f32; 2 * n * ad];
        rng.fill_normal(&mut eps);
        let what = format!("Q₂ = Q₁ + {offset}, {n} rows");
        let (r1, r2) = assert_step_matches_candle(&mut sac, &b, &eps, (od, gd, ad), &what);
        assert_eq!((r1.len(), r2.len()), expected, "{what}");
    }
}

#[test]
fn temperature_moves_towards_the_target_entropy() {
    let mut rng = Rng::seed_from_u64(1);
    let cfg = SacConfig {
        entropy: Entropy::Auto {
            target: Some(50.0), // unreachably high: α must grow
            initial_alpha: 0.2,
        },
        ..tiny_config()
    };
    let mut sac = Sac::new(2, 1, 1, &cfg, &mut rng, "t").unwrap();
    let b = tiny_batch(&mut rng, 5);
    for _ in 0..20 {
        sac.update(&b, &mut rng).unwrap();
    }
    assert!(sac.alpha() > 0.2 * 1.001, "{}", sac.alpha());
    let cfg = SacConfig {
        entropy: Entropy::Fixed { alpha: 0.7 },
        ..tiny_config()
    };
    let mut sac = Sac::new(2, 1, 1, &cfg, &mut rng, "t").unwrap();
    let l = sac.update(&b, &mut rng).unwrap();
    assert_eq!((sac.alpha(), l.alpha, l.alpha_loss), (0.7, 0.7, 0.0));
}

#[test]
fn same_seed_gives_identical_learners_and_updates() {
    let run = |seed: u64| {
        let mut rng = Rng::seed_from_u64(seed);
        let mut sac = Sac::new(2, 1, 1, &tiny_config(), &mut rng, "d").unwrap();
        let mut data = Rng::seed_from_u64(99);
        let mut losses = Vec::new();
        for _ in 0..10 {
            let b = tiny_batch(&mut data, 5);
            losses.push(sac.update(&b, &mut rng).unwrap());
        }
        let a = sac.act(&[0.1, 0.2], &[0.3], false, &mut rng).unwrap();
        (export_vars(&sac.actor.vars()).unwrap(), losses, a)
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4).0, run(5).0);
}

fn filled_learner(seed: u64) -> TaskLearner {
    let mut rng = Rng::seed_from_u64(seed);
    let sac = Sac::new(2, 1, 1, &tiny_config(), &mut rng, "ckpt").unwrap();
    let mut replay = ReplayBuffer::new(50, 2, 1, 1).unwrap();
    let mut data = Rng::seed_from_u64(seed + 1);
    for i in 0..70 {
        let o = [data.normal(), data.normal()];
        let n = [data.normal(), data.normal()];
        replay
            .push(&Transition {
                obs: &o,
                goal: &[data.normal()],
                action: &[data.uniform_range(-1.0, 1.0)],
                reward: -o[0].abs(),
                next_obs: &n,
                terminal: i % 9 == 0,
                truncated: i % 10 == 0,
            })
            .unwrap();
    }
    TaskLearner::new(sac, replay, rng).unwrap()
}

#[test]
fn checkpoint_round_trip_gives_identical_next_action_and_update() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("learner.ckpt");
    let mut a = filled_learner(3);
    a.train(7).unwrap();
    a.save(&path).unwrap();
    let mut b = TaskLearner::load(&path).unwrap();
    assert_eq!(b.policy.name(), "ckpt");
    assert_eq!(b.policy.updates(), 7);
    assert_eq!(b.replay.len(), 50);
    // Same next stochastic action (with equal streams) and deterministic action.
    let (mut ra, mut rb) = (a.rng.clone(), b.rng.clone());
    for det in [false, true] {
        assert_eq!(
            a.policy.act(&[0.3, -0.1], &[0.7], det, &mut ra).unwrap(),
            b.policy.act(&[0.3, -0.1], &[0.7], det, &mut rb).unwrap()
        );
    }
    // Same next updates, bit for bit (weights, targets, moments, α, replay sampling, noise).
    let (la, lb) = (a.train(5).unwrap(), b.train(5).unwrap());
    assert_eq!(la, lb);
    assert_eq!(
        export_vars(&a.sac().unwrap().actor.vars()).unwrap(),
        export_vars(&b.sac().unwrap().actor.vars()).unwrap()
    );
    assert_eq!(
        export_vars(&a.sac().unwrap().critic.vars()).unwrap(),
        export_vars(&b.sac().unwrap().critic.vars()).unwrap()
    );
    assert_eq!(
        a.sac().unwrap().log_alpha.to_bits(),
        b.sac().unwrap().log_alpha.to_bits()
    );
    let ta: Vec<Vec<f32>> = a
        .sac()
        .unwrap()
        .target
        .params
        .iter()
        .map(|t| t.flatten_all().unwrap().to_vec1().unwrap())
        .collect();
    let tb: Vec<Vec<f32>> = b
        .sac()
        .unwrap()
        .target
        .params
        .iter()
        .map(|t| t.flatten_all().unwrap().to_vec1().unwrap())
        .collect();
    assert_eq!(ta, tb);

    // The learner-only file.
    let p2 = dir.path().join("sac.ckpt");
    a.sac().unwrap().save(&p2).unwrap();
    let s = Sac::load(&p2).unwrap();
    let mut r = Rng::seed_from_u64(0);
    assert_eq!(
        s.act(&[0.3, -0.1], &[0.7], false, &mut r.clone()).unwrap(),
        a.policy.act(&[0.3, -0.1], &[0.7], false, &mut r).unwrap()
    );
    let err = TaskLearner::load(&p2).unwrap_err();
    assert!(err.to_string().contains("no replay buffer"), "{err}");
    // No temporary file is left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

#[test]
fn corrupt_truncated_and_foreign_checkpoints_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("l.ckpt");
    let l = filled_learner(5);
    l.save(&path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let check = |bytes: &[u8], needle: &str| {
        let p = dir.path().join("bad.ckpt");
        std::fs::write(&p, bytes).unwrap();
        let err = TaskLearner::load(&p).unwrap_err();
        assert!(
            matches!(err, Error::Checkpoint { .. }) && err.to_string().contains(needle),
            "{needle}: {err}"
        );
    };
    for cut in [0, 5, 12, 30, good.len() / 2, good.len() - 1] {
        check(&good[..cut], if cut < 8 { "magic" } else { "truncated" });
    }
    let mut flipped = good.clone();
    let k = good.len() - 100;
    flipped[k] ^= 0x10;
    check(&flipped, "checksum");
    let mut newer = good.clone();
    newer[8] = 3;
    check(&newer, "version 3");
    // A version-1 file (FNV-framed, before the shared container) is named as older.
    let mut v1 = good.clone();
    v1[8] = 1;
    check(&v1, "older build");
    check(b"PK\x03\x04 definitely a zip file, not ours", "magic");
    let mut trailing = good.clone();
    trailing.push(0);
    check(&trailing, "trailing");
    let err = TaskLearner::load(dir.path().join("missing.ckpt")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
}

#[test]
fn wrong_shapes_are_errors_naming_the_learner() {
    let mut rng = Rng::seed_from_u64(0);
    let mut sac = Sac::new(2, 1, 1, &tiny_config(), &mut rng, "walker").unwrap();
    let err = sac.act(&[0.0], &[0.0], true, &mut rng).unwrap_err();
    assert!(
        matches!(
            err,
            Error::Dimension {
                expected: 2,
                got: 1,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("`walker`"));
    assert!(sac.act(&[0.0, 0.0], &[], true, &mut rng).is_err());
    let mut b = tiny_batch(&mut rng, 5);
    b.action.pop();
    let err = sac.update(&b, &mut rng).unwrap_err();
    assert!(matches!(err, Error::Dimension { .. }) && err.to_string().contains("batch action"));
    let empty = Batch::default();
    assert!(matches!(
        sac.update(&empty, &mut rng),
        Err(Error::Dimension { .. })
    ));
    assert_eq!(sac.updates(), 0);
    assert!(Sac::new(0, 1, 1, &tiny_config(), &mut rng, "x").is_err());
}

#[test]
fn nan_in_inputs_losses_and_weights_is_an_error_naming_the_learner() {
    let mut rng = Rng::seed_from_u64(0);
    let mut sac = Sac::new(2, 1, 1, &tiny_config(), &mut rng, "pusher").unwrap();
    let is_nf = |e: &Error, what: &str| {
        matches!(e, Error::NonFinite { what: w } if w.starts_with("learner `pusher`"))
            && e.to_string().contains(what)
    };
    let e = sac
        .act(&[f32::NAN, 0.0], &[0.0], false, &mut rng)
        .unwrap_err();
    assert!(is_nf(&e, "observation"), "{e}");
    let mut b = tiny_batch(&mut rng, 5);
    b.reward[2] = f32::INFINITY;
    let e = sac.update(&b, &mut rng).unwrap_err();
    assert!(is_nf(&e, "batch reward"), "{e}");
    // A finite but huge reward overflows the critic loss.
    b.reward[2] = 3e38;
    let before = export_vars(&sac.critic.vars()).unwrap();
    let e = sac.update(&b, &mut rng).unwrap_err();
    assert!(is_nf(&e, "critic loss"), "{e}");
    assert_eq!(export_vars(&sac.critic.vars()).unwrap(), before);
    // A NaN weight (e.g. from a bad external write) is caught by the next act and update.
    let b = tiny_batch(&mut rng, 5);
    let w = &sac.actor.mean.w;
    let mut v = w
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    v[0] = f32::NAN;
    w.set(&Tensor::from_slice(&v, w.shape(), &Device::Cpu).unwrap())
        .unwrap();
    let e = sac.act(&[0.1, 0.2], &[0.3], true, &mut rng).unwrap_err();
    assert!(is_nf(&e, "action"), "{e}");
    let e = sac.update(&b, &mut rng).unwrap_err();
    assert!(
        e.to_string().contains("`pusher`") && matches!(e, Error::NonFinite { .. }),
        "{e}"
    );
    assert!(sac.check_weights().is_err());
    // A NaN critic weight, hidden behind a ReLU, is still caught by the weight check.
    let mut rng = Rng::seed_from_u64(0);
    let mut sac = Sac::new(2, 1, 1, &tiny_config(), &mut rng, "pusher").unwrap();
    let w = &sac.critic.q[1][0].b;
    let mut v = w
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    v[3] = f32::NEG_INFINITY;
    w.set(&Tensor::from_slice(&v, w.shape(), &Device::Cpu).unwrap())
        .unwrap();
    let e = sac.update(&b, &mut rng).unwrap_err();
    assert!(is_nf(&e, ""), "{e}");
}

#[test]
fn config_defaults_validation_and_serde() {
    let d = SacConfig::default();
    assert_eq!(
        (
            d.lr,
            d.batch_size,
            d.discount,
            d.tau,
            d.hidden.clone(),
            d.buffer_size,
            d.train_iterations,
            d.reward_scale
        ),
        (3e-4, 64, 0.99, 5e-3, vec![256, 256], 1_000_000, 200, 5.0)
    );
    d.validate().unwrap();
    let json = serde_json::to_string(&d).unwrap();
    assert_eq!(serde_json::from_str::<SacConfig>(&json).unwrap(), d);
    assert!(serde_json::from_str::<SacConfig>(r#"{"learning_rate": 0.1}"#).is_err());
    let auto: SacConfig = serde_json::from_str(
        r#"{"entropy": {"mode": "auto", "target": null, "initial_alpha": 1.0}}"#,
    )
    .unwrap();
    assert!(matches!(auto.entropy, Entropy::Auto { .. }));
    for bad in [
        SacConfig {
            lr: -1.0,
            ..SacConfig::default()
        },
        SacConfig {
            batch_size: 0,
            ..SacConfig::default()
        },
        SacConfig {
            discount: 1.5,
            ..SacConfig::default()
        },
        SacConfig {
            tau: 0.0,
            ..SacConfig::default()
        },
        SacConfig {
            hidden: vec![],
            ..SacConfig::default()
        },
        SacConfig {
            reward_scale: f32::NAN,
            ..SacConfig::default()
        },
        SacConfig {
            entropy: Entropy::Fixed { alpha: -1.0 },
            ..SacConfig::default()
        },
        SacConfig {
            entropy: Entropy::Auto {
                target: None,
                initial_alpha: 0.0,
            },
            ..SacConfig::default()
        },
        SacConfig {
            log_std_min: 3.0,
            ..SacConfig::default()
        },
        SacConfig {
            max_horizon_fraction: 0.0,
            ..SacConfig::default()
        },
        SacConfig {
            max_horizon_fraction: f32::NAN,
            ..SacConfig::default()
        },
    ] {
        assert!(
            matches!(bad.validate(), Err(Error::Config { .. })),
            "{bad:?}"
        );
    }
}

#[test]
fn the_discount_is_capped_by_the_rollout_length() {
    let d = SacConfig::default();
    // The arena's T_T: the paper's 0.99, bit for bit.
    assert_eq!(d.discount_for(1600).to_bits(), 0.99f32.to_bits());
    assert_eq!(d.for_rollout_len(1600), d);
    // Short worlds: the horizon 1/(1 − γ) is 0.4 · T_T.
    for (t, want) in [(25, 0.9f32), (40, 0.9375), (100, 0.975), (250, 0.99)] {
        let g = d.discount_for(t);
        assert!((g - want).abs() < 1e-6, "T_T {t}: {g}");
        assert!((1.0 / (1.0 - f64::from(g)) - 0.4 * t as f64).abs() < 1e-3 * t as f64);
    }
    // A rollout too short for any horizon: γ = 0, not negative.
    assert_eq!(d.discount_for(1), 0.0);
    // A lower `discount` wins, and a huge fraction keeps `discount`.
    let low = SacConfig {
        discount: 0.5,
        ..d.clone()
    };
    assert_eq!(low.discount_for(25), 0.5);
    let off = SacConfig {
        max_horizon_fraction: 1e9,
        ..d.clone()
    };
    assert_eq!(off.discount_for(25), 0.99);
    let cfg = d.for_rollout_len(25);
    assert_eq!(cfg.max_horizon_fraction, d.max_horizon_fraction);
    cfg.validate().unwrap();
}

#[test]
fn the_reward_scale_is_in_units_of_the_tasks_delta() {
    let d = SacConfig {
        reward_unit: RewardUnit::Delta,
        ..SacConfig::default()
    };
    assert_eq!(SacConfig::default().reward_unit, RewardUnit::World);
    // δ = 1 (the arena): the paper's 5, bit for bit, and the whole learner config unchanged
    // but for the unit it now states.
    assert_eq!(d.reward_scale_for(1.0).to_bits(), 5.0f32.to_bits());
    let arena = d.for_task(1600, 1.0);
    assert_eq!(
        arena,
        SacConfig {
            reward_unit: RewardUnit::World,
            ..d.clone()
        }
    );
    // δ = 0.15: 5 / 0.15, with the discount of 25-step rollouts.
    let small = d.for_task(25, 0.15);
    assert!((small.reward_scale - 5.0 / 0.15).abs() < 1e-4);
    assert!((small.discount - 0.9).abs() < 1e-6);
    assert_eq!(small.reward_unit, RewardUnit::World);
    small.validate().unwrap();
    // The paper's unit keeps the scale.
    let world = SacConfig {
        reward_unit: RewardUnit::World,
        ..d.clone()
    };
    assert_eq!(world.reward_scale_for(0.15), 5.0);
    let json: SacConfig = serde_json::from_str(r#"{"reward_unit": "world"}"#).unwrap();
    assert_eq!(json.reward_unit, RewardUnit::World);
    assert!(serde_json::from_str::<SacConfig>(r#"{"reward_unit": "metres"}"#).is_err());
}

#[test]
fn flop_count_matches_the_benchmark_workload() {
    let cfg = SacConfig::default();
    let sac = Sac::new(22, 2, 2, &cfg, &mut Rng::seed_from_u64(0), "f").unwrap();
    let mflop = sac.update_flops(64) / 1e6;
    assert!((mflop - 146.0).abs() < 0.1, "{mflop}");
    // The actor half's backward through the twins: 64 rows over both (not 128), and of the
    // first layer (26 → 256) only the 2 action columns: 2·64·(2·256 + 256·256 + 256·1).
    let saved = 2.0 * 2.0 * 64.0 * (26.0 * 256.0 + 65536.0 + 256.0) - 2.0 * 64.0 * 66304.0;
    let executed = sac.executed_update_flops(64);
    assert!(
        (sac.update_flops(64) - executed - saved).abs() < 1.0,
        "{executed}"
    );
    assert!((executed / 1e6 - 135.9).abs() < 0.1, "{executed}");
}

/// A 2-D point mass: position in [-1, 1]², action = velocity·0.15, goal within the square,
/// success within 0.1. The learner must master it quickly; this is the fast learning check
/// (the arena test is `tests/sac_learning.rs`).
#[test]
fn learns_a_point_mass_goal_reaching_task() {
    let cfg = SacConfig {
        hidden: vec![64, 64],
        batch_size: 64,
        reward_scale: 1.0,
        entropy: Entropy::Auto {
            target: None,
            initial_alpha: 0.1,
        },
        lr: 1e-3,
        ..SacConfig::default()
    };
    let mut rng = Rng::seed_from_u64(7);
    let sac = Sac::new(2, 2, 2, &cfg, &mut rng, "point").unwrap();
    let mut l = TaskLearner::new(sac, ReplayBuffer::new(100_000, 2, 2, 2).unwrap(), rng).unwrap();
    let mut env = Rng::seed_from_u64(8);
    let episode = |l: &mut TaskLearner, env: &mut Rng, det: bool, store: bool| -> bool {
        let mut p = [env.uniform_range(-1.0, 1.0), env.uniform_range(-1.0, 1.0)];
        let g = [env.uniform_range(-0.9, 0.9), env.uniform_range(-0.9, 0.9)];
        for t in 0..25 {
            let a = l.policy.act(&p, &g, det, &mut l.rng).unwrap();
            let n = [
                (p[0] + 0.15 * a[0]).clamp(-1.0, 1.0),
                (p[1] + 0.15 * a[1]).clamp(-1.0, 1.0),
            ];
            let d = ((n[0] - g[0]).powi(2) + (n[1] - g[1]).powi(2)).sqrt();
            let done = d < 0.1;
            if store {
                l.replay
                    .push(&Transition {
                        obs: &p,
                        goal: &g,
                        action: &a,
                        reward: -d,
                        next_obs: &n,
                        terminal: done,
                        truncated: !done && t == 24,
                    })
                    .unwrap();
            }
            if done {
                return true;
            }
            p = n;
        }
        false
    };
    let mut best = 0;
    for cycle in 0..40 {
        for _ in 0..5 {
            episode(&mut l, &mut env, false, true);
        }
        l.train(100).unwrap();
        if cycle >= 10 && cycle % 5 == 4 {
            let wins = (0..50)
                .filter(|_| episode(&mut l, &mut env, true, false))
                .count();
            best = best.max(wins);
            if wins >= 45 {
                break;
            }
        }
    }
    assert!(best >= 45, "best success {best}/50");
}

/// The rows where a twin is the smaller one are compacted before its backward pass; a twin
/// that is the smaller one on exactly one row, the first or a later one, still gives candle's
/// gradient. Independently initialised twins give both splits on some of the seeds tried.
#[test]
fn actor_gradient_with_a_twin_smaller_on_one_row_matches_candle_autograd() {
    let (od, gd, ad, n) = (3, 2, 2, 7);
    let (mut at_first, mut at_later) = (0, 0);
    for seed in 0..400 {
        let cfg = SacConfig {
            hidden: vec![5, 4],
            ..tiny_config()
        };
        let mut rng = Rng::seed_from_u64(seed);
        let mut sac = Sac::new(od, gd, ad, &cfg, &mut rng, "one-row").unwrap();
        let b = wide_batch(&mut rng, n, od, gd, ad);
        let mut eps = vec![0.0f32; 2 * n * ad];
        rng.fill_normal(&mut eps);
        let what = format!("seed {seed}");
        let (r1, r2) = assert_step_matches_candle(&mut sac, &b, &eps, (od, gd, ad), &what);
        for rows in [r1, r2] {
            match rows[..] {
                [0] => at_first += 1,
                [_] => at_later += 1,
                _ => {}
            }
        }
        if at_first > 0 && at_later > 0 {
            return;
        }
    }
    panic!("no single-row split at the first and at a later row: {at_first}, {at_later}");
}
