//! Work on a copy of the engine, on its own thread, so that a live ingest keeps taking
//! input meanwhile: an estimate over a snapshot (`engine::deferred` says how its results
//! come back), or the outer loop's re-filter of all history over a whole copy; and the
//! outlier screen and checksum that adopting an estimate begins with (`AdoptionJob`).

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::engine::{AdoptionChecked, Evidence, Localizer};

/// Whether an estimate's result counts or is only shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Urgency {
    /// The committed estimate, adopted at the next time-step boundary: the input after
    /// that boundary is held until it is done.
    Counts,
    /// A provisional estimate, shown until the committed one is adopted (or dropped as
    /// stale): its threads run at the lowest priority (`LOWEST_PRIORITY`).
    ShownOnly,
}

/// The niceness of a shown-only estimate's threads (Linux's lowest). At a stream's full
/// speed a provisional estimate starts every 100 readings and runs for about 40 ms, so one
/// nearly always runs beside the ingest: with the log's writer, three busy threads on two
/// cores, slowing the ingest's work at a time-step boundary (adopting the committed
/// estimate, snapshotting for the next) and the committed estimate, which must be done by
/// the next boundary or the ingest waits for it. A provisional estimate still running when
/// the committed one starts is stale anyway. At the lowest priority it runs on what the
/// others leave. Measured on issue 14's survey at 1e5 particles streamed at full speed with
/// the log: the longest pause over 5 ms in 3 of 20 runs (5.5, 5.8, 15.9 ms), and in 1 of
/// 30 (5.1 ms; the others at most 4.2 ms) with the provisional estimates lowered.
const LOWEST_PRIORITY: i32 = 19;

/// Lower this thread to `LOWEST_PRIORITY`. On Linux a thread's niceness is its own (and
/// `setpriority` of the calling "process" is of the calling thread); elsewhere it would
/// be the whole process's, so nothing is changed there. A refusal changes nothing either:
/// the estimate runs as before, only not below the ingest.
fn lower_this_thread() {
    #[cfg(target_os = "linux")]
    let _ = rustix::process::setpriority_process(None, LOWEST_PRIORITY);
}

/// Run `work` with one core fewer than rayon's pool has (at least one): the ingest keeps
/// one busy. On the whole pool, the estimate's parallel parts (mean shift, the refit's
/// backward elimination) were time-sliced with the ingest, three threads on two cores, and
/// waited for their slowest part: on issue 14's survey at 1e5 particles streamed at full
/// speed, the first estimate took 61 ms beside the ingest against 31 ms alone, longer than
/// the next pass, so the ingest waited at the next boundary. Results do not depend on the
/// thread count. A pool per estimate, not one kept: a second estimate `install`ed into a
/// shared pool queues behind the first, and the committed one must not wait for a
/// provisional one. A shown-only estimate's workers run at the lowest priority.
fn beside_the_ingest(urgency: Urgency, work: impl FnOnce() + Send) {
    let threads = rayon::current_num_threads().saturating_sub(1).max(1);
    let mut builder = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("radloc-estimate-{i}"));
    if urgency == Urgency::ShownOnly {
        builder = builder.start_handler(|_| lower_this_thread());
    }
    match builder.build() {
        Ok(pool) => pool.install(work),
        Err(_) => work(),
    }
}

pub struct EngineJob {
    run: Run<Localizer>,
    started: Instant,
    urgency: Urgency,
}

enum Run<T> {
    Going(JoinHandle<T>),
    /// The thread could not be started: the work ran in place.
    Done(Box<T>),
}

impl<T> Run<T> {
    fn is_finished(&self) -> bool {
        match self {
            Run::Going(handle) => handle.is_finished(),
            Run::Done(_) => true,
        }
    }

    /// The result, waiting for it. A panic in the work is a bug: it is carried on here,
    /// where the caller's own handling sees it.
    fn wait(self) -> T {
        match self {
            Run::Going(handle) => match handle.join() {
                Ok(done) => done,
                Err(panic) => std::panic::resume_unwind(panic),
            },
            Run::Done(done) => *done,
        }
    }
}

impl EngineJob {
    /// `estimate` on a snapshot of `engine` (the sample clustering takes, no filter), on
    /// the cores the ingest leaves it (`beside_the_ingest`), as urgent as its result.
    pub fn estimate(engine: &Localizer, urgency: Urgency) -> EngineJob {
        Self::estimate_on(engine, || engine.snapshot_for_estimate(), urgency)
    }

    /// `estimate`, on a snapshot holding `evidence`, a copy of `engine`'s own (the one its
    /// adoption's work was done on), so that the snapshot need not copy it again.
    pub fn estimate_from(engine: &Localizer, evidence: Evidence, urgency: Urgency) -> EngineJob {
        Self::estimate_on(
            engine,
            || engine.snapshot_for_estimate_from(evidence),
            urgency,
        )
    }

    fn estimate_on(
        engine: &Localizer,
        snapshot: impl FnOnce() -> Localizer,
        urgency: Urgency,
    ) -> EngineJob {
        Self::start(
            "radloc-estimate",
            snapshot,
            || engine.snapshot_for_estimate(),
            urgency,
            move |e| {
                beside_the_ingest(urgency, || {
                    e.estimate();
                });
            },
        )
    }

    /// The outer loop's next iteration on a copy of `engine`: fresh particles, then every
    /// reading so far re-filtered with the resolved sources in the likelihood.
    pub fn next_iteration(engine: &Localizer) -> EngineJob {
        Self::refiltering(engine, |e| {
            e.next_iteration();
            e.refilter_history();
        })
    }

    /// The operator's re-filter on a copy of `engine`: fresh particles, every reading so far
    /// with the current parameters, then an estimate.
    pub fn refilter(engine: &Localizer) -> EngineJob {
        Self::refiltering(engine, |e| {
            e.refilter_history();
            e.estimate();
        })
    }

    /// A re-filter's `work` on a whole copy of `engine`: its result counts.
    fn refiltering(engine: &Localizer, work: fn(&mut Localizer)) -> EngineJob {
        Self::start(
            "radloc-refilter",
            || engine.clone(),
            || engine.clone(),
            Urgency::Counts,
            work,
        )
    }

    /// `work` on the engine `copy` makes, on a thread named `name`, its result as urgent as
    /// `urgency`; should no thread start, on the one `copy_again` makes, here.
    fn start(
        name: &str,
        copy: impl FnOnce() -> Localizer,
        copy_again: impl FnOnce() -> Localizer,
        urgency: Urgency,
        work: impl FnOnce(&mut Localizer) + Clone + Send + 'static,
    ) -> EngineJob {
        let started = Instant::now();
        let mut copied = copy();
        // Kept for the work in place, should the thread not start.
        let in_place = work.clone();
        let spawned = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                work(&mut copied);
                copied
            });
        let run = match spawned {
            Ok(handle) => Run::Going(handle),
            Err(_) => {
                let mut copied = copy_again();
                in_place(&mut copied);
                Run::Done(Box::new(copied))
            }
        };
        EngineJob {
            run,
            started,
            urgency,
        }
    }

    /// Whether its result counts (every re-filter's does) or is only shown.
    pub fn urgency(&self) -> Urgency {
        self.urgency
    }

    pub fn is_finished(&self) -> bool {
        self.run.is_finished()
    }

    /// How long since it started.
    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }

    /// The engine with the work done, waiting for it if it is still running.
    pub fn wait(self) -> Localizer {
        self.run.wait()
    }
}

/// The outlier screen and checksum that adopting the committed estimate `done` begins with
/// (`Localizer::adoption_work`), on their own thread while the input is held.
pub struct AdoptionJob {
    run: Run<AdoptionChecked>,
}

impl AdoptionJob {
    pub fn start(engine: &Localizer, done: &Localizer) -> AdoptionJob {
        let work = engine.adoption_work(done);
        let spawned = std::thread::Builder::new()
            .name("radloc-adoption".into())
            .spawn(move || work.run());
        let run = match spawned {
            Ok(handle) => Run::Going(handle),
            // Taken again (as `EngineJob::start` copies again) and run here.
            Err(_) => Run::Done(Box::new(engine.adoption_work(done).run())),
        };
        AdoptionJob { run }
    }

    pub fn is_finished(&self) -> bool {
        self.run.is_finished()
    }

    /// The result, waiting for it if the work still runs.
    pub fn wait(self) -> AdoptionChecked {
        self.run.wait()
    }
}

#[cfg(test)]
impl<T: Send + 'static> Run<T> {
    /// This work, done only once `gate` says so (or after `at_most`): a test's work still
    /// running when the ingest looks for it.
    fn held_back(self, gate: std::sync::mpsc::Receiver<()>, at_most: Duration) -> Run<T> {
        Run::Going(std::thread::spawn(move || {
            let _ = gate.recv_timeout(at_most);
            self.wait()
        }))
    }
}

#[cfg(test)]
impl EngineJob {
    /// This job, done only once `gate` says so (or after `at_most`): a test's estimate
    /// that is still running when the boundary that adopts it comes.
    pub fn held_back(self, gate: std::sync::mpsc::Receiver<()>, at_most: Duration) -> EngineJob {
        EngineJob {
            run: self.run.held_back(gate, at_most),
            ..self
        }
    }
}

#[cfg(test)]
impl AdoptionJob {
    /// This work, done only once `gate` says so (or after `at_most`): a test's screen
    /// still running when the ingest looks for it.
    pub fn held_back(self, gate: std::sync::mpsc::Receiver<()>, at_most: Duration) -> AdoptionJob {
        AdoptionJob {
            run: self.run.held_back(gate, at_most),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimate_beside_the_ingest_leaves_it_a_core() {
        let all = rayon::current_num_threads();
        for urgency in [Urgency::Counts, Urgency::ShownOnly] {
            let mut seen = 0;
            beside_the_ingest(urgency, || seen = rayon::current_num_threads());
            assert_eq!(seen, all.saturating_sub(1).max(1));
        }
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_shown_only_estimate_runs_at_the_lowest_priority_and_a_counting_one_as_the_ingest() {
        use rustix::process::getpriority_process;
        let ingest = getpriority_process(None).expect("this thread's niceness");
        let on = |urgency| {
            let mut seen = None;
            beside_the_ingest(urgency, || seen = getpriority_process(None).ok());
            seen.expect("the pool thread's niceness")
        };
        assert_eq!(on(Urgency::Counts), ingest);
        assert_eq!(on(Urgency::ShownOnly), LOWEST_PRIORITY);
        // The ingest itself is left as it was.
        assert_eq!(getpriority_process(None).ok(), Some(ingest));
    }
}
