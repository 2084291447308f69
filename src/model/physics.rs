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
    /// Metres; `[x, y]` for ground sources, `[x, y, z]` in 3-D. A line's midpoint.
    pub position: Vec<f64>,
    /// Total strength (a line's activity, spread uniformly along it).
    pub strength_uci: f64,
    /// A line source (a bulk source such as a wall): the vector from `position` to one end;
    /// the other end is `position - extent`. `None`: a point source.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extent: Option<Vec<f64>>,
    /// The paper's multipole form (eq. 13): a dipole moment `P` (uCi m, one component per
    /// position dimension) on top of the monopole `strength_uci`. `None`: no dipole term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dipole: Option<Vec<f64>>,
}

impl Source {
    /// `x, y[, z]` to two decimals, as messages name a position.
    pub fn position_text(&self) -> String {
        self.position
            .iter()
            .map(|v| format!("{v:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    pub fn ground(x: f64, y: f64, strength_uci: f64) -> Self {
        Source {
            position: vec![x, y],
            strength_uci,
            extent: None,
            dipole: None,
        }
    }

    /// A uniform line source from `a` to `b` holding `strength_uci` in all.
    pub fn line(a: &[f64], b: &[f64], strength_uci: f64) -> Self {
        Source {
            position: a.iter().zip(b).map(|(p, q)| 0.5 * (p + q)).collect(),
            strength_uci,
            extent: Some(a.iter().zip(b).map(|(p, q)| 0.5 * (p - q)).collect()),
            dipole: None,
        }
    }

    /// "point", "line" or "dipole".
    pub fn kind(&self) -> &'static str {
        match (&self.extent, &self.dipole) {
            (Some(_), _) => "line",
            (None, Some(_)) => "dipole",
            (None, None) => "point",
        }
    }

    /// Whether this is a plain point source (the shape particles and the point refit use).
    pub fn is_point(&self) -> bool {
        self.extent.is_none() && self.dipole.is_none()
    }

    /// A line's two ends.
    pub fn ends(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        let e = self.extent.as_ref()?;
        let a = self.position.iter().zip(e).map(|(p, h)| p + h).collect();
        let b = self.position.iter().zip(e).map(|(p, h)| p - h).collect();
        Some((a, b))
    }

    /// Count rate (cps) this source adds at detector position `p`: the one place that
    /// answers it for every source shape (eq. 1 for a point; for a uniform segment, eq. 1
    /// integrated along it, in closed form).
    pub fn rate_at(&self, efficiency: f64, p: [f64; 3]) -> f64 {
        let c = [self.x(), self.y(), self.z()];
        match (&self.extent, &self.dipole) {
            (Some(e), _) => {
                let h = [e[0], e[1], e.get(2).copied().unwrap_or(0.0)];
                line_rate(efficiency, self.strength_uci, c, h, p)
            }
            (None, Some(m)) => {
                let m = [m[0], m[1], m.get(2).copied().unwrap_or(0.0)];
                multipole_rate(efficiency, self.strength_uci, m, c, p)
            }
            (None, None) => source_rate(
                efficiency,
                self.strength_uci,
                distance_sq(p[0], p[1], p[2], c[0], c[1], c[2]),
            ),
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

/// The paper's multipole rate (eq. 13, the field of the potential `Q0 / r + P . r_hat / r^2`):
/// `K (A / r^2 + 2 P . r_hat / r^3)` with `r_hat` from the source to the detector, and never
/// below 0 (a flux cannot be negative; the expansion holds away from the source).
pub fn multipole_rate(
    efficiency: f64,
    strength_uci: f64,
    moment: [f64; 3],
    c: [f64; 3],
    p: [f64; 3],
) -> f64 {
    let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
    let r2 = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).max(MIN_DISTANCE_SQ);
    let r = r2.sqrt();
    let p_dot_rhat = (moment[0] * d[0] + moment[1] * d[1] + moment[2] * d[2]) / r;
    (BQ_PER_UCI * efficiency * (strength_uci / r2 + 2.0 * p_dot_rhat / (r2 * r))).max(0.0)
}

/// Rate of a uniform segment from `c - h` to `c + h` holding `strength_uci` in all:
/// `K (A / L) integral dt / (d^2 + (t - t0)^2) = K (A / L) (atan((L - t0) / d) + atan(t0 / d)) / d`,
/// with `d` the distance from `p` to the segment's line (floored like a point's) and `t0` the
/// position of its foot along the segment from the first end.
pub fn line_rate(efficiency: f64, strength_uci: f64, c: [f64; 3], h: [f64; 3], p: [f64; 3]) -> f64 {
    let length = 2.0 * (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt();
    if length < 1e-9 {
        return source_rate(
            efficiency,
            strength_uci,
            distance_sq(p[0], p[1], p[2], c[0], c[1], c[2]),
        );
    }
    let u = [
        2.0 * h[0] / length,
        2.0 * h[1] / length,
        2.0 * h[2] / length,
    ];
    let a = [c[0] - h[0], c[1] - h[1], c[2] - h[2]];
    let w = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
    let t0 = w[0] * u[0] + w[1] * u[1] + w[2] * u[2];
    let d2 = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - t0 * t0).max(MIN_DISTANCE_SQ);
    let d = d2.sqrt();
    let integral = ((length - t0) / d).atan() + (t0 / d).atan();
    BQ_PER_UCI * efficiency * strength_uci / length * integral / d
}

/// A point source's rate at detector offset `diff = p - s` and its derivatives: the rate
/// (cps), the factor `g` with `d rate / d s_q = g * diff_q` for each source coordinate, and
/// `d rate / d strength`. `d(1/r^2)/ds = 2 (p - s) / r^4`, zero inside the distance floor.
#[inline]
pub fn point_rate_and_gradient(
    efficiency: f64,
    strength_uci: f64,
    diff: [f64; 3],
) -> (f64, f64, f64) {
    let raw = diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2];
    let r2 = raw.max(MIN_DISTANCE_SQ);
    let per_uci = BQ_PER_UCI * efficiency / r2;
    let g = if raw > MIN_DISTANCE_SQ {
        2.0 * per_uci * strength_uci / r2
    } else {
        0.0
    };
    (per_uci * strength_uci, g, per_uci)
}

/// The strength (uCi) of a point source that adds `rate_cps` at squared distance `r2`: eq. 1
/// solved for the strength (thresholds and prior windows are set from rates).
pub fn strength_for_rate(efficiency: f64, rate_cps: f64, r2: f64) -> f64 {
    rate_cps * r2 / (BQ_PER_UCI * efficiency)
}

/// Count rate (cps) that a set of sources adds at detector position `p` (no background).
pub fn sources_rate(efficiency: f64, sources: &[Source], p: [f64; 3]) -> f64 {
    sources.iter().map(|s| s.rate_at(efficiency, p)).sum()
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
    fn a_line_source_is_the_integral_of_points_along_it() {
        // 6 m wall on the ground, 100 uCi in all, read from 1 m up at several places: the
        // closed form against 6,000 points of 1/60 uCi each.
        let wall = Source::line(&[2.0, 5.0], &[8.0, 5.0], 100.0);
        assert_eq!(wall.kind(), "line");
        assert_eq!(wall.position, vec![5.0, 5.0]);
        let points: Vec<Source> = (0..6000)
            .map(|i| Source::ground(2.0 + (i as f64 + 0.5) * 0.001, 5.0, 100.0 / 6000.0))
            .collect();
        for p in [
            [5.0, 5.0, 1.0],
            [1.0, 3.0, 1.0],
            [9.5, 5.5, 1.0],
            [5.0, 9.0, 1.0],
        ] {
            let closed = wall.rate_at(1e-3, p);
            let summed = sources_rate(1e-3, &points, p);
            assert!(
                (closed / summed - 1.0).abs() < 1e-4,
                "{p:?}: {closed} vs {summed}"
            );
        }
        let (a, b) = wall.ends().unwrap();
        assert_eq!((a, b), (vec![2.0, 5.0], vec![8.0, 5.0]));
        // A segment of zero length is a point.
        let dot = Source::line(&[3.0, 3.0], &[3.0, 3.0], 10.0);
        let point = Source::ground(3.0, 3.0, 10.0);
        let p = [4.0, 3.0, 1.0];
        assert!((dot.rate_at(1e-3, p) - point.rate_at(1e-3, p)).abs() < 1e-9);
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
            extent: None,
            dipole: None,
        };
        assert_eq!(s.z(), 3.0);
        let r = sources_rate(1.0, &[s], [0.0, 0.0, 1.0]);
        assert!((r - BQ_PER_UCI / 4.0).abs() < 1e-9);
        assert_eq!(Geometry::Volume.param_dims(), 4);
        assert_eq!(Geometry::Ground.strength_index(), 2);
    }
}
