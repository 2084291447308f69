//! Readings whose positions are off (GPS, odometry), and what that does to the fit.
//!
//! A reading taken at `x + e` but said to be at `x` reads the rate of `x + e`: near a source
//! at 1 m height a 0.1 m error moves the counts by 10 %, over the counting noise of a few
//! hundred counts. Poisson then takes the scatter near each source as signal, and the refit
//! explains it with ghosts around the source (measured on `scripts/position_error_scene.py`'s
//! scenes of three sources with positions off by a normal of 0.1-0.3 m: F1 0.22-0.86
//! against 1.00 with exact positions).
//!
//! A site's counts vary by `I + s^2 g` (`g`: the squared gradient of its expected counts
//! over position, summed over its readings, whose errors are independent), `s` the position
//! error's standard deviation per axis. `s^2` is fitted to the residuals of the model just
//! fitted by moments (the excess of each squared residual over `I`, regressed on `g`), and
//! taken only when it stands well clear of its standard error under Poisson: 0.06-0.11 m
//! read on ten such scenes at 0.1 m, none on 279 field-like scenes with exact positions,
//! the shipped missions or ten Safecast logs.
//!
//! Choice: a quasi-likelihood. Each site weighs `w = I / (I + s^2 g)` in the fit: its counts
//! and dwell scaled by `w`, which scales its Poisson log-likelihood by `w` and `p*`'s
//! squared deviation in `c_k` likewise, and leaves the fit code as it is. The filter keeps
//! its Poisson likelihood: on 48 fresh such scenes (seeds 2401-2412 at 0.05-0.3 m) the
//! weighed fit alone took mean F1 from 0.79 to 0.93 with the error read, 0.99 with it
//! stated (the mission's `estimate.position_error_m`).

use super::labeling::{Labeling, Status};
use super::sites::Site;
use crate::model::physics::{self, sources_rate};
use crate::model::{Detector, Geometry, Source};

/// How many standard errors (under Poisson with exact positions) the fitted variance of
/// the position error must stand above 0 to be taken.
const Z_TAKEN: f64 = 5.0;

/// Step of the central differences for the gradient (metres).
const STEP_M: f64 = 1e-3;

/// The squared gradient over the detector's position of the rate from `sources` (cps^2 /
/// m^2), over the axes a position may be off in (`geometry`'s).
pub fn squared_slope(
    efficiency: f64,
    geometry: Geometry,
    sources: &[Source],
    position: [f64; 3],
) -> f64 {
    let mut grad2 = 0.0;
    for d in 0..geometry.position_dims() {
        let (mut ahead, mut behind) = (position, position);
        ahead[d] += STEP_M;
        behind[d] -= STEP_M;
        let slope = (sources_rate(efficiency, sources, ahead)
            - sources_rate(efficiency, sources, behind))
            / (2.0 * STEP_M);
        grad2 += slope * slope;
    }
    grad2
}

/// The squared gradient over position of a site's expected counts from `sources`, each of
/// its readings with its own dwell (`sum dwell^2 |grad rate|^2`).
fn squared_gradient(site: &Site, geometry: Geometry, sources: &[Source]) -> f64 {
    let dwell2: f64 = site.readings.iter().map(|&(_, dwell)| dwell * dwell).sum();
    squared_slope(site.efficiency, geometry, sources, site.position) * dwell2
}

/// The position error's variance per axis that the residuals of `sources` on `sites` call
/// for (m^2), when it stands `Z_TAKEN` standard errors above 0; else `None`. At most
/// `linear_bound`.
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
    (variance > Z_TAKEN * standard_error).then_some(variance.min(linear_bound(sites, sources)))
}

/// The largest variance (m^2) read as a position error: that of half the shortest distance
/// from a site to a source. The variance model takes the counts as linear in the error,
/// which holds only well under that distance; the larger reads measured were the fit's
/// misfit, not position error (1.1-2.2 m read on scenes whose positions were 0.2 m off,
/// the fit a source 0.9 m off and a third its strength: weighed for that, every source was
/// lost). Capped, mean F1 on 12 such scenes at 0.2 m went 0.84 -> 0.97 (seeds 2301-2312).
fn linear_bound(sites: &[Site], sources: &[Source]) -> f64 {
    let nearest2 = sites
        .iter()
        .flat_map(|site| {
            let [x, y, z] = site.position;
            sources
                .iter()
                .map(move |s| physics::distance_sq(x, y, z, s.x(), s.y(), s.z()))
        })
        .fold(f64::INFINITY, f64::min);
    0.25 * nearest2
}

/// `sites` with each one weighed by its share of counting noise in its variance under a
/// position error of `variance` per axis (the module's quasi-likelihood).
pub fn weighed(
    sites: &[Site],
    detector: Detector,
    geometry: Geometry,
    sources: &[Source],
    variance: f64,
) -> Vec<Site> {
    sites
        .iter()
        .map(|site| {
            // The counts as read stand for the expected ones: a source the model lacks
            // still sets how much its readings scatter.
            let expected = site.expected(detector, sources).max(site.counts);
            let spread = variance * squared_gradient(site, geometry, sources);
            // Where nothing is expected nothing scatters; and a site of no dwell would make
            // its rate 0 / 0 in `c_k`.
            let w = if expected > 0.0 {
                expected / (expected + spread)
            } else {
                1.0
            };
            Site {
                counts: site.counts * w,
                dwell_s: site.dwell_s * w,
                readings: site
                    .readings
                    .iter()
                    .map(|&(counts, dwell)| (counts * w, dwell * w))
                    .collect(),
                ..site.clone()
            }
        })
        .collect()
}

/// Fits on sites weighed for the position error, each step weighed by the sources of the
/// fit before it. Mean F1 on 16 position-error scenes (`scripts/position_error_scene.py`,
/// seeds 2101-2108 at 0.1 and 0.2 m): 0.78 before the weighing, 0.83 with only the
/// checksum widened for the error, 0.94 after one step, 0.97 after two or three, 0.96 after
/// five.
const STEPS: usize = 2;

/// `labeling`, made on `as_read`, made again (`relabel`) on the sites weighed for a
/// position error of `variance` per axis (m^2), `STEPS` times. The sites are weighed by the
/// sources the labelling took and the candidates it left open: a source whose readings
/// scatter too much to be resolved is still there.
pub fn relabel_weighed(
    as_read: &[Site],
    detector: Detector,
    geometry: Geometry,
    variance: f64,
    mut labeling: Labeling,
    relabel: impl Fn(&[Site]) -> Labeling,
) -> Labeling {
    for _ in 0..STEPS {
        let spread_by: Vec<Source> = labeling
            .model
            .iter()
            .cloned()
            .chain(
                labeling
                    .candidates
                    .iter()
                    .filter(|c| c.status == Status::Candidate)
                    .map(|c| c.source.clone()),
            )
            .collect();
        labeling = relabel(&weighed(as_read, detector, geometry, &spread_by, variance));
    }
    labeling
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

    #[test]
    fn a_site_is_weighed_by_its_share_of_counting_noise_under_the_position_error() {
        // Beside a source (the gradient test's site, 100 counts where ~1,760 are expected):
        // I / (I + s^2 slope^2), the point source's own slope; far off, about 1.
        let source = Source::ground(10.0, 10.0, 50.0);
        let (near, far) = (
            Reading::new(0.0, [10.6, 10.8, 1.0], 100, 1.0),
            Reading::new(0.0, [60.0, 60.0, 1.0], 2, 1.0),
        );
        let sites = pool(&[&near, &far], DETECTOR);
        let ka = BQ_PER_UCI * DETECTOR.efficiency * 50.0;
        let d2: f64 = 0.6 * 0.6 + 0.8 * 0.8;
        let slope = 2.0 * ka * d2.sqrt() / (d2 + 1.0).powi(2);
        let expected = DETECTOR.background_cps + ka / (d2 + 1.0);
        let variance = 0.2 * 0.2;
        let share = expected / (expected + variance * slope * slope);
        let sources = [source];
        let w = weighed(&sites, DETECTOR, Geometry::Ground, &sources, variance);
        assert!(share < 0.1, "{share}");
        for (weighed_site, site) in w.iter().zip(&sites) {
            assert_eq!(weighed_site.position, site.position);
        }
        assert!((w[0].dwell_s / share - 1.0).abs() < 1e-5, "{:?}", w[0]);
        assert!(
            (w[0].counts / (100.0 * share) - 1.0).abs() < 1e-5,
            "{:?}",
            w[0]
        );
        assert_eq!(w[0].readings, vec![(w[0].counts, w[0].dwell_s)]);
        assert!(
            w[1].dwell_s > 0.999 && w[1].counts > 0.999 * 2.0,
            "{:?}",
            w[1]
        );
        // No error: as read. Nothing expected (no background, no source): as read, not a
        // site of no dwell.
        assert_eq!(
            weighed(&sites, DETECTOR, Geometry::Ground, &sources, 0.0),
            sites
        );
        let dark = Detector {
            background_cps: 0.0,
            ..DETECTOR
        };
        let zero = Reading::new(0.0, [3.0, 3.0, 1.0], 0, 1.0);
        let dark_sites = pool(&[&zero], dark);
        assert_eq!(
            weighed(&dark_sites, dark, Geometry::Ground, &[], variance),
            dark_sites
        );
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

    #[test]
    fn a_model_fitted_in_the_wrong_place_reads_no_more_than_half_its_distance_to_a_reading() {
        // Exact positions, but the model holds one source 0.9 m off at a third of its
        // strength and lacks the other: its misfit reads as an error of metres, which the
        // variance model cannot describe.
        let sources = [
            Source::ground(7.3, 11.1, 60.0),
            Source::ground(14.2, 5.6, 40.0),
        ];
        let misfit = [Source::ground(7.9, 11.8, 20.0)];
        let sites = survey(&sources, 0.0, 1);
        let bound = linear_bound(&sites, &misfit);
        // The grid passes 1 m over the ground, within a metre or so of (7.9, 11.8).
        assert!((0.25..0.6).contains(&bound), "{bound}");
        let read = fitted_variance(&sites, DETECTOR, Geometry::Ground, &misfit).expect("read");
        assert_eq!(read, bound);
    }
}
