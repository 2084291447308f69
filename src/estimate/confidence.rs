//! The k-th order confidence `c_k` of eq. 12.

use super::sites::{Site, nearest};
use crate::model::poisson::pstar_with_model_error;
use crate::model::{Detector, Source};

/// How `c_k` is computed.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfidenceParams {
    pub k: usize,
    /// `w_i` of eq. 12, nearest site first; empty means uniform `1/k`.
    pub weights: Vec<f64>,
    /// Relative model error used to widen `p*` (see `pstar_with_model_error`).
    pub model_error: f64,
}

/// `c_k = sum_i w_i p*(m(S_i) | I(S_i, candidate))` over the k distinct sites nearest to the
/// candidate, where `I` includes the background and the `others` (resolved sources, eq. 11).
/// A site read several times scores the mean `p*` of its readings. With fewer than k sites,
/// the weights of the sites present are renormalised.
pub fn confidence(
    candidate: &Source,
    others: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &ConfidenceParams,
) -> f64 {
    let near = nearest(sites, candidate, params.k);
    confidence_at(candidate, others, sites, &near, detector, params)
}

/// `confidence` at sites already found: `near`, the `params.k` nearest to the candidate,
/// nearest first (labelling finds them once for `local_strength_at` and this).
pub fn confidence_at(
    candidate: &Source,
    others: &[Source],
    sites: &[Site],
    near: &[usize],
    detector: Detector,
    params: &ConfidenceParams,
) -> f64 {
    if near.is_empty() {
        return 0.0;
    }
    let weight = |i: usize| {
        if params.weights.is_empty() {
            1.0
        } else {
            params.weights.get(i).copied().unwrap_or(0.0)
        }
    };
    let mut model = Vec::with_capacity(others.len() + 1);
    model.extend_from_slice(others);
    model.push(candidate.clone());
    let (mut score, mut total_weight) = (0.0, 0.0);
    for (rank, &s) in near.iter().enumerate() {
        let site = &sites[s];
        let rate = site.expected(detector, &model) / site.dwell_s;
        let mean_pstar = site
            .readings
            .iter()
            .map(|&(m, dt)| pstar_with_model_error(m, rate * dt, params.model_error))
            .sum::<f64>()
            / site.readings.len() as f64;
        score += weight(rank) * mean_pstar;
        total_weight += weight(rank);
    }
    if total_weight > 0.0 {
        score / total_weight
    } else {
        0.0
    }
}

/// The Poisson maximum-likelihood strength of `candidate` at `near`, its k nearest distinct
/// sites (`nearest`), its position held and the background and `others` known (Newton's
/// method on the one strength; the log-likelihood is concave in it).
pub fn local_strength_at(
    candidate: &Source,
    others: &[Source],
    sites: &[Site],
    near: &[usize],
    detector: Detector,
) -> f64 {
    let unit = Source {
        strength_uci: 1.0,
        ..candidate.clone()
    };
    // Per site: counts, what others and background explain, counts per uCi of the candidate.
    let terms: Vec<(f64, f64, f64)> = near
        .iter()
        .map(|&i| {
            let site = &sites[i];
            let per_uci = site.expected(detector, std::slice::from_ref(&unit))
                - site.dwell_s * detector.background_cps;
            (site.counts, site.expected(detector, others), per_uci)
        })
        .collect();
    let mut a = candidate.strength_uci.max(1e-6);
    for _ in 0..50 {
        let (mut grad, mut curvature) = (0.0, 0.0);
        for &(m, base, g) in &terms {
            let i = (base + a * g).max(1e-12);
            grad += m * g / i - g;
            curvature += m * g * g / (i * i);
        }
        if curvature <= 0.0 {
            break;
        }
        let next = (a + grad / curvature).max(1e-6);
        let done = (next - a).abs() <= 1e-9 * a;
        a = next;
        if done {
            break;
        }
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    const DET: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    fn survey(truth: &[Source]) -> Vec<Site> {
        crate::estimate::sites::grid_survey(truth, DET, 1, None)
    }

    fn params(model_error: f64) -> ConfidenceParams {
        ConfidenceParams {
            k: 3,
            weights: vec![],
            model_error,
        }
    }

    #[test]
    fn the_true_source_scores_high_and_a_wrong_one_low() {
        let truth = Source::ground(6.3, 7.1, 40.0);
        let sites = survey(std::slice::from_ref(&truth));
        assert!(confidence(&truth, &[], &sites, DET, &params(0.0)) > 0.9);
        let too_strong = Source::ground(6.3, 7.1, 60.0);
        assert!(confidence(&too_strong, &[], &sites, DET, &params(0.0)) < 0.01);
        let misplaced = Source::ground(12.0, 3.0, 40.0);
        assert!(confidence(&misplaced, &[], &sites, DET, &params(0.0)) < 0.01);
    }

    #[test]
    fn resolved_sources_are_part_of_the_expected_intensity() {
        // Two sources 3 m apart: each alone explains its neighbourhood badly, together well.
        let a = Source::ground(5.0, 5.0, 50.0);
        let b = Source::ground(8.0, 5.0, 50.0);
        let sites = survey(&[a.clone(), b.clone()]);
        let alone = confidence(&a, &[], &sites, DET, &params(0.0));
        let with_b = confidence(&a, &[b], &sites, DET, &params(0.0));
        assert!(
            with_b > 0.9 && alone < with_b,
            "alone {alone}, with b {with_b}"
        );
    }

    #[test]
    fn c_k_looks_at_k_distinct_positions_not_k_readings_of_one() {
        // Three passes: every spot is read three times. A candidate one grid step off the
        // truth, with the strength that explains the spot under it, fits that spot and no
        // other. Over the 3 nearest distinct positions it scores low; over the 3 nearest
        // readings (the same spot three times) it would score ~1.
        let truth = Source::ground(9.0, 9.0, 40.0);
        let sites = crate::estimate::sites::grid_survey(std::slice::from_ref(&truth), DET, 3, None);
        let per_reading = 37.0 * 40.0 / 5.0;
        let misplaced = Source::ground(11.0, 9.0, per_reading / 37.0);
        let c = confidence(&misplaced, &[], &sites, DET, &params(0.05));
        assert!(c < 0.5, "c_k {c}");
        assert!(confidence(&truth, &[], &sites, DET, &params(0.05)) > 0.9);
    }

    #[test]
    fn the_local_strength_undoes_a_neighbours_inflation() {
        let a = Source::ground(8.0, 10.0, 54.0);
        let b = Source::ground(11.4, 10.0, 40.0);
        let sites = survey(&[a.clone(), b.clone()]);
        // A cluster mode between the two, inflated as the filter leaves it.
        let inflated = Source::ground(8.0, 10.0, 74.0);
        // Alone, the three nearest sites still hold some of the neighbour's tail.
        let near = nearest(&sites, &inflated, 3);
        let local = local_strength_at(&inflated, &[], &sites, &near, DET);
        assert!(local < 64.0 && local > 54.0, "{local}");
        // With the neighbour known, it comes out at the truth.
        let known = local_strength_at(&inflated, &[b], &sites, &near, DET);
        assert!((known - 54.0).abs() < 0.01 * 54.0, "{known}");
    }

    #[test]
    fn weights_pick_which_neighbours_count() {
        let truth = Source::ground(6.3, 7.1, 40.0);
        let sites = survey(std::slice::from_ref(&truth));
        let wrong = Source::ground(6.3, 7.1, 44.0);
        let nearest_only = ConfidenceParams {
            k: 3,
            weights: vec![1.0, 0.0, 0.0],
            model_error: 0.0,
        };
        let uniform = params(0.0);
        let a = confidence(&wrong, &[], &sites, DET, &nearest_only);
        let b = confidence(&wrong, &[], &sites, DET, &uniform);
        assert!((a - b).abs() > 1e-6);
    }
}
