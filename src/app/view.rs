//! The engine's state as a view sees it: one immutable snapshot that the console, logs and
//! reports all read. Built on the engine thread, so the UI never touches the particle store.

use std::collections::VecDeque;

use crate::engine::{Localizer, Params, Stats};
use crate::estimate::labeling::Candidate;
use crate::filter::store::ParticleStore;
use crate::model::Source;
use crate::readings::Reading;

/// Uniform-prior particles a drawn map cell's density is averaged over at least
/// (`DensityGrid::times_uniform`): at 16 the prior's noise reaches 2x uniform at 4 standard
/// deviations.
pub const MIN_PARTICLES_PER_WINDOW: f64 = 16.0;

/// Weighted particle density on a regular grid over the area (row 0 at `min` y).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DensityGrid {
    pub nx: usize,
    pub ny: usize,
    /// Normalised so the densest cell is 1.
    pub values: Vec<f32>,
    /// The densest cell's share of the whole posterior mass (to turn `values` into shares).
    pub peak_share: f32,
    /// The particles it was binned from (a sample of a large set: `sampled`).
    pub points: usize,
}

impl DensityGrid {
    /// Bin `(x, y, w)` into `nx * ny` cells over `min..max`.
    pub fn build(
        xs: &[f64],
        ys: &[f64],
        ws: &[f64],
        min: [f64; 2],
        max: [f64; 2],
        nx: usize,
        ny: usize,
    ) -> DensityGrid {
        Self::build_every(xs, ys, ws, (min, max), (nx, ny), 1)
    }

    /// `build` over an even sample of at most `MAX_DENSITY_POINTS` particles: what the console
    /// draws, `DENSITY_CELLS` square.
    pub fn sampled(
        xs: &[f64],
        ys: &[f64],
        ws: &[f64],
        min: [f64; 2],
        max: [f64; 2],
    ) -> DensityGrid {
        let step = ws.len().div_ceil(MAX_DENSITY_POINTS).max(1);
        Self::build_every(xs, ys, ws, (min, max), (DENSITY_CELLS, DENSITY_CELLS), step)
    }

    /// Bin every `step`-th particle.
    fn build_every(
        xs: &[f64],
        ys: &[f64],
        ws: &[f64],
        (min, max): ([f64; 2], [f64; 2]),
        (nx, ny): (usize, usize),
        step: usize,
    ) -> DensityGrid {
        let (nx, ny) = (nx.max(1), ny.max(1));
        let mut values = vec![0f32; nx * ny];
        let (sx, sy) = (
            nx as f64 / (max[0] - min[0]).max(1e-9),
            ny as f64 / (max[1] - min[1]).max(1e-9),
        );
        let mut points = 0;
        let n = xs.len().min(ys.len()).min(ws.len());
        let (xs, ys, ws) = (&xs[..n], &ys[..n], &ws[..n]);
        for i in (0..n).step_by(step.max(1)) {
            let (x, y, w) = (xs[i], ys[i], ws[i]);
            let cx = (((x - min[0]) * sx) as usize).min(nx - 1);
            let cy = (((y - min[1]) * sy) as usize).min(ny - 1);
            values[cy * nx + cx] += w as f32;
            points += 1;
        }
        let peak = values.iter().copied().fold(0f32, f32::max);
        let total: f32 = values.iter().sum();
        if peak > 0.0 {
            values.iter_mut().for_each(|v| *v /= peak);
        }
        DensityGrid {
            nx,
            ny,
            values,
            peak_share: if total > 0.0 { peak / total } else { 0.0 },
            points,
        }
    }

    /// Posterior mass pooled into `cols x rows` cells (row 0 at the top, as drawn), each
    /// as a multiple of what it would hold if the mass were spread evenly: about 1 for the
    /// uniform prior, high where the filter has gathered the mass. Pooling (not sampling
    /// one fine cell per drawn cell) keeps a lone crowded fine cell from painting a hot
    /// spot; with few `particles` per drawn cell the pooled values are averaged over a
    /// window holding at least `MIN_PARTICLES_PER_WINDOW` of the uniform prior, so the
    /// prior's own counting noise (2,000 particles over 1,100 cells: 2x in one cell in 10)
    /// does not read as mass either.
    pub fn times_uniform(&self, cols: usize, rows: usize, particles: usize) -> Vec<f32> {
        let (cols, rows) = (cols.max(1), rows.max(1));
        let mut pooled = vec![0f32; cols * rows];
        for cy in 0..self.ny {
            let row = rows - 1 - ((cy * rows) / self.ny).min(rows - 1);
            for cx in 0..self.nx {
                let col = ((cx * cols) / self.nx).min(cols - 1);
                pooled[row * cols + col] += self.values[cy * self.nx + cx];
            }
        }
        let scale = self.peak_share * (cols * rows) as f32;
        pooled.iter_mut().for_each(|v| *v *= scale);
        let per_cell = particles as f64 / (cols * rows) as f64;
        let side = (MIN_PARTICLES_PER_WINDOW / per_cell.max(1e-9))
            .sqrt()
            .ceil() as usize;
        let r = side.clamp(1, 9) / 2;
        if r == 0 {
            return pooled;
        }
        let mut out = vec![0f32; cols * rows];
        for row in 0..rows {
            for col in 0..cols {
                let (mut sum, mut n) = (0f32, 0f32);
                for y in row.saturating_sub(r)..(row + r + 1).min(rows) {
                    for x in col.saturating_sub(r)..(col + r + 1).min(cols) {
                        sum += pooled[y * cols + x];
                        n += 1.0;
                    }
                }
                out[row * cols + col] = sum / n;
            }
        }
        out
    }

    /// Density at fractional position `(u, v)` in `0..1` of the area.
    pub fn at(&self, u: f64, v: f64) -> f32 {
        if self.values.is_empty() {
            return 0.0;
        }
        let cx = ((u * self.nx as f64) as usize).min(self.nx - 1);
        let cy = ((v * self.ny as f64) as usize).min(self.ny - 1);
        self.values[cy * self.nx + cx]
    }
}

/// Where readings come from, as the status line names it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Feed {
    Replay {
        speed: f64,
    },
    /// `waiting`: nothing has arrived for a while; `held`: inputs waiting for the engine,
    /// and what for.
    Live {
        waiting: bool,
        held: usize,
        held_for: HeldFor,
    },
}

/// What a live feed's held inputs wait for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeldFor {
    /// The outer loop's (or the operator's) re-filter of the history.
    Refilter,
    /// The estimate a time step's end adopts: still running, or the outlier screen its
    /// adoption begins with (`app::live`).
    Estimate,
    /// Nothing now: the engine is taking them in.
    CatchUp,
}

/// One line of the event log.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Survey time (seconds) when it happened.
    pub t: f64,
    pub text: String,
}

/// Everything the console draws, at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineView {
    pub mission: String,
    pub area_min: [f64; 2],
    pub area_max: [f64; 2],
    pub density: DensityGrid,
    /// Up to `MAX_DRAWN_PARTICLES` particle positions, heaviest first.
    pub particles: Vec<(f64, f64)>,
    pub candidates: Vec<Candidate>,
    /// The evidence around each candidate at the last estimate (the detail view).
    pub fits: Vec<crate::engine::CandidateFit>,
    pub resolved: Vec<Source>,
    pub truth: Option<Vec<Source>>,
    /// Readings so far: position and count rate (cps), oldest first, at most `MAX_PATH`.
    pub path: Vec<(f64, f64, f64)>,
    pub stats: Stats,
    pub params: Params,
    pub feed: Feed,
    pub paused: bool,
    pub finished: bool,
    /// Survey time of the last reading (seconds).
    pub time_s: f64,
    pub arrival: Option<Arrival>,
    pub rejected: u64,
    /// Readings assimilated per second of engine time, recently.
    pub engine_rate: f64,
    pub particle_count: usize,
    pub events: Vec<Event>,
    /// Where the run's log is written, if it is.
    pub log_path: Option<String>,
    /// Conditions under which the result should not be trusted (`Localizer::warnings`).
    pub warnings: Vec<String>,
    /// A 3-D run seen from the side: x across, z up.
    pub side: Option<SideView>,
    /// The contamination map last fitted (`m` draws it in place of the particle density).
    pub contamination: Option<std::sync::Arc<crate::estimate::contamination::Raster>>,
    /// Counts per second per uSv/h, when the detector's preset gives it.
    pub cps_per_usv_h: Option<f64>,
}

/// The x-z projection of a 3-D run, for the map's side view.
#[derive(Debug, Clone, PartialEq)]
pub struct SideView {
    pub z_min: f64,
    pub z_max: f64,
    pub density: DensityGrid,
    /// Particle positions (x, z), the same sample as the top view's.
    pub particles: Vec<(f64, f64)>,
    /// Readings (x, z, count rate).
    pub path: Vec<(f64, f64, f64)>,
}

/// Particles drawn on the map at most: enough to show the shape of the cloud at 200x60
/// braille dots, and cheap to copy 30 times a second.
pub const MAX_DRAWN_PARTICLES: usize = 4000;
/// Readings kept for the path and reading overlay.
pub const MAX_PATH: usize = 5000;
/// Density grid resolution: finer than any terminal cell grid the map gets.
pub const DENSITY_CELLS: usize = 160;
/// Particles the console's density is binned from at most: 62 a fine cell, 50 a drawn
/// cell of a 120x40 screen, were the mass spread evenly. Binning all of 1e6 took 7 ms of a
/// 5 ms frame budget (criterion, `console_frame/capture_view`).
pub const MAX_DENSITY_POINTS: usize = 160_000;

/// What the engine thread knows besides the engine.
pub struct ViewContext<'a> {
    pub mission: &'a str,
    pub truth: Option<&'a [Source]>,
    pub path: &'a VecDeque<Reading>,
    pub feed: Feed,
    pub paused: bool,
    pub finished: bool,
    pub rejected: u64,
    pub engine_rate: f64,
    pub events: &'a VecDeque<Event>,
    pub log_path: Option<&'a str>,
    /// The latest survey time seen (seconds): never back, whatever a new feed sends.
    pub time_s: f64,
    /// A live feed's arrivals.
    pub arrival: Option<Arrival>,
    pub contamination: Option<std::sync::Arc<crate::estimate::contamination::Raster>>,
    pub cps_per_usv_h: Option<f64>,
}

/// How a live feed is arriving.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// Readings a second over the last `ARRIVAL_WINDOW` of wall-clock time.
    pub rate_per_s: f64,
    /// Wall-clock seconds since the last reading, if one came.
    pub last_age_s: Option<f64>,
}

impl<'a> ViewContext<'a> {
    /// A context of a mission, the path and the events alone: no truth, not paused, not
    /// finished, nothing rejected, no live arrivals.
    pub fn plain(
        mission: &'a str,
        path: &'a VecDeque<Reading>,
        events: &'a VecDeque<Event>,
        feed: Feed,
    ) -> ViewContext<'a> {
        ViewContext {
            mission,
            truth: None,
            path,
            feed,
            paused: false,
            finished: false,
            rejected: 0,
            engine_rate: 0.0,
            events,
            log_path: None,
            time_s: path.iter().map(|r| r.t).fold(0.0, f64::max),
            arrival: None,
            contamination: None,
            cps_per_usv_h: None,
        }
    }
}

impl EngineView {
    /// Snapshot the engine for drawing.
    pub fn capture(engine: &Localizer, ctx: &ViewContext<'_>) -> EngineView {
        Self::capture_with(engine, ctx, engine.particles())
    }

    /// The engine's view without its particles: the placeholder of a session nobody draws
    /// (a headless run), where binning the particles was wasted (2 % of a Table-I replay).
    pub fn without_particles(engine: &Localizer, ctx: &ViewContext<'_>) -> EngineView {
        let none = ParticleStore::new(engine.particles().dims());
        Self::capture_with(engine, ctx, &none)
    }

    /// The view with `store` as the particles.
    fn capture_with(
        engine: &Localizer,
        ctx: &ViewContext<'_>,
        store: &ParticleStore,
    ) -> EngineView {
        let config = engine.config();
        let (min, max) = (
            [config.area_min[0], config.area_min[1]],
            [config.area_max[0], config.area_max[1]],
        );
        let (xs, ys, ws) = (store.column(0), store.column(1), store.weights());
        let density = DensityGrid::sampled(xs, ys, ws, min, max);
        let step = (store.len() / MAX_DRAWN_PARTICLES).max(1);
        let particles = (0..store.len())
            .step_by(step)
            .map(|i| (xs[i], ys[i]))
            .collect();
        let path = ctx
            .path
            .iter()
            .map(|r| (r.x, r.y, r.counts as f64 / r.dwell_s))
            .collect();
        let side = (store.dims() > 3 && config.area_min.len() > 2).then(|| {
            let zs = store.column(2);
            let (z_min, z_max) = (config.area_min[2], config.area_max[2]);
            SideView {
                z_min,
                z_max,
                density: DensityGrid::sampled(xs, zs, ws, [min[0], z_min], [max[0], z_max]),
                particles: (0..store.len())
                    .step_by(step)
                    .map(|i| (xs[i], zs[i]))
                    .collect(),
                path: ctx
                    .path
                    .iter()
                    .map(|r| (r.x, r.z, r.counts as f64 / r.dwell_s))
                    .collect(),
            }
        });
        EngineView {
            mission: ctx.mission.to_string(),
            area_min: min,
            area_max: max,
            density,
            particles,
            candidates: engine.candidates().to_vec(),
            fits: engine.fits().to_vec(),
            resolved: engine.resolved().to_vec(),
            truth: ctx.truth.map(<[Source]>::to_vec),
            path,
            stats: engine.stats().clone(),
            params: engine.params().clone(),
            feed: ctx.feed,
            paused: ctx.paused,
            finished: ctx.finished,
            time_s: ctx.time_s,
            arrival: ctx.arrival,
            rejected: ctx.rejected,
            engine_rate: ctx.engine_rate,
            particle_count: store.len(),
            events: ctx.events.iter().cloned().collect(),
            log_path: ctx.log_path.map(str::to_string),
            warnings: engine.warnings(),
            side,
            contamination: ctx.contamination.clone(),
            cps_per_usv_h: ctx.cps_per_usv_h,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_is_normalised_and_located() {
        let g = DensityGrid::build(
            &[1.0, 1.1, 9.0],
            &[1.0, 1.0, 9.0],
            &[1.0, 1.0, 1.0],
            [0.0, 0.0],
            [10.0, 10.0],
            10,
            10,
        );
        assert_eq!(g.at(0.15, 0.15), 1.0);
        assert_eq!(g.at(0.95, 0.95), 0.5);
        assert_eq!(g.at(0.5, 0.5), 0.0);
    }

    #[test]
    fn pooled_density_is_mass_against_the_uniform_prior() {
        // Evenly spread particles read 1x uniform in every pooled cell, however fine the grid.
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for i in 0..100 {
            xs.push(0.05 + 0.1 * (i % 10) as f64);
            ys.push(0.05 + 0.1 * (i / 10) as f64);
        }
        let ws = vec![0.01; 100];
        let g = DensityGrid::build(&xs, &ys, &ws, [0.0, 0.0], [1.0, 1.0], 10, 10);
        let even = g.times_uniform(5, 5, 1_000_000);
        assert!(even.iter().all(|v| (v - 1.0).abs() < 1e-5), "{even:?}");
        // All the mass in one corner: that pooled cell holds 4x uniform (2x2 cells), top row
        // first as drawn: the corner at low y is the bottom-left cell.
        let g = DensityGrid::build(&[0.1], &[0.1], &[1.0], [0.0, 0.0], [1.0, 1.0], 10, 10);
        let corner = g.times_uniform(2, 2, 1_000_000);
        assert_eq!(corner, vec![0.0, 0.0, 4.0, 0.0]);
        // Few particles a cell: averaged over a window (here 3x3 of 5x5 cells).
        let g = DensityGrid::build(&[0.5], &[0.5], &[1.0], [0.0, 0.0], [1.0, 1.0], 5, 5);
        let smoothed = g.times_uniform(5, 5, 50);
        assert!((smoothed[12] - 25.0 / 9.0).abs() < 1e-4, "{smoothed:?}");
    }

    #[test]
    fn a_sampled_density_of_a_million_particles_matches_the_full_one() {
        // 1e6 particles: 30 % of the mass in a blob at (2, 7), the rest spread evenly.
        let n = 1_000_000;
        let (mut xs, mut ys) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for i in 0..n {
            let u = (i as f64 * 0.618_033_988_75).fract();
            let v = (i as f64 * 0.754_877_666_2).fract();
            if i % 10 < 3 {
                xs.push(2.0 + 0.3 * (u - 0.5));
                ys.push(7.0 + 0.3 * (v - 0.5));
            } else {
                xs.push(10.0 * u);
                ys.push(10.0 * v);
            }
        }
        let ws = vec![1.0 / n as f64; n];
        let (min, max) = ([0.0, 0.0], [10.0, 10.0]);
        let full = DensityGrid::build(&xs, &ys, &ws, min, max, DENSITY_CELLS, DENSITY_CELLS);
        let sampled = DensityGrid::sampled(&xs, &ys, &ws, min, max);
        assert!(sampled.points <= MAX_DENSITY_POINTS && sampled.points * 8 >= MAX_DENSITY_POINTS);
        let (a, b) = (
            full.times_uniform(120, 40, full.points),
            sampled.times_uniform(120, 40, sampled.points),
        );
        let worst = a
            .iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs() / p.max(1.0))
            .fold(0f32, f32::max);
        assert!(worst < 0.25, "worst relative difference {worst}");
        // The blob's hottest cell is as hot in the sample (the blob spans a few drawn cells
        // of nearly equal mass, so which one is hottest is noise).
        let top = (0..a.len()).max_by(|&i, &j| a[i].total_cmp(&a[j])).unwrap();
        assert!(b[top] > 0.8 * a[top], "{} against {}", b[top], a[top]);
    }
}
