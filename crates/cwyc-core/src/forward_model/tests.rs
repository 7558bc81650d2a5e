//! Tests of the forward model: surprise fires on a contact in its goal space only (both rules,
//! burn-in), configs parse, checkpoints round-trip, and bad values are errors naming it.

use super::*;
use crate::rollout_record::RolloutParts;
use crate::test_support::{goal_spaces, locomotion_rollout};

/// A synthetic arena rollout: the agent moves by `0.3·a` with random actions (turning back
/// before the walls), the random
/// object circles smoothly, the others rest; optionally the tool jumps by 2 at `jump`.
fn rollout(steps: usize, rng: &mut Rng, jump: Option<usize>) -> Rollout {
    let mut s = vec![0.0f32; 16];
    for v in s.iter_mut().take(8) {
        *v = rng.uniform_range(-8.0, 8.0);
    }
    let phase = rng.uniform_range(0.0, std::f32::consts::TAU);
    s[8] = 5.0 * phase.cos();
    s[9] = 5.0 * phase.sin();
    let (mut obs, mut act) = (s.clone(), Vec::new());
    for t in 0..steps {
        let mut a = [rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)];
        // Turn back before the walls (a wall contact would be a genuine surprise).
        for d in 0..2 {
            if (s[d] + 0.3 * a[d]).abs() > 9.0 {
                a[d] = -a[d];
            }
            s[d] += 0.3 * a[d];
        }
        s[10] = 0.3 * a[0];
        s[11] = 0.3 * a[1];
        let ang = phase + 0.02 * (t + 1) as f32;
        s[8] = 5.0 * ang.cos();
        s[9] = 5.0 * ang.sin();
        if jump == Some(t) {
            s[2] += 2.0;
            s[3] -= 1.0;
        }
        obs.extend_from_slice(&s);
        act.extend_from_slice(&a);
    }
    locomotion_rollout(obs, act, steps)
}

fn trained(surprise: SurpriseConfig) -> (ForwardModel, Rng) {
    let cfg = ForwardModelConfig {
        lr: 3e-3,
        iterations: 1000,
        surprise,
        ..ForwardModelConfig::default()
    };
    let mut rng = Rng::seed_from_u64(4);
    let mut fm = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
    for _ in 0..50 {
        let r = rollout(100, &mut rng, None);
        fm.observe(&r).unwrap();
    }
    let l0 = fm.update(&mut rng).unwrap().unwrap();
    let l1 = fm.update(&mut rng).unwrap().unwrap();
    eprintln!("forward model loss: {l0:.4} then {l1:.4}");
    assert!(l1 < l0);
    (fm, rng)
}

fn check_contact_fires_only_there(fm: &ForwardModel, rng: &mut Rng, name: &str) {
    for trial in 0..3 {
        let smooth = rollout(400, rng, None);
        let m = fm.surprise(&smooth).unwrap();
        let counts: Vec<usize> = (0..5).map(|k| m.count(k)).collect();
        eprintln!("{name} trial {trial}: smooth rollout surprises per task {counts:?}");
        assert_eq!(counts, vec![0; 5], "{name}: smooth motion fired");
        let bump = rollout(400, rng, Some(200));
        let m = fm.surprise(&bump).unwrap();
        let counts: Vec<usize> = (0..5).map(|k| m.count(k)).collect();
        eprintln!("{name} trial {trial}: tool jump at 200, surprises per task {counts:?}");
        assert!(
            m.get(200, 1),
            "{name}: the contact did not fire in the tool space"
        );
        assert!((0..400).all(|t| !m.get(t, 1) || (200..=201).contains(&t)));
        assert_eq!(counts[0] + counts[2] + counts[3] + counts[4], 0);
    }
}

#[test]
fn a_contact_fires_surprise_in_its_goal_space_only() {
    let (fm, mut rng) = trained(SurpriseConfig::default());
    check_contact_fires_only_there(&fm, &mut rng, "derivative (paper)");
}

#[test]
fn original_running_error_surprise_fires_on_the_contact_too() {
    let (mut fm, mut rng) = trained(SurpriseConfig::RunningError {
        sigmas: 5.0,
        burn_in_updates: 3,
    });
    let bump = rollout(400, &mut rng, Some(200));
    // Burn-in: two updates so far, so no surprise yet.
    assert_eq!(fm.surprise(&bump).unwrap().count(1), 0);
    fm.update(&mut rng).unwrap();
    check_contact_fires_only_there(&fm, &mut rng, "running error (original)");
}

#[test]
fn derivative_burn_in_silences_the_first_updates_only() {
    let (mut fm, mut rng) = trained(SurpriseConfig::Derivative {
        sigmas: 5.0,
        min_jump: 0.01,
        burn_in_updates: 3,
        short_rollouts: super::ShortRollouts::Robust,
    });
    let bump = rollout(400, &mut rng, Some(200));
    // Two updates so far: the contact is not flagged yet.
    assert_eq!(fm.surprise(&bump).unwrap().count(1), 0);
    fm.update(&mut rng).unwrap();
    assert!(fm.surprise(&bump).unwrap().get(200, 1));
    check_contact_fires_only_there(&fm, &mut rng, "derivative with burn-in");
    // A stored config without the key keeps the paper's rule (no burn-in).
    let c: SurpriseConfig =
        serde_json::from_str(r#"{"kind":"derivative","sigmas":5,"min_jump":0.01}"#).unwrap();
    assert_eq!(c, SurpriseConfig::default());
}

#[test]
fn surprise_config_parses_and_rejects_stray_keys() {
    let c: ForwardModelConfig = serde_json::from_str(
        r#"{"surprise":{"kind":"running_error","sigmas":5,"burn_in_updates":49}}"#,
    )
    .unwrap();
    assert_eq!(
        c.surprise,
        SurpriseConfig::RunningError {
            sigmas: 5.0,
            burn_in_updates: 49
        }
    );
    assert_eq!(c.hidden, vec![64, 64]);
    for bad in [
        r#"{"surprise":{"kind":"derivative","sigmas":5,"min_jump":0,"x":1}}"#,
        r#"{"surprise":{"kind":"off","sigmas":5}}"#,
        r#"{"hiden":[64]}"#,
    ] {
        assert!(
            serde_json::from_str::<ForwardModelConfig>(bad).is_err(),
            "{bad}"
        );
    }
    let c: ForwardModelConfig = serde_json::from_str(r#"{"lr":-1}"#).unwrap();
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("forward_model.lr")
    );
}

#[test]
fn state_round_trips_and_continues_identically() {
    let cfg = ForwardModelConfig {
        iterations: 5,
        ..ForwardModelConfig::default()
    };
    let mut rng = Rng::seed_from_u64(1);
    let mut a = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
    a.observe(&rollout(50, &mut rng, None)).unwrap();
    a.update(&mut rng).unwrap();
    let json = serde_json::to_string(&a.state().unwrap()).unwrap();
    // Built from the same settings (other initial weights), then restored.
    let mut b = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut Rng::seed_from_u64(9)).unwrap();
    b.restore(serde_json::from_str(&json).unwrap()).unwrap();
    assert_eq!(a.state().unwrap(), b.state().unwrap());
    let r = rollout(50, &mut rng, Some(20));
    let mut rb = Rng::from_state(&rng.state());
    for fm in [&mut a, &mut b] {
        fm.observe(&r).unwrap();
    }
    let la = a.update(&mut rng).unwrap();
    let lb = b.update(&mut rb).unwrap();
    assert_eq!(la, lb);
    assert_eq!(a.state().unwrap(), b.state().unwrap());
    assert_eq!(a.surprise(&r).unwrap(), b.surprise(&r).unwrap());
    assert_eq!(a.errors(&r).unwrap(), b.errors(&r).unwrap());
}

#[test]
fn nan_is_an_error_naming_the_forward_model() {
    let mut rng = Rng::seed_from_u64(2);
    let mut fm = ForwardModel::new(
        &ForwardModelConfig::default(),
        16,
        2,
        goal_spaces(),
        &mut rng,
    )
    .unwrap();
    // A rollout with a non-finite value cannot be built, so the model never stores one.
    let mut parts = rollout(10, &mut rng, None).into_parts();
    parts.observations[5] = f32::NAN;
    assert!(matches!(Rollout::new(parts), Err(Error::NonFinite { .. })));
    assert!(fm.is_empty());
    // A NaN that reached the replay (e.g. from an old checkpoint) makes the loss NaN.
    fm.observe(&rollout(10, &mut rng, None)).unwrap();
    let before = fm.state().unwrap().weights;
    fm.buffer[3] = f32::NAN;
    fm.config.batch_size = 4096;
    let err = fm.update(&mut rng).unwrap_err();
    assert!(matches!(err, Error::NonFiniteLoss { .. }), "{err}");
    assert!(err.to_string().contains("forward_model"), "{err}");
    assert_eq!(fm.state().unwrap().weights, before);
}

#[test]
fn corrupt_state_and_malformed_rollouts_are_errors() {
    let cfg = ForwardModelConfig {
        iterations: 1,
        capacity: 100,
        ..ForwardModelConfig::default()
    };
    let mut rng = Rng::seed_from_u64(4);
    let mut fm = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
    fm.observe(&rollout(30, &mut rng, None)).unwrap();
    let good = fm.state().unwrap();
    let row = fm.row();
    let mut corrupt = Vec::new();
    let mut s = good.clone();
    s.buffer = vec![0.0; 101 * row];
    corrupt.push(("buffer over capacity", s));
    let mut s = good.clone();
    s.next = 100;
    corrupt.push(("write position", s));
    let mut s = good.clone();
    s.obs_stats.mean.pop();
    corrupt.push(("obs_stats width", s));
    let mut s = good.clone();
    s.act_stats.m2.push(0.0);
    corrupt.push(("act_stats width", s));
    let mut s = good.clone();
    s.err_stats.count = f64::NAN;
    corrupt.push(("err_stats count", s));
    let mut s = good.clone();
    s.weights[0][0] = f32::INFINITY;
    corrupt.push(("weight", s));
    let mut s = good.clone();
    s.buffer[0] = f32::NAN;
    corrupt.push(("buffer value", s));
    for (what, s) in corrupt {
        let err = fm.restore(s).err();
        assert!(matches!(err, Some(Error::State { .. })), "{what}: {err:?}");
        assert_eq!(
            fm.state().unwrap(),
            good,
            "{what}: a refused state changed the model"
        );
    }
    fm.restore(good).unwrap();

    // Rollouts of other widths (a consistent rollout of another world).
    let r = rollout(20, &mut rng, None).into_parts();
    let narrow = RolloutParts {
        obs_dim: 8,
        observations: r.observations[..21 * 8].to_vec(),
        ..r.clone()
    };
    let one_handed = RolloutParts {
        action_dim: 1,
        actions: r.actions[..20].to_vec(),
        ..r
    };
    for bad in [narrow, one_handed] {
        let bad = Rollout::new(bad).unwrap();
        assert!(matches!(fm.observe(&bad), Err(Error::Dimension { .. })));
        assert!(matches!(fm.errors(&bad), Err(Error::Dimension { .. })));
        assert!(matches!(fm.surprise(&bad), Err(Error::Dimension { .. })));
    }
}

/// A 30-step rollout with the tool's jump at step 15: S13–S14's Gaussian cannot flag it
/// (29 derivatives ≤ 2 · 5²), the default judges the short rollout by the median and MAD and
/// flags it in the tool's space only; smooth short rollouts stay quiet.
#[test]
fn a_contact_in_a_short_rollout_fires_with_the_default_only() {
    let gaussian = SurpriseConfig::Derivative {
        sigmas: 5.0,
        min_jump: 0.01,
        burn_in_updates: 0,
        short_rollouts: super::ShortRollouts::Gaussian,
    };
    let (mut fm, mut rng) = trained(SurpriseConfig::default());
    for _ in 0..3 {
        let bump = rollout(30, &mut rng, Some(15));
        let m = fm.surprise(&bump).unwrap();
        assert!(
            m.get(15, 1),
            "default: the short rollout's contact did not fire"
        );
        assert!((0..30).all(|t| !m.get(t, 1) || (15..=16).contains(&t)));
        assert_eq!(
            (0..5)
                .filter(|&k| k != 1)
                .map(|k| m.count(k))
                .sum::<usize>(),
            0
        );
        let smooth = rollout(30, &mut rng, None);
        let quiet = fm.surprise(&smooth).unwrap();
        assert_eq!(
            (0..5).map(|k| quiet.count(k)).sum::<usize>(),
            0,
            "smooth fired"
        );
        fm.set_surprise_config(gaussian.clone()).unwrap();
        assert_eq!(
            fm.surprise(&bump).unwrap().count(1),
            0,
            "the Gaussian fired"
        );
        fm.set_surprise_config(SurpriseConfig::default()).unwrap();
    }
}

/// The floor is in units of each task's δ²: the tool's jump by (2, −1) (a squared error of
/// ≈ 5) fires with δ = 1 (floor 0.01) and not with δ = 30 (floor 9). The scales survive a
/// restore and must match the goal spaces.
#[test]
fn the_floor_scales_with_each_tasks_delta() {
    let (fm, mut rng) = trained(SurpriseConfig::default());
    let bump = rollout(400, &mut rng, Some(200));
    assert!(fm.surprise(&bump).unwrap().get(200, 1));
    let mut wide = fm.with_goal_scales(&[30.0; 5]).unwrap();
    assert_eq!(wide.surprise(&bump).unwrap().count(1), 0);
    let state = wide.state().unwrap();
    wide.restore(state).unwrap();
    assert_eq!(wide.goal_scales(), &[30.0; 5]);
    assert_eq!(wide.surprise(&bump).unwrap().count(1), 0);
    assert!(wide.with_goal_scales(&[1.0; 4]).is_err());
}
