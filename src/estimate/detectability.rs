//! What the survey can detect: Currie's detection limit, per candidate and for the survey.
//!
//! A source is reportable when the counts it adds at its nearest readings stand clear of the
//! counting noise there (background and every other source), whatever the strongest source
//! in the scene is. Currie's `L_D = 2.71 + 4.65 sqrt(B)` (counts, for a known mean `B`) is the
//! excess that is detected with 95 % probability at a 5 % false-positive rate.

use super::sites::{Site, nearest};
use crate::model::physics::strength_for_rate;
use crate::model::{Detector, Source};

/// Currie's detection limit `L_D` in counts over a known mean of `mean_counts`.
pub fn currie_detection_limit(mean_counts: f64) -> f64 {
    2.71 + 4.65 * mean_counts.max(0.0).sqrt()
}

/// The test of one candidate against its `k` nearest sites: the counts it predicts there
/// over background, the counts measured there over what background and `others` explain,
/// and Currie's limit for the counts that background and `others` explain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub predicted_excess: f64,
    pub measured_excess: f64,
    pub limit: f64,
}

impl Detection {
    /// Detected: the candidate would stand clear of the noise, and the readings do.
    pub fn detected(&self) -> bool {
        self.predicted_excess >= self.limit && self.measured_excess >= self.limit
    }
}

/// Test `candidate` at its `k` nearest sites, with `others` taken as known.
///
/// Both sides count: a ring ghost in the tail of a strong source predicts counts over the
/// limit, but the strong source already explains what was measured there, so its measured
/// excess is ~0; a weak source beside a strong one shows its own counts over the strong
/// one's tail.
pub fn detection(
    candidate: &Source,
    others: &[Source],
    sites: &[Site],
    detector: Detector,
    k: usize,
) -> Detection {
    let near = nearest(sites, candidate, k.max(1));
    let (mut predicted, mut measured, mut base) = (0.0, 0.0, 0.0);
    for &s in &near {
        let site = &sites[s];
        let with = site.expected(detector, std::slice::from_ref(candidate));
        predicted += with - site.dwell_s * detector.background_cps;
        let explained = site.expected(detector, others);
        measured += site.counts - explained;
        base += explained;
    }
    Detection {
        predicted_excess: predicted,
        measured_excess: measured,
        limit: currie_detection_limit(base),
    }
}

/// `detection(..).detected()`.
pub fn detectable(
    candidate: &Source,
    others: &[Source],
    sites: &[Site],
    detector: Detector,
    k: usize,
) -> bool {
    detection(candidate, others, sites, detector, k).detected()
}

/// The weakest source (uCi) that one reading of `dwell_s` detects from the worst place on
/// the ground between readings `spacing_m` apart (half a cell's diagonal off, `height_m`
/// below), over background alone: the survey's minimum detectable activity, the default
/// `source_thresh`.
pub fn minimum_detectable_uci(
    detector: Detector,
    height_m: f64,
    spacing_m: f64,
    dwell_s: f64,
) -> f64 {
    let r2 = height_m * height_m + 0.5 * spacing_m * spacing_m;
    let limit = currie_detection_limit(detector.background_cps * dwell_s);
    strength_for_rate(detector.efficiency, limit / dwell_s, r2)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DET: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    #[test]
    fn the_detection_limit_is_curries() {
        assert!((currie_detection_limit(0.0) - 2.71).abs() < 1e-12);
        assert!((currie_detection_limit(100.0) - 49.21).abs() < 1e-9);
    }

    #[test]
    fn the_minimum_detectable_activity_follows_the_survey_not_the_sources() {
        // Table I: 2 cps, 1 s, 1 m high, 2 m grid: L_D = 9.29 counts from r^2 = 3 m^2.
        let mda = minimum_detectable_uci(DET, 1.0, 2.0, 1.0);
        assert!((mda - 9.286 * 3.0 / 37.0).abs() < 1e-3, "{mda}");
        // A lower detector sees more; a longer dwell sees more.
        assert!(minimum_detectable_uci(DET, 0.3, 2.0, 1.0) < mda);
        assert!(minimum_detectable_uci(DET, 1.0, 2.0, 10.0) < mda);
    }

    #[test]
    fn a_weak_source_is_detected_beside_background_but_not_under_a_strong_one() {
        let weak = Source::ground(9.0, 9.0, 0.5);
        let sites = crate::estimate::sites::grid_survey(std::slice::from_ref(&weak), DET, 1, None);
        assert!(detectable(&weak, &[], &sites, DET, 3));
        let faint = Source::ground(9.0, 9.0, 0.05);
        assert!(!detectable(&faint, &[], &sites, DET, 3));
        // Beside a 500 uCi source 1 m away, its counting noise hides 0.5 uCi.
        let strong = Source::ground(10.0, 9.0, 500.0);
        let both =
            crate::estimate::sites::grid_survey(&[weak.clone(), strong.clone()], DET, 1, None);
        assert!(!detectable(&weak, &[strong], &both, DET, 3));
    }

    #[test]
    fn a_ghost_in_the_tail_of_a_real_source_is_not_detected_and_a_real_neighbour_is() {
        let strong = Source::ground(9.0, 9.0, 80.0);
        let weak = Source::ground(15.0, 9.0, 10.0);
        let sites =
            crate::estimate::sites::grid_survey(&[strong.clone(), weak.clone()], DET, 4, Some(2));
        // A 5 uCi ghost 3 m from the strong source predicts counts over the limit, but the
        // strong source explains what was measured there.
        let ghost = Source::ground(9.0, 12.0, 5.0);
        let d = detection(&ghost, &[strong.clone(), weak.clone()], &sites, DET, 3);
        assert!(d.predicted_excess > d.limit && !d.detected(), "{d:?}");
        // Without the strong source in the model, the same counts look like a source.
        assert!(detectable(
            &ghost,
            std::slice::from_ref(&weak),
            &sites,
            DET,
            3
        ));
        // The real 10 uCi source 6 m away shows its own counts over the strong one's tail.
        assert!(detectable(&weak, &[strong], &sites, DET, 3));
    }
}
