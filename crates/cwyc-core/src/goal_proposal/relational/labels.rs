//! The training labels of Eq. S9, `r^G(s_t) = min(1, succ_next · Γ(s_t) + surprise_next(t))`,
//! and the data rules of Suppl. E: which states of a rollout each network stores as positives
//! (a surprise of the next task, [`super::LearnedGoalConfig::surprise_delay`]; a successful
//! switch, [`SwitchingState`]) and as undetermined negatives ([`NegativeSource`]; none after
//! the first positive).

use super::{NegativeSource, RelationalGoals, Replacement, SwitchingState};
use crate::rng::Rng;
use crate::rollout_record::Rollout;

impl RelationalGoals {
    /// Stores one rollout's states as positives and negatives (Eq. S9, Suppl. E).
    pub(super) fn ingest(&mut self, r: &Rollout, rng: &mut Rng) {
        let k = self.goal_spaces.len();
        let cfg = self.config.clone();
        for c in 0..k {
            let steps: Vec<usize> = (0..r.len()).filter(|&t| r.active()[t] == c).collect();
            if steps.is_empty() && cfg.negatives == NegativeSource::CurrentTask {
                continue;
            }
            for n in (0..k).filter(|&n| n != c) {
                // Positives as (ordering key, state index): a surprise of `next` at transition
                // t labels s_{t+d} (d = `surprise_delay`); a successful switch c → n after
                // transition t labels s_{t+1} (or, `first_response`, s_{t'+d} for the first
                // surprise t' of `next` in its own segment). Negatives come before the first key.
                let mut pos: Vec<(f64, usize)> = steps
                    .iter()
                    .filter(|&&t| r.surprise().get(t, n))
                    .map(|&t| (t as f64, t.saturating_add(cfg.surprise_delay).min(r.len())))
                    .collect();
                for m in 0..r.chain().len().saturating_sub(1) {
                    if r.chain()[m] == c
                        && r.chain()[m + 1] == n
                        && r.solved_at()[m + 1].is_some()
                        && let Some(ts) = r.solved_at()[m]
                    {
                        let state = match cfg.switching_state {
                            SwitchingState::HandOver => ts + 1,
                            SwitchingState::FirstResponse => r
                                .segment(m + 1)
                                .find(|&t| r.surprise().get(t, n))
                                .map_or(ts + 1, |t| {
                                    t.saturating_add(cfg.surprise_delay).min(r.len())
                                }),
                        };
                        pos.push((ts as f64 + 0.5, state));
                    }
                }
                pos.sort_by(|a, b| a.0.total_cmp(&b.0));
                let first = pos.first().map_or(f64::INFINITY, |p| p.0);
                if cfg.only_first_positive {
                    pos.truncate(1);
                }
                let is_pos = |t: usize| pos.iter().any(|p| p.1 == t);
                let negatives: Vec<usize> = match cfg.negatives {
                    NegativeSource::CurrentTask => steps
                        .iter()
                        .copied()
                        .filter(|&t| (t as f64) < first && !is_pos(t))
                        .collect(),
                    NegativeSource::WholeRollout => (0..r.len())
                        .filter(|&t| (t as f64) < first && !is_pos(t))
                        .collect(),
                };
                let Some(net) = self.nets[c * k + n].as_mut() else {
                    continue;
                };
                for &t in &negatives {
                    match cfg.negative_replacement {
                        Replacement::Random => net.negatives.push_random(r.obs(t), rng),
                        Replacement::Fifo => net.negatives.push(r.obs(t)),
                    }
                }
                for &(_, t) in &pos {
                    net.positives.push(r.obs(t));
                }
                if !pos.is_empty() && net.positives.len() < cfg.reset_below_positives {
                    net.needs_reset = true;
                }
            }
        }
    }
}
