//! Placeholder until this topic's issue adds its benchmarks.
fn main() {}
