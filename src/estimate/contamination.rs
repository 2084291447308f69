//! A contamination map for distributed deposition (fallout along a road, a spill): ground
//! intensity on a grid, non-negative, fitted by Poisson maximum likelihood with a
//! smoothness prior, the background fitted with it, a per-cell uncertainty, and hotspots
//! flagged where one cell stands out of its neighbourhood as a point source would.
//!
//! Choices, where the issue and the literature leave room:
//! - **Model.** A cell of area `c^2` holding `q` uCi/m^2 adds `3.7e4 E q c^2 / r^2` cps at
//!   a detector `r` away (eq. 2 with the cell as a point; within two cells the `1/r^2` is
//!   integrated over the cell exactly, `cell_kernel`). Cells farther than `kernel_radius`
//!   are left out: their sum is nearly constant along a survey and the fitted background
//!   takes it, so `background_cps` is "natural background plus far field".
//! - **Fit.** EMS (Silverman et al. 1990): an MLEM step, which keeps every cell
//!   non-negative and raises the Poisson likelihood, then a smoothing of each cell toward
//!   its neighbours' mean. The smoothing is the prior; without it MLEM fits noise cell by
//!   cell. Counts that resolved point sources explain are a known term of the mean.
//! - **Grid.** Cells of `max(median reading spacing, detector height)` (finer cells than
//!   the readings can tell apart only spread noise), kept only within `kernel_radius` of a
//!   reading, so a 30 km drive holds thousands of cells, not millions.
//! - **Uncertainty.** One standard deviation from the Fisher information of each cell
//!   alone, `1 / sqrt(sum_j K_jc^2 / mu_j)`: a lower bound that ignores the correlation
//!   between neighbours, said as such in the report.

use std::collections::HashMap;

use crate::model::Detector;
use crate::model::physics::BQ_PER_UCI;
use crate::model::poisson::deviance as poisson_deviance;
use crate::readings::Reading;

/// EMS iterations: the log-likelihood changes by under 1e-4 of itself after ~100 on the
/// Safecast drives; 200 leaves margin at a cost of milliseconds.
pub const ITERATIONS: usize = 200;

/// Weight of the neighbours' mean in each smoothing step.
pub const SMOOTHING: f64 = 0.95;

/// Cells farther than this many cell sizes (or detector heights, if larger) are not in a
/// reading's kernel.
const KERNEL_CELLS: f64 = 3.0;

/// Cells are kept this many cell sizes around the readings, beyond the kernel: where no
/// reading is, the smoothing carries the neighbours' intensity in (a harmonic
/// interpolation), so the map predicts across gaps in the survey (a stretch of road driven
/// without a fix, a position not visited) instead of falling to background there.
const FILL_CELLS: f64 = 48.0;

/// Cells the grid stays under (by `cells_bound`): cells grow past the reading spacing when a
/// dense walk would need more (a 6 km walk at 2 m spacing: 800,000 cells and 70 s), which
/// keeps a map to seconds and ~100 MB.
pub const TARGET_CELLS: f64 = 250_000.0;

/// Cells at most; a grid that would need more is refused (the caller warns).
pub const MAX_CELLS: usize = 2_000_000;

/// A cell is a hotspot when a point source at it, in place of the map's bump there, lowers
/// the deviance of the readings around it by this much: 3 sigma for the one parameter the
/// point source adds, in chi-square terms (9 = 3^2).
const HOTSPOT_DEVIANCE: f64 = 9.0;

#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Centre, metres in the survey's frame.
    pub x: f64,
    pub y: f64,
    /// Ground intensity (uCi/m^2) and one standard deviation of it.
    pub intensity: f64,
    pub sd: f64,
    pub hotspot: bool,
}

#[derive(Debug, Clone)]
pub struct ContaminationMap {
    pub cells: Vec<Cell>,
    pub cell_m: f64,
    pub kernel_radius_m: f64,
    pub background_cps: f64,
    pub efficiency: f64,
    index: HashMap<(i64, i64), usize>,
}

/// A reading as the fit sees it.
struct Obs {
    p: [f64; 3],
    efficiency: f64,
    counts: f64,
    dwell: f64,
    /// Counts the resolved point sources explain: a known part of the mean.
    known: f64,
    /// (cell, counts per unit intensity) over the cells within the kernel radius.
    kernel: Vec<(usize, f64)>,
}

impl ContaminationMap {
    fn key(&self, x: f64, y: f64) -> (i64, i64) {
        cell_key(x, y, self.cell_m)
    }

    /// Count rate (cps) the map and its background give at `p` for efficiency `e`.
    pub fn rate_at(&self, e: f64, p: [f64; 3]) -> f64 {
        let (cx, cy) = self.key(p[0], p[1]);
        let reach = (self.kernel_radius_m / self.cell_m).ceil() as i64;
        let mut rate = self.background_cps;
        for dx in -reach..=reach {
            for dy in -reach..=reach {
                if let Some(&i) = self.index.get(&(cx + dx, cy + dy)) {
                    let c = &self.cells[i];
                    if let Some(k) = cell_kernel(self.cell_m, self.kernel_radius_m, [c.x, c.y], p) {
                        rate += e * k * c.intensity;
                    }
                }
            }
        }
        rate
    }

    pub fn hotspots(&self) -> impl Iterator<Item = &Cell> {
        self.cells.iter().filter(|c| c.hotspot)
    }

    /// The strongest cell's intensity.
    pub fn peak(&self) -> f64 {
        self.cells.iter().map(|c| c.intensity).fold(0.0, f64::max)
    }
}

/// The map on a regular grid (row 0 at `min` y), for the log's `foxglove.Grid` and the
/// console's heatmap: cells the fit did not hold are NaN ("no estimate", not zero).
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub min: [f64; 2],
    /// Side of a raster cell: the map's cell, or a whole multiple of it when the map's
    /// extent would need more than the cap (each raster cell then holds the strongest map
    /// cell inside it, so a hotspot is never averaged away).
    pub cell_m: f64,
    pub nx: usize,
    pub ny: usize,
    pub intensity: Vec<f32>,
    pub sd: Vec<f32>,
    pub peak: f64,
}

impl Raster {
    /// The value at `(x, y)`, `None` outside the raster or where the map has no cell.
    pub fn at(&self, x: f64, y: f64) -> Option<f32> {
        let cx = ((x - self.min[0]) / self.cell_m).floor();
        let cy = ((y - self.min[1]) / self.cell_m).floor();
        if cx < 0.0 || cy < 0.0 || cx >= self.nx as f64 || cy >= self.ny as f64 {
            return None;
        }
        let v = self.intensity[cy as usize * self.nx + cx as usize];
        (!v.is_nan()).then_some(v)
    }
}

impl ContaminationMap {
    /// The map as a raster of at most `max_cells` cells.
    pub fn raster(&self, max_cells: usize) -> Raster {
        let (mut lo, mut hi) = ((i64::MAX, i64::MAX), (i64::MIN, i64::MIN));
        for &(kx, ky) in self.index.keys() {
            lo = (lo.0.min(kx), lo.1.min(ky));
            hi = (hi.0.max(kx), hi.1.max(ky));
        }
        if self.index.is_empty() {
            return Raster {
                min: [0.0, 0.0],
                cell_m: self.cell_m,
                nx: 0,
                ny: 0,
                intensity: Vec::new(),
                sd: Vec::new(),
                peak: 0.0,
            };
        }
        let (wide, tall) = ((hi.0 - lo.0 + 1) as f64, (hi.1 - lo.1 + 1) as f64);
        let factor = ((wide * tall / max_cells.max(1) as f64).sqrt().ceil() as i64).max(1);
        let nx = ((hi.0 - lo.0) / factor + 1) as usize;
        let ny = ((hi.1 - lo.1) / factor + 1) as usize;
        let mut intensity = vec![f32::NAN; nx * ny];
        let mut sd = vec![f32::NAN; nx * ny];
        for (&(kx, ky), &i) in &self.index {
            let at = ((ky - lo.1) / factor) as usize * nx + ((kx - lo.0) / factor) as usize;
            let c = &self.cells[i];
            if intensity[at].is_nan() || c.intensity as f32 > intensity[at] {
                intensity[at] = c.intensity as f32;
                sd[at] = c.sd as f32;
            }
        }
        Raster {
            min: [lo.0 as f64 * self.cell_m, lo.1 as f64 * self.cell_m],
            cell_m: self.cell_m * factor as f64,
            nx,
            ny,
            intensity,
            sd,
            peak: self.peak(),
        }
    }
}

fn cell_key(x: f64, y: f64, cell: f64) -> (i64, i64) {
    ((x / cell).floor() as i64, (y / cell).floor() as i64)
}

/// cps per unit intensity (uCi/m^2) per unit efficiency that the cell centred at `c` adds
/// at detector `p`; `None` beyond the kernel radius.
///
/// `1/r^2` over a cell much wider than the detector's height is sharply peaked under the
/// detector, so sub-point sampling gives values that jump with the detector's place in the
/// cell (predictions at unseen places were worse than a nearest-reading guess). Within two
/// cells the integral is taken exactly in polar coordinates about the detector:
/// `int dA / (rho^2 + h^2) = int dtheta 1/2 ln((rho_out^2 + h^2) / (rho_in^2 + h^2))`, with
/// the entry and exit distances of each ray through the cell; farther out a point suffices.
fn cell_kernel(cell: f64, radius: f64, c: [f64; 2], p: [f64; 3]) -> Option<f64> {
    let d2 = (c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2);
    if d2 > radius * radius {
        return None;
    }
    let h2 = (p[2] * p[2]).max(crate::model::physics::MIN_DISTANCE_SQ);
    let integral = if d2 < 4.0 * cell * cell {
        polar_cell_integral(cell, c, p, h2)
    } else {
        cell * cell / (d2 + h2)
    };
    Some(BQ_PER_UCI * integral)
}

/// Rays per full turn for `polar_cell_integral`: a cell two cells away spans ~28 degrees,
/// ~20 rays.
const RAYS: usize = 256;

fn polar_cell_integral(cell: f64, c: [f64; 2], p: [f64; 3], h2: f64) -> f64 {
    let half = 0.5 * cell;
    let (lo, hi) = ([c[0] - half, c[1] - half], [c[0] + half, c[1] + half]);
    let step = std::f64::consts::TAU / RAYS as f64;
    let mut sum = 0.0;
    for k in 0..RAYS {
        let theta = (k as f64 + 0.5) * step;
        let u = [theta.cos(), theta.sin()];
        // Slab intersection of the ray p + t u (t >= 0) with the cell.
        let (mut t_in, mut t_out) = (0.0f64, f64::INFINITY);
        for axis in 0..2 {
            if u[axis].abs() < 1e-12 {
                if p[axis] < lo[axis] || p[axis] > hi[axis] {
                    t_out = -1.0;
                }
                continue;
            }
            let a = (lo[axis] - p[axis]) / u[axis];
            let b = (hi[axis] - p[axis]) / u[axis];
            t_in = t_in.max(a.min(b));
            t_out = t_out.min(a.max(b));
        }
        if t_out > t_in {
            sum += 0.5 * ((t_out * t_out + h2) / (t_in * t_in + h2)).ln();
        }
    }
    sum * step
}

/// An upper bound on the cells within the fill radius of the readings for cells of `cell_m`:
/// the blocks of one fill radius that hold readings and their neighbours, times the cells a
/// block holds. Cheap (one hash per reading), so the cell size can be chosen before the grid
/// is built.
fn cells_bound(readings: &[&Reading], cell_m: f64) -> f64 {
    let block = FILL_CELLS * cell_m;
    let mut blocks = std::collections::HashSet::new();
    for r in readings {
        let (bx, by) = cell_key(r.x, r.y, block);
        for dx in -1..=1 {
            for dy in -1..=1 {
                blocks.insert((bx + dx, by + dy));
            }
        }
    }
    blocks.len() as f64 * FILL_CELLS * FILL_CELLS
}

/// Median distance from each reading to its nearest distinct neighbour (metres).
pub fn median_spacing(readings: &[&Reading]) -> f64 {
    use kiddo::SquaredEuclidean;
    use kiddo::immutable::float::kdtree::ImmutableKdTree;
    let mut points: Vec<[f64; 2]> = readings.iter().map(|r| [r.x, r.y]).collect();
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 2 {
        return 0.0;
    }
    let tree: ImmutableKdTree<f64, u32, 2, 32> = ImmutableKdTree::new_from_slice(&points);
    let Some(two) = std::num::NonZero::new(2) else {
        return 0.0;
    };
    let mut d: Vec<f64> = points
        .iter()
        .filter_map(|p| {
            tree.nearest_n::<SquaredEuclidean>(p, two)
                .iter()
                .map(|n| n.distance)
                .find(|&d| d > 0.0)
        })
        .map(f64::sqrt)
        .collect();
    if d.is_empty() {
        return 0.0;
    }
    let mid = d.len() / 2;
    d.select_nth_unstable_by(mid, f64::total_cmp);
    d[mid]
}

/// Fit the map to `readings`, `known(r)` being the counts point sources explain at each.
/// `None` when there is nothing to fit or the grid would be too large.
pub fn fit(
    readings: &[&Reading],
    detector: Detector,
    height_m: f64,
    known: impl Fn(&Reading) -> f64,
) -> Option<ContaminationMap> {
    if readings.len() < 3 {
        return None;
    }
    let spacing = median_spacing(readings);
    let mut cell_m = spacing.max(height_m.abs()).max(0.1);
    while cells_bound(readings, cell_m) > TARGET_CELLS {
        cell_m *= 1.25;
    }
    let kernel_radius_m = KERNEL_CELLS * cell_m.max(height_m.abs());
    let reach = (kernel_radius_m / cell_m).ceil() as i64;
    let fill_m = kernel_radius_m.max(FILL_CELLS * cell_m);
    let fill = (fill_m / cell_m).ceil() as i64;
    // The active cells: every cell within the fill radius of a reading.
    let mut index: HashMap<(i64, i64), usize> = HashMap::new();
    let mut centres: Vec<[f64; 2]> = Vec::new();
    for r in readings {
        let (cx, cy) = cell_key(r.x, r.y, cell_m);
        for dx in -fill..=fill {
            for dy in -fill..=fill {
                let key = (cx + dx, cy + dy);
                let centre = [(key.0 as f64 + 0.5) * cell_m, (key.1 as f64 + 0.5) * cell_m];
                let d2 = (centre[0] - r.x).powi(2) + (centre[1] - r.y).powi(2);
                if d2 <= fill_m * fill_m && !index.contains_key(&key) {
                    index.insert(key, centres.len());
                    centres.push(centre);
                    if centres.len() > MAX_CELLS {
                        return None;
                    }
                }
            }
        }
    }
    let obs: Vec<Obs> = readings
        .iter()
        .map(|r| {
            let e = r.efficiency.unwrap_or(detector.efficiency);
            let p = r.position();
            let (cx, cy) = cell_key(r.x, r.y, cell_m);
            let mut kernel = Vec::new();
            for dx in -reach..=reach {
                for dy in -reach..=reach {
                    if let Some(&i) = index.get(&(cx + dx, cy + dy))
                        && let Some(k) = cell_kernel(cell_m, kernel_radius_m, centres[i], p)
                    {
                        kernel.push((i, r.dwell_s * e * k));
                    }
                }
            }
            Obs {
                p,
                efficiency: e,
                counts: r.counts as f64,
                dwell: r.dwell_s,
                known: known(r),
                kernel,
            }
        })
        .collect();
    let neighbours: Vec<Vec<usize>> = centres
        .iter()
        .map(|c| {
            let (cx, cy) = cell_key(c[0], c[1], cell_m);
            let mut n = Vec::new();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    if (dx, dy) != (0, 0)
                        && let Some(&j) = index.get(&(cx + dx, cy + dy))
                    {
                        n.push(j);
                    }
                }
            }
            n
        })
        .collect();
    let (mut q, background) = ems(&obs, &neighbours, centres.len(), detector.background_cps);
    fill_unseen(&mut q, &obs, &neighbours);
    // Fisher information of each cell alone, at the fitted means.
    let mut information = vec![0.0; centres.len()];
    for o in &obs {
        let mu = mean(o, &q, background).max(1e-9);
        for &(i, k) in &o.kernel {
            information[i] += k * k / mu;
        }
    }
    let mut cells: Vec<Cell> = centres
        .iter()
        .zip(&q)
        .zip(&information)
        .map(|((c, &intensity), &info)| Cell {
            x: c[0],
            y: c[1],
            intensity,
            sd: if info > 0.0 {
                1.0 / info.sqrt()
            } else {
                f64::INFINITY
            },
            hotspot: false,
        })
        .collect();
    for i in point_like_cells(&obs, &q, background, &centres, &neighbours) {
        cells[i].hotspot = true;
    }
    Some(ContaminationMap {
        cells,
        cell_m,
        kernel_radius_m,
        background_cps: background,
        efficiency: detector.efficiency,
        index,
    })
}

/// The local maxima of the map where a point source explains the readings around them
/// better than the map does: the cell and its neighbours are set to the level of the ring
/// around them, a point source at the cell's centre takes the rest (its strength fitted by
/// Poisson maximum likelihood), and the deviance of the readings that see the cell is
/// compared.
fn point_like_cells(
    obs: &[Obs],
    q: &[f64],
    background: f64,
    centres: &[[f64; 2]],
    neighbours: &[Vec<usize>],
) -> Vec<usize> {
    let mut seen_by: Vec<Vec<usize>> = vec![Vec::new(); q.len()];
    for (j, o) in obs.iter().enumerate() {
        for &(i, _) in &o.kernel {
            seen_by[i].push(j);
        }
    }
    let mut out = Vec::new();
    for i in 0..q.len() {
        let nb = &neighbours[i];
        if seen_by[i].is_empty() || nb.is_empty() || nb.iter().any(|&j| q[j] > q[i]) {
            continue;
        }
        // The ring: neighbours of the neighbours, outside the 3 x 3 block.
        let block: std::collections::HashSet<usize> =
            nb.iter().copied().chain(std::iter::once(i)).collect();
        let ring: std::collections::HashSet<usize> = nb
            .iter()
            .flat_map(|&j| neighbours[j].iter().copied())
            .filter(|j| !block.contains(j))
            .collect();
        let level = if ring.is_empty() {
            0.0
        } else {
            ring.iter().map(|&j| q[j]).sum::<f64>() / ring.len() as f64
        };
        let local: Vec<(f64, f64, f64)> = seen_by[i]
            .iter()
            .map(|&j| {
                let o = &obs[j];
                let map_mu = mean(o, q, background);
                let flattened = map_mu
                    - o.kernel
                        .iter()
                        .filter(|(c, _)| block.contains(c))
                        .map(|&(c, k)| k * (q[c] - level))
                        .sum::<f64>();
                let c = centres[i];
                let r2 = (c[0] - o.p[0]).powi(2)
                    + (c[1] - o.p[1]).powi(2)
                    + (o.p[2] * o.p[2]).max(crate::model::physics::MIN_DISTANCE_SQ);
                let per_uci = o.dwell * o.efficiency * BQ_PER_UCI / r2;
                (o.counts, flattened.max(1e-9), per_uci)
            })
            .collect();
        let strength = fit_point_strength(&local);
        let dev = |mu: &dyn Fn(&(f64, f64, f64)) -> f64| -> f64 {
            local.iter().map(|t| poisson_deviance(t.0, mu(t))).sum()
        };
        let map_dev: f64 = seen_by[i]
            .iter()
            .map(|&j| poisson_deviance(obs[j].counts, mean(&obs[j], q, background)))
            .sum();
        let point_dev = dev(&|t| t.1 + strength * t.2);
        if map_dev - point_dev > HOTSPOT_DEVIANCE {
            out.push(i);
        }
    }
    out
}

/// The point strength (uCi, >= 0) maximising the Poisson likelihood of (counts, base mean,
/// mean per uCi) triples: Newton's method on a concave function of one variable.
fn fit_point_strength(local: &[(f64, f64, f64)]) -> f64 {
    let mut a = {
        let excess: f64 = local.iter().map(|t| t.0 - t.1).sum();
        let per: f64 = local.iter().map(|t| t.2).sum();
        (excess / per.max(1e-12)).max(0.0)
    };
    for _ in 0..30 {
        let (mut g, mut h) = (0.0, 0.0);
        for &(y, base, per) in local {
            let mu = base + a * per;
            g += per * (y / mu - 1.0);
            h -= per * per * y / (mu * mu);
        }
        if h >= 0.0 {
            break;
        }
        let next = (a - g / h).max(0.0);
        if (next - a).abs() <= 1e-9 * a.max(1e-9) {
            a = next;
            break;
        }
        a = next;
    }
    a
}

/// Cells no reading sees get the harmonic interpolation of their neighbours (Gauss-Seidel
/// sweeps of the neighbour mean, the seen cells held): across a gap in the survey the map
/// runs from one side's intensity to the other's, as a stretch of road does.
fn fill_unseen(q: &mut [f64], obs: &[Obs], neighbours: &[Vec<usize>]) {
    let mut seen = vec![false; q.len()];
    for o in obs {
        for &(i, _) in &o.kernel {
            seen[i] = true;
        }
    }
    let unseen: Vec<usize> = (0..q.len()).filter(|&i| !seen[i]).collect();
    let peak = q.iter().copied().fold(0.0, f64::max);
    for _ in 0..FILL_SWEEPS {
        let mut change: f64 = 0.0;
        for &i in &unseen {
            let nb = &neighbours[i];
            if nb.is_empty() {
                continue;
            }
            let v = nb.iter().map(|&j| q[j]).sum::<f64>() / nb.len() as f64;
            // Over-relaxed (SOR): converges in tens of sweeps where plain sweeps take
            // thousands; kept non-negative.
            let next = (q[i] + OVER_RELAXATION * (v - q[i])).max(0.0);
            change = change.max((next - q[i]).abs());
            q[i] = next;
        }
        if change <= 1e-6 * peak {
            break;
        }
    }
}

/// Sweeps of the gap fill at most.
const FILL_SWEEPS: usize = 2_000;

/// SOR factor of the gap fill (1: plain Gauss-Seidel; near 2 for large grids).
const OVER_RELAXATION: f64 = 1.9;

fn mean(o: &Obs, q: &[f64], background: f64) -> f64 {
    o.known + o.dwell * background + o.kernel.iter().map(|&(i, k)| k * q[i]).sum::<f64>()
}

/// EMS: MLEM steps for the cells and the background, each followed by a smoothing.
fn ems(obs: &[Obs], neighbours: &[Vec<usize>], n: usize, background0: f64) -> (Vec<f64>, f64) {
    // Start flat: a tenth of the mean excess spread evenly, and the mission's background.
    let total_dwell: f64 = obs.iter().map(|o| o.dwell).sum();
    let mut background = if background0 > 0.0 {
        background0
    } else {
        0.5 * obs.iter().map(|o| o.counts).sum::<f64>() / total_dwell.max(1e-9)
    };
    let sensitivity: Vec<f64> = {
        let mut s = vec![0.0; n];
        for o in obs {
            for &(i, k) in &o.kernel {
                s[i] += k;
            }
        }
        s
    };
    let excess: f64 = obs
        .iter()
        .map(|o| (o.counts - o.known - o.dwell * background).max(0.0))
        .sum();
    let total_sensitivity: f64 = sensitivity.iter().sum();
    let start = 0.1 * excess / total_sensitivity.max(1e-12);
    let mut q = vec![start.max(1e-12); n];
    let mut back = vec![0.0; n];
    // The prior smooths seen cells toward seen neighbours only; unseen ones are filled after.
    let seen_neighbours: Vec<Vec<usize>> = neighbours
        .iter()
        .map(|nb| {
            nb.iter()
                .copied()
                .filter(|&j| sensitivity[j] > 0.0)
                .collect()
        })
        .collect();
    for _ in 0..ITERATIONS {
        back.iter_mut().for_each(|b| *b = 0.0);
        let mut back_background = 0.0;
        for o in obs {
            let ratio = o.counts / mean(o, &q, background).max(1e-12);
            for &(i, k) in &o.kernel {
                back[i] += k * ratio;
            }
            back_background += o.dwell * ratio;
        }
        for i in 0..n {
            if sensitivity[i] > 0.0 {
                q[i] *= back[i] / sensitivity[i];
            }
        }
        background *= back_background / total_dwell.max(1e-12);
        let smoothed: Vec<f64> = (0..n)
            .map(|i| {
                let nb = &seen_neighbours[i];
                if nb.is_empty() || sensitivity[i] == 0.0 {
                    q[i]
                } else {
                    let around = nb.iter().map(|&j| q[j]).sum::<f64>() / nb.len() as f64;
                    (1.0 - SMOOTHING) * q[i] + SMOOTHING * around
                }
            })
            .collect();
        q = smoothed;
    }
    (q, background)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DET: Detector = Detector {
        efficiency: 1e-4,
        background_cps: 1.0,
    };

    /// Readings every 2 m along a 200 m road, 1 m up, 5 s dwell, with counts at their mean
    /// for a deposit of `q(x, y)` uCi/m^2 over a 10 m strip.
    fn road(q: impl Fn(f64, f64) -> f64) -> Vec<Reading> {
        (0..100)
            .map(|i| {
                let x = 2.0 * i as f64;
                let mut rate = DET.background_cps;
                let step = 0.5;
                let mut gx = -20.0;
                while gx < 220.0 {
                    let mut gy = -5.0;
                    while gy < 5.0 {
                        let r2 = (gx - x).powi(2) + gy * gy + 1.0;
                        rate += BQ_PER_UCI * DET.efficiency * q(gx, gy) * step * step / r2;
                        gy += step;
                    }
                    gx += step;
                }
                Reading::new(
                    i as f64 * 5.0,
                    [x, 0.0, 1.0],
                    (rate * 5.0).round() as u64,
                    5.0,
                )
            })
            .collect()
    }

    #[test]
    fn a_deposit_that_rises_along_a_road_is_mapped_rising_and_predicts_the_counts() {
        let readings = road(|x, _| if x > 100.0 { 0.02 } else { 0.002 });
        let refs: Vec<&Reading> = readings.iter().collect();
        let map = fit(&refs, DET, 1.0, |_| 0.0).unwrap();
        assert!(map.cells.iter().all(|c| c.intensity >= 0.0));
        let mean_where = |lo: f64, hi: f64| {
            let cs: Vec<&Cell> = map
                .cells
                .iter()
                .filter(|c| c.x > lo && c.x < hi && c.y.abs() < 3.0)
                .collect();
            cs.iter().map(|c| c.intensity).sum::<f64>() / cs.len() as f64
        };
        assert!(mean_where(130.0, 190.0) > 4.0 * mean_where(10.0, 70.0));
        // The fitted model reproduces the readings it was fitted to within a few percent.
        for r in &readings {
            let mu = r.dwell_s * map.rate_at(DET.efficiency, r.position());
            assert!(
                (mu - r.counts as f64).abs() < 0.1 * r.counts as f64 + 3.0,
                "{} counts, {mu:.1} fitted at x = {}",
                r.counts,
                r.x
            );
        }
    }

    #[test]
    fn the_raster_holds_every_cell_where_it_lies_and_keeps_the_peak_when_pooled() {
        let readings = road(|x, _| if (x - 150.0).abs() < 4.0 { 0.05 } else { 0.002 });
        let refs: Vec<&Reading> = readings.iter().collect();
        let map = fit(&refs, DET, 1.0, |_| 0.0).unwrap();
        let full = map.raster(usize::MAX);
        assert_eq!(full.cell_m, map.cell_m);
        for c in map.cells.iter().step_by(97) {
            assert_eq!(
                full.at(c.x, c.y),
                Some(c.intensity as f32),
                "cell at {}, {}",
                c.x,
                c.y
            );
        }
        // Outside the cells the fit held there is no estimate, not a zero.
        assert_eq!(full.at(full.min[0] - 1.0, full.min[1]), None);
        assert!(full.intensity.iter().any(|v| v.is_nan()));
        // Capped: whole multiples of the cell, and the strongest cell survives the pooling.
        let small = map.raster(500);
        assert!(small.nx * small.ny <= 500, "{} x {}", small.nx, small.ny);
        assert_eq!(
            small.cell_m / map.cell_m,
            (small.cell_m / map.cell_m).round()
        );
        let top = small
            .intensity
            .iter()
            .copied()
            .filter(|v| !v.is_nan())
            .fold(0f32, f32::max);
        assert_eq!(top, map.peak() as f32);
    }

    #[test]
    fn the_cell_integral_matches_a_fine_sum_wherever_the_detector_is() {
        let fine = |c: [f64; 2], p: [f64; 3], cell: f64| {
            let n = 400;
            let step = cell / n as f64;
            let mut sum = 0.0;
            for i in 0..n {
                for j in 0..n {
                    let x = c[0] - 0.5 * cell + (i as f64 + 0.5) * step;
                    let y = c[1] - 0.5 * cell + (j as f64 + 0.5) * step;
                    sum += step * step / ((x - p[0]).powi(2) + (y - p[1]).powi(2) + p[2] * p[2]);
                }
            }
            sum
        };
        for p in [
            [0.0, 0.0, 1.0],
            [20.0, -7.0, 1.0],
            [33.0, 0.0, 1.0],
            [70.0, 40.0, 2.0],
        ] {
            let exact = fine([0.0, 0.0], p, 66.0);
            let got = polar_cell_integral(66.0, [0.0, 0.0], p, p[2] * p[2]);
            assert!(
                (got - exact).abs() < 0.01 * exact,
                "{p:?}: {got} against {exact}"
            );
        }
    }

    #[test]
    fn background_alone_gives_a_near_empty_map_and_the_background_back() {
        let readings = road(|_, _| 0.0);
        let refs: Vec<&Reading> = readings.iter().collect();
        let map = fit(&refs, DET, 1.0, |_| 0.0).unwrap();
        assert!(
            (map.background_cps - 1.0).abs() < 0.1,
            "{}",
            map.background_cps
        );
        assert_eq!(map.hotspots().count(), 0);
    }

    #[test]
    fn one_hot_cell_among_a_flat_deposit_is_flagged_as_a_hotspot() {
        let readings = road(|x, y| {
            if (x - 101.0).abs() < 1.0 && y.abs() < 1.0 {
                5.0
            } else {
                0.002
            }
        });
        let refs: Vec<&Reading> = readings.iter().collect();
        let map = fit(&refs, DET, 1.0, |_| 0.0).unwrap();
        let hot: Vec<&Cell> = map.hotspots().collect();
        assert!(!hot.is_empty());
        assert!(hot.iter().all(|c| (c.x - 101.0).abs() < 6.0), "{hot:?}");
    }
}
