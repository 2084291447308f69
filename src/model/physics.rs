//! Expected count rate at a detector (eq. 1-2, in the general form of DESIGN.md).
//!
//! `I = 3.7e4 * E * sum_j A_j / |p - a_j|^2 + B` counts per second, positions in metres and
//! strengths in microcurie. A 2-D survey puts sources on the ground (z = 0) and the detector at
//! the reading's height z, so `|p - a|^2 = h^2 + d^2`, which is eq. 1.

use serde::{Deserialize, Serialize};

/// microcurie -> decays per second (Bq).
pub const BQ_PER_UCI: f64 = 3.7e4;

/// Closest approach used in `1/r^2`: a detector has a size, and a hypothesis sitting exactly
/// on a reading must not predict an infinite rate.
pub const MIN_DISTANCE_SQ: f64 = 0.01;

/// Where sources may be: on the ground plane (2-D survey) or anywhere in space (3-D).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Geometry {
    /// Parameters `(x, y, A)`: sources at z = 0.
    #[default]
    Ground,
    /// Parameters `(x, y, z, A)`.
    Volume,
}

impl Geometry {
    /// Number of position parameters.
    pub fn position_dims(self) -> usize {
        match self {
            Geometry::Ground => 2,
            Geometry::Volume => 3,
        }
    }

    /// Length of a source's parameter vector: position, then strength. Extra terms (dipole
    /// moments, ...) would follow the strength.
    pub fn param_dims(self) -> usize {
        self.position_dims() + 1
    }

    /// Index of the strength in a parameter vector.
    pub fn strength_index(self) -> usize {
        self.position_dims()
    }
}

/// One source, resolved or hypothesised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Source {
    /// Metres; `[x, y]` for ground sources, `[x, y, z]` in 3-D.
    pub position: Vec<f64>,
    pub strength_uci: f64,
}

impl Source {
    pub fn ground(x: f64, y: f64, strength_uci: f64) -> Self {
        Source {
            position: vec![x, y],
            strength_uci,
        }
    }

    pub fn x(&self) -> f64 {
        self.position[0]
    }

    pub fn y(&self) -> f64 {
        self.position[1]
    }

    /// Height of the source; ground sources are at 0.
    pub fn z(&self) -> f64 {
        self.position.get(2).copied().unwrap_or(0.0)
    }

    /// Distance to another source in space (ground sources are at z = 0, where it is the
    /// horizontal distance).
    pub fn distance(&self, other: &Source) -> f64 {
        (self.horizontal_distance(other).powi(2) + (self.z() - other.z()).powi(2)).sqrt()
    }

    /// Distance to another source in the horizontal plane.
    pub fn horizontal_distance(&self, other: &Source) -> f64 {
        (self.x() - other.x()).hypot(self.y() - other.y())
    }
}

/// What the detector is: the constants of eq. 2 for one reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detector {
    /// E of eq. 2 (counts per decay reaching the detector at 1 m).
    pub efficiency: f64,
    /// B of eq. 2, counts per second.
    pub background_cps: f64,
}

/// Squared distance from a detector at `(px, py, pz)` to a source at `(sx, sy, sz)`, floored.
#[inline]
pub fn distance_sq(px: f64, py: f64, pz: f64, sx: f64, sy: f64, sz: f64) -> f64 {
    let (dx, dy, dz) = (px - sx, py - sy, pz - sz);
    (dx * dx + dy * dy + dz * dz).max(MIN_DISTANCE_SQ)
}

/// Count rate (cps) that one source of `strength_uci` adds at squared distance `r2`, for
/// efficiency `e`: the `3.7e4 * E * A / r^2` term of eq. 2.
#[inline]
pub fn source_rate(efficiency: f64, strength_uci: f64, r2: f64) -> f64 {
    BQ_PER_UCI * efficiency * strength_uci / r2
}

/// Count rate (cps) that a set of sources adds at detector position `p` (no background).
pub fn sources_rate(efficiency: f64, sources: &[Source], p: [f64; 3]) -> f64 {
    sources
        .iter()
        .map(|s| {
            let r2 = distance_sq(p[0], p[1], p[2], s.x(), s.y(), s.z());
            source_rate(efficiency, s.strength_uci, r2)
        })
        .sum()
}

/// Expected rate of eq. 2 at `p`: sources plus background, counts per second.
pub fn expected_rate(detector: Detector, sources: &[Source], p: [f64; 3]) -> f64 {
    sources_rate(detector.efficiency, sources, p) + detector.background_cps
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq1_and_eq2_directly_below_and_beside_a_source() {
        let det = Detector {
            efficiency: 1e-3,
            background_cps: 2.0,
        };
        let s = [Source::ground(0.0, 0.0, 50.0)];
        // At height 1 m straight above: 3.7e4 * 1e-3 * 50 / 1 + 2.
        assert!((expected_rate(det, &s, [0.0, 0.0, 1.0]) - 1852.0).abs() < 1e-9);
        // 2 m to the side at 1 m height: h^2 + d^2 = 5.
        assert!((expected_rate(det, &s, [2.0, 0.0, 1.0]) - (1850.0 / 5.0 + 2.0)).abs() < 1e-9);
    }

    #[test]
    fn rates_of_several_sources_add_up() {
        let det = Detector {
            efficiency: 1e-3,
            background_cps: 0.0,
        };
        let a = Source::ground(0.0, 0.0, 10.0);
        let b = Source::ground(4.0, 0.0, 30.0);
        let p = [1.0, 2.0, 1.0];
        let both = expected_rate(det, &[a.clone(), b.clone()], p);
        let sum = expected_rate(det, &[a], p) + expected_rate(det, &[b], p);
        assert!((both - sum).abs() < 1e-9);
    }

    #[test]
    fn a_detector_on_top_of_a_source_sees_a_finite_rate() {
        let r = sources_rate(1e-3, &[Source::ground(1.0, 1.0, 50.0)], [1.0, 1.0, 0.0]);
        assert!(r.is_finite() && r > 0.0);
    }

    #[test]
    fn volume_sources_use_their_height() {
        let s = Source {
            position: vec![0.0, 0.0, 3.0],
            strength_uci: 1.0,
        };
        assert_eq!(s.z(), 3.0);
        let r = sources_rate(1.0, &[s], [0.0, 0.0, 1.0]);
        assert!((r - BQ_PER_UCI / 4.0).abs() < 1e-9);
        assert_eq!(Geometry::Volume.param_dims(), 4);
        assert_eq!(Geometry::Ground.strength_index(), 2);
    }
}
