//! Progress of `cwyc train` on the terminal: an `indicatif` bar on a terminal, plain lines on
//! stderr otherwise (`--no-bar`), fed by the training driver's events
//! (`cwyc_core::experiment::Event`).

use std::io::IsTerminal;
use std::time::Instant;

use cwyc_core::experiment::{CycleStatus, Event};

/// Shows the events of one training session.
pub struct Reporter {
    /// Plain lines instead of a bar even on a terminal.
    lines_only: bool,
    bar: Option<indicatif::ProgressBar>,
    last_line: Option<Instant>,
}

impl Reporter {
    /// A reporter; `lines_only` never draws a bar.
    pub fn new(lines_only: bool) -> Self {
        Self {
            lines_only,
            bar: None,
            last_line: None,
        }
    }

    /// Shows one event of the driver.
    pub fn event(&mut self, event: Event<'_>) {
        match event {
            Event::Start {
                env_steps,
                steps_budget,
                resumed_from,
                warnings,
                ..
            } => {
                for w in warnings {
                    eprintln!("warning: {w}");
                }
                if let Some(ckpt) = resumed_from {
                    eprintln!("resuming from {} ({env_steps} env steps)", ckpt.display());
                }
                if !self.lines_only && std::io::stderr().is_terminal() {
                    let bar = indicatif::ProgressBar::new(steps_budget);
                    bar.set_style(
                        indicatif::ProgressStyle::with_template(
                            "{bar:30} {human_pos}/{human_len} steps  {per_sec}  ETA {eta}  {msg}",
                        )
                        .expect("invariant: valid template"),
                    );
                    bar.set_position(env_steps.min(steps_budget));
                    self.bar = Some(bar);
                }
            }
            Event::Cycle(status) => self.cycle(status),
        }
    }

    fn cycle(&mut self, s: &CycleStatus) {
        let comp: Vec<String> = s
            .competence
            .iter()
            .map(|(n, x)| format!("{} {x:.2}", &n[..n.len().min(5)]))
            .collect();
        if let Some(bar) = &self.bar {
            bar.set_position(s.env_steps);
            bar.set_message(comp.join(" "));
            return;
        }
        let due = self
            .last_line
            .is_none_or(|t| t.elapsed().as_secs_f64() >= 10.0);
        if s.cycle <= 3 || due {
            self.last_line = Some(Instant::now());
            let t = &s.timing;
            eprintln!(
                "cycle {} | {} env steps | {:.0} steps/s | cycle {:.2} s (rollouts {:.2}, learn {:.2}: \
                 sac {:.2}, fm {:.2}, G {:.2}) | {}",
                s.cycle,
                s.env_steps,
                t.steps_per_s,
                t.cycle_s,
                t.rollout_s,
                t.learn_s,
                t.sac_s,
                t.forward_model_s,
                t.goal_proposal_s,
                comp.join(" ")
            );
        }
    }

    /// Clears the bar (at the end of the session, however it ended).
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
