//! Readings pooled by position: the "distinct positions" that `c_k` and the refit work on.
//!
//! With several passes, the k nearest readings of a candidate are the same spot read k times
//! (DESIGN.md); `c_k` therefore takes the k nearest distinct sites. Counts at one site add up
//! to one Poisson observation, which makes the refit cost independent of the pass count.

use std::collections::BTreeMap;

use crate::model::physics::sources_rate;
use crate::model::{Detector, Source};
use crate::readings::Reading;

/// Readings at one position (to the millimetre) with one efficiency.
#[derive(Debug, Clone, PartialEq)]
pub struct Site {
    pub position: [f64; 3],
    pub efficiency: f64,
    /// Sum of counts and of dwell times over the site's readings.
    pub counts: f64,
    pub dwell_s: f64,
    /// Each reading's (counts, dwell) for per-reading scores.
    pub readings: Vec<(f64, f64)>,
}

impl Site {
    /// Expected counts over the whole site for a set of sources (plus background).
    pub fn expected(&self, detector: Detector, sources: &[Source]) -> f64 {
        self.dwell_s
            * (detector.background_cps + sources_rate(self.efficiency, sources, self.position))
    }
}

/// Pool readings into sites, in order of first appearance.
pub fn pool(readings: &[&Reading], detector: Detector) -> Vec<Site> {
    pool_onto(Vec::new(), readings, detector)
}

/// Pool readings onto sites already pooled (the evidence folded earlier): a reading at a
/// site's position joins it.
pub fn pool_onto(mut sites: Vec<Site>, readings: &[&Reading], detector: Detector) -> Vec<Site> {
    let mm = |v: f64| (v * 1000.0).round() as i64;
    let mut index: BTreeMap<(i64, i64, i64, u64), usize> = sites
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let p = s.position;
            ((mm(p[0]), mm(p[1]), mm(p[2]), s.efficiency.to_bits()), i)
        })
        .collect();
    for r in readings {
        let efficiency = r.efficiency.unwrap_or(detector.efficiency);
        let key = (mm(r.x), mm(r.y), mm(r.z), efficiency.to_bits());
        let i = *index.entry(key).or_insert_with(|| {
            sites.push(Site {
                position: r.position(),
                efficiency,
                counts: 0.0,
                dwell_s: 0.0,
                readings: Vec::new(),
            });
            sites.len() - 1
        });
        let site = &mut sites[i];
        site.counts += r.counts as f64;
        site.dwell_s += r.dwell_s;
        site.readings.push((r.counts as f64, r.dwell_s));
    }
    sites
}

/// Indices of the `k` sites nearest to a source (3-D distance to the detector), nearest first;
/// ties go to the lower index.
///
/// One pass keeping the best `k` in order, without allocating per site: paper labelling asks
/// this once per cluster (and again for a cluster's detectability), for a hundred clusters,
/// and sorting a list of every site each time was a tenth of the estimate.
pub fn nearest(sites: &[Site], source: &Source, k: usize) -> Vec<usize> {
    let k = k.min(sites.len());
    if k == 0 {
        return Vec::new();
    }
    let (x, y, z) = (source.x(), source.y(), source.z());
    let before = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
    for (i, s) in sites.iter().enumerate() {
        let p = s.position;
        let entry = (
            (p[0] - x).powi(2) + (p[1] - y).powi(2) + (p[2] - z).powi(2),
            i,
        );
        if best.len() == k && before(&entry, &best[k - 1]).is_ge() {
            continue;
        }
        let at = best.partition_point(|b| before(b, &entry).is_lt());
        best.insert(at, entry);
        best.truncate(k);
    }
    best.into_iter().map(|(_, i)| i).collect()
}

/// Test fixture: readings of a 10 x 10 grid (2 m spacing, 1 s dwell) at `height_m` over
/// `truth`, `passes` times; counts exact (rounded) when `seed` is `None`, else Poisson.
#[cfg(test)]
pub fn grid_readings(
    truth: &[Source],
    detector: Detector,
    passes: usize,
    seed: Option<u64>,
    height_m: f64,
) -> Vec<Reading> {
    use crate::model::physics::expected_rate;
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed.unwrap_or(0));
    let mut rs = Vec::new();
    for _ in 0..passes {
        for gx in 0..10 {
            for gy in 0..10 {
                let p = [1.0 + 2.0 * gx as f64, 1.0 + 2.0 * gy as f64, height_m];
                let mean = expected_rate(detector, truth, p);
                let counts = if seed.is_some() {
                    crate::sim::poisson_count(mean, &mut rng)
                } else {
                    mean.round() as u64
                };
                rs.push(Reading {
                    t: 0.0,
                    x: p[0],
                    y: p[1],
                    z: height_m,
                    counts,
                    dwell_s: 1.0,
                    pass: None,
                    sensor: None,
                    efficiency: None,
                    line: 0,
                });
            }
        }
    }
    rs
}

/// Test fixture: `grid_readings` at 1 m, pooled into sites.
#[cfg(test)]
pub fn grid_survey(
    truth: &[Source],
    detector: Detector,
    passes: usize,
    seed: Option<u64>,
) -> Vec<Site> {
    let rs = grid_readings(truth, detector, passes, seed, 1.0);
    pool(&rs.iter().collect::<Vec<_>>(), detector)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(x: f64, counts: u64) -> Reading {
        Reading {
            t: 0.0,
            x,
            y: 0.0,
            z: 1.0,
            counts,
            dwell_s: 1.0,
            pass: None,
            sensor: None,
            efficiency: None,
            line: 0,
        }
    }

    #[test]
    fn repeated_positions_pool_into_one_site() {
        let rs = [reading(0.0, 3), reading(1.0, 4), reading(0.0, 5)];
        let refs: Vec<&Reading> = rs.iter().collect();
        let sites = pool(
            &refs,
            Detector {
                efficiency: 1e-3,
                background_cps: 1.0,
            },
        );
        assert_eq!(sites.len(), 2);
        assert_eq!(
            (sites[0].counts, sites[0].dwell_s, sites[0].readings.len()),
            (8.0, 2.0, 2)
        );
    }

    #[test]
    fn nearest_sites_are_distinct_positions_in_distance_order() {
        let rs: Vec<Reading> = [5.0, 0.0, 3.0, 0.0, 1.0, 0.0]
            .iter()
            .map(|&x| reading(x, 1))
            .collect();
        let refs: Vec<&Reading> = rs.iter().collect();
        let sites = pool(
            &refs,
            Detector {
                efficiency: 1e-3,
                background_cps: 1.0,
            },
        );
        let near = nearest(&sites, &Source::ground(0.2, 0.0, 1.0), 3);
        let xs: Vec<f64> = near.iter().map(|&i| sites[i].position[0]).collect();
        assert_eq!(xs, vec![0.0, 1.0, 3.0]);
    }

    #[test]
    fn nearest_sites_are_the_first_k_of_a_full_sort_ties_to_the_lower_index() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        // Positions on a coarse grid, so that many distances tie.
        let rs: Vec<Reading> = (0..300)
            .map(|_| {
                let mut r = reading(rng.random_range(0..8) as f64, 1);
                r.y = rng.random_range(0..8) as f64;
                r
            })
            .collect();
        let refs: Vec<&Reading> = rs.iter().collect();
        let detector = Detector {
            efficiency: 1e-3,
            background_cps: 1.0,
        };
        let mut sites = pool(&refs, detector);
        // Duplicated positions as separate sites: exact ties.
        sites.extend(sites.clone());
        let source = Source::ground(3.0, 4.0, 1.0);
        let mut all: Vec<(f64, usize)> = sites
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let d2 = (s.position[0] - 3.0).powi(2)
                    + (s.position[1] - 4.0).powi(2)
                    + (s.position[2] - source.z()).powi(2);
                (d2, i)
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for k in [0, 1, 3, 7, 40, sites.len(), sites.len() + 5] {
            let want: Vec<usize> = all.iter().take(k).map(|&(_, i)| i).collect();
            assert_eq!(nearest(&sites, &source, k), want, "k = {k}");
        }
    }
}
