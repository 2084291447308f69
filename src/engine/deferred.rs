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

//!
//! Adopting a committed estimate screens the evidence for outliers first, over every recent
//! reading, then works out the checksum over all of it: at 20,000 readings of a spot read 50
//! times the screen took 47 ms and the checksum 1.5-2.9 ms, which held a live ingest (issue
//! 14's survey read for 50 passes at 1e5 particles: the longest pause 60 ms). So both can be
//! taken out (`adoption_work`), run on another thread on a copy of the evidence while the
//! input is held, and handed to `adopt_checked_estimate`: the same flags and checksum, so
//! the same results.

use super::evidence::Evidence;
use super::{CandidateFit, ChecksumInputs, ChecksumStats, Localizer, checksum_of};
use crate::estimate::labeling::Candidate;
use crate::estimate::outliers::Screen;
use crate::filter::update::ParticleFilter;

/// What a provisional estimate shows.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Provisional {
    pub candidates: Vec<Candidate>,
    pub fits: Vec<CandidateFit>,
}

/// What adopting an estimate begins with, out of the engine: the outlier screen (unless
/// its flags hold already) over a copy of the evidence, then the checksum under the model
/// the estimate brings.
#[derive(Debug, Clone)]
pub struct AdoptionWork {
    key: (usize, Screen),
    screen: bool,
    evidence: Evidence,
    inputs: ChecksumInputs,
}

/// The result of an `AdoptionWork`, for the evidence and model it was taken for.
#[derive(Debug, Clone)]
pub struct AdoptionChecked {
    key: (usize, Screen),
    inputs: ChecksumInputs,
    checksum: ChecksumStats,
    /// The copy the work was done on, its outlier flags set (the ones adopted): the next
    /// estimate's snapshot takes it.
    evidence: Evidence,
}

impl AdoptionWork {
    pub fn run(mut self) -> AdoptionChecked {
        if self.screen {
            let flags = self.key.1.flags(self.evidence.recent());
            self.evidence.set_outliers(flags);
        }
        AdoptionChecked {
            checksum: checksum_of(&self.evidence, &self.inputs),
            key: self.key,
            inputs: self.inputs,
            evidence: self.evidence,
        }
    }
}

impl Localizer {
    /// What `adopt_estimate(done)` would work out over the evidence now, to run elsewhere.
    /// Copying the evidence costs a fiftieth of screening it (0.10 against 47 ms at 20,000
    /// readings).
    pub fn adoption_work(&self, done: &Localizer) -> AdoptionWork {
        let key = (self.evidence.len(), self.outlier_screen());
        AdoptionWork {
            key,
            screen: self.screened != Some(key),
            evidence: self.evidence.clone(),
            inputs: self.checksum_inputs_after(done),
        }
    }

    /// `adopt_estimate`, with the outlier flags and checksum of `checked` where they are
    /// this evidence's and this model's (nothing read, and nothing changed, since it was
    /// taken); otherwise they are worked out here. Returns the evidence copy the work was
    /// done on when it is this engine's evidence as adopted, for the next snapshot.
    pub fn adopt_checked_estimate(
        &mut self,
        done: Localizer,
        checked: AdoptionChecked,
    ) -> Option<Evidence> {
        let now = (self.evidence.len(), self.outlier_screen());
        let flags = checked.evidence.outlier_flags();
        let holds = checked.key == now && flags.len() == self.evidence.recent().len();
        if holds {
            self.set_screened(checked.key, flags.to_vec());
        } else {
            self.screen_outliers();
        }
        self.take_estimate(done);
        if holds && checked.inputs == self.checksum_inputs() {
            self.set_checksum(checked.checksum);
        } else {
            self.update_checksum();
        }
        holds.then_some(checked.evidence)
    }

    /// A copy of this engine to run `estimate` on beside the ingest. Clustering takes at
    /// most a systematic sample of the particles (`points_to_cluster`), so the copy holds
    /// only that sample and an empty filter: a whole copy at 1e6 particles held the ingest
    /// 21 ms (measured). The estimate on it gives what it would give here.
    pub fn snapshot_for_estimate(&self) -> Localizer {
        self.snapshot_for_estimate_from(self.evidence.clone())
    }

    /// `snapshot_for_estimate` holding `evidence`, a copy of this engine's (as
    /// `adopt_checked_estimate` hands one back).
    pub fn snapshot_for_estimate_from(&self, evidence: Evidence) -> Localizer {
        debug_assert_eq!(evidence.len(), self.evidence.len());
        let (points, scale) = self.points_to_cluster();
        Localizer {
            config: self.config.clone(),
            params: self.params.clone(),
            rng: self.rng.clone(),
            filter: ParticleFilter::empty(self.config.geometry, self.filter.bounds().clone()),
            evidence,
            passes: self.passes,
            resolved: self.resolved.clone(),
            resolved_records: self.resolved_records.clone(),
            candidates: self.candidates.clone(),
            stats: self.stats.clone(),
            stale_filter: self.stale_filter.clone(),
            next_id: self.next_id,
            fits: self.fits.clone(),
            provisional: None,
            cluster_points: Some((points.into_owned(), scale)),
            screened: self.screened,
            second_opinion: None,
        }
    }

    /// Take the result of `estimate` run on a snapshot of this engine as if it had run here:
    /// candidates, resolved sources, source numbers, the fitted background. The outlier
    /// screen and the checksum are redone on the evidence as it is now, which holds the
    /// readings taken since the snapshot; the screen with the background the estimate
    /// began with, as `estimate` screens before it fits (with the fitted one, the test's
    /// scene with positions off flagged 63 readings where the estimate in place flagged 61).
    pub fn adopt_estimate(&mut self, done: Localizer) {
        self.screen_outliers();
        self.take_estimate(done);
        self.update_checksum();
    }

    /// What `adopt_estimate` takes of the estimate, between the screen and the checksum.
    fn take_estimate(&mut self, done: Localizer) {
        self.candidates = done.candidates;
        self.resolved = done.resolved;
        self.resolved_records = done.resolved_records;
        self.next_id = done.next_id;
        self.fits = done.fits;
        self.second_opinion = done.second_opinion;
        self.stats.background_cps = done.stats.background_cps;
        self.stats.background_sd_cps = done.stats.background_sd_cps;
        self.stats.candidates_left_out = done.stats.candidates_left_out;
        self.stats.dropout_share = done.stats.dropout_share;
        self.stats.position_error_m = done.stats.position_error_m;
        self.stats.progressed = done.stats.progressed;
        self.stats.estimates += 1;
        self.provisional = None;
    }

    /// Show the candidates of `estimate` run on a snapshot of this engine, changing nothing
    /// else: until the next committed estimate they are what `candidates` and `fits` give.
    pub fn show_provisional(&mut self, done: &Localizer) {
        self.provisional = Some(Provisional {
            candidates: done.candidates.clone(),
            fits: done.fits.clone(),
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
    fn an_estimate_on_a_snapshot_adopted_is_the_estimate_run_in_place() {
        // 1,000 particles are clustered whole; 30,000 through the systematic sample the
        // snapshot holds instead of the particles.
        for particles in [1_000, 30_000] {
            let (engine, passes) = engine_and_passes(3);
            let mut config = engine.config().clone();
            config.params.particles = particles;
            let mut here = Localizer::new(config);
            observe_all(&mut here, &passes);
            let mut snapshot = here.snapshot_for_estimate();
            assert!(snapshot.particles().is_empty());
            snapshot.estimate();
            let mut direct = here.clone();
            direct.estimate();
            here.adopt_estimate(snapshot);
            assert!(!direct.candidates().is_empty());
            assert_eq!(here.candidates(), direct.candidates(), "{particles}");
            assert_eq!(here.resolved(), direct.resolved());
            assert_eq!(here.resolved_records(), direct.resolved_records());
            assert_eq!(here.fits(), direct.fits());
            assert_eq!(here.stats(), direct.stats());
            assert_eq!(here.next_id, direct.next_id);
        }
        // A channel dropping out and positions off: what the fit made of them carries over.
        let (engine, passes) = engine_and_passes(3);
        let mut k = 0;
        let passes: Vec<Vec<Reading>> = crate::engine::tests::positions_off(passes, 0.2, 7)
            .into_iter()
            .map(|pass| {
                pass.into_iter()
                    .map(|mut r| {
                        k += 1;
                        if k % 6 == 0 {
                            r.counts = 0;
                        }
                        r
                    })
                    .collect()
            })
            .collect();
        let mut here = Localizer::new(engine.config().clone());
        observe_all(&mut here, &passes);
        let mut snapshot = here.snapshot_for_estimate();
        snapshot.estimate();
        let mut direct = here.clone();
        direct.estimate();
        here.adopt_estimate(snapshot);
        let stats = direct.stats();
        assert!(stats.dropout_share.is_some() && stats.position_error_m.is_some());
        assert_eq!(here.stats(), stats);
    }

    /// The screen and checksum taken out at a boundary, run elsewhere and handed back,
    /// give the adoption in place; what is handed back is what the adoption takes (not
    /// worked out again), unless it was taken before a reading it did not see.
    #[test]
    fn an_adoption_checked_beside_is_the_adoption_in_place() {
        let (mut here, mut passes) = engine_and_passes(5);
        // A spike in the last pass, so that the flags carry something.
        let last = passes.len() - 1;
        passes[last][7].counts = 20_000;
        observe_all(&mut here, &passes[..last]);
        here.end_time_step(true);
        let mut snapshot = here.snapshot_for_estimate();
        snapshot.estimate();
        for r in &passes[last] {
            here.observe(r);
        }
        here.end_time_step(true);
        let mut in_place = here.clone();
        in_place.adopt_estimate(snapshot.clone());
        assert_eq!(in_place.stats().outliers, 1, "the spike is screened out");
        assert!(!in_place.resolved().is_empty(), "a model for the checksum");
        let checked = here.adoption_work(&snapshot).run();
        let mut beside = here.clone();
        let copy = beside.adopt_checked_estimate(snapshot.clone(), checked.clone());
        assert_eq!(beside.stats(), in_place.stats());
        assert_eq!(beside.candidates(), in_place.candidates());
        assert_eq!(beside.resolved(), in_place.resolved());
        // The evidence copy handed back makes the snapshot the engine's own would.
        let mut from_copy = beside.snapshot_for_estimate_from(copy.expect("a copy"));
        let mut own = beside.snapshot_for_estimate();
        from_copy.estimate();
        own.estimate();
        assert_eq!(from_copy.stats(), own.stats());
        assert_eq!(from_copy.candidates(), own.candidates());
        // What is handed back is taken: a flag cleared stays cleared, a checksum stays.
        let mut altered = checked.clone();
        let clear = vec![false; altered.evidence.recent().len()];
        altered.evidence.set_outliers(clear);
        altered.checksum.checksum = 12345.0;
        let mut taken = here.clone();
        taken.adopt_checked_estimate(snapshot.clone(), altered.clone());
        assert_eq!(taken.stats().outliers, 0);
        assert_eq!(taken.stats().checksum, 12345.0);
        // Worked out for another model (no source resolved), the checksum is not taken.
        let other = here.adoption_work(&here).run();
        let mut other_model = here.clone();
        other_model.adopt_checked_estimate(snapshot.clone(), other);
        assert_eq!(other_model.stats(), in_place.stats());
        // Taken before a reading it did not see, it is not: the adoption works it out anew.
        let mut later = here.clone();
        later.observe(&passes[last][8]);
        let mut reference = later.clone();
        reference.adopt_estimate(snapshot.clone());
        assert!(later.adopt_checked_estimate(snapshot, altered).is_none());
        assert_eq!(later.stats().outliers, 1);
        assert_eq!(later.stats(), reference.stats());
    }

    #[test]
    fn a_provisional_estimate_is_shown_but_changes_neither_the_filter_nor_the_next_estimate() {
        let (mut shown, passes) = engine_and_passes(4);
        let (first, rest) = passes.split_at(2);
        observe_all(&mut shown, first);
        let mut plain = shown.clone();
        let mut snapshot = shown.snapshot_for_estimate();
        snapshot.estimate();
        // It resolved sources: had they fed back, the rest would differ.
        assert!(!snapshot.resolved().is_empty());
        shown.show_provisional(&snapshot);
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
