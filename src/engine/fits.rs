//! How well the model explains the readings around each candidate: what the console's
//! detail view shows, so the operator can judge a candidate from its evidence.

use super::Localizer;
use crate::model::physics::sources_rate;

/// The readings within one fusion range of a candidate, against the model in force (the
/// resolved sources and the background) with and without the candidate itself.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CandidateFit {
    /// The candidate's number (`Candidate::id`).
    pub id: usize,
    pub readings: usize,
    pub observed_counts: f64,
    /// Expected counts from the resolved sources and the background alone.
    pub expected_without: f64,
    /// The same with the candidate added (for a resolved candidate: the model itself).
    pub expected_with: f64,
    /// Largest |observed - expected| / sqrt(expected) with the candidate in the model.
    pub worst_residual: f64,
}

impl Localizer {
    /// One `CandidateFit` per candidate, over the evidence that is not an outlier.
    pub(super) fn candidate_fits(&self) -> Vec<CandidateFit> {
        let det = self.detector();
        let radius = self.params.fusion_range_m;
        // The evidence once, with its positions and the counts the model in force expects
        // there: every candidate scans all of it (a paper-mode estimate keeps a hundred
        // candidates), and walking the evidence and the model again per candidate (outlier
        // flags, folded sites made into readings) was a fifth of the estimate. The positions
        // apart, for the distance test that turns most readings away.
        let (positions, evidence): (Vec<[f64; 3]>, Vec<_>) = self
            .evidence_readings()
            .map(|r| {
                let (p, e) = (r.position(), r.efficiency.unwrap_or(det.efficiency));
                let known = r.dwell_s * (det.background_cps + sources_rate(e, &self.resolved, p));
                (p, (r, e, known))
            })
            .unzip();
        self.candidates
            .iter()
            .map(|c| {
                let mut fit = CandidateFit {
                    id: c.id,
                    ..CandidateFit::default()
                };
                let in_model = self.resolved.contains(&c.source);
                for (&p, (r, e, known)) in positions.iter().zip(&evidence) {
                    let d2: f64 = c
                        .source
                        .position
                        .iter()
                        .zip(&p)
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum();
                    if d2 > radius * radius {
                        continue;
                    }
                    let (e, known) = (*e, *known);
                    // `known` holds the candidate already when it is in the model.
                    let own = r.dwell_s * c.source.rate_at(e, p);
                    let without = if in_model { known - own } else { known };
                    let with = without + own;
                    fit.readings += 1;
                    fit.observed_counts += r.counts as f64;
                    fit.expected_without += without;
                    fit.expected_with += with;
                    let z = (r.counts as f64 - with).abs() / with.max(1e-9).sqrt();
                    fit.worst_residual = fit.worst_residual.max(z);
                }
                fit
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use crate::estimate::labeling::Status;

    #[test]
    fn a_resolved_source_explains_the_counts_around_it_and_without_it_they_are_short() {
        let engine = crate::tui::testing::solved_fig5();
        let resolved: Vec<_> = engine
            .candidates()
            .iter()
            .filter(|c| c.status == Status::Resolved)
            .collect();
        assert_eq!(resolved.len(), 3);
        for c in resolved {
            let f = engine.fits().iter().find(|f| f.id == c.id).expect("a fit");
            assert!(f.readings > 5, "{f:?}");
            let off = |e: f64| (e / f.observed_counts - 1.0).abs();
            assert!(off(f.expected_with) < 0.1, "{f:?}");
            assert!(f.expected_without < 0.5 * f.observed_counts, "{f:?}");
        }
    }
}
