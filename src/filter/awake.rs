//! The pool's other workers kept awake while a replay assimilates its readings, so that one
//! reading's work can be split across cores (`chunks::Plan`).
//!
//! On this project's 2-core VM a sleeping rayon worker took 20-150 us to wake
//! (`chunks::PARALLEL_FROM`), longer than a reading's 1,800 particles at 1e5 take. A worker
//! kept busy looking for work (`rayon::yield_now`) picks a split up within about a
//! microsecond: two halves of 4.4 us of work joined in 5.7 us with one kept awake, against
//! 12.5 us with it asleep and 8.7 us on one thread (medians of 3,000, measured). A kept
//! worker spins a whole core, so only a replay asks for it (a live stream's estimates need
//! that core), and only for as long as it runs.

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    /// Workers kept awake for the work this thread runs (`with_helpers_awake`).
    static HELPERS_AWAKE: Cell<usize> = const { Cell::new(0) };
}

/// How many of the pool's other workers are kept awake for this thread's work.
pub fn helpers_awake() -> usize {
    HELPERS_AWAKE.with(Cell::get)
}

/// Run `work` with the current rayon pool's other workers (`helpers_for` says how many)
/// kept looking for work until it returns (or unwinds). On a thread outside a pool, or in a
/// pool of one, `work` just runs.
pub fn with_helpers_awake<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    let Some(owner) = rayon::current_thread_index() else {
        return work();
    };
    let helpers = helpers_for(rayon::current_num_threads());
    if helpers == 0 {
        return work();
    }
    let stop = AtomicBool::new(false);
    rayon::scope(|s| {
        for _ in 0..helpers {
            s.spawn(|_| keep_looking(owner, &stop));
        }
        // Raised however `work` ends: a helper still looking would hold the scope open.
        let _ending = Ending {
            stop: &stop,
            before: HELPERS_AWAKE.replace(helpers),
        };
        work()
    })
}

/// `a` and `b`, side by side when a helper is kept awake for this thread, else one after
/// the other (a sleeping worker would wake later than the two take).
pub fn join<RA: Send, RB: Send>(
    a: impl FnOnce() -> RA + Send,
    b: impl FnOnce() -> RB + Send,
) -> (RA, RB) {
    if helpers_awake() > 0 {
        rayon::join(a, b)
    } else {
        (a(), b())
    }
}

/// The most helpers kept awake. A reading has few pieces to share (a lone chunk at 1e5
/// particles, nine chunks at 1e6 on the 40 m survey), so more would mostly spin; the rest
/// of a larger pool sleeps, and a fork wakes it as before.
const MAX_HELPERS: usize = 3;

/// Helpers for a pool of `threads`: no more than the machine has other cores, or a pool
/// larger than that (a test's, or `RAYON_NUM_THREADS` set high) would have its helpers spin
/// on the owner's core, and no more than `MAX_HELPERS`.
pub(crate) fn helpers_for(threads: usize) -> usize {
    threads.min(cores()).saturating_sub(1).min(MAX_HELPERS)
}

/// The cores this process may run on, looked up once: `available_parallelism` reads the
/// cgroup's quota files each call, 55 us here (measured), and a replay asks at every batch
/// of readings (`app::session`), every 2 ms: 2.7 % of its time.
pub fn cores() -> usize {
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, usize::from))
}

/// A helper's loop: run whatever work the pool has, and spin while it has none.
fn keep_looking(owner: usize, stop: &AtomicBool) {
    // The owner itself can pick a helper's job up (waiting on a split of its own, it runs
    // its queued jobs): it must not spin on its own stop flag.
    if rayon::current_thread_index() == Some(owner) {
        return;
    }
    let mut idle = 0u32;
    while !stop.load(Ordering::Acquire) {
        if rayon::yield_now() == Some(rayon::Yield::Executed) {
            idle = 0;
            continue;
        }
        idle += 1;
        if idle.is_multiple_of(YIELD_EVERY) {
            // Let a thread waiting for this core run (other work of the process, a test
            // beside this one): the owner runs a split's half itself if none takes it.
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Idle looks between a helper's offers of its core to the scheduler: a look for work takes
/// about 60 ns here (measured), so it offers its core about every 15 us, shorter than the
/// serial part of a 1e5 reading, and a split waits on it rarely (with nothing else to run,
/// the offer returns at once).
const YIELD_EVERY: u32 = 256;

/// Stops the helpers and restores the owner's count when `work` is done.
struct Ending<'a> {
    stop: &'a AtomicBool,
    before: usize,
}

impl Drop for Ending<'_> {
    fn drop(&mut self) {
        HELPERS_AWAKE.set(self.before);
        self.stop.store(true, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool")
    }

    #[test]
    fn work_on_a_pool_of_two_has_one_helper_awake_and_none_after() {
        let pool = pool(2);
        pool.install(|| {
            assert_eq!(helpers_awake(), 0);
            let inside = with_helpers_awake(|| {
                // The helper runs what the work hands over.
                let (a, b) = rayon::join(|| 1, || 2);
                (helpers_awake(), a + b)
            });
            assert_eq!(inside, (cores().min(2) - 1, 3));
            assert_eq!(helpers_awake(), 0);
        });
    }

    #[test]
    fn outside_a_pool_or_in_a_pool_of_one_the_work_just_runs() {
        assert_eq!(with_helpers_awake(helpers_awake), 0);
        assert_eq!(pool(1).install(|| with_helpers_awake(helpers_awake)), 0);
    }

    #[test]
    fn a_pool_larger_than_the_machine_keeps_no_more_helpers_than_it_has_other_cores() {
        let awake = pool(cores() + 2).install(|| with_helpers_awake(helpers_awake));
        assert_eq!(awake, (cores() - 1).min(MAX_HELPERS));
        // However many cores: at most `MAX_HELPERS` spin.
        assert!(helpers_for(1_000) <= MAX_HELPERS);
        assert_eq!(helpers_for(1), 0);
    }

    #[test]
    fn work_that_panics_still_releases_its_helpers() {
        let pool = pool(3);
        let caught = pool.install(|| {
            std::panic::catch_unwind(|| with_helpers_awake(|| panic!("the work failed")))
        });
        assert!(caught.is_err());
        // The helpers stopped: the pool runs new work on all its threads.
        let threads: std::collections::BTreeSet<_> = pool
            .broadcast(|_| rayon::current_thread_index())
            .into_iter()
            .collect();
        assert_eq!(threads.len(), 3);
        assert_eq!(pool.install(helpers_awake), 0);
    }
}
