//! The `cwyc` command-line program.
fn main() {}
