//! Temp dirs of one test: named by the suite, the case and the process id, so that test
//! binaries running at the same time never share one, and emptied first, so that an earlier
//! run's leftovers can never pass for this run's output.

use std::path::PathBuf;

/// `<tmp>/dualv-<suite>-<case>-<pid>`, removed if it was there and created empty.
///
/// # Panics
/// If the dir cannot be created (nothing of the test could run).
pub fn fresh_dir(suite: &str, case: &str) -> PathBuf {
    let dir = absent_dir(suite, case);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

/// `<tmp>/dualv-<suite>-<case>-<pid>`, removed if it was there and *not* created: for an
/// output dir that the command under test must create itself (or must not create).
pub fn absent_dir(suite: &str, case: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dualv-{suite}-{case}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fresh_dir_is_empty_and_an_absent_one_is_gone() {
        let d = fresh_dir("testkit", "fresh");
        std::fs::write(d.join("old"), "leftover").expect("write");
        let again = fresh_dir("testkit", "fresh");
        assert_eq!(again, d);
        assert_eq!(std::fs::read_dir(&again).expect("dir").count(), 0);
        assert!(!absent_dir("testkit", "fresh").exists());
    }
}
