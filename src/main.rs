//! The `railquake` command line.
fn main() {}
