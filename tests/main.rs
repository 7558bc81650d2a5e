//! Integration tests of the cwyc workspace (one test binary).
mod sac_learning;
