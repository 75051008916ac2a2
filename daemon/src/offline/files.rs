//! Output files of offline runs: the atomic writer of [`crate::fsutil`], and the output
//! folder checked (and claimed) before a long run starts.

use std::fs;
use std::path::Path;

use crate::fsutil::create_exclusive;
pub use crate::fsutil::{AtomicFile, OutputLock, write_atomic};

/// Create `dir` (and parents) and prove it is writable before a long run starts.
pub fn prepare_output_dir(dir: &Path) -> Result<(), String> {
    fs::create_dir_all(dir)
        .map_err(|e| format!("cannot create output folder {}: {e}", dir.display()))?;
    let probe = dir.join(".dualvd-write-test");
    create_exclusive(&probe)
        .and_then(|_| fs::remove_file(&probe))
        .map_err(|e| format!("output folder {} is not writable: {e}", dir.display()))
}

/// [`prepare_output_dir`], then take the folder's [`OutputLock`] (one writer per folder).
pub fn claim_output_dir(dir: &Path) -> Result<OutputLock, String> {
    claim_output_dir_for(dir, "--out")
}

/// [`claim_output_dir`] for a folder given by the option `flag` (named in the refusal).
pub fn claim_output_dir_for(dir: &Path, flag: &str) -> Result<OutputLock, String> {
    prepare_output_dir(dir)?;
    OutputLock::acquire_for(dir, flag)
}
