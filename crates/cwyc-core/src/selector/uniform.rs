//! The uniform task selector: every task with probability `1/K`, whatever the outcomes (the
//! SAC baseline of Sec. 3.2 and the selector ablation).

use serde::{Deserialize, Serialize};

use super::{SelectorObservation, TaskSelector, bad_state, no_tasks};
use crate::error::Result;

/// The uniform selector has no settings; the empty struct rejects stray keys.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UniformConfig {}

/// Uniform selection over `n_tasks` tasks. It learns nothing, so its checkpoint state is
/// empty.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UniformSelector {
    n_tasks: usize,
}

impl UniformSelector {
    /// A uniform selector over `n_tasks` tasks.
    ///
    /// # Errors
    /// [`crate::Error::Config`] for `n_tasks == 0`.
    pub fn new(n_tasks: usize) -> Result<Self> {
        if n_tasks == 0 {
            return Err(no_tasks());
        }
        Ok(Self { n_tasks })
    }
}

impl TaskSelector for UniformSelector {
    fn name(&self) -> &str {
        "uniform"
    }

    fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    fn probabilities(&self) -> Vec<f64> {
        vec![1.0 / self.n_tasks as f64; self.n_tasks]
    }

    /// Checks the observation and ignores it.
    fn observe(&mut self, obs: &SelectorObservation<'_>) -> Result<()> {
        obs.check(self.n_tasks)
    }

    fn state(&self) -> Result<serde_json::Value> {
        Ok(serde_json::Value::Object(serde_json::Map::new()))
    }

    /// Accepts only the empty state [`TaskSelector::state`] writes.
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        match state.as_object() {
            Some(m) if m.is_empty() => Ok(()),
            _ => Err(bad_state(format!(
                "the uniform selector has no learned values, got {state}"
            ))),
        }
    }

    fn box_clone(&self) -> Box<dyn TaskSelector> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_selector_is_uniform_and_ignores_outcomes() {
        let mut sel = UniformSelector::new(4).unwrap();
        sel.observe(&SelectorObservation {
            task: 1,
            subtasks: &[],
            progress: &[0.0, 1.0, 0.0, 0.0],
            surprised: &[true; 4],
        })
        .unwrap();
        assert_eq!(sel.probabilities(), vec![0.25; 4]);
        assert_eq!(sel.values(), vec![0.0; 4]);
        let state = sel.state().unwrap();
        sel.restore(&state).unwrap();
        let err = sel
            .restore(&serde_json::json!({"q": [0.1]}))
            .unwrap_err()
            .to_string();
        assert!(err.contains("selector"), "{err}");
        assert!(UniformSelector::new(0).is_err());
    }
}
