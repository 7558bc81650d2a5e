//! [`RowBuffer`], the positive and undetermined (negative) states each network `G_{i,j}`
//! trains on (Suppl. E): fixed-width rows, FIFO or replacing a uniformly drawn row once full
//! ([`super::LearnedGoalConfig::negative_replacement`]), checked when a checkpoint restores it.

use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// A FIFO buffer of fixed-width rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowBuffer {
    pub(super) width: usize,
    pub(super) capacity: usize,
    pub(super) data: Vec<f32>,
    pub(super) next: usize,
}

impl RowBuffer {
    pub(super) fn new(width: usize, capacity: usize) -> Self {
        Self {
            width,
            capacity,
            data: Vec::new(),
            next: 0,
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.data.len() / self.width.max(1)
    }

    /// Whether the buffer is empty.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub(super) fn push(&mut self, row: &[f32]) {
        if self.len() < self.capacity {
            self.data.extend_from_slice(row);
        } else {
            let at = self.next * self.width;
            self.data[at..at + self.width].copy_from_slice(row);
            self.next = (self.next + 1) % self.capacity;
        }
    }

    /// Appends while not full, then overwrites a uniformly drawn row (draws only then).
    pub(super) fn push_random(&mut self, row: &[f32], rng: &mut Rng) {
        if self.len() < self.capacity {
            self.data.extend_from_slice(row);
        } else {
            let at = rng.below(self.capacity) * self.width;
            self.data[at..at + self.width].copy_from_slice(row);
        }
    }

    pub(super) fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.width..(i + 1) * self.width]
    }

    /// Checks a deserialised buffer against the width and capacity it must have.
    pub(super) fn validate(
        &self,
        width: usize,
        capacity: usize,
    ) -> std::result::Result<(), String> {
        if self.width != width || self.capacity != capacity {
            return Err(format!(
                "buffer of width {} and capacity {}, expected {width} and {capacity}",
                self.width, self.capacity
            ));
        }
        if !self.data.len().is_multiple_of(width.max(1))
            || self.data.len() > capacity.saturating_mul(width)
        {
            return Err(format!(
                "buffer holds {} values: not whole rows of {width} within capacity {capacity}",
                self.data.len()
            ));
        }
        if self.next >= capacity {
            return Err(format!("write position {} not below {capacity}", self.next));
        }
        if !self.data.iter().all(|x| x.is_finite()) {
            return Err("non-finite value in a buffer".into());
        }
        Ok(())
    }
}
