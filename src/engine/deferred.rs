//! Estimates run beside a live ingest, on a snapshot of the engine (a clone): readings keep
//! being assimilated while the snapshot clusters, scores and labels, and the result comes
//! back at a point the input fixes, so a recorded input gives the same sources however fast
//! the machine is.
//!
//! The two kinds come back differently:
//! - a committed estimate (due at the end of a time step) is adopted at the next time-step
//!   boundary: its resolved sources enter the likelihood there (eq. 11) and the outer loop
//!   decides there;
//! - a provisional one (every N readings, so candidates show mid-pass) is only shown: its
//!   candidates stand in for the committed ones until the next committed estimate, and
//!   nothing in the filter or in later estimates depends on it or on when it finished.

use super::{CandidateFit, Localizer};
use crate::estimate::labeling::Candidate;

/// What a provisional estimate shows.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Provisional {
    pub candidates: Vec<Candidate>,
    pub fits: Vec<CandidateFit>,
}

impl Localizer {
    /// Take the result of `estimate` run on a snapshot of this engine as if it had run here:
    /// candidates, resolved sources, source numbers, the fitted background. The outlier
    /// screen and the checksum are redone on the evidence as it is now, which holds the
    /// readings taken since the snapshot.
    pub fn adopt_estimate(&mut self, done: Localizer) {
        self.candidates = done.candidates;
        self.resolved = done.resolved;
        self.resolved_records = done.resolved_records;
        self.next_id = done.next_id;
        self.fits = done.fits;
        self.stats.background_cps = done.stats.background_cps;
        self.stats.background_sd_cps = done.stats.background_sd_cps;
        self.stats.candidates_left_out = done.stats.candidates_left_out;
        self.stats.progressed = done.stats.progressed;
        self.stats.estimates += 1;
        self.provisional = None;
        self.screen_outliers();
        self.update_checksum();
    }

    /// Show the candidates of `estimate` run on a snapshot of this engine, changing nothing
    /// else: until the next committed estimate they are what `candidates` and `fits` give.
    pub fn show_provisional(&mut self, done: Localizer) {
        self.provisional = Some(Provisional {
            candidates: done.candidates,
            fits: done.fits,
        });
    }
}

#[cfg(test)]
mod tests {
    use crate::engine::Localizer;
    use crate::engine::tests::engine;
    use crate::estimate::labeling::Method;
    use crate::readings::Reading;

    fn engine_and_passes(seed: u64) -> (Localizer, Vec<Vec<Reading>>) {
        let (engine, passes, _) = engine(2, 4, Method::Refit, seed);
        (engine, passes)
    }

    fn observe_all(engine: &mut Localizer, passes: &[Vec<Reading>]) {
        for (k, pass) in passes.iter().enumerate() {
            for r in pass {
                engine.observe(r);
            }
            if k + 1 < passes.len() {
                engine.end_time_step(true);
            }
        }
    }

    #[test]
    fn an_adopted_estimate_is_the_estimate_run_in_place() {
        let (mut here, passes) = engine_and_passes(3);
        observe_all(&mut here, &passes);
        let mut snapshot = here.clone();
        snapshot.estimate();
        let mut direct = here.clone();
        direct.estimate();
        here.adopt_estimate(snapshot);
        assert!(!direct.candidates().is_empty());
        assert_eq!(here.candidates(), direct.candidates());
        assert_eq!(here.resolved(), direct.resolved());
        assert_eq!(here.resolved_records(), direct.resolved_records());
        assert_eq!(here.fits(), direct.fits());
        assert_eq!(here.stats(), direct.stats());
        assert_eq!(here.next_id, direct.next_id);
    }

    #[test]
    fn a_provisional_estimate_is_shown_but_changes_neither_the_filter_nor_the_next_estimate() {
        let (mut shown, passes) = engine_and_passes(4);
        let (first, rest) = passes.split_at(2);
        observe_all(&mut shown, first);
        let mut plain = shown.clone();
        let mut snapshot = shown.clone();
        snapshot.estimate();
        assert!(!snapshot.candidates().is_empty());
        shown.show_provisional(snapshot.clone());
        assert_eq!(shown.candidates(), snapshot.candidates());
        assert!(shown.resolved().is_empty(), "nothing resolved feeds back");
        // The rest of the survey and the next estimate come out the same bits.
        for engine in [&mut shown, &mut plain] {
            engine.end_time_step(true);
            observe_all(engine, rest);
            engine.estimate();
        }
        assert_eq!(shown.particles(), plain.particles());
        assert_eq!(shown.candidates(), plain.candidates());
        assert_eq!(shown.resolved(), plain.resolved());
    }
}
