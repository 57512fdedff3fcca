//! Crash points for the kill tests: a run can be made to abort (as a kill would, mid-write,
//! with nothing cleaned up) at the n-th time it reaches a named point. The command line arms
//! one from `RELMOBNET_FAIL_AT=POINT:N`. Only a build with the `fault-injection` feature (the
//! test suite's, scripts/test.sh) can abort: elsewhere a point is an empty function and arming
//! one is an error, so a library an application embeds holds no abort.

use crate::error::{Error, Result};

/// Environment variable the command line reads to arm a crash point (tests only).
pub const FAIL_AT_ENV: &str = "RELMOBNET_FAIL_AT";

/// The points: a step, a stage's end (its weights and predictions, before the training
/// checkpoint), and the training checkpoint after each epoch and stage end, in that order.
pub const POINTS: [&str; 6] = [
    // An optimizer step was recorded and submitted.
    "step",
    // At a stage's end: its final weights are in their temporary file, not yet renamed.
    "stage-checkpoint-temp",
    // At a stage's end: its predictions are in their temporary file, not yet renamed.
    "predictions-temp",
    // A checkpoint's bytes are in its temporary file (fsynced), not yet renamed.
    "checkpoint-temp",
    // The checkpoint is in place; older ones are not yet removed.
    "checkpoint-renamed",
    // Older checkpoints are removed; metrics.csv is not yet rewritten.
    "checkpoint-pruned",
];

#[cfg(feature = "fault-injection")]
static ARMED: std::sync::OnceLock<(&'static str, usize)> = std::sync::OnceLock::new();
#[cfg(feature = "fault-injection")]
static HITS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Arms `POINT:N` (N ≥ 1). Only one point can be armed per process.
pub fn arm(spec: &str) -> Result<()> {
    let bad =
        || Error::InvalidArgument(format!("{FAIL_AT_ENV}={spec:?}: expected POINT:N with POINT one of {POINTS:?}"));
    let (name, n) = spec.split_once(':').ok_or_else(bad)?;
    let point = POINTS.iter().find(|p| **p == name).ok_or_else(bad)?;
    let n: usize = n.parse().ok().filter(|&n| n >= 1).ok_or_else(bad)?;
    arm_point(point, n)
}

#[cfg(feature = "fault-injection")]
fn arm_point(point: &'static str, n: usize) -> Result<()> {
    ARMED.set((point, n)).map_err(|_| Error::InvalidArgument(format!("{FAIL_AT_ENV}: a point is armed already")))
}

#[cfg(not(feature = "fault-injection"))]
fn arm_point(_point: &'static str, _n: usize) -> Result<()> {
    Err(Error::InvalidArgument(format!(
        "{FAIL_AT_ENV} needs a build with the `fault-injection` feature (scripts/test.sh builds the suite with it)"
    )))
}

/// Aborts the process the n-th time the armed point is reached.
#[cfg(feature = "fault-injection")]
pub fn point(name: &str) {
    if let Some(&(armed, n)) = ARMED.get() {
        if armed == name && HITS.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1 == n {
            eprintln!("{FAIL_AT_ENV}: aborting at {name} #{n}");
            std::process::abort();
        }
    }
}

/// Without the `fault-injection` feature a point does nothing.
#[cfg(not(feature = "fault-injection"))]
#[inline(always)]
pub fn point(_name: &str) {}
