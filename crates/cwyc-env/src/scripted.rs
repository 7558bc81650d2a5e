//! A hand-written controller that solves every controllable task.
