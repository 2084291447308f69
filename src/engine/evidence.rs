//! The readings kept as evidence, in bounded memory: the latest `RECENT_READINGS` as they
//! were read, the older ones folded into sites by position.
//!
//! A stream may run for days; keeping every reading made memory grow without bound
//! (104 bytes a reading and more). Counts at one position add up to one Poisson observation
//! (`estimate::sites`), so folding loses nothing the estimate uses: `c_k`, the refit, the
//! checksum and a re-filter see a folded site as the readings it holds, pooled. What folding
//! costs, and where it is said:
//! - the outlier screen judges the recent readings only (older ones were screened when they
//!   were folded, and those flagged then are left out and counted);
//! - `c_k` averages a site's per-reading scores over its last `SITE_SAMPLE` readings;
//! - a re-filter (`R`) fuses each folded site once, before the recent readings;
//! - when more than `MAX_FOLDED_SITES` distinct positions are folded (a robot that never
//!   returns to one spot), positions are pooled into cells, doubled in size until they fit,
//!   and a warning names the cell size.

use std::borrow::Cow;
use std::collections::HashMap;

use crate::estimate::sites::Site;
use crate::model::Detector;
use crate::readings::Reading;

/// Readings kept as read: about 5 MB, and enough for every survey in the tests and the
/// paper (the largest, 20,000) to be judged reading by reading.
pub const RECENT_READINGS: usize = 50_000;

/// Folded positions kept before neighbouring ones are pooled into coarser cells (~10 MB).
pub const MAX_FOLDED_SITES: usize = 50_000;

/// Per-reading (counts, dwell) a folded site keeps for `c_k`'s per-reading average.
pub const SITE_SAMPLE: usize = 8;

/// Folded positions start pooled to the millimetre, as `estimate::sites::pool` does.
const FIRST_CELL_M: f64 = 0.001;

/// Readings pooled at one position (or cell) and efficiency.
#[derive(Debug, Clone)]
struct Folded {
    site: Site,
    /// Sum of dwell x position, for the dwell-weighted centroid when cells are merged.
    dwell_position: [f64; 3],
    /// The next `site.readings` slot to overwrite once the sample is full.
    next_sample: usize,
}

#[derive(Debug, Clone)]
pub struct Evidence {
    /// The latest readings as read, and whether the last screen flagged each.
    recent: Vec<Reading>,
    outlier: Vec<bool>,
    folded: Vec<Folded>,
    index: HashMap<(i64, i64, i64, u64), usize>,
    cell_m: f64,
    /// Every reading taken, folded or not.
    total: usize,
    /// Readings folded, and those left out then as outliers.
    folded_readings: usize,
    folded_outliers: usize,
    recent_limit: usize,
    site_limit: usize,
}

impl Default for Evidence {
    fn default() -> Self {
        Evidence::with_limits(RECENT_READINGS, MAX_FOLDED_SITES)
    }
}

impl Evidence {
    /// A store with other bounds (tests use small ones).
    pub fn with_limits(recent: usize, sites: usize) -> Evidence {
        Evidence {
            recent: Vec::new(),
            outlier: Vec::new(),
            folded: Vec::new(),
            index: HashMap::new(),
            cell_m: FIRST_CELL_M,
            total: 0,
            folded_readings: 0,
            folded_outliers: 0,
            recent_limit: recent.max(2),
            site_limit: sites.max(1),
        }
    }

    /// Every reading taken.
    pub fn len(&self) -> usize {
        self.total
    }

    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// Take a reading. When the recent window is full, its older half is folded first,
    /// `screen` flagging the outliers to leave out (it sees the whole window).
    pub fn push(
        &mut self,
        r: Reading,
        detector: Detector,
        screen: impl FnOnce(&[Reading]) -> Vec<bool>,
    ) {
        if self.recent.len() >= self.recent_limit {
            self.outlier = screen(&self.recent);
            self.fold_oldest(self.recent_limit / 2, detector);
        }
        self.recent.push(r);
        self.outlier.push(false);
        self.total += 1;
    }

    /// The recent readings as read, in order, outliers too (the outlier screen, a re-filter,
    /// the GeoJSON path).
    pub fn recent(&self) -> &[Reading] {
        &self.recent
    }

    /// The screen's flags on the recent readings, in order.
    pub fn outlier_flags(&self) -> &[bool] {
        &self.outlier
    }

    /// Set the screen's flags on the recent readings.
    pub fn set_outliers(&mut self, flags: Vec<bool>) {
        debug_assert_eq!(flags.len(), self.recent.len());
        self.outlier = flags;
    }

    /// The recent readings flagged, in order.
    pub fn outliers(&self) -> impl Iterator<Item = &Reading> {
        self.recent
            .iter()
            .zip(&self.outlier)
            .filter(|(_, o)| **o)
            .map(|(r, _)| r)
    }

    /// Readings left out as outliers: flagged now, or when they were folded.
    pub fn outlier_count(&self) -> usize {
        self.outlier.iter().filter(|o| **o).count() + self.folded_outliers
    }

    /// The recent readings that are not outliers.
    pub fn kept_recent(&self) -> impl Iterator<Item = &Reading> {
        self.recent
            .iter()
            .zip(&self.outlier)
            .filter(|(_, o)| !**o)
            .map(|(r, _)| r)
    }

    /// The folded sites, pooled.
    pub fn folded_sites(&self) -> impl Iterator<Item = &Site> {
        self.folded.iter().map(|f| &f.site)
    }

    /// Each folded site as one reading of its summed counts over its summed dwell.
    pub fn folded_readings(&self) -> impl Iterator<Item = Reading> + '_ {
        self.folded.iter().map(|f| site_reading(&f.site))
    }

    /// Everything the estimate uses, as readings: the folded sites, then the recent
    /// readings but the outliers.
    pub fn kept(&self) -> impl Iterator<Item = Cow<'_, Reading>> {
        self.folded_readings()
            .map(Cow::Owned)
            .chain(self.kept_recent().map(Cow::Borrowed))
    }

    /// Why the evidence is not every reading as read, when it is not.
    pub fn note(&self) -> Option<String> {
        if self.folded_readings == 0 {
            return None;
        }
        let pooled = if self.cell_m > FIRST_CELL_M {
            format!(
                ", positions pooled into {:.2} m cells (more than {} distinct positions)",
                self.cell_m, self.site_limit
            )
        } else {
            String::new()
        };
        Some(format!(
            "{} older readings are kept folded into {} sites by position to bound memory (the latest {} are kept as read){pooled}; the estimate uses them all, the outlier screen only the latest",
            self.folded_readings,
            self.folded.len(),
            self.recent.len(),
        ))
    }

    fn fold_oldest(&mut self, n: usize, detector: Detector) {
        let n = n.min(self.recent.len());
        let flags: Vec<bool> = self.outlier.drain(..n).collect();
        for (r, flagged) in self.recent.drain(..n).zip(flags) {
            if flagged {
                self.folded_outliers += 1;
                continue;
            }
            self.folded_readings += 1;
            let efficiency = r.efficiency.unwrap_or(detector.efficiency);
            fold_into(
                &mut self.folded,
                &mut self.index,
                self.cell_m,
                &site_of(&r, efficiency),
                r.dwell_s,
            );
        }
        while self.folded.len() > self.site_limit {
            self.coarsen();
        }
    }

    /// Double the cell and pool the folded sites again.
    fn coarsen(&mut self) {
        self.cell_m *= 2.0;
        let old = std::mem::take(&mut self.folded);
        self.index.clear();
        for f in old {
            let dwell = f.site.dwell_s;
            fold_into(
                &mut self.folded,
                &mut self.index,
                self.cell_m,
                &f.site,
                dwell,
            );
        }
    }
}

/// A reading as a one-reading site.
fn site_of(r: &Reading, efficiency: f64) -> Site {
    Site {
        position: r.position(),
        efficiency,
        counts: r.counts as f64,
        dwell_s: r.dwell_s,
        readings: vec![(r.counts as f64, r.dwell_s)],
    }
}

/// Pool `site` (dwell `dwell`) into the cell of its position.
fn fold_into(
    folded: &mut Vec<Folded>,
    index: &mut HashMap<(i64, i64, i64, u64), usize>,
    cell_m: f64,
    site: &Site,
    dwell: f64,
) {
    let cell = |v: f64| (v / cell_m).round() as i64;
    let p = site.position;
    let key = (
        cell(p[0]),
        cell(p[1]),
        cell(p[2]),
        site.efficiency.to_bits(),
    );
    let i = *index.entry(key).or_insert_with(|| {
        folded.push(Folded {
            site: Site {
                readings: Vec::new(),
                counts: 0.0,
                dwell_s: 0.0,
                ..site.clone()
            },
            dwell_position: [0.0; 3],
            next_sample: 0,
        });
        folded.len() - 1
    });
    let f = &mut folded[i];
    f.site.counts += site.counts;
    f.site.dwell_s += site.dwell_s;
    let total_dwell = f.site.dwell_s.max(f64::MIN_POSITIVE);
    for ((sum, centre), v) in f.dwell_position.iter_mut().zip(&mut f.site.position).zip(p) {
        *sum += dwell * v;
        *centre = *sum / total_dwell;
    }
    for &sample in &site.readings {
        if f.site.readings.len() < SITE_SAMPLE {
            f.site.readings.push(sample);
        } else {
            f.site.readings[f.next_sample] = sample;
            f.next_sample = (f.next_sample + 1) % SITE_SAMPLE;
        }
    }
}

/// A site as one reading of its summed counts over its summed dwell.
fn site_reading(site: &Site) -> Reading {
    Reading {
        t: 0.0,
        x: site.position[0],
        y: site.position[1],
        z: site.position[2],
        counts: site.counts.round() as u64,
        dwell_s: site.dwell_s,
        pass: None,
        sensor: None,
        efficiency: Some(site.efficiency),
        line: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sites::grid_readings;
    use crate::model::Source;

    const DET: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    fn no_outliers(rs: &[Reading]) -> Vec<bool> {
        vec![false; rs.len()]
    }

    #[test]
    fn folding_keeps_every_count_and_dwell_and_bounds_what_is_held() {
        let truth = [Source::ground(5.0, 5.0, 40.0)];
        let readings = grid_readings(&truth, DET, 30, Some(1), 1.0);
        let mut e = Evidence::with_limits(400, 1_000);
        for r in &readings {
            e.push(r.clone(), DET, no_outliers);
        }
        assert_eq!(e.len(), 3_000);
        assert!(e.recent.len() <= 400, "{}", e.recent.len());
        // 100 positions, each folded into one site.
        assert_eq!(e.folded.len(), 100);
        assert!(e.folded_sites().all(|s| s.readings.len() <= SITE_SAMPLE));
        let counts: u64 = e.kept().map(|r| r.counts).sum();
        let dwell: f64 = e.kept().map(|r| r.dwell_s).sum();
        assert_eq!(counts, readings.iter().map(|r| r.counts).sum::<u64>());
        assert!((dwell - 3_000.0).abs() < 1e-6);
        assert!(
            e.note()
                .is_some_and(|n| n.contains("folded into 100 sites"))
        );
        assert_eq!(e.cell_m, FIRST_CELL_M);
    }

    #[test]
    fn too_many_positions_are_pooled_into_cells_that_keep_the_dwell_weighted_centre() {
        let mut e = Evidence::with_limits(10, 4);
        // 40 readings on a 0.1 m line: more distinct positions than sites allowed.
        for i in 0..40 {
            let r = Reading {
                t: i as f64,
                x: 0.1 * i as f64,
                y: 0.0,
                z: 1.0,
                counts: 10,
                dwell_s: 1.0,
                pass: None,
                sensor: None,
                efficiency: None,
                line: 0,
            };
            e.push(r, DET, no_outliers);
        }
        assert!(e.folded.len() <= 4);
        assert!(e.cell_m > FIRST_CELL_M);
        assert!(
            e.note().is_some_and(|n| n.contains("m cells")),
            "{:?}",
            e.note()
        );
        let counts: u64 = e.kept().map(|r| r.counts).sum();
        assert_eq!(counts, 400);
        // The centroid of what was folded is the centroid of the sites, weighted by dwell.
        let (folded_x, folded_dwell) = e.folded_sites().fold((0.0, 0.0), |(x, d), s| {
            (x + s.position[0] * s.dwell_s, d + s.dwell_s)
        });
        let n = e.folded_readings as f64;
        let expected = (0..e.folded_readings).map(|i| 0.1 * i as f64).sum::<f64>() / n;
        assert!((folded_x / folded_dwell - expected).abs() < 1e-9);
    }

    #[test]
    fn readings_flagged_when_folded_are_left_out_and_counted() {
        let mut e = Evidence::with_limits(10, 100);
        for i in 0..11u64 {
            let r = Reading {
                t: i as f64,
                x: i as f64,
                y: 0.0,
                z: 1.0,
                counts: if i == 2 { 50_000 } else { 3 },
                dwell_s: 1.0,
                pass: None,
                sensor: None,
                efficiency: None,
                line: 0,
            };
            e.push(r, DET, |rs| rs.iter().map(|r| r.counts > 1_000).collect());
        }
        assert_eq!(e.outlier_count(), 1);
        assert_eq!(e.kept().map(|r| r.counts).sum::<u64>(), 30);
    }
}
