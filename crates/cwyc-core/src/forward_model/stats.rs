//! [`RunningStats`], per-dimension running mean and variance (Welford): the normalisers of
//! the model's inputs and `Δs` target, and the all-time error statistics of the original's
//! surprise rule (`surprise.rs`), with their standard-deviation floor.

use serde::{Deserialize, Serialize};

/// Per-dimension running mean and variance (Welford), all-time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningStats {
    pub(super) count: f64,
    pub(super) mean: Vec<f64>,
    pub(super) m2: Vec<f64>,
}

impl RunningStats {
    /// Empty statistics of `dim` dimensions.
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Adds one sample.
    pub fn push(&mut self, x: &[f32]) {
        self.count += 1.0;
        for ((m, m2), &x) in self.mean.iter_mut().zip(&mut self.m2).zip(x) {
            let d = f64::from(x) - *m;
            *m += d / self.count;
            *m2 += d * (f64::from(x) - *m);
        }
    }

    /// Mean of dimension `d` (0 without samples).
    pub fn mean(&self, d: usize) -> f64 {
        self.mean[d]
    }

    /// Population standard deviation of dimension `d`, at least `floor`.
    pub fn std(&self, d: usize, floor: f64) -> f64 {
        if self.count == 0.0 {
            return 1.0_f64.max(floor);
        }
        (self.m2[d] / self.count).sqrt().max(floor)
    }

    /// Number of samples.
    pub fn count(&self) -> f64 {
        self.count
    }
}

/// The floor of every standard deviation the model uses (normalisers, surprise thresholds).
pub(super) const STD_FLOOR: f64 = 0.01;
