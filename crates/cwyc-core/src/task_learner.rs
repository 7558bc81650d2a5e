//! One SAC learner per task, trained in parallel on the machine's cores.
//!
//! A [`TaskLearner`] bundles a learner with its own replay buffer and its own sampling stream,
//! so its training depends on nothing shared: [`train_parallel`] may split the learners over
//! any number of OS threads and every learner ends in the same state, bit for bit.
//!
//! # Threads
//! Parallelism is across learners: a few OS threads (`std::thread::scope`) share the learners,
//! chunk by chunk of steps (see [`train_parallel`]). candle's own intra-op threads must be off, otherwise each learner's
//! matmuls and large elementwise ops also fan out and oversubscribe the cores (measured 1.5×
//! slower, `docs/sac.md` P3): set `RAYON_NUM_THREADS=1` (read by candle on every
//! matmul, and for its elementwise pool) in the environment of the process. candle offers no
//! programmatic switch; [`intra_op_threads`] reports what candle will use.

use std::path::Path;

use crate::error::{Error, Result};
use crate::low_level::{self, GoalLearner};
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::Rng;
use crate::sac::{Sac, SacLosses};

/// The number of threads candle uses inside one matmul (`RAYON_NUM_THREADS`, else the number of
/// physical cores). It should be 1 when learners run in parallel.
pub fn intra_op_threads() -> usize {
    candle_core::utils::get_num_threads()
}

/// A task's learner with its own replay buffer and random stream.
#[derive(Debug)]
pub struct TaskLearner {
    /// The goal-conditioned learner (the kind the config's `agent.learner` names:
    /// [`crate::low_level`]).
    pub policy: Box<dyn GoalLearner>,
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
    /// [`Error::Dimension`] if the buffer's widths differ from the learner's.
    pub fn new<L: GoalLearner + 'static>(
        learner: L,
        replay: ReplayBuffer,
        rng: Rng,
    ) -> Result<Self> {
        Self::new_boxed(Box::new(learner), replay, rng)
    }

    /// [`TaskLearner::new`] for a learner of any kind.
    ///
    /// # Errors
    /// As [`TaskLearner::new`].
    pub fn new_boxed(policy: Box<dyn GoalLearner>, replay: ReplayBuffer, rng: Rng) -> Result<Self> {
        let m = replay.meta();
        let (o, g, a) = policy.dims();
        for (what, expected, got) in [
            ("replay obs_dim", o, m.obs_dim),
            ("replay goal_dim", g, m.goal_dim),
            ("replay act_dim", a, m.act_dim),
        ] {
            if expected != got {
                return Err(Error::Dimension {
                    what: format!("{}: {what}", crate::sac::learner(policy.name())),
                    expected,
                    got,
                });
            }
        }
        Ok(Self {
            policy,
            replay,
            rng,
            batch: Batch::default(),
        })
    }

    /// The learner as SAC, if it is one (for tests and benchmarks that read its networks).
    pub fn sac(&self) -> Option<&Sac> {
        self.policy.as_any().downcast_ref::<Sac>()
    }

    /// `iterations` gradient steps on batches of the learner's batch size drawn
    /// from the buffer. Returns the mean losses, or `None` if the buffer is empty (nothing to
    /// learn from yet; the original trained regardless of the amount of data,
    /// `docs/original.md` §12).
    ///
    /// # Errors
    /// The first error of [`Sac::update`]; the steps before it are kept.
    pub fn train(&mut self, iterations: usize) -> Result<Option<SacLosses>> {
        if self.replay.is_empty() || iterations == 0 {
            return Ok(None);
        }
        let mut sum = SacLosses::default();
        self.train_into(iterations, &mut sum)?;
        Ok(Some(mean(sum, iterations)))
    }

    /// `iterations` steps, adding each step's losses to `sum` in order (so splitting a run into
    /// chunks gives bit-identical sums). The buffer must not be empty.
    fn train_into(&mut self, iterations: usize, sum: &mut SacLosses) -> Result<()> {
        let n = self.policy.batch_size();
        for _ in 0..iterations {
            self.replay.sample_into(n, &mut self.rng, &mut self.batch)?;
            let l = self.policy.update(&self.batch, &mut self.rng)?;
            sum.critic += l.critic;
            sum.actor += l.actor;
            sum.alpha_loss += l.alpha_loss;
            sum.alpha += l.alpha;
            sum.entropy += l.entropy;
            sum.q_mean += l.q_mean;
        }
        Ok(())
    }

    /// Saves learner, replay buffer and stream to one file (atomically), so that a restored
    /// task learner takes exactly the same next actions and updates.
    ///
    /// # Errors
    /// As [`GoalLearner::save`].
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        self.policy.save(path.as_ref(), &self.replay, &self.rng)
    }

    /// Restores a file written by [`TaskLearner::save`] into this task learner, whatever its
    /// kind ([`GoalLearner::restore`]): its learned values, replay buffer and stream.
    ///
    /// # Errors
    /// As [`GoalLearner::restore`]; [`Error::Dimension`] for a buffer of other widths (the
    /// task learner is unchanged then, its learner restored).
    pub fn restore(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let (replay, rng) = self.policy.restore(path.as_ref())?;
        let m = replay.meta();
        let (o, g, a) = self.policy.dims();
        if (m.obs_dim, m.goal_dim, m.act_dim) != (o, g, a) {
            return Err(Error::Dimension {
                what: format!("{}: replay widths", crate::sac::learner(self.policy.name())),
                expected: o + g + a,
                got: m.obs_dim + m.goal_dim + m.act_dim,
            });
        }
        self.replay = replay;
        self.rng = rng;
        Ok(())
    }

    /// Loads a file written by [`TaskLearner::save`] ([`low_level::load`]).
    ///
    /// # Errors
    /// As [`low_level::load`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let (policy, replay, rng) = low_level::load(path.as_ref())?;
        Self::new_boxed(policy, replay, rng)
    }
}

fn mean(sum: SacLosses, iterations: usize) -> SacLosses {
    let k = iterations as f32;
    SacLosses {
        critic: sum.critic / k,
        actor: sum.actor / k,
        alpha_loss: sum.alpha_loss / k,
        alpha: sum.alpha / k,
        entropy: sum.entropy / k,
        q_mean: sum.q_mean / k,
    }
}

/// Steps per scheduling chunk in [`train_parallel`]: small enough to balance 5 learners over 2
/// threads to within a few percent, large enough that the scheduler's lock is negligible.
const CHUNK: usize = 10;

/// Scheduler state of one learner in [`train_parallel`].
struct Job {
    remaining: usize,
    busy: bool,
    sum: SacLosses,
    result: Option<Result<Option<SacLosses>>>,
}

/// A job that runs beside the SAC learners in [`train_parallel_with`] (in the training loop:
/// the forward model's update, G's update), on one thread, start to end.
pub type SideJob<'a> = Box<dyn FnOnce() + Send + 'a>;

/// What [`train_parallel_with`] did.
#[derive(Debug)]
pub struct ParallelOutcome {
    /// Each learner's mean losses, in order (as [`train_parallel`]).
    pub results: Vec<Result<Option<SacLosses>>>,
    /// Seconds from the start until the last learner's last step (the side jobs may end
    /// earlier or later).
    pub sac_seconds: f64,
}

/// Trains every learner for `iterations` steps on `threads` OS threads (clamped to
/// `1..=learners.len()`), and returns each learner's mean losses in order.
///
/// Scheduling: the threads repeatedly take the idle learner with the most remaining steps and
/// run a chunk of 10 steps on it. A learner may thus move between threads, but its
/// steps always run in order on its own buffer and stream, so the results are independent of
/// `threads` and of timing, bit for bit. Chunking balances the load: 5 learners on 2 threads
/// take ≈ 2.5 learner-runs instead of the 3 of a static 3 + 2 split.
///
/// # Errors
/// Per learner, as [`TaskLearner::train`]; each error names its learner. A failing learner does
/// not stop the others.
pub fn train_parallel(
    learners: &mut [TaskLearner],
    iterations: usize,
    threads: usize,
) -> Vec<Result<Option<SacLosses>>> {
    train_parallel_with(learners, iterations, threads, Vec::new()).results
}

/// [`train_parallel`] with `side` jobs run on the same threads (clamped to `1..=learners +
/// side jobs`): each thread first takes a waiting side job, if any, and runs it whole, then
/// joins the learners' chunks, so the learners' chunks fill the time around the side jobs
/// and all threads end together within a chunk. On one thread the learners train first,
/// then the side jobs run in order.
///
/// The side jobs must not touch the learners (the borrow checker sees to that); each runs on
/// one thread start to end, so if its own result does not depend on the thread it runs on,
/// nothing here depends on `threads`. A panicking side job propagates its panic to the
/// caller after the other threads finish.
///
/// # Errors
/// As [`train_parallel`]; side jobs report their own errors through what they capture.
pub fn train_parallel_with<'a>(
    learners: &mut [TaskLearner],
    iterations: usize,
    threads: usize,
    side: Vec<SideJob<'a>>,
) -> ParallelOutcome {
    use std::sync::{Condvar, Mutex, PoisonError};
    let start = std::time::Instant::now();
    let threads = threads.clamp(1, (learners.len() + side.len()).max(1));
    if threads == 1 {
        let results = learners.iter_mut().map(|l| l.train(iterations)).collect();
        let sac_seconds = start.elapsed().as_secs_f64();
        for job in side {
            job();
        }
        return ParallelOutcome {
            results,
            sac_seconds,
        };
    }
    struct State<'a> {
        jobs: Vec<Job>,
        side: Vec<SideJob<'a>>,
        sac_done: Option<f64>,
    }
    let jobs: Vec<Job> = learners
        .iter()
        .map(|l| {
            let idle = l.replay.is_empty() || iterations == 0;
            Job {
                remaining: if idle { 0 } else { iterations },
                busy: false,
                sum: SacLosses::default(),
                result: idle.then_some(Ok(None)),
            }
        })
        .collect();
    let mut side = side;
    side.reverse(); // taken from the back: in the caller's order
    let state = Mutex::new(State {
        jobs,
        side,
        sac_done: None,
    });
    let wake = Condvar::new();
    let slots: Vec<Mutex<&mut TaskLearner>> = learners.iter_mut().map(Mutex::new).collect();
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                let mut guard = state.lock().unwrap_or_else(PoisonError::into_inner);
                loop {
                    if let Some(job) = guard.side.pop() {
                        drop(guard);
                        job();
                        guard = state.lock().unwrap_or_else(PoisonError::into_inner);
                        continue;
                    }
                    let pick = guard
                        .jobs
                        .iter()
                        .enumerate()
                        .filter(|(_, j)| !j.busy && j.remaining > 0)
                        .max_by_key(|(i, j)| (j.remaining, std::cmp::Reverse(*i)))
                        .map(|(i, _)| i);
                    let Some(i) = pick else {
                        if guard.jobs.iter().all(|j| j.remaining == 0) {
                            if guard.sac_done.is_none() {
                                guard.sac_done = Some(start.elapsed().as_secs_f64());
                            }
                            wake.notify_all();
                            return;
                        }
                        guard = wake.wait(guard).unwrap_or_else(PoisonError::into_inner);
                        continue;
                    };
                    let k = guard.jobs[i].remaining.min(CHUNK);
                    guard.jobs[i].busy = true;
                    let mut sum = guard.jobs[i].sum;
                    drop(guard);
                    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        slots[i]
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner)
                            .train_into(k, &mut sum)
                    }));
                    guard = state.lock().unwrap_or_else(PoisonError::into_inner);
                    let job = &mut guard.jobs[i];
                    job.busy = false;
                    job.sum = sum;
                    let r = match r {
                        Ok(r) => r,
                        Err(panic) => {
                            // Never leave the other threads waiting on a dead job.
                            job.remaining = 0;
                            wake.notify_all();
                            drop(guard);
                            std::panic::resume_unwind(panic);
                        }
                    };
                    match r {
                        Ok(()) => {
                            job.remaining -= k;
                            if job.remaining == 0 {
                                job.result = Some(Ok(Some(mean(sum, iterations))));
                            }
                        }
                        Err(e) => {
                            job.remaining = 0;
                            job.result = Some(Err(e));
                        }
                    }
                    wake.notify_all();
                }
            });
        }
    });
    let state = state.into_inner().unwrap_or_else(PoisonError::into_inner);
    ParallelOutcome {
        sac_seconds: state
            .sac_done
            .unwrap_or_else(|| start.elapsed().as_secs_f64()),
        results: state
            .jobs
            .into_iter()
            .map(|j| j.result.unwrap_or(Ok(None)))
            .collect(),
    }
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
        crate::nn::export_vars(&l.sac().unwrap().actor().vars()).unwrap()
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let mut one = learners(5);
        let mut two = learners(5);
        let mut five = learners(5);
        // 23 = two full chunks and a partial one, so learners move between threads.
        let r1 = train_parallel(&mut one, 23, 1);
        let r2 = train_parallel(&mut two, 23, 2);
        let r5 = train_parallel(&mut five, 23, 8);
        for k in 0..5 {
            assert_eq!(r1[k].as_ref().unwrap(), r2[k].as_ref().unwrap());
            assert_eq!(r1[k].as_ref().unwrap(), r5[k].as_ref().unwrap());
            assert_eq!(weights(&one[k]), weights(&two[k]));
            assert_eq!(weights(&one[k]), weights(&five[k]));
            assert_eq!(one[k].policy.updates(), 23);
            assert_eq!(two[k].policy.updates(), 23);
        }
        // Different learners really differ.
        assert_ne!(weights(&one[0]), weights(&one[1]));
    }

    /// Side jobs run once each beside the learners, whatever the thread count, and do not
    /// change what the learners learn; with no learners they still run.
    #[test]
    fn side_jobs_run_once_beside_the_learners() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let mut reference = learners(3);
        let want = train_parallel(&mut reference, 23, 1);
        for threads in [1, 2, 3, 8] {
            let mut ls = learners(3);
            let (mut a, mut b) = (0u64, Vec::new());
            let calls = AtomicUsize::new(0);
            let out = train_parallel_with(
                &mut ls,
                23,
                threads,
                vec![
                    Box::new(|| {
                        a = (0..1000u64).sum();
                        calls.fetch_add(1, Ordering::Relaxed);
                    }),
                    Box::new(|| {
                        b.push(7);
                        calls.fetch_add(1, Ordering::Relaxed);
                    }),
                ],
            );
            assert_eq!((a, b.as_slice()), (499_500, &[7][..]), "{threads} threads");
            assert_eq!(calls.load(Ordering::Relaxed), 2);
            assert!(out.sac_seconds >= 0.0);
            for k in 0..3 {
                assert_eq!(out.results[k].as_ref().unwrap(), want[k].as_ref().unwrap());
                assert_eq!(weights(&ls[k]), weights(&reference[k]));
            }
        }
        let mut ran = false;
        let out = train_parallel_with(&mut [], 5, 2, vec![Box::new(|| ran = true)]);
        assert!(ran && out.results.is_empty());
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
