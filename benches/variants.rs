//! Criterion benches of the kernel variants (being written).
fn main() {}
