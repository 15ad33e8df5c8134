//! A minimal deferred renderer embedding vkphong (being written).
fn main() {}
