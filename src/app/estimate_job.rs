//! One estimate on its own thread, over a snapshot of the engine, so that a live ingest
//! keeps assimilating readings meanwhile (`engine::deferred` says how results come back).

use std::thread::JoinHandle;

use crate::engine::Localizer;

pub enum EstimateJob {
    Running(JoinHandle<Localizer>),
    /// The thread could not be started: the estimate ran in place.
    Done(Box<Localizer>),
}

impl EstimateJob {
    /// Start `estimate` on a snapshot of `engine`.
    pub fn start(engine: &Localizer) -> EstimateJob {
        let mut snapshot = engine.snapshot_for_estimate();
        let spawned = std::thread::Builder::new()
            .name("radloc-estimate".into())
            .spawn(move || {
                snapshot.estimate();
                snapshot
            });
        match spawned {
            Ok(handle) => EstimateJob::Running(handle),
            Err(_) => {
                let mut snapshot = engine.snapshot_for_estimate();
                snapshot.estimate();
                EstimateJob::Done(Box::new(snapshot))
            }
        }
    }

    pub fn is_finished(&self) -> bool {
        match self {
            EstimateJob::Running(handle) => handle.is_finished(),
            EstimateJob::Done(_) => true,
        }
    }

    /// The snapshot with its estimate, waiting for it if it is still running. A panic in the
    /// estimate is a bug: it is carried on here, where the caller's own handling sees it.
    pub fn wait(self) -> Localizer {
        match self {
            EstimateJob::Running(handle) => match handle.join() {
                Ok(done) => done,
                Err(panic) => std::panic::resume_unwind(panic),
            },
            EstimateJob::Done(done) => *done,
        }
    }
}
