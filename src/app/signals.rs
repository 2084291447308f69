//! Stopping cleanly on SIGINT, SIGTERM and SIGHUP (a dropped SSH session).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;

/// A flag that becomes true when the process gets SIGINT, SIGTERM or SIGHUP. The default
/// action (dying mid-write) is replaced: the caller stops at its next check, finishes its
/// log and restores the terminal.
pub fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
        signal_hook::consts::SIGINT,
    ] {
        signal_hook::flag::register(sig, stop.clone()).context("installing signal handlers")?;
    }
    Ok(stop)
}
