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

/// Exit status of a run that was stopped before its survey ended (128 + SIGINT, as shells
/// report an interrupt): the log and the report hold what was done.
pub const CUT_SHORT: u8 = 130;

/// A last resort for a console whose own thread is stuck (a write to a terminal that went
/// away can block): once `stop` is raised, the console gets `grace` to end by itself; then
/// this thread has the engine finish its log and exits the process, within 2 s in all.
pub struct Watchdog {
    done: Arc<AtomicBool>,
}

/// How long the console gets to end by itself after a signal.
pub const GRACE: std::time::Duration = std::time::Duration::from_millis(1000);
/// How long the engine then gets to finish its log.
const CLOSE_WAIT: std::time::Duration = std::time::Duration::from_millis(800);

impl Watchdog {
    pub fn arm(stop: Arc<AtomicBool>, closer: crate::app::session::Closer) -> Watchdog {
        let done = Arc::new(AtomicBool::new(false));
        let seen = done.clone();
        let spawned = std::thread::Builder::new()
            .name("radloc-watchdog".into())
            .spawn(move || {
                use std::sync::atomic::Ordering::Relaxed;
                let tick = std::time::Duration::from_millis(20);
                while !stop.load(Relaxed) {
                    if seen.load(Relaxed) {
                        return;
                    }
                    std::thread::sleep(tick);
                }
                let raised = std::time::Instant::now();
                while raised.elapsed() < GRACE {
                    if seen.load(Relaxed) {
                        return;
                    }
                    std::thread::sleep(tick);
                }
                let closed = closer.close(CLOSE_WAIT);
                crate::error::warn(&format!(
                    "the console did not stop within {} ms of a signal; {}",
                    GRACE.as_millis(),
                    if closed {
                        "the log is finished"
                    } else {
                        "the log could not be finished in time"
                    }
                ));
                std::process::exit(i32::from(CUT_SHORT));
            });
        if spawned.is_err() {
            crate::error::warn("warning: no watchdog thread; a stuck console may need kill -9");
        }
        Watchdog { done }
    }
}

impl Drop for Watchdog {
    /// The console ended by itself: the watchdog stands down.
    fn drop(&mut self) {
        self.done.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}
