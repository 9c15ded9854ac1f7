//! Visibility benchmarks (filled in next).
fn main() {}
