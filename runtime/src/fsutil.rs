//! Files that are never half-written, temporaries nobody can redirect, and one writer per
//! output folder.
//!
//! - Every output goes to a temporary name in the same folder first and is renamed into
//!   place only once complete, flushed and fsync'ed ([`AtomicFile`], [`write_atomic`]);
//!   a failed or abandoned write removes its temporary, so no `*.partial` or `*.tmp` is
//!   left behind except the one a crash leaves (on purpose: it is post-mortem evidence).
//! - Temporaries are created with `O_CREAT | O_EXCL | O_NOFOLLOW` ([`create_exclusive`]):
//!   a symlink planted at the temporary name is unlinked, never followed, and a file that
//!   reappears between the unlink and the create makes the create fail instead of being
//!   truncated. `rename(2)` replaces a symlink at the final name without following it.
//! - [`OutputLock`] holds an exclusive `flock(2)` on `DIR/.dualvd.lock` for as long as a
//!   run writes into `DIR`: a second run into the same folder is refused at start.
//! - [`claim_output_dir`] proves an output folder writable and takes its lock before a
//!   long run starts (the offline runs, `run`, `serve`).

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};

/// Mode of the files dualvd writes (the unit's `UMask=` may narrow it further).
const FILE_MODE: u32 = 0o644;

/// Creates `path` for writing, refusing to follow or reuse anything already there: a
/// stale file or a symlink at `path` is unlinked first (the link, not its target), then
/// the file is created with `O_EXCL | O_NOFOLLOW`.
pub fn create_exclusive(path: &Path) -> io::Result<File> {
    match fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => {
            return Err(io::Error::new(
                io::ErrorKind::AlreadyExists,
                format!("{} is a directory", path.display()),
            ));
        }
        Ok(_) => fs::remove_file(path)?,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(FILE_MODE)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
}

/// `path` with `suffix` appended to its file name (`telemetry.csv` → `telemetry.csv.partial`).
pub fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// The temporary name a streamed output is written under: `dir/.NAME.partial` for
/// `dir/NAME` (hidden, so that a folder listing shows only finished files).
pub fn partial_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "telemetry".into());
    path.with_file_name(format!(".{name}.partial"))
}

/// `dir/stem.TAG.ext` for `dir/stem.ext`.
pub fn tagged_path(path: &Path, tag: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "telemetry".into());
    let name = match path.extension() {
        Some(ext) => format!("{stem}.{tag}.{}", ext.to_string_lossy()),
        None => format!("{stem}.{tag}"),
    };
    path.with_file_name(name)
}

/// The path an incomplete streamed output is kept under: `dir/stem.incomplete.ext`.
pub fn incomplete_path(path: &Path) -> PathBuf {
    tagged_path(path, "incomplete")
}

/// A `.partial` (see [`partial_path`]) left by an earlier run that crashed is evidence:
/// it is moved aside to `dir/stem.interrupted-<unix time>.ext` before `path` is written
/// again, never truncated. Returns where it went, if there was one.
pub fn keep_earlier_partial(path: &Path) -> io::Result<Option<PathBuf>> {
    let tmp = partial_path(path);
    match fs::symlink_metadata(&tmp) {
        Ok(m) if m.is_file() => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let aside = tagged_path(path, &format!("interrupted-{secs}"));
            fs::rename(&tmp, &aside)?;
            tracing::warn!(
                "an earlier run left {} (it was interrupted): kept as {}",
                tmp.display(),
                aside.display()
            );
            Ok(Some(aside))
        }
        _ => Ok(None),
    }
}

/// A file being written; [`AtomicFile::commit`] makes it appear under its final name.
#[derive(Debug)]
pub struct AtomicFile {
    final_path: PathBuf,
    partial_path: PathBuf,
    writer: Option<BufWriter<File>>,
}

impl AtomicFile {
    /// Starts `PATH.partial` (created exclusively, see [`create_exclusive`]).
    pub fn create(path: &Path) -> io::Result<Self> {
        let partial_path = with_suffix(path, ".partial");
        let file = create_exclusive(&partial_path)?;
        Ok(Self {
            final_path: path.to_owned(),
            partial_path,
            writer: Some(BufWriter::with_capacity(1 << 20, file)),
        })
    }

    /// The writer (present for the file's whole life: `commit` consumes it).
    pub fn writer(&mut self) -> &mut BufWriter<File> {
        self.writer
            .as_mut()
            .expect("the writer is present until commit, which consumes the file")
    }

    /// Flush, fsync, rename into place, fsync the folder. On any failure the temporary
    /// file is removed and the final name is left as it was.
    pub fn commit(mut self) -> io::Result<()> {
        let result = self.finish();
        if result.is_err() {
            let _ = fs::remove_file(&self.partial_path);
        }
        result
    }

    fn finish(&mut self) -> io::Result<()> {
        if let Some(writer) = self.writer.take() {
            let file = writer.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()?;
        }
        fs::rename(&self.partial_path, &self.final_path)?;
        if let Some(dir) = self.final_path.parent() {
            sync_dir(dir);
        }
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.writer.is_some() {
            // Abandoned: remove the partial file rather than leave a truncated one.
            let _ = fs::remove_file(&self.partial_path);
        }
    }
}

/// Writes a whole file atomically (see [`AtomicFile`]).
pub fn write_atomic(path: &Path, contents: &[u8]) -> io::Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.writer().write_all(contents)?;
    f.commit()
}

/// Disk space set aside for the small files that must be written at the end even when
/// the disk has filled meanwhile (an experiment's `metrics.json`, the session's
/// `rt-stats.json`): a file of zeros, created when there is room, removed by
/// [`Reserve::release`] just before those files are written into the space it held.
/// Works wherever a write allocates its blocks (tmpfs; ext4 reserves delayed-allocation
/// blocks at `write(2)`). Dropped, it is removed too; a crash leaves it (the next start
/// removes it).
#[derive(Debug)]
pub struct Reserve {
    path: Option<PathBuf>,
}

impl Reserve {
    /// `bytes` of zeros at `path` (created exclusively; a leftover is replaced).
    pub fn create(path: &Path, bytes: usize) -> io::Result<Self> {
        let mut f = create_exclusive(path)?;
        let block = [0u8; 8192];
        let mut left = bytes;
        let written = (|| {
            while left > 0 {
                let n = left.min(block.len());
                f.write_all(&block[..n])?;
                left -= n;
            }
            f.sync_all()
        })();
        if let Err(e) = written {
            let _ = fs::remove_file(path);
            return Err(e);
        }
        Ok(Self {
            path: Some(path.to_owned()),
        })
    }

    /// Gives the space back (removes the file).
    pub fn release(mut self) {
        if let Some(p) = self.path.take() {
            let _ = fs::remove_file(p);
        }
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = fs::remove_file(p);
        }
    }
}

/// Bytes free for an unprivileged writer on the file system holding `path`.
pub fn free_bytes(path: &Path) -> io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "path with a NUL byte"))?;
    // SAFETY: `c` is a valid NUL-terminated path; `st` is plain data statvfs fills in.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    // The field types differ between platforms (u32 or u64).
    #[allow(clippy::unnecessary_cast)]
    let free = st.f_bavail as u64 * st.f_frsize as u64;
    Ok(free)
}

/// fsync of a directory (after a rename into it); errors ignored (not all filesystems allow it).
pub fn sync_dir(dir: &Path) {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Name of the lock file inside an output folder.
pub const LOCK_FILE: &str = ".dualvd.lock";

/// An exclusive claim on an output folder, held until dropped (or the process ends: the
/// kernel releases `flock` locks of a dead process, so a crash never leaves the folder
/// locked).
#[derive(Debug)]
pub struct OutputLock {
    _file: File,
    path: PathBuf,
}

impl OutputLock {
    /// Takes the lock on `dir` (which must exist) or says who holds it.
    pub fn acquire(dir: &Path) -> Result<Self, String> {
        Self::acquire_for(dir, "--out")
    }

    /// [`acquire`](Self::acquire), the refusal naming the option `flag` that chose `dir`.
    pub fn acquire_for(dir: &Path, flag: &str) -> Result<Self, String> {
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(FILE_MODE)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
            .map_err(|e| format!("cannot open the lock file {}: {e}", path.display()))?;
        // SAFETY: a valid open descriptor; flock has no memory preconditions.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if rc != 0 {
            let err = io::Error::last_os_error();
            let holder = fs::read_to_string(&path).unwrap_or_default();
            let holder = holder.trim();
            return Err(if err.raw_os_error() == Some(libc::EWOULDBLOCK) {
                format!(
                    "another dualvd is writing to {} ({}): choose another {flag}, or wait for it to finish",
                    dir.display(),
                    if holder.is_empty() {
                        "holder unknown".to_string()
                    } else {
                        format!("pid {holder}")
                    }
                )
            } else {
                format!("cannot lock {}: {err}", path.display())
            });
        }
        // Who holds it, for the message above (best effort).
        let _ = file.set_len(0);
        let _ = writeln!(file, "{}", std::process::id());
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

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

/// A folder's `metrics.json`, or why it cannot be read (naming the file). The service's
/// recovery and `dualvd report` read finished runs with it.
pub fn read_metrics(dir: &Path) -> Result<serde_json::Value, String> {
    let path = dir.join("metrics.json");
    let bytes = fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_slice(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("fsutil", tag)
    }

    #[test]
    fn a_planted_symlink_is_replaced_not_followed() {
        let dir = tmpdir("symlink");
        let victim = dir.join("victim.txt");
        fs::write(&victim, "precious").expect("victim");
        let target = dir.join("metrics.json");
        std::os::unix::fs::symlink(&victim, with_suffix(&target, ".partial")).expect("plant");
        std::os::unix::fs::symlink(&victim, &target).expect("plant final");
        write_atomic(&target, b"{}").expect("write");
        assert_eq!(fs::read_to_string(&victim).expect("victim"), "precious");
        assert_eq!(fs::read_to_string(&target).expect("target"), "{}");
        assert!(!fs::symlink_metadata(&target).expect("meta").is_symlink());
        assert!(!with_suffix(&target, ".partial").exists());
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_failed_commit_leaves_no_partial_file() {
        let dir = tmpdir("fail");
        // The final name is a non-empty directory: the rename fails.
        let target = dir.join("metrics.json");
        fs::create_dir_all(target.join("inside")).expect("blocker");
        let mut f = AtomicFile::create(&target).expect("create");
        f.writer().write_all(b"data").expect("write");
        assert!(f.commit().is_err());
        assert!(!with_suffix(&target, ".partial").exists(), "no leftover");
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_second_lock_on_the_same_folder_is_refused_and_released_on_drop() {
        let dir = tmpdir("lock");
        let first = OutputLock::acquire(&dir).expect("first");
        let e = OutputLock::acquire(&dir).expect_err("second");
        assert!(e.contains("another dualvd"), "{e}");
        assert!(e.contains(&std::process::id().to_string()), "{e}");
        drop(first);
        OutputLock::acquire(&dir).expect("free again");
        let _ = fs::remove_dir_all(&dir);
    }
}
