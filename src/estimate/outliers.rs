//! Readings that no source configuration can explain: a physical consistency screen.
//!
//! For any set of non-negative point sources (a line or a wall is a sum of points too), the
//! excess rate at a detector `j` is bounded below by the excess at a nearby detector `i`:
//! each source at distance `r_i >= r_min` from `i` is at most `d_ij + r_i` from `j`, so its
//! contribution at `j` is at least `r_i^2 / (d_ij + r_i)^2 >= r_min^2 / (d_ij + r_min)^2` of
//! its contribution at `i`. On the ground plane `r_min` is the detector's height. A reading
//! whose counts break that bound against most of its neighbours (a 20,000-count spike among
//! background, a 0 where the same spot read 900 on the last pass) is an outlier whatever the
//! sources are, so it is screened out before `c_k`, the refit and the checksum see it.
//!
//! The test is a one-sided z-test of `Z_BOUND` standard deviations on the counts, with the
//! noise of both readings, and a factor up to `RATE_TOLERANCE` for what the point-source
//! model does not know (shielding, detector anisotropy, position error), growing from 1 for
//! two readings of the same spot to its full value at the edge of the neighbourhood. So a
//! reading is flagged only when the violation is gross.

use super::neighbours::Neighbourhood;
use crate::model::physics::MIN_DISTANCE_SQ;
use crate::model::{Detector, Geometry};
use crate::readings::Reading;

/// Standard deviations by which a pair must break the bound (one-sided).
const Z_BOUND: f64 = 5.0;

/// At the edge of the neighbourhood, a neighbour's excess may fall short of the physical
/// bound by this factor before the pair is called inconsistent.
const RATE_TOLERANCE: f64 = 2.0;

/// Neighbours compared at most per reading (the nearest ones): keeps a detector parked in one
/// spot for hours from making the screen quadratic.
const MAX_NEIGHBOURS: usize = 48;

/// A reading is blamed only when it contradicts at least this many neighbours: one pair
/// that disagrees cannot say which of the two is wrong.
const MIN_NEIGHBOURS: usize = 2;

/// What the test needs of each reading.
struct Counts {
    counts: Vec<f64>,
    dwell: Vec<f64>,
    efficiency: Vec<f64>,
    /// Count rate over background, cps: most readings have none to bound a neighbour by.
    excess_cps: Vec<f64>,
    /// The excess rate a neighbour must predict here for these counts to fall `MIN_SHORTFALL`
    /// short of it, cps.
    short_of_cps: Vec<f64>,
    background_cps: f64,
}

fn counts(readings: &[Reading], detector: Detector) -> Counts {
    Counts {
        counts: readings.iter().map(|r| r.counts as f64).collect(),
        dwell: readings.iter().map(|r| r.dwell_s).collect(),
        efficiency: readings
            .iter()
            .map(|r| r.efficiency.unwrap_or(detector.efficiency))
            .collect(),
        excess_cps: readings
            .iter()
            .map(|r| r.counts as f64 / r.dwell_s - detector.background_cps)
            .collect(),
        short_of_cps: readings
            .iter()
            .map(|r| (r.counts as f64 + MIN_SHORTFALL) / r.dwell_s - detector.background_cps)
            .collect(),
        background_cps: detector.background_cps,
    }
}

/// Closest any source can be to the detector of reading `r`.
fn closest_source_m(r: &Reading, geometry: Geometry) -> f64 {
    let floor = MIN_DISTANCE_SQ.sqrt();
    match geometry {
        Geometry::Ground => r.z.abs().max(floor),
        Geometry::Volume => floor,
    }
}

/// A pair is inconsistent only when `j` falls more than `Z_BOUND` standard deviations, and
/// so more than `Z_BOUND` counts, short of its bound. `can_fall_short` asks whether it can
/// fall even this many: a count less, so that rounding cannot turn away a pair that
/// `breaks_bound` would take.
const MIN_SHORTFALL: f64 = Z_BOUND - 1.0;

/// Whether reading `i`'s counts are too high for neighbour `j` (distance `d`) to be true.
/// Nearly every pair is consistent, so the cheap `can_fall_short` answers first: the chain
/// of divisions and the square root of `breaks_bound` was most of the screen's time.
fn too_high(c: &Counts, i: usize, j: usize, d: f64, r_min: f64, radius: f64) -> bool {
    can_fall_short(c, i, j, d, r_min) && breaks_bound(c, i, j, d, r_min, radius)
}

/// Whether `j` can fall `MIN_SHORTFALL` counts short of the bound from `i` even with the
/// attenuation at its largest (`tolerance` 1): a product, without a division.
fn can_fall_short(c: &Counts, i: usize, j: usize, d: f64, r_min: f64) -> bool {
    let near = d + r_min;
    c.excess_cps[i] > 0.0
        && r_min * r_min * c.efficiency[j] * c.excess_cps[i]
            > c.short_of_cps[j] * near * near * c.efficiency[i]
}

/// The whole test: `j`'s excess must be at least `a` times `i`'s, with `a` the attenuation
/// bound over the tolerance. It predicts `j`'s counts at that bound from `i`'s and asks
/// whether `j` fell more than `Z_BOUND` standard deviations (of both counts) short of it,
/// or, for a 0 at least `MIN_SHORTFALL` short of it, whether Poisson makes that 0 as
/// unlikely (`zero_breaks_bound`).
fn breaks_bound(c: &Counts, i: usize, j: usize, d: f64, r_min: f64, radius: f64) -> bool {
    let excess_i = c.excess_cps[i];
    if excess_i <= 0.0 {
        return false;
    }
    let tolerance = 1.0 + (RATE_TOLERANCE - 1.0) * (d / radius).min(1.0);
    let a = (r_min / (d + r_min)).powi(2) / tolerance * c.efficiency[j] / c.efficiency[i];
    let predicted = c.dwell[j] * (c.background_cps + a * excess_i);
    let spread = a * c.dwell[j] / c.dwell[i];
    let variance = predicted + spread * spread * c.counts[i] + 1.0;
    let shortfall = predicted - c.counts[j];
    shortfall > Z_BOUND * variance.sqrt()
        || (shortfall > MIN_SHORTFALL && zero_breaks_bound(c, i, j, a))
}

/// `-ln` of the one-sided `Z_BOUND` tail, `Phi(-5)` = 2.9e-7: odds below which a 0 breaks
/// the bound as a `Z_BOUND`-sigma shortfall does.
const ZERO_ODDS_BOUND: f64 = 15.065;

/// Whether `j`'s 0 is too unlikely at the bound from `i` (`a` as in `breaks_bound`). The
/// normal test is lenient on a 0: it asks for a shortfall of five spreads, about 40 counts
/// at a mean of 30, where Poisson gives a 0 odds of 1e-13. A stuck channel reads 0 beside a
/// source at means of 15-40, and the zeros left in the fit read the source weaker and made
/// a ghost beside it (`make_scenes.py --seed 6151`, measured). The odds are Poisson's of a
/// 0 at the bound's mean `d_j (b (1 - a) + a m_i / d_i)`, averaged over the mean `m_i` that
/// `i`'s counts leave possible (its posterior from a flat prior, Gamma(counts + 1)):
/// `exp(-d_j b (1 - a)) (1 + a d_j / d_i)^-(counts_i + 1)`. Two readings of one spot: a 0
/// beside 21 counts or more.
fn zero_breaks_bound(c: &Counts, i: usize, j: usize, a: f64) -> bool {
    if c.counts[j] != 0.0 {
        return false;
    }
    let k = a * c.dwell[j] / c.dwell[i];
    let background = c.dwell[j] * c.background_cps * (1.0 - a).max(0.0);
    background + (c.counts[i] + 1.0) * k.ln_1p() > ZERO_ODDS_BOUND
}

/// The screen as the engine's parameters set it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Screen {
    pub enabled: bool,
    pub detector: Detector,
    pub geometry: Geometry,
    pub radius_m: f64,
}

impl Screen {
    /// One flag per reading (none when the screen is off).
    pub fn flags(&self, readings: &[Reading]) -> Vec<bool> {
        if self.enabled {
            screen(readings, self.detector, self.geometry, self.radius_m)
        } else {
            vec![false; readings.len()]
        }
    }
}

/// Flag the readings that no source configuration reconciles with their neighbours within
/// `radius_m`. Returns one flag per reading.
///
/// A pair that breaks the bound says one of the two is wrong, not which. The blame goes to
/// the reading that contradicts the larger share of its neighbours: a spike contradicts all of
/// them, a stuck 0 beside a source contradicts the readings of the same spot and the nearest
/// ones, while each of those contradicts only the bad reading. A reading is flagged when it
/// contradicts at least `MIN_NEIGHBOURS` neighbours and a larger share than every neighbour
/// it contradicts. Flagged readings then leave the neighbour sets and the screen repeats.
pub fn screen(
    readings: &[Reading],
    detector: Detector,
    geometry: Geometry,
    radius_m: f64,
) -> Vec<bool> {
    let n = readings.len();
    let mut flagged = vec![false; n];
    if n <= MIN_NEIGHBOURS || !(radius_m.is_finite() && radius_m > 0.0) {
        return flagged;
    }
    let c = counts(readings, detector);
    let points = readings.iter().map(Reading::position).collect();
    let near_by = Neighbourhood::new(points, radius_m, MAX_NEIGHBOURS);
    let r_min: Vec<f64> = readings
        .iter()
        .map(|r| closest_source_m(r, geometry))
        .collect();
    let mut near = Vec::new();
    // Who each reading contradicts, `against[starts[i]..starts[i + 1]]` (one buffer, not a
    // vector a reading: their allocations were a tenth of the screen), and the share of its
    // live neighbours that is.
    let (mut against, mut starts) = (Vec::new(), Vec::with_capacity(n + 1));
    // Neighbours are looked up again in each round instead of stored: a stored list was
    // 48 pairs a reading (25 MB at 50,000 readings, the largest allocation of a stream),
    // and a second round runs only when the first flagged something.
    for _round in 0..3 {
        against.clear();
        starts.clear();
        let mut share = vec![0.0; n];
        for i in 0..n {
            starts.push(against.len());
            if flagged[i] {
                continue;
            }
            near_by.of(i, &mut near);
            let mut live = 0;
            for &(d, j) in near.iter().filter(|(_, j)| !flagged[*j]) {
                live += 1;
                if too_high(&c, i, j, d, r_min[i], radius_m)
                    || too_high(&c, j, i, d, r_min[j], radius_m)
                {
                    against.push(j);
                }
            }
            if live > 0 {
                share[i] = (against.len() - starts[i]) as f64 / live as f64;
            }
        }
        starts.push(against.len());
        let of = |i: usize| &against[starts[i]..starts[i + 1]];
        let blamed: Vec<usize> = (0..n)
            .filter(|&i| {
                of(i).len() >= MIN_NEIGHBOURS && of(i).iter().all(|&j| share[i] > share[j])
            })
            .collect();
        if blamed.is_empty() {
            break;
        }
        for i in blamed {
            flagged[i] = true;
        }
    }
    flagged
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Source;

    const DET: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    /// A 10 x 10 grid (2 m, 1 m high) read `passes` times with Poisson counts.
    fn survey(truth: &[Source], passes: usize, seed: u64) -> Vec<Reading> {
        survey_at(truth, passes, seed, 1.0)
    }

    fn survey_at(truth: &[Source], passes: usize, seed: u64, height: f64) -> Vec<Reading> {
        crate::estimate::sites::grid_readings(truth, DET, passes, Some(seed), height)
    }

    fn flagged(readings: &[Reading]) -> Vec<usize> {
        screen(readings, DET, Geometry::Ground, 3.0)
            .iter()
            .enumerate()
            .filter(|(_, f)| **f)
            .map(|(i, _)| i)
            .collect()
    }

    #[test]
    fn clean_surveys_over_strong_and_weak_sources_flag_nothing() {
        // A 500 uCi source right under a reading (the steepest a real field gets), a weak
        // one, and the detector at 0.3 m where the field falls off fastest.
        let truth = [
            Source::ground(9.0, 9.0, 500.0),
            Source::ground(15.2, 4.1, 10.0),
        ];
        for seed in 0..5 {
            assert_eq!(flagged(&survey(&truth, 4, seed)), Vec::<usize>::new());
        }
        assert_eq!(flagged(&survey_at(&truth, 2, 9, 0.3)), Vec::<usize>::new());
    }

    #[test]
    fn a_spike_among_background_is_flagged_alone() {
        let truth = [Source::ground(4.0, 4.0, 40.0)];
        let mut rs = survey(&truth, 4, 1);
        rs[177].counts = 20_000;
        assert_eq!(flagged(&rs), vec![177]);
        // Even with one pass, where the spike's only neighbours are the grid around it.
        let mut one = survey(&truth, 1, 2);
        one[77].counts = 20_000;
        assert_eq!(flagged(&one), vec![77]);
    }

    #[test]
    fn zeros_where_hundreds_are_expected_are_flagged_and_background_zeros_are_not() {
        let truth = [Source::ground(9.0, 9.0, 8.0)];
        let mut rs = survey(&truth, 4, 3);
        // Reading 144 is (9, 9): right over the source, ~300 counts on every other pass.
        rs[144].counts = 0;
        // Reading 100 is at (1, 1), ~11 m away, where the mean is 4.3 counts: 0 is a
        // plausible count there. (Beside an 80 uCi source the mean there is 25, and a 0 has
        // odds of 1e-11: `a_zero_where_poisson_cannot_give_one_is_flagged...`.)
        rs[100].counts = 0;
        assert_eq!(flagged(&rs), vec![144]);
    }

    #[test]
    fn a_zero_where_poisson_cannot_give_one_is_flagged_and_one_it_can_is_not() {
        // A stuck channel beside a source: a 0 where the other passes read about 30 (odds
        // of 1e-13 for Poisson), which a five-sigma test on the normal approximation lets
        // through; and a 0 where they read about 6 (odds of 2e-3), which is kept.
        let truth = [Source::ground(9.0, 9.0, 30.0)];
        let spot_near = |mean: f64| {
            let rs = survey_at(&truth, 1, 0, 1.0);
            (0..rs.len())
                .min_by(|&a, &b| {
                    let off = |k: usize| {
                        let e = crate::model::physics::expected_rate(DET, &truth, rs[k].position());
                        (e - mean).abs()
                    };
                    off(a).total_cmp(&off(b))
                })
                .unwrap_or(0)
        };
        let (thirty, six) = (spot_near(30.0), spot_near(6.0));
        for seed in 0..4 {
            let mut rs = survey(&truth, 4, seed);
            rs[thirty].counts = 0;
            rs[100 + six].counts = 0;
            assert_eq!(flagged(&rs), vec![thirty], "seed {seed}");
        }
    }

    #[test]
    fn the_zero_odds_bound_is_the_tail_of_z_bound() {
        // `ZERO_ODDS_BOUND` is written out (no `erfc` in a const): it must follow `Z_BOUND`.
        let tail = 0.5 * statrs::function::erf::erfc(Z_BOUND / std::f64::consts::SQRT_2);
        assert!((ZERO_ODDS_BOUND + tail.ln()).abs() < 1e-3, "{}", -tail.ln());
    }

    #[test]
    fn the_quick_test_never_turns_away_a_pair_the_whole_test_takes() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let (mut taken, mut asked) = (0, 0);
        for _ in 0..200_000 {
            // Two readings of any counts, dwell and efficiency, near the bound and far from it.
            let reading = |rng: &mut rand_chacha::ChaCha8Rng| {
                // Log-uniform, so that small counts (where the bound is only a few counts
                // wide) are as common as large ones.
                let counts = 10f64.powf(rng.random_range(-0.5..4.5)).floor() as u64;
                let dwell = rng.random_range(0.1..5.0);
                let mut r = Reading::new(0.0, [0.0, 0.0, 1.0], counts, dwell);
                r.efficiency = Some(rng.random_range(2e-4..2e-3));
                r
            };
            let pair = [reading(&mut rng), reading(&mut rng)];
            let c = counts(&pair, DET);
            let (d, r_min) = (rng.random_range(0.0..3.0), rng.random_range(0.1..2.0));
            if breaks_bound(&c, 0, 1, d, r_min, 3.0) {
                taken += 1;
                assert!(
                    can_fall_short(&c, 0, 1, d, r_min),
                    "{pair:?} d {d} r_min {r_min}"
                );
            }
            asked += usize::from(can_fall_short(&c, 0, 1, d, r_min));
        }
        // Both answers occur, and the quick one turns most pairs away.
        assert!(
            taken > 1_000 && asked < 150_000,
            "{taken} taken, {asked} asked"
        );
    }

    #[test]
    fn a_lone_pair_that_disagrees_is_not_judged() {
        let mut rs = survey(&[], 1, 4);
        rs.truncate(2);
        rs[0].counts = 50_000;
        assert_eq!(flagged(&rs), Vec::<usize>::new());
    }
}
