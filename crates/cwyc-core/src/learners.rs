//! One SAC learner per task, trained in parallel on the machine's cores.
//!
//! A [`TaskLearner`] bundles a learner with its own replay buffer and its own sampling stream,
//! so its training depends on nothing shared: [`train_parallel`] may split the learners over
//! any number of OS threads and every learner ends in the same state, bit for bit.
//!
//! # Threads
//! Parallelism is across learners: one OS thread per chunk of learners
//! (`std::thread::scope`). candle's own intra-op threads must be off, otherwise each learner's
//! matmuls and large elementwise ops also fan out and oversubscribe the cores (measured 1.5×
//! slower, `guides/perf-candle.md` §3b): set `RAYON_NUM_THREADS=1` (read by candle on every
//! matmul, and for its elementwise pool) in the environment of the process. candle offers no
//! programmatic switch; [`intra_op_threads`] reports what candle will use.

use std::path::Path;

use crate::replay::{Batch, ReplayBuffer};
use crate::rng::Rng;
use crate::sac::{Sac, SacError, SacLosses, checkpoint};

/// The number of threads candle uses inside one matmul (`RAYON_NUM_THREADS`, else the number of
/// physical cores). It should be 1 when learners run in parallel.
pub fn intra_op_threads() -> usize {
    candle_core::utils::get_num_threads()
}

/// A task's learner with its own replay buffer and random stream.
#[derive(Debug)]
pub struct TaskLearner {
    /// The SAC learner.
    pub sac: Sac,
    /// Its replay buffer.
    pub replay: ReplayBuffer,
    /// Its stream for batch sampling and update noise.
    pub rng: Rng,
    batch: Batch,
}

impl TaskLearner {
    /// Bundles a learner, a buffer and a stream.
    ///
    /// # Errors
    /// [`SacError::Shape`] if the buffer's widths differ from the learner's.
    pub fn new(sac: Sac, replay: ReplayBuffer, rng: Rng) -> Result<Self, SacError> {
        let m = replay.meta();
        let (o, g, a) = sac.dims();
        for (what, expected, got) in [
            ("replay obs_dim", o, m.obs_dim),
            ("replay goal_dim", g, m.goal_dim),
            ("replay act_dim", a, m.act_dim),
        ] {
            if expected != got {
                return Err(SacError::Shape {
                    learner: sac.name().into(),
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        Ok(Self {
            sac,
            replay,
            rng,
            batch: Batch::default(),
        })
    }

    /// `iterations` gradient steps on batches of [`crate::sac::SacConfig::batch_size`] drawn
    /// from the buffer. Returns the mean losses, or `None` if the buffer is empty (nothing to
    /// learn from yet; the original trained regardless of the amount of data, reference §3).
    ///
    /// # Errors
    /// The first error of [`Sac::update`]; the steps before it are kept.
    pub fn train(&mut self, iterations: usize) -> Result<Option<SacLosses>, SacError> {
        if self.replay.is_empty() || iterations == 0 {
            return Ok(None);
        }
        let n = self.sac.config().batch_size;
        let mut sum = SacLosses::default();
        for _ in 0..iterations {
            self.replay.sample_into(n, &mut self.rng, &mut self.batch)?;
            let l = self.sac.update(&self.batch, &mut self.rng)?;
            sum.critic += l.critic;
            sum.actor += l.actor;
            sum.alpha_loss += l.alpha_loss;
            sum.alpha += l.alpha;
            sum.entropy += l.entropy;
            sum.q_mean += l.q_mean;
        }
        let k = iterations as f32;
        Ok(Some(SacLosses {
            critic: sum.critic / k,
            actor: sum.actor / k,
            alpha_loss: sum.alpha_loss / k,
            alpha: sum.alpha / k,
            entropy: sum.entropy / k,
            q_mean: sum.q_mean / k,
        }))
    }

    /// Saves learner, replay buffer and stream to one file (atomically), so that a restored
    /// task learner takes exactly the same next actions and updates.
    ///
    /// # Errors
    /// As [`checkpoint::save`].
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), SacError> {
        checkpoint::save(
            path.as_ref(),
            &self.sac,
            Some(&self.replay),
            Some(&self.rng),
        )
    }

    /// Loads a file written by [`TaskLearner::save`].
    ///
    /// # Errors
    /// As [`checkpoint::load`], and [`SacError::Checkpoint`] if the file holds no replay buffer
    /// or stream.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, SacError> {
        let path = path.as_ref();
        let l = checkpoint::load(path)?;
        let (Some(replay), Some(rng)) = (l.replay, l.rng) else {
            return Err(SacError::Checkpoint {
                path: path.display().to_string(),
                reason: "a learner-only checkpoint has no replay buffer or RNG".into(),
            });
        };
        Self::new(l.sac, replay, rng)
    }
}

/// Trains every learner for `iterations` steps, spreading them over `threads` OS threads
/// (contiguous chunks; `threads` is clamped to `1..=learners.len()`). Results are independent
/// of `threads`. Returns each learner's result in order.
///
/// # Errors
/// Per learner, as [`TaskLearner::train`]; each error names its learner. A failing learner does
/// not stop the others.
pub fn train_parallel(
    learners: &mut [TaskLearner],
    iterations: usize,
    threads: usize,
) -> Vec<Result<Option<SacLosses>, SacError>> {
    if learners.is_empty() {
        return Vec::new();
    }
    let threads = threads.clamp(1, learners.len());
    if threads == 1 {
        return learners.iter_mut().map(|l| l.train(iterations)).collect();
    }
    let chunk = learners.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = learners
            .chunks_mut(chunk)
            .map(|ls| {
                scope.spawn(move || {
                    ls.iter_mut()
                        .map(|l| l.train(iterations))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| match h.join() {
                Ok(rs) => rs,
                // A panic inside candle would be a bug; re-raise it on the caller's thread.
                Err(p) => std::panic::resume_unwind(p),
            })
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Transition;
    use crate::sac::SacConfig;

    fn learners(n: usize) -> Vec<TaskLearner> {
        let cfg = SacConfig {
            hidden: vec![16, 16],
            batch_size: 8,
            entropy: crate::sac::Entropy::Auto {
                target: None,
                initial_alpha: 0.5,
            },
            ..SacConfig::default()
        };
        (0..n)
            .map(|k| {
                let mut rng = Rng::derive(11, &[k as u64]);
                let sac = Sac::new(3, 2, 2, &cfg, &mut rng, format!("task{k}")).unwrap();
                let mut replay = ReplayBuffer::new(100, 3, 2, 2).unwrap();
                for i in 0..40 {
                    let x = (i as f32 * 0.37 + k as f32).sin();
                    replay
                        .push(&Transition {
                            obs: &[x, -x, 0.5 * x],
                            goal: &[0.1, x],
                            action: &[x.cos() * 0.9, -0.2],
                            reward: -x.abs(),
                            next_obs: &[x + 0.1, -x, 0.5],
                            terminal: i % 13 == 0,
                            truncated: i % 7 == 0,
                        })
                        .unwrap();
                }
                TaskLearner::new(sac, replay, rng).unwrap()
            })
            .collect()
    }

    fn weights(l: &TaskLearner) -> Vec<Vec<f32>> {
        crate::nn::export_vars(&l.sac.actor().vars()).unwrap()
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let mut one = learners(5);
        let mut two = learners(5);
        let mut five = learners(5);
        let r1 = train_parallel(&mut one, 6, 1);
        let r2 = train_parallel(&mut two, 6, 2);
        let r5 = train_parallel(&mut five, 6, 8);
        for k in 0..5 {
            assert_eq!(r1[k].as_ref().unwrap(), r2[k].as_ref().unwrap());
            assert_eq!(r1[k].as_ref().unwrap(), r5[k].as_ref().unwrap());
            assert_eq!(weights(&one[k]), weights(&two[k]));
            assert_eq!(weights(&one[k]), weights(&five[k]));
            assert_eq!(one[k].sac.updates(), 6);
        }
        // Different learners really differ.
        assert_ne!(weights(&one[0]), weights(&one[1]));
    }

    #[test]
    fn empty_buffer_trains_nothing_and_mismatched_buffer_is_rejected() {
        let cfg = SacConfig {
            hidden: vec![4],
            ..SacConfig::default()
        };
        let mut rng = Rng::seed_from_u64(0);
        let sac = Sac::new(3, 2, 2, &cfg, &mut rng, "t").unwrap();
        let mut l =
            TaskLearner::new(sac, ReplayBuffer::new(10, 3, 2, 2).unwrap(), rng.clone()).unwrap();
        assert!(l.train(5).unwrap().is_none());
        let sac = Sac::new(3, 2, 2, &cfg, &mut rng, "t").unwrap();
        let err = TaskLearner::new(sac, ReplayBuffer::new(10, 4, 2, 2).unwrap(), rng).unwrap_err();
        assert!(err.to_string().contains("`t`"), "{err}");
        assert!(train_parallel(&mut [], 3, 2).is_empty());
    }
}
