//! Particle initialization: uniform over the area and a strength window, or guided by a prior
//! density given as weighted points (a saliency map, a point cloud).

use rand::{Rng, RngExt};
use rand_distr::{Distribution, Normal};

use super::store::ParticleStore;
use crate::model::Geometry;

/// The box particles live in: position bounds per position dimension and a strength window.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamBounds {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub strength_min: f64,
    pub strength_max: f64,
}

impl ParamBounds {
    /// Clamp a position coordinate d into the bounds.
    #[inline]
    pub fn clamp_position(&self, d: usize, v: f64) -> f64 {
        v.clamp(self.min[d], self.max[d])
    }

    #[inline]
    pub fn clamp_strength(&self, v: f64) -> f64 {
        v.clamp(self.strength_min, self.strength_max)
    }

    /// Draw one strength. Log-uniform: a window of 1-1000 uCi must not put 99.9 % of the
    /// particles above 1 uCi, so each decade gets the same share.
    pub fn sample_strength<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        self.log_window().sample(rng)
    }

    /// The strength window on the log scale it is drawn on, for many draws.
    pub fn log_window(&self) -> LogWindow {
        LogWindow {
            lo: self.strength_min.ln(),
            hi: self.strength_max.ln(),
            min: self.strength_min,
        }
    }

    /// Draw a uniform parameter vector into `out` (position, then strength).
    pub fn sample_uniform<R: Rng + ?Sized>(
        &self,
        geometry: Geometry,
        rng: &mut R,
        out: &mut [f64],
    ) {
        self.sample_uniform_in(geometry, &self.log_window(), rng, out);
    }

    /// `sample_uniform` with the strength window's logarithms taken once: their two `ln`
    /// were a third of drawing a particle (measured, 1e5 particles).
    fn sample_uniform_in<R: Rng + ?Sized>(
        &self,
        geometry: Geometry,
        window: &LogWindow,
        rng: &mut R,
        out: &mut [f64],
    ) {
        for (d, o) in out.iter_mut().enumerate().take(geometry.position_dims()) {
            let (lo, hi) = (self.min[d], self.max[d]);
            *o = if hi > lo {
                rng.random_range(lo..hi)
            } else {
                lo
            };
        }
        out[geometry.strength_index()] = window.sample(rng);
    }
}

/// A strength window's logarithms (`ParamBounds::log_window`).
#[derive(Debug, Clone, Copy)]
pub struct LogWindow {
    lo: f64,
    hi: f64,
    min: f64,
}

impl LogWindow {
    /// One strength, log-uniform in the window (`ParamBounds::sample_strength`).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        if self.hi > self.lo {
            rng.random_range(self.lo..self.hi).exp()
        } else {
            self.min
        }
    }
}

/// `n` particles uniform in the area and the strength window, equal weights `1/n`.
pub fn uniform<R: Rng + ?Sized>(
    n: usize,
    geometry: Geometry,
    bounds: &ParamBounds,
    rng: &mut R,
) -> ParticleStore {
    let mut store = ParticleStore::with_capacity(geometry.param_dims(), n);
    let mut p = vec![0.0; geometry.param_dims()];
    let w = 1.0 / n.max(1) as f64;
    let window = bounds.log_window();
    for i in 0..n {
        bounds.sample_uniform_in(geometry, &window, rng, &mut p);
        store.push(&p, w, i as u32);
    }
    store
}

/// A prior density over source positions: points with non-negative weights, and how far
/// (metres, standard deviation) a particle may lie from the point it was drawn from.
#[derive(Debug, Clone, PartialEq)]
pub struct PositionPrior {
    pub points: Vec<Vec<f64>>,
    pub weights: Vec<f64>,
    pub spread_m: f64,
    /// The horizontal area the prior covers, when known (a survey corridor): particles per
    /// fusion range are counted over it, not over the bounding box.
    pub area_m2: Option<f64>,
}

/// `n` particles drawn from a prior: a point is picked with probability proportional to its
/// weight, the position gets Gaussian spread, the strength is uniform in the window.
/// Returns `None` when the prior has no point with positive weight.
/// Draws particles from a `PositionPrior` by weight.
pub struct PriorSampler<'a> {
    prior: &'a PositionPrior,
    cumulative: Vec<f64>,
    total: f64,
    spread: Normal<f64>,
}

impl<'a> PriorSampler<'a> {
    /// `None` when no weight is positive, the lengths differ, or the spread is not finite.
    pub fn new(prior: &'a PositionPrior) -> Option<Self> {
        let mut cumulative = Vec::with_capacity(prior.weights.len());
        let mut total = 0.0;
        for &w in &prior.weights {
            total += if w.is_finite() && w > 0.0 { w } else { 0.0 };
            cumulative.push(total);
        }
        if total <= 0.0 || prior.points.len() != prior.weights.len() {
            return None;
        }
        let spread = Normal::new(0.0, prior.spread_m.max(0.0)).ok()?;
        Some(PriorSampler {
            prior,
            cumulative,
            total,
            spread,
        })
    }

    /// One particle's parameters into `p`: a prior point by weight, spread, clamped to the
    /// bounds, and a strength from the window.
    pub fn draw<R: Rng + ?Sized>(
        &self,
        geometry: Geometry,
        bounds: &ParamBounds,
        rng: &mut R,
        p: &mut [f64],
    ) {
        let u = rng.random_range(0.0..self.total);
        let k = self
            .cumulative
            .partition_point(|&c| c <= u)
            .min(self.prior.points.len() - 1);
        let point = &self.prior.points[k];
        for (d, v) in p.iter_mut().enumerate().take(geometry.position_dims()) {
            let base = point.get(d).copied().unwrap_or(0.0);
            *v = bounds.clamp_position(d, base + self.spread.sample(rng));
        }
        p[geometry.strength_index()] = bounds.sample_strength(rng);
    }
}

pub fn guided<R: Rng + ?Sized>(
    n: usize,
    geometry: Geometry,
    bounds: &ParamBounds,
    prior: &PositionPrior,
    rng: &mut R,
) -> Option<ParticleStore> {
    let sampler = PriorSampler::new(prior)?;
    let mut store = ParticleStore::with_capacity(geometry.param_dims(), n);
    let mut p = vec![0.0; geometry.param_dims()];
    let w = 1.0 / n.max(1) as f64;
    for i in 0..n {
        sampler.draw(geometry, bounds, rng, &mut p);
        store.push(&p, w, i as u32);
    }
    Some(store)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn bounds() -> ParamBounds {
        ParamBounds {
            min: vec![0.0, 10.0],
            max: vec![20.0, 15.0],
            strength_min: 1.0,
            strength_max: 100.0,
        }
    }

    #[test]
    fn uniform_particles_fill_the_box_with_equal_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = uniform(4000, Geometry::Ground, &bounds(), &mut rng);
        assert_eq!(s.len(), 4000);
        assert!(s.column(0).iter().all(|&x| (0.0..20.0).contains(&x)));
        assert!(s.column(1).iter().all(|&y| (10.0..15.0).contains(&y)));
        assert!(s.column(2).iter().all(|&a| (1.0..=100.0).contains(&a)));
        let mean_x = s.column(0).iter().sum::<f64>() / 4000.0;
        assert!((mean_x - 10.0).abs() < 0.5, "{mean_x}");
        // Log-uniform: about half the particles below 10 uCi.
        let below = s.column(2).iter().filter(|&&a| a < 10.0).count();
        assert!((1800..2200).contains(&below), "{below}");
        assert!((s.total_weight() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn guided_particles_follow_the_prior_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let prior = PositionPrior {
            points: vec![vec![2.0, 11.0], vec![18.0, 14.0]],
            weights: vec![1.0, 3.0],
            spread_m: 0.1,
            area_m2: None,
        };
        let s = guided(4000, Geometry::Ground, &bounds(), &prior, &mut rng).unwrap();
        let near_second = s
            .column(0)
            .iter()
            .filter(|&&x| (x - 18.0).abs() < 1.0)
            .count();
        assert!((2800..3200).contains(&near_second), "{near_second}");
        let empty = PositionPrior {
            points: vec![vec![1.0, 1.0]],
            weights: vec![0.0],
            spread_m: 0.1,
            area_m2: None,
        };
        assert!(guided(10, Geometry::Ground, &bounds(), &empty, &mut rng).is_none());
    }
}
