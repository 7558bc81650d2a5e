//! Integration tests of the cwyc workspace, compiled into one test binary.

/// The arena's physics invariants, solvability, determinism and error paths.
mod arena;
mod sac_learning;
