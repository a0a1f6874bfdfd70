//! armrl
fn main() {}
