//! The output folder of a run: its lock, and what a new run clears before it starts.
//!
//! - [`FolderLock`]: one run at a time per folder. `DIR/.lock` records who holds it (process
//!   id, host, start time) and is held with an OS advisory lock ([`std::fs::File::try_lock`]),
//!   which the operating system releases when the process ends however it ends, so the lock of
//!   a killed run never blocks the next one. A second run into a held folder is refused with
//!   [`GraphError::Locked`] naming the holder.
//! - [`clean_temporaries`]: the temporary files of interrupted atomic writes (`.NAME.tmpPID`
//!   from the network's checkpoint writer, `.NAME.PID-N.tmp` from [`crate::writers::write_atomic`])
//!   are removed, which is safe once the folder's lock is held.
//! - [`remove_stale_outputs`]: the previous run's results (metrics, curves, summary, per-frame
//!   files, plots, written meshes, parameters, overlays and animations) are removed before a new
//!   run starts, so a run that fails never leaves another run's results beside its own
//!   `pipeline.ron`. Checkpoints stay: [`crate::checkpoint`] decides whether they can be resumed.
//!
//! Advisory locks are reliable on local file systems; on network file systems (NFS, Lustre)
//! they depend on the server's lock support, so give sharded runs folders of their own.

use crate::error::GraphError;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The lock file's name inside an output folder.
pub const LOCK_FILE: &str = ".lock";

/// Folders this process holds, with how many [`FolderLock`]s share each (a suite holds its
/// folder while `graph-run` already does).
static HELD: Mutex<Vec<(PathBuf, File, usize)>> = Mutex::new(Vec::new());

fn held() -> std::sync::MutexGuard<'static, Vec<(PathBuf, File, usize)>> {
    HELD.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The exclusive right to write into an output folder, released when dropped (or when the
/// process ends). Taking a folder this process already holds shares its lock.
#[derive(Debug)]
pub struct FolderLock {
    key: PathBuf,
}

impl FolderLock {
    /// Creates `dir` if needed and takes its lock, or fails with [`GraphError::Locked`] naming
    /// the process that holds it.
    ///
    /// ```
    /// use mocap_graph::folder::FolderLock;
    ///
    /// let dir = std::env::temp_dir().join(format!("mocap-lock-doc-{}", std::process::id()));
    /// let lock = FolderLock::acquire(&dir)?;
    /// let again = FolderLock::acquire(&dir)?; // the same process shares it
    /// drop((lock, again));
    /// # std::fs::remove_dir_all(&dir).ok();
    /// # Ok::<(), mocap_graph::GraphError>(())
    /// ```
    pub fn acquire(dir: &Path) -> Result<Self, GraphError> {
        std::fs::create_dir_all(dir).map_err(|e| GraphError::io("creating", dir, e))?;
        let key = dir.canonicalize().map_err(|e| GraphError::io("resolving", dir, e))?;
        let mut held = held();
        if let Some(entry) = held.iter_mut().find(|e| e.0 == key) {
            entry.2 += 1;
            return Ok(Self { key });
        }
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| GraphError::io("opening", &path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&path).unwrap_or_default();
                let holder = holder.trim();
                return Err(GraphError::Locked {
                    dir: dir.to_path_buf(),
                    holder: if holder.is_empty() {
                        "a process that has not yet written its name into .lock".into()
                    } else {
                        holder.to_string()
                    },
                });
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(GraphError::io("locking", &path, e))
            }
        }
        let me = format!("pid {} on {}, since {}\n", std::process::id(), host_name(), utc_now());
        file.set_len(0)
            .and_then(|()| file.write_all(me.as_bytes()))
            .and_then(|()| file.flush())
            .map_err(|e| GraphError::io("writing", &path, e))?;
        held.push((key.clone(), file, 1));
        Ok(Self { key })
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let mut held = held();
        if let Some(i) = held.iter().position(|e| e.0 == self.key) {
            held[i].2 -= 1;
            if held[i].2 == 0 {
                // Closing the file releases the OS lock; the file itself stays (removing it
                // would race with a process that has just opened it).
                held.swap_remove(i);
            }
        }
    }
}

/// This machine's name, for the lock file.
fn host_name() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|p| std::fs::read_to_string(p).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .unwrap_or_else(|| "an unknown host".into())
}

/// The current time as `YYYY-MM-DD HH:MM:SS UTC`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (the proleptic Gregorian calendar, 400-year eras).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Whether `name` is the temporary file of an interrupted atomic write: `.NAME.tmpPID` (the
/// network's checkpoint writer) or `.NAME.PID-N.tmp` ([`mocap_smpl::write_atomic_with`]).
pub fn is_temporary(name: &str) -> bool {
    let Some(rest) = name.strip_prefix('.') else { return false };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if let Some((_, pid)) = rest.rsplit_once(".tmp") {
        if digits(pid) {
            return true;
        }
    }
    if let Some(stem) = rest.strip_suffix(".tmp") {
        if let Some((_, tag)) = stem.rsplit_once('.') {
            if let Some((pid, n)) = tag.split_once('-') {
                return digits(pid) && digits(n);
            }
        }
    }
    false
}

/// Removes the temporary files of interrupted writes from `dir` and its `subdirs` (not
/// recursively: other folders below may be other runs'). Call it holding the folder's lock.
/// Returns the files removed.
pub fn clean_temporaries(dir: &Path, subdirs: &[&str]) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let dirs = std::iter::once(dir.to_path_buf()).chain(subdirs.iter().map(|s| dir.join(s)));
    for d in dirs {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let name = e.file_name();
            if is_temporary(&name.to_string_lossy())
                && e.file_type().is_ok_and(|t| t.is_file())
                && std::fs::remove_file(e.path()).is_ok()
            {
                removed.push(e.path());
            }
        }
    }
    if !removed.is_empty() {
        tracing::info!(
            "removed {} temporary file(s) of an interrupted run in {}",
            removed.len(),
            dir.display()
        );
    }
    removed
}

/// The folders of a run folder that hold its outputs (cleaned of temporaries at the start).
pub const RUN_SUBDIRS: &[&str] =
    &["checkpoints", "plots", "params", "overlays", "meshes", "animation"];

/// Files a finished run leaves in its folder (besides `pipeline.ron`, `resolved.json`, `run.log`
/// and the checkpoints), by folder: `(subfolder, exact names, extensions)`.
const RUN_OUTPUTS: &[(&str, &[&str], &[&str])] = &[
    (
        "",
        &[
            "summary.json",
            "metrics.json",
            "metrics.md",
            "frames.json",
            "curves.json",
            "diagnostics.json",
            "diagnostics.md",
            // A suite's report and a sweep's table, when the folder held one.
            "report.md",
            "sweep.json",
            "sweep.md",
        ],
        &[],
    ),
    ("plots", &["loss.png", "error.png", "error_vs_iteration.png"], &[]),
    ("params", &["params.json"], &["npz"]),
    ("overlays", &[], &["png"]),
    ("meshes", &[], &["obj"]),
    ("animation", &[], &["bvh", "glb", "npz"]),
];

/// Removes the outputs a previous run left in `dir` (see the module docs): only files of the
/// names and kinds runs write, never anything else. Call it holding the folder's lock.
pub fn remove_stale_outputs(dir: &Path) -> Result<Vec<PathBuf>, GraphError> {
    let mut removed = Vec::new();
    for (sub, names, exts) in RUN_OUTPUTS {
        let d = if sub.is_empty() { dir.to_path_buf() } else { dir.join(sub) };
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let path = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            let ext = path.extension().map(|x| x.to_string_lossy().into_owned());
            let ours =
                names.contains(&name.as_str()) || ext.is_some_and(|x| exts.contains(&x.as_str()));
            if ours && e.file_type().is_ok_and(|t| t.is_file()) {
                std::fs::remove_file(&path).map_err(|e| GraphError::io("removing", &path, e))?;
                removed.push(path);
            }
        }
    }
    if !removed.is_empty() {
        tracing::info!(
            "removed {} output file(s) of the previous run in {}",
            removed.len(),
            dir.display()
        );
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temporary_names_are_recognised_and_nothing_else() {
        assert!(is_temporary(".regressor.safetensors.tmp4242"));
        assert!(is_temporary(".state.json.4242-7.tmp"));
        assert!(!is_temporary("regressor.safetensors"));
        assert!(!is_temporary(".lock"));
        assert!(!is_temporary(".state.json.tmp"));
        assert!(!is_temporary(".notes.tmpx"));
        assert!(!is_temporary("state.json.4242-7.tmp"));
        assert!(!is_temporary(".a.4242-.tmp"));
    }

    #[test]
    fn utc_dates_are_civil_dates() {
        let s = utc_now();
        assert!(s.ends_with(" UTC") && s.len() == 23, "{s}");
        assert!(s.as_str() > "2024-01-01", "{s}");
    }
}
