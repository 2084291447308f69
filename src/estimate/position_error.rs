//! Readings whose positions are off (GPS, odometry), and what that does to the fit.
//!
//! A reading taken at `x + e` but said to be at `x` reads the rate of `x + e`: near a source
//! at 1 m height a 0.1 m error moves the counts by 10 %, over the counting noise of a few
//! hundred counts. Poisson then takes the scatter near each source as signal, and the refit
//! explains it with ghosts around the source (measured on `scripts/position_error_scene.py`'s
//! scenes of three sources with positions off by a normal of 0.1-0.3 m: F1 0.22-0.86
//! against 1.00 with exact positions).
//!
//! What this does: it tells. A site's counts vary by `I + s^2 g` (`g`: the squared gradient
//! of its expected counts over position, summed over its readings, whose errors are
//! independent), `s` the position error's standard deviation per axis. `s^2` is fitted to
//! the residuals of the model just fitted by moments (the excess of each squared residual
//! over `I`, regressed on `g`), and said only when it stands well clear of its standard
//! error under Poisson: 0.06-0.11 m read on ten such scenes at 0.1 m, none on 279
//! field-like scenes with exact positions, the shipped missions or ten Safecast logs.
//!
//! Not done yet: weighing the fit for it. A quasi-likelihood, each site scaled by
//! `I / (I + s^2 g)`, raised F1 on those scenes from a mean 0.60 to 0.80 (0.44-1.00) but
//! no further: `c_k` still rejects a real source once its ghosts merge into it, and the
//! filter's likelihood, the checksum and `c_k` need the same variance.

use super::sites::Site;
use crate::model::physics::sources_rate;
use crate::model::{Detector, Geometry, Source};

/// How many standard errors (under Poisson with exact positions) the fitted variance of
/// the position error must stand above 0 to be said.
const Z_TAKEN: f64 = 5.0;

/// Step of the central differences for the gradient (metres).
const STEP_M: f64 = 1e-3;

/// The squared gradient over position of a site's expected counts from `sources`, each of
/// its readings with its own dwell (`sum dwell^2 |grad rate|^2`).
fn squared_gradient(site: &Site, geometry: Geometry, sources: &[Source]) -> f64 {
    let mut grad2 = 0.0;
    for d in 0..geometry.position_dims() {
        let (mut ahead, mut behind) = (site.position, site.position);
        ahead[d] += STEP_M;
        behind[d] -= STEP_M;
        let slope = (sources_rate(site.efficiency, sources, ahead)
            - sources_rate(site.efficiency, sources, behind))
            / (2.0 * STEP_M);
        grad2 += slope * slope;
    }
    let dwell2: f64 = site.readings.iter().map(|&(_, dwell)| dwell * dwell).sum();
    grad2 * dwell2
}

/// The position error's variance per axis that the residuals of `sources` on `sites` call
/// for (m^2), when it stands `Z_TAKEN` standard errors above 0; else `None`.
pub fn fitted_variance(
    sites: &[Site],
    detector: Detector,
    geometry: Geometry,
    sources: &[Source],
) -> Option<f64> {
    let (mut cross, mut gg, mut noise) = (0.0, 0.0, 0.0);
    for site in sites {
        let expected = site.expected(detector, sources);
        let g = squared_gradient(site, geometry, sources);
        let excess = (site.counts - expected).powi(2) - expected;
        cross += excess * g;
        gg += g * g;
        // Var[(m - I)^2] under Poisson: I (1 + 2 I).
        noise += g * g * expected * (1.0 + 2.0 * expected);
    }
    if gg <= 0.0 {
        return None;
    }
    let variance = cross / gg;
    let standard_error = noise.sqrt() / gg;
    (variance > Z_TAKEN * standard_error).then_some(variance)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sites::pool;
    use crate::model::physics::BQ_PER_UCI;
    use crate::readings::Reading;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal, Poisson};

    const DETECTOR: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    #[test]
    fn the_squared_gradient_is_the_point_sources_own() {
        // K A / (d^2 + h^2): |grad| = 2 K A d / (d^2 + h^2)^2, and two readings of 1 s.
        let source = Source::ground(10.0, 10.0, 50.0);
        let r = Reading::new(0.0, [10.6, 10.8, 1.0], 100, 1.0);
        let site = pool(&[&r, &r], DETECTOR)[0].clone();
        let ka = BQ_PER_UCI * DETECTOR.efficiency * 50.0;
        let d2: f64 = 0.6 * 0.6 + 0.8 * 0.8;
        let slope = 2.0 * ka * d2.sqrt() / (d2 + 1.0).powi(2);
        let g = squared_gradient(&site, Geometry::Ground, &[source]);
        assert!((g / (2.0 * slope * slope) - 1.0).abs() < 1e-5, "{g}");
    }

    /// Four passes of a 2 m grid over a 20 m square around `sources`, each reading's counts
    /// from where it was, its position off by a normal of `sd` per axis. (Not
    /// `sites::grid_readings`: its 10 x 10 grid has too few readings where the counts
    /// change fastest to read 0.1 m back within 30 %: 0.055-0.063 m on two seeds.)
    fn survey(sources: &[Source], sd: f64, seed: u64) -> Vec<Site> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let off = Normal::new(0.0, sd.max(1e-12)).expect("a valid sd");
        let mut readings = Vec::new();
        for _ in 0..4 {
            for i in 0..=10 {
                for j in 0..=10 {
                    let at = [2.0 * i as f64, 2.0 * j as f64, 1.0];
                    let mean =
                        DETECTOR.background_cps + sources_rate(DETECTOR.efficiency, sources, at);
                    let counts = Poisson::new(mean).expect("a mean").sample(&mut rng) as u64;
                    let said = if sd > 0.0 {
                        [
                            at[0] + off.sample(&mut rng),
                            at[1] + off.sample(&mut rng),
                            1.0,
                        ]
                    } else {
                        at
                    };
                    readings.push(Reading::new(0.0, said, counts, 1.0));
                }
            }
        }
        let refs: Vec<&Reading> = readings.iter().collect();
        pool(&refs, DETECTOR)
    }

    #[test]
    fn the_position_error_is_read_from_the_scatter_and_none_is_read_from_counting_noise() {
        let sources = [
            Source::ground(7.3, 11.1, 60.0),
            Source::ground(14.2, 5.6, 40.0),
        ];
        // Counting noise alone: the fitted variance stands clear of 0 on no seed (it is
        // above 0 on about half of them).
        for seed in 1..=12 {
            let exact = fitted_variance(
                &survey(&sources, 0.0, seed),
                DETECTOR,
                Geometry::Ground,
                &sources,
            );
            assert_eq!(exact, None, "seed {seed}: counting noise alone");
        }
        for seed in [1, 2, 3] {
            for sd in [0.1, 0.3] {
                let sites = survey(&sources, sd, seed);
                let read = fitted_variance(&sites, DETECTOR, Geometry::Ground, &sources)
                    .map(f64::sqrt)
                    .expect("a position error of 0.1 m or more stands out");
                assert!(
                    (read / sd - 1.0).abs() < 0.3,
                    "seed {seed}: {read} for {sd}"
                );
            }
        }
    }
}
