//! Fault injection for the crash tests: with `MOCAP_KILL_AT=<event>:<n>` in its environment, the
//! process kills itself with `SIGKILL` the `n`-th time (from 1) it reaches the named point, so
//! a test can stop a run at an exact place (between the checkpoint's rename and the
//! `state.json` write, half-way through a file, after a given training step) and check that a
//! rerun in the same folder ends as an uninterrupted run does. Without the variable every point
//! is a no-op (one relaxed atomic load).
//!
//! The points:
//!
//! | event | where |
//! |---|---|
//! | `step` | after a training step (its update applied), before the next |
//! | `checkpoint-half` | half of the checkpoint's bytes in its temporary file |
//! | `between-renames` | the checkpoint renamed into place, `state.json` not yet written |
//! | `after-state` | `state.json` renamed into place, the next epoch not yet started |
//! | `write` | half of any other output file's bytes in its temporary file ([`crate::writers::write_atomic`]) |
//! | `outputs` | training done, before the run's reports are written |

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

/// The environment variable that arms a kill point.
pub const KILL_AT: &str = "MOCAP_KILL_AT";

/// The armed point: its event and the occurrence to stop at.
fn armed_point() -> Option<&'static (String, usize)> {
    static POINT: OnceLock<Option<(String, usize)>> = OnceLock::new();
    POINT
        .get_or_init(|| {
            let spec = std::env::var(KILL_AT).ok()?;
            let (event, n) = spec.rsplit_once(':').unwrap_or((spec.as_str(), "1"));
            match n.parse::<usize>() {
                Ok(n) if n >= 1 => Some((event.to_string(), n)),
                _ => {
                    tracing::warn!("{KILL_AT}={spec}: expected EVENT:N with N >= 1; ignored");
                    None
                }
            }
        })
        .as_ref()
}

/// Whether a kill point is armed (callers may skip preparing for one otherwise).
pub fn armed() -> bool {
    armed_point().is_some()
}

/// Counts a passage through the point `event`; kills the process there when it is the armed
/// point's `n`-th passage.
pub fn kill_point(event: &str) {
    static PASSED: AtomicUsize = AtomicUsize::new(0);
    let Some((armed, n)) = armed_point() else { return };
    if armed != event {
        return;
    }
    if PASSED.fetch_add(1, Ordering::Relaxed) + 1 == *n {
        kill_self();
    }
}

#[cfg(unix)]
fn kill_self() -> ! {
    // SAFETY: getpid and kill have no preconditions; SIGKILL ends the process at once.
    unsafe {
        libc::kill(libc::getpid(), libc::SIGKILL);
    }
    std::process::abort()
}

#[cfg(not(unix))]
fn kill_self() -> ! {
    std::process::abort()
}
