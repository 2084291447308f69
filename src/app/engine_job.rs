//! Work on a copy of the engine, on its own thread, so that a live ingest keeps taking
//! input meanwhile: an estimate over a snapshot (`engine::deferred` says how its results
//! come back), or the outer loop's re-filter of all history over a whole copy.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::engine::Localizer;

/// Run `work` with one core fewer than rayon's pool has (at least one): the ingest keeps
/// one busy. On the whole pool, the estimate's parallel parts (mean shift, the refit's
/// backward elimination) were time-sliced with the ingest, three threads on two cores, and
/// waited for their slowest part: on issue 14's survey at 1e5 particles streamed at full
/// speed, the first estimate took 61 ms beside the ingest against 31 ms alone, longer than
/// the next pass, so the ingest waited at the next boundary. Results do not depend on the
/// thread count. A pool per estimate, not one kept: a second estimate `install`ed into a
/// shared pool queues behind the first, and the committed one must not wait for a
/// provisional one.
fn beside_the_ingest(work: impl FnOnce() + Send) {
    let threads = rayon::current_num_threads().saturating_sub(1).max(1);
    match rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("radloc-estimate-{i}"))
        .build()
    {
        Ok(pool) => pool.install(work),
        Err(_) => work(),
    }
}

pub struct EngineJob {
    run: Run,
    started: Instant,
}

enum Run {
    Going(JoinHandle<Localizer>),
    /// The thread could not be started: the work ran in place.
    Done(Box<Localizer>),
}

impl EngineJob {
    /// `estimate` on a snapshot of `engine` (the sample clustering takes, no filter), on
    /// the cores the ingest leaves it (`beside_the_ingest`).
    pub fn estimate(engine: &Localizer) -> EngineJob {
        Self::start(
            "radloc-estimate",
            engine,
            Localizer::snapshot_for_estimate,
            |e| {
                beside_the_ingest(|| {
                    e.estimate();
                });
            },
        )
    }

    /// The outer loop's next iteration on a copy of `engine`: fresh particles, then every
    /// reading so far re-filtered with the resolved sources in the likelihood.
    pub fn next_iteration(engine: &Localizer) -> EngineJob {
        Self::start("radloc-refilter", engine, Localizer::clone, |e| {
            e.next_iteration();
            e.refilter_history();
        })
    }

    /// The operator's re-filter on a copy of `engine`: fresh particles, every reading so far
    /// with the current parameters, then an estimate.
    pub fn refilter(engine: &Localizer) -> EngineJob {
        Self::start("radloc-refilter", engine, Localizer::clone, |e| {
            e.refilter_history();
            e.estimate();
        })
    }

    /// `work` on `copy(engine)` on a thread named `name`.
    fn start(
        name: &str,
        engine: &Localizer,
        copy: fn(&Localizer) -> Localizer,
        work: fn(&mut Localizer),
    ) -> EngineJob {
        let started = Instant::now();
        let mut copied = copy(engine);
        let spawned = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                work(&mut copied);
                copied
            });
        let run = match spawned {
            Ok(handle) => Run::Going(handle),
            Err(_) => {
                let mut copied = copy(engine);
                work(&mut copied);
                Run::Done(Box::new(copied))
            }
        };
        EngineJob { run, started }
    }

    pub fn is_finished(&self) -> bool {
        match &self.run {
            Run::Going(handle) => handle.is_finished(),
            Run::Done(_) => true,
        }
    }

    /// How long since it started.
    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }

    /// The engine with the work done, waiting for it if it is still running. A panic in
    /// the work is a bug: it is carried on here, where the caller's own handling sees it.
    pub fn wait(self) -> Localizer {
        match self.run {
            Run::Going(handle) => match handle.join() {
                Ok(done) => done,
                Err(panic) => std::panic::resume_unwind(panic),
            },
            Run::Done(done) => *done,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimate_beside_the_ingest_leaves_it_a_core() {
        let all = rayon::current_num_threads();
        let mut seen = 0;
        beside_the_ingest(|| seen = rayon::current_num_threads());
        assert_eq!(seen, all.saturating_sub(1).max(1));
    }
}
