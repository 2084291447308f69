//! Ground truth -> readings: trajectories, Poisson counts, random scenes.

use rand::{Rng, RngExt};
use rand_distr::{Distribution, Poisson};
use serde::{Deserialize, Serialize};

use crate::model::physics::expected_rate;
use crate::model::{Detector, Source};
use crate::readings::Reading;

/// How the robot covers the area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Pattern {
    /// Boustrophedon rows `spacing` apart, a reading every `spacing` along each row.
    #[default]
    Lawnmower,
    /// As many positions as the lawnmower, uniform at random (new ones each pass).
    Random,
}

/// One survey to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    pub pattern: Pattern,
    pub area_min: [f64; 2],
    pub area_max: [f64; 2],
    pub spacing_m: f64,
    pub passes: usize,
    pub height_m: f64,
    /// Detector heights (z) of a 3-D survey: each pass flies the pattern once at every
    /// height in turn. Empty: `height_m` only.
    pub heights_m: Vec<f64>,
    pub dwell_s: f64,
    pub detector: Detector,
}

/// Lawnmower waypoints: cell centres of a `spacing` grid, rows alternating direction.
pub fn lawnmower(min: [f64; 2], max: [f64; 2], spacing: f64) -> Vec<[f64; 2]> {
    let axis = |lo: f64, hi: f64| -> Vec<f64> {
        let n = (((hi - lo) / spacing).floor() as usize).max(1);
        let margin = (hi - lo - (n - 1) as f64 * spacing) / 2.0;
        (0..n).map(|i| lo + margin + i as f64 * spacing).collect()
    };
    let (xs, ys) = (axis(min[0], max[0]), axis(min[1], max[1]));
    let mut out = Vec::with_capacity(xs.len() * ys.len());
    for (row, &y) in ys.iter().enumerate() {
        let ordered: Box<dyn Iterator<Item = &f64>> = if row % 2 == 0 {
            Box::new(xs.iter())
        } else {
            Box::new(xs.iter().rev())
        };
        out.extend(ordered.map(|&x| [x, y]));
    }
    out
}

/// Draw a Poisson count; a non-positive mean gives 0.
pub fn poisson_count<R: Rng + ?Sized>(mean: f64, rng: &mut R) -> u64 {
    match Poisson::new(mean) {
        Ok(d) => d.sample(rng) as u64,
        Err(_) => 0,
    }
}

/// Simulate the survey over `truth`: one `pass` per time step, fresh Poisson noise each.
pub fn simulate<R: Rng + ?Sized>(survey: &Survey, truth: &[Source], rng: &mut R) -> Vec<Reading> {
    let grid = lawnmower(survey.area_min, survey.area_max, survey.spacing_m);
    let mut out = Vec::with_capacity(grid.len() * survey.passes);
    let mut t = 0.0;
    for pass in 0..survey.passes {
        let points: Vec<[f64; 2]> = match survey.pattern {
            Pattern::Lawnmower => grid.clone(),
            Pattern::Random => (0..grid.len())
                .map(|_| {
                    [
                        rng.random_range(survey.area_min[0]..survey.area_max[0]),
                        rng.random_range(survey.area_min[1]..survey.area_max[1]),
                    ]
                })
                .collect(),
        };
        let heights = if survey.heights_m.is_empty() {
            std::slice::from_ref(&survey.height_m)
        } else {
            &survey.heights_m[..]
        };
        for (&z, p) in heights
            .iter()
            .flat_map(|z| points.iter().map(move |p| (z, p)))
        {
            let pos = [p[0], p[1], z];
            let mean = expected_rate(survey.detector, truth, pos) * survey.dwell_s;
            out.push(Reading {
                t,
                x: p[0],
                y: p[1],
                z,
                counts: poisson_count(mean, rng),
                dwell_s: survey.dwell_s,
                pass: Some(pass as u32),
                sensor: None,
                efficiency: None,
                line: 0,
            });
            t += survey.dwell_s;
        }
    }
    out
}

/// A random scene: `count` ground sources at least `min_separation` apart, `margin` inside
/// the area, strengths uniform in `strength`. `None` if no such scene was found.
pub fn random_scene<R: Rng + ?Sized>(
    count: usize,
    min: [f64; 2],
    max: [f64; 2],
    margin: f64,
    min_separation: f64,
    strength: [f64; 2],
    rng: &mut R,
) -> Option<Vec<Source>> {
    let (lo, hi) = (
        [min[0] + margin, min[1] + margin],
        [max[0] - margin, max[1] - margin],
    );
    if hi[0] <= lo[0] || hi[1] <= lo[1] || strength[1] < strength[0] {
        return None;
    }
    'attempt: for _ in 0..1000 {
        let mut scene: Vec<Source> = Vec::with_capacity(count);
        for _ in 0..count {
            let mut placed = false;
            for _ in 0..1000 {
                let s = Source::ground(
                    rng.random_range(lo[0]..hi[0]),
                    rng.random_range(lo[1]..hi[1]),
                    0.0,
                );
                if scene.iter().all(|o| o.distance(&s) >= min_separation) {
                    scene.push(s);
                    placed = true;
                    break;
                }
            }
            if !placed {
                continue 'attempt;
            }
        }
        for s in &mut scene {
            s.strength_uci = if strength[1] > strength[0] {
                rng.random_range(strength[0]..strength[1])
            } else {
                strength[0]
            };
        }
        return Some(scene);
    }
    None
}

/// Independent, reproducible seeds for the parts of one run (SplitMix64 of seed and stream).
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn lawnmower_covers_a_20_m_square_with_100_readings() {
        let pts = lawnmower([0.0, 0.0], [20.0, 20.0], 2.0);
        assert_eq!(pts.len(), 100);
        assert_eq!(pts[0], [1.0, 1.0]);
        assert_eq!(pts[9], [19.0, 1.0]);
        // The second row runs back.
        assert_eq!(pts[10], [19.0, 3.0]);
        assert_eq!(pts[99], [1.0, 19.0]);
    }

    #[test]
    fn simulated_counts_follow_the_model() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let survey = Survey {
            pattern: Pattern::Lawnmower,
            area_min: [0.0, 0.0],
            area_max: [10.0, 10.0],
            spacing_m: 1.0,
            passes: 3,
            height_m: 1.0,
            heights_m: Vec::new(),
            dwell_s: 2.0,
            detector: Detector {
                efficiency: 1e-3,
                background_cps: 5.0,
            },
        };
        let rs = simulate(&survey, &[], &mut rng);
        assert_eq!(rs.len(), 300);
        assert_eq!(rs[299].pass, Some(2));
        // Background only: mean 10 counts per 2 s dwell.
        let mean = rs.iter().map(|r| r.counts as f64).sum::<f64>() / 300.0;
        assert!((mean - 10.0).abs() < 0.6, "{mean}");
    }

    #[test]
    fn random_scenes_keep_their_separation_and_window() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..50 {
            let s = random_scene(
                4,
                [0.0, 0.0],
                [20.0, 20.0],
                1.0,
                3.0,
                [20.0, 100.0],
                &mut rng,
            )
            .unwrap();
            assert_eq!(s.len(), 4);
            for i in 0..4 {
                assert!((20.0..100.0).contains(&s[i].strength_uci));
                assert!((1.0..=19.0).contains(&s[i].x()));
                for j in 0..i {
                    assert!(s[i].distance(&s[j]) >= 3.0);
                }
            }
        }
        assert!(random_scene(50, [0.0, 0.0], [5.0, 5.0], 0.0, 3.0, [1.0, 2.0], &mut rng).is_none());
    }

    #[test]
    fn derived_seeds_differ_by_stream() {
        assert_ne!(derive_seed(7, 1), derive_seed(7, 2));
        assert_eq!(derive_seed(7, 1), derive_seed(7, 1));
    }
}
