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
        self.candidates
            .iter()
            .map(|c| {
                let mut fit = CandidateFit {
                    id: c.id,
                    ..CandidateFit::default()
                };
                let in_model = self.resolved.contains(&c.source);
                for (r, _) in self
                    .evidence
                    .iter()
                    .zip(&self.outlier)
                    .filter(|(_, o)| !**o)
                {
                    let p = r.position();
                    let d = c
                        .source
                        .position
                        .iter()
                        .zip(p)
                        .take(c.source.position.len());
                    if d.map(|(a, b)| (a - b) * (a - b)).sum::<f64>() > radius * radius {
                        continue;
                    }
                    let e = r.efficiency.unwrap_or(det.efficiency);
                    let known =
                        r.dwell_s * (det.background_cps + sources_rate(e, &self.resolved, p));
                    let own = if in_model {
                        0.0
                    } else {
                        r.dwell_s * c.source.rate_at(e, p)
                    };
                    let with = known + own;
                    fit.readings += 1;
                    fit.observed_counts += r.counts as f64;
                    fit.expected_without += known
                        - if in_model {
                            r.dwell_s * c.source.rate_at(e, p)
                        } else {
                            0.0
                        };
                    fit.expected_with += with;
                    let z = (r.counts as f64 - with).abs() / with.max(1e-9).sqrt();
                    fit.worst_residual = fit.worst_residual.max(z);
                }
                fit
            })
            .collect()
    }
}
