//! Driving the engine over a recorded survey, one reading at a time.
//!
//! `Localizer::solve` runs it to the end; the console steps it at the replay speed. Time
//! step t of an iteration reads pass `t mod passes`; a reading is evidence the first time it
//! is read and re-filtered after that.

use super::Localizer;
use crate::readings::Reading;

/// What one call to `advance` did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// One reading assimilated.
    Assimilated,
    /// A time step ended without an estimate.
    StepEnded,
    /// An estimate ran; `more`: another iteration follows.
    Estimated { more: bool },
    /// Nothing left to do.
    Finished,
}

#[derive(Debug, Clone)]
pub struct Replay {
    passes: Vec<Vec<Reading>>,
    /// Readings of each pass already taken as evidence.
    observed: Vec<usize>,
    /// Time step within the iteration, and the next reading of its pass.
    step: usize,
    next: usize,
    finished: bool,
}

impl Replay {
    pub fn new(passes: Vec<Vec<Reading>>) -> Replay {
        let observed = vec![0; passes.len()];
        let finished = passes.iter().all(Vec::is_empty);
        Replay {
            passes,
            observed,
            step: 0,
            next: 0,
            finished,
        }
    }

    pub fn is_finished(&self) -> bool {
        self.finished
    }

    fn pass(&self) -> usize {
        self.step % self.passes.len()
    }

    /// The reading `advance` will assimilate next, if the next call assimilates one.
    pub fn upcoming(&self) -> Option<&Reading> {
        if self.finished {
            return None;
        }
        self.passes[self.pass()].get(self.next)
    }

    /// Whether the upcoming reading is read for the first time (evidence, not a re-filter).
    pub fn upcoming_is_new(&self) -> bool {
        !self.finished && self.next >= self.observed[self.pass()]
    }

    /// End the current time step now (the operator's `n`): its remaining readings are skipped.
    pub fn end_step_now(&mut self) {
        if !self.finished {
            self.next = self.passes[self.pass()].len();
        }
    }

    /// Do the next piece of work: one reading, or the end of a time step (with the estimate
    /// and the outer-loop decision when one is due).
    pub fn advance(&mut self, engine: &mut Localizer) -> Progress {
        if self.finished {
            return Progress::Finished;
        }
        let k = self.pass();
        if let Some(r) = self.passes[k].get(self.next) {
            if self.next < self.observed[k] {
                engine.refilter(r);
            } else {
                engine.observe(r);
                self.observed[k] = self.next + 1;
            }
            self.next += 1;
            return Progress::Assimilated;
        }
        let first_read = self.step < self.passes.len() && engine.stats().iteration == 1;
        engine.end_time_step(first_read);
        self.step += 1;
        self.next = 0;
        if !engine.estimate_due() {
            return Progress::StepEnded;
        }
        engine.estimate();
        let more = engine.needs_another_iteration();
        if more {
            engine.next_iteration();
            self.step = 0;
        } else {
            self.finished = true;
        }
        Progress::Estimated { more }
    }
}
