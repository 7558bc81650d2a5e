//! Learning from a cycle's rollouts (paper Algorithm 1, lines 17–24).
//!
//! For each rollout in worker order: surprise from the forward model *before* it trains on the
//! rollout (Eq. S13–S14), the history's success and learning progress (S12), the selector (S4–S5),
//! the planner (S6–S7), G's positives and negatives (S9, Suppl. E), the forward model's replay,
//! the learners' replays. Then, together on the threads: SAC on every learner (200 steps each),
//! and beside them the forward model (Suppl. D: 100 steps; our default 1000) and every G
//! network (Suppl. D: 30 steps; our default 100), see `train_components`.

use std::time::Instant;

use crate::agent::Agent;
use crate::error::Result;
use crate::goal_proposal::NetworkLoss;
use crate::replay::Transition;
use crate::rollout::Recorded;
use crate::sac::SacLosses;
use crate::selector::SelectorObservation;
use crate::task_learner::train_parallel_with;

/// What one call of [`Agent::learn`] did.
#[derive(Clone, Debug, Default)]
pub struct LearnReport {
    /// Mean SAC losses per task (`None`: the task's buffer is still empty).
    pub sac: Vec<Option<SacLosses>>,
    /// Mean forward-model loss (`None` while it has no data).
    pub forward_model: Option<f32>,
    /// The mean loss of every trained goal-proposal network.
    pub goal_proposal: Vec<NetworkLoss>,
    /// Learning progress ρ of every task after the cycle.
    pub progress: Vec<f64>,
    /// Seconds of the SAC updates, from the start of the phase until the last learner's last
    /// step. The three phase times overlap: the forward model and G train beside the learners.
    pub sac_s: f64,
    /// Seconds of the forward model's update.
    pub forward_model_s: f64,
    /// Seconds of G's update.
    pub goal_proposal_s: f64,
    /// Wall-clock seconds of the whole learning phase (all three together).
    pub learn_s: f64,
}

impl Agent {
    /// Every component learns from the cycle's rollouts (see the module docs). Fills each
    /// rollout's surprise mask.
    ///
    /// # Errors
    /// The first component error; a non-finite loss names its component or learner.
    pub fn learn<F>(
        &mut self,
        rollouts: &mut [Recorded<F>],
        threads: usize,
    ) -> Result<LearnReport> {
        self.ingest(rollouts)?;
        self.train_components(threads)
    }

    /// The first half of [`Agent::learn`]: every component ingests the rollouts (surprise,
    /// history, selector, planner, G's data, the replay buffers); nothing trains.
    ///
    /// # Errors
    /// The first component error.
    pub fn ingest<F>(&mut self, rollouts: &mut [Recorded<F>]) -> Result<()> {
        for rec in rollouts.iter_mut() {
            let surprise = self.forward_model.surprise(&rec.rollout)?;
            rec.rollout.set_surprise(surprise)?;
        }
        for rec in rollouts.iter() {
            let r = &rec.rollout;
            r.check_tasks("agent", self.tasks.len())?;
            r.check_obs_dim("agent", self.obs_dim)?;
            // Subtask attempts first (they happened first), then the final task's (S12).
            let mut subtasks = Vec::new();
            if self.history.counts_subtasks() {
                for (task, success) in r.subtask_attempts() {
                    self.history.record_subtask(task, success);
                    subtasks.push(task);
                }
            }
            self.history.record(r.final_task(), r.final_success());
            let surprised = r.surprise().any_per_task();
            self.selector.observe(&SelectorObservation {
                task: r.final_task(),
                subtasks: &subtasks,
                progress: self.history.progresses(),
                surprised: &surprised,
            })?;
            self.planner.observe(r)?;
            if self.goals.ingests_after(self.forward_model.updates()) {
                self.goals.observe(r, &mut self.rng)?;
            }
            self.forward_model.observe(r)?;
            self.store_transitions(r)?;
        }
        Ok(())
    }

    /// Every step of `r` into the replay of its active task's learner, with the configured
    /// reward and, with relabelling on, `k` hindsight copies each ([`crate::relabel`]).
    fn store_transitions(&mut self, r: &crate::Rollout) -> Result<()> {
        let (reward, copies) = (self.config.reward, self.config.relabel.copies());
        let ends = if copies > 0 {
            crate::relabel::segment_ends(r.active())
        } else {
            Vec::new()
        };
        let mut hindsight = Vec::new();
        for t in 0..r.len() {
            let m = r.active()[t];
            let task = &self.tasks[m];
            let next = r.obs(t + 1);
            let learner = &mut self.learners[m];
            learner.replay.push(&Transition {
                obs: r.obs(t),
                goal: r.goal(t),
                action: r.action(t),
                // The rollout's reward is the distance one (Suppl. A.1), recomputed only for
                // another kind, so a run with the default stores the same bits as before.
                reward: match reward {
                    crate::Reward::Distance => r.reward(t),
                    other => other.of(task, next, r.goal(t)),
                },
                next_obs: next,
                terminal: r.terminal(t),
                truncated: r.truncated(t),
            })?;
            // The segment's last step (only read with relabelling on).
            let end = ends.get(t).copied().unwrap_or(t);
            for _ in 0..copies {
                // HER's `future`: a state of the same segment after s_t, i.e. s_{t'} with
                // t' in t + 1 ..= end + 1.
                let later = t + 1 + learner.rng.below(end - t + 1);
                hindsight.resize(task.goal_space.dim(), 0.0);
                task.goal_space.achieved_into(r.obs(later), &mut hindsight);
                learner.replay.push(&Transition {
                    obs: r.obs(t),
                    goal: &hindsight,
                    action: r.action(t),
                    reward: reward.of(task, next, &hindsight),
                    next_obs: next,
                    terminal: false,
                    truncated: r.truncated(t),
                })?;
            }
        }
        Ok(())
    }

    /// The SAC learners, the forward model and G train on `threads` threads together: the
    /// forward model's and G's updates run as side jobs beside the learners' chunks
    /// ([`train_parallel_with`]). None of them reads what another writes in this phase, and
    /// each draws from its own stream, so the result does not depend on `threads`. G's seed
    /// material is drawn from the agent's stream before the forward model draws its batches
    /// from it (it was drawn after while the two ran one after the other, so a run of an older
    /// binary differs from here on in the bits, not in its distribution).
    fn train_components(&mut self, threads: usize) -> Result<LearnReport> {
        let mut report = LearnReport::default();
        let clock = Instant::now();
        let iterations = self.config.sac.train_iterations;
        let base = self.rng.next_u64();
        let (forward_model, goals, rng) = (&mut self.forward_model, &mut self.goals, &mut self.rng);
        let (mut fm, mut g) = ((None, 0.0), (None, 0.0));
        let outcome = train_parallel_with(
            &mut self.learners,
            iterations,
            threads,
            vec![
                Box::new(|| {
                    let t = Instant::now();
                    g = (Some(goals.update(base)), t.elapsed().as_secs_f64());
                }),
                Box::new(|| {
                    let t = Instant::now();
                    fm = (Some(forward_model.update(rng)), t.elapsed().as_secs_f64());
                }),
            ],
        );
        report.learn_s = clock.elapsed().as_secs_f64();
        for r in outcome.results {
            report.sac.push(r?);
        }
        report.forward_model = fm.0.expect("invariant: every side job ran")?;
        report.goal_proposal = g.0.expect("invariant: every side job ran")?;
        (report.sac_s, report.forward_model_s, report.goal_proposal_s) =
            (outcome.sac_seconds, fm.1, g.1);
        report.progress = self.history.progresses().to_vec();
        Ok(report)
    }
}
