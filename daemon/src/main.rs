//! `dualvd`: the dualv daemon.
fn main() {}
