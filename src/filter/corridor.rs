//! The corridor a survey can see: for a long, thin track (a road driven across a district)
//! the particles start, and are re-injected, within reach of a reading, not over the whole
//! bounding box. A particle farther than the fusion range from every reading is never
//! weighed, so spreading particles there only thins them where the readings are: on a
//! 30 km coast drive the box held 17 particles per fusion range, the corridor a thousand.

use std::collections::HashSet;

use super::init::PositionPrior;
use crate::readings::Reading;

/// Corridor cells per reach: cells of half the reach, so a cell's centre is within 0.36
/// reach of any point in it.
const CELLS_PER_REACH: f64 = 2.0;

/// Prior points at most: a million-reading track would otherwise hold millions of cells
/// (hundreds of MB as prior points). Past it the cells double until the corridor fits.
pub const MAX_CORRIDOR_CELLS: usize = 200_000;

/// Where particles may be drawn: the centres of the cells within `reach_m` of a reading,
/// equally weighted, spread over their cell; and the area those cells cover.
#[derive(Debug, Clone, PartialEq)]
pub struct Corridor {
    pub prior: PositionPrior,
    pub area_m2: f64,
}

/// The corridor of cells within `reach_m` (horizontally) of any reading; `None` without
/// readings or a usable reach.
pub fn corridor(readings: &[Reading], reach_m: f64) -> Option<Corridor> {
    if readings.is_empty() || !(reach_m.is_finite() && reach_m > 0.0) {
        return None;
    }
    let mut cell = reach_m / CELLS_PER_REACH;
    let cells = loop {
        if let Some(cells) = cells_within(readings, reach_m, cell) {
            break cells;
        }
        cell *= 2.0;
    };
    // Sorted, so the prior (and every draw from it) is the same for a seed.
    let mut keys: Vec<(i64, i64)> = cells.into_iter().collect();
    keys.sort_unstable();
    let points: Vec<Vec<f64>> = keys
        .iter()
        .map(|&(kx, ky)| vec![(kx as f64 + 0.5) * cell, (ky as f64 + 0.5) * cell])
        .collect();
    let area_m2 = points.len() as f64 * cell * cell;
    Some(Corridor {
        prior: PositionPrior {
            weights: vec![1.0; points.len()],
            points,
            // A Gaussian of half a cell's width fills the cell and blurs its edge.
            spread_m: 0.5 * cell,
            area_m2: Some(area_m2),
        },
        area_m2,
    })
}

/// The cells of side `cell` whose centre is within `reach_m` of a reading (and each
/// reading's own cell); `None` past `MAX_CORRIDOR_CELLS`.
fn cells_within(readings: &[Reading], reach_m: f64, cell: f64) -> Option<HashSet<(i64, i64)>> {
    let span = (reach_m / cell).ceil() as i64 + 1;
    // A cell wider than the reach must still hold the reading inside it.
    let reach = reach_m.max(0.75 * cell);
    let mut cells: HashSet<(i64, i64)> = HashSet::new();
    for r in readings {
        let (cx, cy) = ((r.x / cell).floor() as i64, (r.y / cell).floor() as i64);
        for dx in -span..=span {
            for dy in -span..=span {
                let (kx, ky) = (cx + dx, cy + dy);
                let centre = ((kx as f64 + 0.5) * cell, (ky as f64 + 0.5) * cell);
                if (centre.0 - r.x).hypot(centre.1 - r.y) <= reach {
                    cells.insert((kx, ky));
                }
            }
        }
        if cells.len() > MAX_CORRIDOR_CELLS {
            return None;
        }
    }
    Some(cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn along(n: usize, step: f64) -> Vec<Reading> {
        (0..n)
            .map(|i| Reading::new(i as f64, [step * i as f64, 0.0, 1.0], 1, 1.0))
            .collect()
    }

    #[test]
    fn a_straight_road_gets_a_strip_as_wide_as_twice_the_reach() {
        // 10 km of road, a reading every 50 m, reach 100 m: a strip 10 km x 200 m.
        let c = corridor(&along(201, 50.0), 100.0).unwrap();
        let strip = 10_000.0 * 200.0;
        assert!(
            (c.area_m2 / strip - 1.0).abs() < 0.15,
            "{} m^2 against {strip}",
            c.area_m2
        );
        assert!(c.prior.points.iter().all(|p| p[1].abs() <= 100.0));
        assert!(
            c.prior
                .points
                .iter()
                .all(|p| p[0] >= -100.0 && p[0] <= 10_100.0)
        );
        assert_eq!(corridor(&[], 100.0), None);
    }

    #[test]
    fn a_track_too_long_for_fine_cells_gets_coarser_ones_and_keeps_every_reading_inside() {
        // 2,000 km at 10 m: 1.6 million fine cells; capped, coarser, still along the road.
        let road = along(200_001, 10.0);
        let c = corridor(&road, 15.0).unwrap();
        assert!(
            c.prior.points.len() <= MAX_CORRIDOR_CELLS,
            "{}",
            c.prior.points.len()
        );
        let cell = 2.0 * c.prior.spread_m;
        assert!(cell > 7.5, "{cell}");
        for r in road.iter().step_by(997) {
            let inside = c.prior.points.iter().any(|p| {
                (p[0] - r.x).abs() <= 0.5 * cell + 1e-9 && (p[1] - r.y).abs() <= 0.5 * cell + 1e-9
            });
            assert!(inside, "reading at {} outside the corridor", r.x);
        }
    }
}
