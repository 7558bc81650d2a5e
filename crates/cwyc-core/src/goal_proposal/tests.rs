//! Tests of the seam: an implementation of our own behind [`GoalProposal`]'s checks, and the
//! states of the kinds that learn nothing.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::*;
use crate::test_support::goal_spaces;

/// A proposal of our own: always the point (1, 2), counting its calls and the rollouts it
/// was shown (its learned value).
struct Fixed {
    spaces: Vec<GoalSpace>,
    calls: Arc<AtomicUsize>,
    seen: u64,
}

impl GoalProposer for Fixed {
    fn obs_dim(&self) -> usize {
        16
    }

    fn goal_spaces(&self) -> &[GoalSpace] {
        &self.spaces
    }

    fn propose(&self, _: &[usize], _: usize, _: &[f32], _: &mut Rng) -> Result<Vec<f32>> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        Ok(vec![1.0, 2.0])
    }

    fn propose_noiseless(&self, c: &[usize], p: usize, o: &[f32]) -> Result<Option<Vec<f32>>> {
        self.propose(c, p, o, &mut Rng::seed_from_u64(0)).map(Some)
    }

    fn observe(&mut self, _: &Rollout, _: &mut Rng) -> Result<()> {
        self.seen += 1;
        Ok(())
    }

    fn update(&mut self, _: u64) -> Result<Vec<NetworkLoss>> {
        Ok(Vec::new())
    }

    fn state(&self) -> Result<Vec<u8>> {
        encode_state(&self.seen)
    }

    fn restore(&mut self, state: &[u8]) -> Result<()> {
        self.seen = decode_state(state)?;
        Ok(())
    }
}

fn fixed(calls: &Arc<AtomicUsize>) -> Fixed {
    Fixed {
        spaces: goal_spaces(),
        calls: Arc::clone(calls),
        seen: 0,
    }
}

#[test]
fn an_own_implementation_plugs_in_behind_the_same_checks() {
    let calls = Arc::new(AtomicUsize::new(0));
    let mut rng = Rng::seed_from_u64(0);
    let g = GoalProposal::from_impl(Box::new(fixed(&calls))).unwrap();
    let obs = vec![0.0f32; 16];
    assert_eq!(
        g.propose(&[0, 1], 0, &obs, &mut rng).unwrap(),
        vec![1.0, 2.0]
    );
    // Clamping applies to every implementation: agent.x, agent.y within [1.5, 1.8].
    let (mut lo, mut hi) = (vec![f32::NEG_INFINITY; 16], vec![f32::INFINITY; 16]);
    (lo[0], lo[1], hi[0], hi[1]) = (1.5, 1.5, 1.8, 1.8);
    let bounds = GoalBounds::new(lo, hi).unwrap();
    let within = g
        .propose_within(&[0, 1], 0, &obs, &bounds, &mut rng)
        .unwrap();
    assert_eq!(within, vec![1.5, 1.8]);
    assert_eq!(
        g.propose_noiseless_within(&[0, 1], 0, &obs, &bounds)
            .unwrap(),
        Some(vec![1.5, 1.8])
    );
    assert_eq!(calls.load(Ordering::Relaxed), 3);
    // Invalid input never reaches it.
    for (chain, pos, width) in [
        (vec![0, 1], 1, 16), // the final task's goal comes from the environment
        (vec![0, 9], 0, 16), // no task 9
        (vec![0, 1], 0, 15), // wrong observation width
    ] {
        let o = vec![0.0f32; width];
        assert!(
            g.propose(&chain, pos, &o, &mut rng).is_err(),
            "{chain:?} {pos} {width}"
        );
        assert!(
            g.propose_noiseless_within(&chain, pos, &o, &bounds)
                .is_err()
        );
        if chain[1] == 9 || width != 16 {
            assert!(g.value(chain[0], chain[1], &o).is_err());
        }
    }
    assert_eq!(calls.load(Ordering::Relaxed), 3);
    // A goal space outside its observation is refused when it is plugged in.
    let mut wide = fixed(&calls);
    wide.spaces[0].indices[0] = 16;
    assert!(GoalProposal::from_impl(Box::new(wide)).is_err());
}

#[test]
fn an_own_state_round_trips_through_the_component() {
    let calls = Arc::new(AtomicUsize::new(0));
    let mut a = GoalProposal::from_impl(Box::new(fixed(&calls))).unwrap();
    let mut b = GoalProposal::from_impl(Box::new(fixed(&calls))).unwrap();
    assert_ne!(a.state().unwrap(), encode_state(&7u64).unwrap());
    a.restore(&encode_state(&7u64).unwrap()).unwrap();
    b.restore(&a.state().unwrap()).unwrap();
    assert_eq!(b.state().unwrap(), encode_state(&7u64).unwrap());
    assert!(b.restore(b"not a state").is_err());
}

/// The crafted and random kinds learn nothing: their state is empty, and a state of another
/// kind (e.g. a learned G's checkpoint under a crafted config) is refused, not ignored.
#[test]
fn fixed_kinds_accept_only_the_empty_state() {
    let mut rng = Rng::seed_from_u64(0);
    let learned = GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng)
        .unwrap()
        .state()
        .unwrap();
    assert!(!learned.is_empty());
    for cfg in [
        GoalProposalConfig::Crafted(CraftedGoalConfig {}),
        GoalProposalConfig::Random(RandomGoalConfig::default()),
    ] {
        let mut g = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
        assert!(g.state().unwrap().is_empty());
        g.restore(&[]).unwrap();
        let err = g.restore(&learned).unwrap_err().to_string();
        assert!(err.contains("learns nothing"), "{err}");
    }
    // And a learned G refuses the empty state of a fixed kind.
    let mut g =
        GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
    assert!(g.restore(&[]).is_err());
}

/// The built-in kinds check their input themselves too: called directly (not through
/// `GoalProposal`), bad input is an error, not a panic.
#[test]
fn built_in_kinds_called_directly_refuse_bad_input() {
    let mut rng = Rng::seed_from_u64(0);
    for cfg in [
        GoalProposalConfig::default(),
        GoalProposalConfig::Crafted(CraftedGoalConfig {}),
        GoalProposalConfig::Random(RandomGoalConfig::default()),
    ] {
        let g = build(&cfg, 16, goal_spaces(), &mut rng).unwrap();
        let obs = vec![0.5f32; 16];
        assert!(g.propose(&[0, 1], 0, &obs, &mut rng).is_ok(), "{cfg:?}");
        for (chain, width) in [(vec![0], 16), (vec![0, 7], 16), (vec![0, 1], 15)] {
            let o = vec![0.5f32; width];
            let err = g.propose(&chain, 0, &o, &mut rng);
            assert!(err.is_err(), "{cfg:?}: {chain:?}, width {width}");
        }
    }
}
