//! Weighted mean shift with a flat kernel and a bandwidth per dimension.
//!
//! It follows scikit-learn's `MeanShift` (seeds, stopping rule, merge order, labels) so its
//! tests carry over, with two extensions: each point has a weight, and each dimension its own
//! bandwidth (metres for position, microcurie for strength). Internally every coordinate is
//! divided by its bandwidth, so the kernel is the unit ball.
//!
//! Neighbour search: points sorted into a grid of unit cells over the first two scaled
//! dimensions (compressed rows, contiguous memory); a query scans the 3x3 cells around it.

use rayon::prelude::*;

/// Where the mean-shift iterations start.
#[derive(Debug, Clone, PartialEq)]
pub enum Seeding {
    /// One seed per occupied bin of size = bandwidth (scikit-learn's `bin_seeding=True`).
    Bins { min_bin_freq: usize },
    /// Every point is a seed.
    AllPoints,
    /// Given seeds, in the points' units.
    Given(Vec<Vec<f64>>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct MeanShiftParams {
    pub bandwidth: Vec<f64>,
    pub seeding: Seeding,
    pub max_iter: usize,
    /// Label every point with its nearest centre (true), or only points within the bandwidth.
    pub cluster_all: bool,
}

impl MeanShiftParams {
    pub fn new(bandwidth: Vec<f64>) -> Self {
        MeanShiftParams {
            bandwidth,
            seeding: Seeding::Bins { min_bin_freq: 1 },
            max_iter: 300,
            cluster_all: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeanShiftError {
    #[error("bandwidth must be positive and finite in every dimension (got {0:?})")]
    BadBandwidth(Vec<f64>),
    #[error("points have {points} dimensions but {expected} were expected")]
    DimensionMismatch { points: usize, expected: usize },
    #[error("no points to cluster")]
    NoPoints,
    #[error(
        "No point was within bandwidth={0:?} of any seed. Try a different seeding strategy or increase the bandwidth."
    )]
    NoPointNearSeeds(Vec<f64>),
}

/// Cluster centres ordered by intensity (largest first), and each point's label.
#[derive(Debug, Clone, PartialEq)]
pub struct MeanShiftResult {
    pub centers: Vec<Vec<f64>>,
    /// Weight within one bandwidth of each centre when its seed converged.
    pub intensity: Vec<f64>,
    /// Index into `centers`, or `None` for an orphan (only when `cluster_all` is false).
    pub labels: Vec<Option<usize>>,
    /// Most iterations any seed took.
    pub iterations: usize,
}

impl MeanShiftResult {
    /// Number of points labelled with each centre, and their total weight.
    pub fn support(&self, weights: &[f64]) -> Vec<(usize, f64)> {
        super::clustering::support(&self.labels, weights, self.centers.len())
    }
}

/// Points in scaled space, grouped by grid cell.
struct ScaledGrid {
    dims: usize,
    points: Vec<f64>,
    weights: Vec<f64>,
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    cell_start: Vec<usize>,
}

impl ScaledGrid {
    fn new(scaled: &[f64], weights: &[f64], dims: usize) -> Self {
        let n = weights.len();
        let coord = |i: usize, d: usize| if d < dims { scaled[i * dims + d] } else { 0.0 };
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for i in 0..n {
            for d in 0..2 {
                lo[d] = lo[d].min(coord(i, d));
                hi[d] = hi[d].max(coord(i, d));
            }
        }
        // Unit cells, unless that would mean millions of cells for widely spread points.
        let span = [(hi[0] - lo[0]).max(1.0), (hi[1] - lo[1]).max(1.0)];
        let cell = 1f64.max((span[0] * span[1] / 1e6).sqrt());
        let nx = (span[0] / cell) as usize + 1;
        let ny = (span[1] / cell) as usize + 1;
        let cell_of = |i: usize| {
            let cx = (((coord(i, 0) - lo[0]) / cell) as usize).min(nx - 1);
            let cy = (((coord(i, 1) - lo[1]) / cell) as usize).min(ny - 1);
            cy * nx + cx
        };
        let cells: Vec<usize> = (0..n).map(cell_of).collect();
        let mut cell_start = vec![0usize; nx * ny + 1];
        for &c in &cells {
            cell_start[c + 1] += 1;
        }
        for c in 0..nx * ny {
            cell_start[c + 1] += cell_start[c];
        }
        let mut fill = cell_start.clone();
        let mut points = vec![0.0; n * dims];
        let mut sorted_weights = vec![0.0; n];
        for (i, &c) in cells.iter().enumerate() {
            let k = fill[c];
            fill[c] += 1;
            points[k * dims..(k + 1) * dims].copy_from_slice(&scaled[i * dims..(i + 1) * dims]);
            sorted_weights[k] = weights[i];
        }
        ScaledGrid {
            dims,
            points,
            weights: sorted_weights,
            origin: lo,
            cell,
            nx,
            ny,
            cell_start,
        }
    }

    /// Weighted sum and total weight of the points within distance 1 of `q` (weights are
    /// positive, so a total of zero means no point).
    fn ball_sum(&self, q: &[f64], sum: &mut [f64]) -> f64 {
        sum.iter_mut().for_each(|s| *s = 0.0);
        let dims = self.dims;
        let q0 = q[0];
        let q1 = if dims > 1 { q[1] } else { 0.0 };
        let cell_range = |v: f64, o: f64, n: usize| {
            let lo = ((v - 1.0 - o) / self.cell).floor();
            let hi = ((v + 1.0 - o) / self.cell).floor();
            if hi < 0.0 || lo > (n - 1) as f64 {
                return None;
            }
            Some((lo.max(0.0) as usize, (hi as usize).min(n - 1)))
        };
        let (Some((x0, x1)), Some((y0, y1))) = (
            cell_range(q0, self.origin[0], self.nx),
            cell_range(q1, self.origin[1], self.ny),
        ) else {
            return 0.0;
        };
        // The point sizes of the ground (x, y, strength) and of a volume get loops of a known
        // length, which the compiler unrolls (mean shift 16-18 % faster at 1e4-1e5 points,
        // measured); any other size takes the same loop at run time.
        let cells = ((x0, x1), (y0, y1));
        match dims {
            3 => self.scan::<3>(q, sum, cells),
            4 => self.scan::<4>(q, sum, cells),
            _ => self.scan::<0>(q, sum, cells),
        }
    }

    /// `ball_sum` over the cells `x0..=x1` by `y0..=y1`, for points of `D` values (0: of
    /// `self.dims`).
    #[inline(always)]
    fn scan<const D: usize>(
        &self,
        q: &[f64],
        sum: &mut [f64],
        ((x0, x1), (y0, y1)): ((usize, usize), (usize, usize)),
    ) -> f64 {
        let dims = if D == 0 { self.dims } else { D };
        let (q, sum) = (&q[..dims], &mut sum[..dims]);
        let mut total = 0.0;
        for cy in y0..=y1 {
            let row = cy * self.nx;
            let (start, end) = (self.cell_start[row + x0], self.cell_start[row + x1 + 1]);
            let points = &self.points[start * dims..end * dims];
            // Without a branch: a point outside the ball adds a weight of zero, which leaves
            // every sum as it was to the bit (`s + 0.0 * v == s` for finite `v`), in the same
            // order. The branch went either way about as often near a mode: mispredicted,
            // it was most of the scan.
            for (p, &w) in points.chunks_exact(dims).zip(&self.weights[start..end]) {
                let d2: f64 = p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
                let w = if d2 <= 1.0 { w } else { 0.0 };
                total += w;
                for (s, &v) in sum.iter_mut().zip(p) {
                    *s += w * v;
                }
            }
        }
        total
    }
}

/// Seeds from binning: bins of `bin_size` per dimension, kept when they hold at least
/// `min_bin_freq` points, returned as bin centres in ascending order. When every point has a
/// bin of its own, the points themselves are returned (as scikit-learn does). `points` are
/// row-major, `bin_size.len()` values each.
///
/// The bins are runs of a sort by key rather than a map: a `BTreeMap` keyed by a `Vec` per
/// point (and a `Vec` per point to read from) was a tenth of an estimate at 1,000 particles.
pub fn bin_seeds(points: &[f64], bin_size: &[f64], min_bin_freq: usize) -> Vec<Vec<f64>> {
    let dims = bin_size.len();
    if dims == 0 {
        return Vec::new();
    }
    // A loop, not `flat_map`: collecting that (no length known ahead) was a fifth of it.
    let mut keys: Vec<i64> = Vec::with_capacity(points.len());
    for p in points.chunks_exact(dims) {
        keys.extend(
            p.iter()
                .zip(bin_size)
                .map(|(v, b)| (v / b).round_ties_even() as i64),
        );
    }
    let key = |i: usize| &keys[i * dims..(i + 1) * dims];
    let (order, same_bin) = bin_order(&keys, dims);
    // (first member in `order`, count) per bin, bins ascending.
    let mut bins: Vec<(usize, usize)> = Vec::new();
    for at in 0..order.len() {
        match bins.last_mut() {
            Some((_, count)) if same_bin[at - 1] => *count += 1,
            // The first point (no bin yet), or one whose bin differs from the last.
            _ => bins.push((at, 1)),
        }
    }
    if bins.len() == order.len() {
        return points.chunks_exact(dims).map(<[f64]>::to_vec).collect();
    }
    bins.into_iter()
        .filter(|&(_, count)| count >= min_bin_freq)
        .map(|(first, _)| {
            key(order[first])
                .iter()
                .zip(bin_size)
                .map(|(&k, b)| k as f64 * b)
                .collect()
        })
        .collect()
}

/// Points in order of their bin keys (`dims` a point, compared lexicographically; points of
/// one bin in index order), and for each consecutive pair whether it shares a bin.
///
/// Sorting (key, point) integers instead of points by their key slices: the slice
/// comparisons were most of the seeding, 3 % of a paper-mode Table I run (measured).
fn bin_order(keys: &[i64], dims: usize) -> (Vec<usize>, Vec<bool>) {
    match packed_keys(keys, dims) {
        Some(packed) => {
            let mut pairs: Vec<(u64, usize)> = packed.into_iter().zip(0..).collect();
            pairs.sort_unstable();
            let same = pairs.windows(2).map(|w| w[0].0 == w[1].0).collect();
            (pairs.into_iter().map(|(_, i)| i).collect(), same)
        }
        None => {
            let key = |i: usize| &keys[i * dims..(i + 1) * dims];
            let mut order: Vec<usize> = (0..keys.len() / dims).collect();
            order.sort_unstable_by(|&a, &b| key(a).cmp(key(b)).then(a.cmp(&b)));
            let same = order.windows(2).map(|w| key(w[0]) == key(w[1])).collect();
            (order, same)
        }
    }
}

/// Each point's bin keys (`dims` a point) as one integer that sorts as they do
/// lexicographically: digits over each dimension's range of keys, the first dimension most
/// significant. `None` when the ranges' product passes 64 bits.
fn packed_keys(keys: &[i64], dims: usize) -> Option<Vec<u64>> {
    let mut low = vec![i64::MAX; dims];
    let mut high = vec![i64::MIN; dims];
    for point in keys.chunks_exact(dims) {
        for ((l, h), &k) in low.iter_mut().zip(&mut high).zip(point) {
            (*l, *h) = ((*l).min(k), (*h).max(k));
        }
    }
    // Digit weights, the last dimension's 1.
    let mut weight = vec![0u64; dims];
    let mut next: u128 = 1;
    for d in (0..dims).rev() {
        weight[d] = u64::try_from(next).ok()?;
        let range = (i128::from(high[d]) - i128::from(low[d]) + 1).max(1) as u128;
        next = next
            .checked_mul(range)
            .filter(|&n| n <= u128::from(u64::MAX) + 1)?;
    }
    Some(
        keys.chunks_exact(dims)
            .map(|point| {
                point
                    .iter()
                    .zip(&low)
                    .zip(&weight)
                    .map(|((&k, &l), &w)| (k.abs_diff(l)) * w)
                    .sum()
            })
            .collect(),
    )
}

/// Above this many points, mean shift runs on points merged into bins of a quarter
/// bandwidth (each bin's weighted centroid, carrying its total weight). Converged particle
/// clouds put tens of thousands of particles inside one kernel, so each iteration summed
/// them all (measured: 1e5 particles, 90 % of a live stream's time). The centroid keeps the
/// first moment exact; the kernel boundary is resolved to a quarter bandwidth.
pub const AGGREGATE_ABOVE: usize = 4_096;
const AGGREGATE_BIN: f64 = 0.25;

/// Merge scaled points (row-major) into bins of `AGGREGATE_BIN`: centroids and weights, in
/// a deterministic order (sorted by bin).
fn aggregate(scaled: &[f64], weights: &[f64], dims: usize) -> (Vec<f64>, Vec<f64>) {
    // The bins' members summed in index order, as a stable sort by key gives them.
    let keys: Vec<i64> = scaled
        .iter()
        .map(|v| (v / AGGREGATE_BIN).floor() as i64)
        .collect();
    let (order, same_bin) = bin_order(&keys, dims);
    let (mut points, mut out_w) = (Vec::new(), Vec::new());
    let mut k = 0;
    while k < order.len() {
        let mut j = k;
        let (mut w, mut sum) = (0.0, vec![0.0; dims]);
        while j < order.len() && (j == k || same_bin[j - 1]) {
            let i = order[j];
            w += weights[i];
            for (d, s) in sum.iter_mut().enumerate() {
                *s += weights[i] * scaled[i * dims + d];
            }
            j += 1;
        }
        if w > 0.0 {
            points.extend(sum.iter().map(|s| s / w));
            out_w.push(w);
        }
        k = j;
    }
    (points, out_w)
}

/// Run weighted mean shift over points given as columns (`columns[d][i]`).
pub fn mean_shift(
    columns: &[&[f64]],
    weights: &[f64],
    params: &MeanShiftParams,
) -> Result<MeanShiftResult, MeanShiftError> {
    let dims = params.bandwidth.len();
    if dims == 0 || params.bandwidth.iter().any(|b| !b.is_finite() || *b <= 0.0) {
        return Err(MeanShiftError::BadBandwidth(params.bandwidth.clone()));
    }
    if columns.len() != dims {
        return Err(MeanShiftError::DimensionMismatch {
            points: columns.len(),
            expected: dims,
        });
    }
    let n = weights.len();
    if n == 0 {
        return Err(MeanShiftError::NoPoints);
    }
    let bw = &params.bandwidth;
    let mut scaled = vec![0.0; n * dims];
    for (d, col) in columns.iter().enumerate() {
        for i in 0..n {
            scaled[i * dims + d] = col[i] / bw[d];
        }
    }
    let (work, work_weights) = if n > AGGREGATE_ABOVE {
        aggregate(&scaled, weights, dims)
    } else {
        (scaled.clone(), weights.to_vec())
    };
    let m = work_weights.len();
    let point = |i: usize| work[i * dims..(i + 1) * dims].to_vec();
    let unit = vec![1.0; dims];
    let seeds: Vec<Vec<f64>> = match &params.seeding {
        Seeding::AllPoints => (0..m).map(point).collect(),
        Seeding::Bins { min_bin_freq } => bin_seeds(&work, &unit, *min_bin_freq),
        Seeding::Given(seeds) => seeds
            .iter()
            .map(|s| s.iter().zip(bw).map(|(v, b)| v / b).collect())
            .collect(),
    };
    let grid = ScaledGrid::new(&work, &work_weights, dims);
    let max_iter = params.max_iter;
    // scikit-learn stops when a shift is under 1e-3 bandwidths.
    let stop = 1e-3;
    let converged: Vec<(Vec<f64>, f64, usize)> = seeds
        .par_iter()
        .map(|seed| {
            let mut mean = seed.clone();
            let mut sum = vec![0.0; dims];
            let mut iterations = 0;
            let mut intensity;
            loop {
                let total = grid.ball_sum(&mean, &mut sum);
                intensity = total;
                if total.is_nan() || total <= 0.0 {
                    break;
                }
                let new: Vec<f64> = sum.iter().map(|s| s / total).collect();
                let shift = new
                    .iter()
                    .zip(&mean)
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
                    .sqrt();
                mean = new;
                if shift <= stop || iterations == max_iter {
                    break;
                }
                iterations += 1;
            }
            (mean, intensity, iterations)
        })
        .collect();
    let iterations = converged.iter().map(|c| c.2).max().unwrap_or(0);
    let mut modes: Vec<(Vec<f64>, f64)> = converged
        .into_iter()
        .filter(|c| c.1 > 0.0)
        .map(|c| (c.0, c.1))
        .collect();
    if modes.is_empty() {
        return Err(MeanShiftError::NoPointNearSeeds(bw.clone()));
    }
    // Highest intensity first; ties broken by the centre, descending, as scikit-learn does.
    modes.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| cmp_desc(&a.0, &b.0)));
    // Greedy suppression: a mode is kept unless a stronger kept mode lies within one
    // bandwidth. The kept modes are looked up in a grid: a pairwise scan over the modes, and
    // labelling each point against every mode, were quadratic, 85 % of a 30 km drive's run
    // (thousands of modes over a spread-out posterior).
    let mut index = ModeIndex::default();
    let mut kept: Vec<(Vec<f64>, f64)> = Vec::new();
    for mode in modes {
        if index.nearest_within_one(&kept, &mode.0).is_none() {
            index.insert(kept.len(), &mode.0);
            kept.push(mode);
        }
    }
    let labels: Vec<Option<usize>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let p = &scaled[i * dims..(i + 1) * dims];
            match index.nearest_within_one(&kept, p) {
                Some(c) => Some(c),
                None if params.cluster_all => kept
                    .iter()
                    .enumerate()
                    .map(|(c, (center, _))| (c, dist2(center, p)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(c, _)| c),
                None => None,
            }
        })
        .collect();
    let centers = kept
        .iter()
        .map(|(c, _)| c.iter().zip(bw).map(|(v, b)| v * b).collect())
        .collect();
    let intensity = kept.iter().map(|(_, i)| *i).collect();
    Ok(MeanShiftResult {
        centers,
        intensity,
        labels,
        iterations,
    })
}

/// Up to this many modes, `ModeIndex` scans them all instead of looking up cells.
const SCAN_MODES_UP_TO: usize = 24;

/// Modes by unit cell of their first two scaled coordinates: every mode within distance 1
/// of a point lies in the point's cell or one of its eight neighbours.
#[derive(Default)]
struct ModeIndex {
    /// Fx hashing: labelling each point looks up nine cells, and SipHash's were half of it.
    cells: rustc_hash::FxHashMap<(i64, i64), Vec<usize>>,
}

impl ModeIndex {
    fn cell(p: &[f64]) -> (i64, i64) {
        let c = |d: usize| p.get(d).map_or(0, |v| v.floor() as i64);
        (c(0), c(1))
    }

    fn insert(&mut self, i: usize, p: &[f64]) {
        self.cells.entry(Self::cell(p)).or_default().push(i);
    }

    /// The nearest of `modes` within distance 1 of `p` (the first inserted on a tie, as a
    /// scan in order would give).
    fn nearest_within_one(&self, modes: &[(Vec<f64>, f64)], p: &[f64]) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        let mut consider = |i: usize| {
            let d2 = dist2(&modes[i].0, p);
            let better = match best {
                None => true,
                Some((j, b)) => d2 < b || (d2 == b && i < j),
            };
            if d2 <= 1.0 && better {
                best = Some((i, d2));
            }
        };
        // A few modes (a survey's sources) are quicker to scan than nine cells are to
        // look up: the lookups were 5 % of a Table-I run (measured). Same answer either way.
        if modes.len() <= SCAN_MODES_UP_TO {
            (0..modes.len()).for_each(consider);
            return best.map(|(i, _)| i);
        }
        let (cx, cy) = Self::cell(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(list) = self.cells.get(&(cx + dx, cy + dy)) {
                    list.iter().copied().for_each(&mut consider);
                }
            }
        }
        best.map(|(i, _)| i)
    }
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn cmp_desc(a: &[f64], b: &[f64]) -> std::cmp::Ordering {
    for (x, y) in a.iter().zip(b) {
        match y.total_cmp(x) {
            std::cmp::Ordering::Equal => continue,
            other => return other,
        }
    }
    std::cmp::Ordering::Equal
}

/// Behaviour tests ported from scikit-learn's `sklearn/cluster/tests/test_mean_shift.py`.
#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn columns(points: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let dims = points[0].len();
        (0..dims)
            .map(|d| points.iter().map(|p| p[d]).collect())
            .collect()
    }

    fn run(
        points: &[Vec<f64>],
        weights: &[f64],
        params: &MeanShiftParams,
    ) -> Result<MeanShiftResult, MeanShiftError> {
        let cols = columns(points);
        let refs: Vec<&[f64]> = cols.iter().map(|c| c.as_slice()).collect();
        mean_shift(&refs, weights, params)
    }

    /// make_blobs(n_samples=300, centers=[[1,1],[-1,-1],[1,-1]] + 10, cluster_std=0.4).
    fn three_blobs() -> (Vec<Vec<f64>>, Vec<usize>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.4).unwrap();
        let centers = [[11.0, 11.0], [9.0, 9.0], [11.0, 9.0]];
        let mut points = Vec::new();
        let mut truth = Vec::new();
        for k in 0..300 {
            let c = centers[k % 3];
            points.push(vec![
                c[0] + noise.sample(&mut rng),
                c[1] + noise.sample(&mut rng),
            ]);
            truth.push(k % 3);
        }
        (points, truth)
    }

    #[test]
    fn three_blobs_give_three_centres_at_bandwidth_1_2() {
        let (points, truth) = three_blobs();
        for seeding in [Seeding::Bins { min_bin_freq: 1 }, Seeding::AllPoints] {
            let params = MeanShiftParams {
                seeding,
                ..MeanShiftParams::new(vec![1.2, 1.2])
            };
            let result = run(&points, &vec![1.0; 300], &params).unwrap();
            assert_eq!(result.centers.len(), 3, "{:?}", result.centers);
            // Every blob maps to one centre, and labels agree with the blobs.
            for blob in 0..3 {
                let labels: Vec<_> = (0..300)
                    .filter(|&i| truth[i] == blob)
                    .map(|i| result.labels[i])
                    .collect();
                let first = labels[0];
                let agree = labels.iter().filter(|&&l| l == first).count();
                assert!(agree >= 98, "blob {blob}: {agree} of 100 agree");
            }
        }
    }

    #[test]
    fn bin_seeds_match_scikit_learn() {
        let x = vec![
            vec![1.0, 1.0],
            vec![1.4, 1.4],
            vec![1.8, 1.2],
            vec![2.0, 1.0],
            vec![2.1, 1.1],
            vec![0.0, 0.0],
        ];
        assert_eq!(
            bin_seeds(&x.concat(), &[1.0, 1.0], 1),
            vec![vec![0.0, 0.0], vec![1.0, 1.0], vec![2.0, 1.0]]
        );
        assert_eq!(
            bin_seeds(&x.concat(), &[1.0, 1.0], 2),
            vec![vec![1.0, 1.0], vec![2.0, 1.0]]
        );
        // Bins so small that every point has its own: the points themselves are the seeds.
        assert_eq!(bin_seeds(&x.concat(), &[0.01, 0.01], 1), x);
    }

    #[test]
    fn aggregation_merges_each_quarter_bandwidth_bin_into_its_weighted_centroid() {
        // Bins of 0.25: (0.1, 0.1) and (0.2, 0.05) share one, the others have their own.
        let scaled = [0.1, 0.1, 0.3, 0.1, 0.2, 0.05, -0.1, 0.1];
        let weights = [1.0, 2.0, 3.0, 1.0];
        let (points, w) = aggregate(&scaled, &weights, 2);
        assert_eq!(w, vec![1.0, 4.0, 2.0]);
        let want = [
            -0.1,
            0.1,
            (0.1 + 3.0 * 0.2) / 4.0,
            (0.1 + 3.0 * 0.05) / 4.0,
            0.3,
            0.1,
        ];
        for (got, want) in points.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{points:?}");
        }
        assert_eq!(points.len(), want.len());
    }

    #[test]
    fn packed_bin_keys_sort_as_the_keys_do() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        use rand::RngExt;
        for dims in 1..=4 {
            // Negative and positive keys, narrow and wide ranges, many exact repeats.
            let keys: Vec<i64> = (0..dims * 300)
                .map(|i| rng.random_range(-7..=7) * [1, 1_000, 3, 50_000][i % dims])
                .collect();
            let packed = packed_keys(&keys, dims).expect("the ranges fit 64 bits");
            let key = |i: usize| &keys[i * dims..(i + 1) * dims];
            for a in 0..300 {
                for b in [0, 7, 150, 299] {
                    assert_eq!(
                        packed[a].cmp(&packed[b]),
                        key(a).cmp(key(b)),
                        "{dims} {a} {b}"
                    );
                }
            }
        }
        // Ranges past 64 bits: the caller sorts by the keys themselves, with the same seeds.
        assert_eq!(packed_keys(&[i64::MIN, 0, i64::MAX, 1], 2), None);
        let far = [-1e300, 0.0, 1e300, 1.0, 1e300, 1.0, 5.0, 5.0];
        let seeds = bin_seeds(&far, &[1.0, 1.0], 1);
        assert_eq!(seeds.len(), 3);
        assert!(seeds.windows(2).all(|w| w[0] < w[1]), "{seeds:?}");
    }

    #[test]
    fn seeds_far_from_every_point_are_an_error() {
        let (points, _) = three_blobs();
        let params = MeanShiftParams {
            seeding: Seeding::Given(vec![vec![-9.0, -9.0], vec![-10.0, -10.0]]),
            ..MeanShiftParams::new(vec![0.1, 0.1])
        };
        let err = run(&points, &vec![1.0; 300], &params).unwrap_err();
        assert!(
            err.to_string().contains("No point was within bandwidth"),
            "{err}"
        );
    }

    #[test]
    fn one_point_is_its_own_centre() {
        let result = run(
            &[vec![3.0, -2.0, 40.0]],
            &[1.0],
            &MeanShiftParams::new(vec![0.5, 0.5, 5.0]),
        )
        .unwrap();
        assert_eq!(result.centers, vec![vec![3.0, -2.0, 40.0]]);
        assert_eq!(result.labels, vec![Some(0)]);
    }

    #[test]
    fn identical_points_form_one_cluster_each() {
        // scikit-learn's zero-bandwidth case: [1,1,1,2,2,2,3,3] gives three clusters.
        let points: Vec<Vec<f64>> = [1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 3.0, 3.0]
            .iter()
            .map(|&v| vec![v])
            .collect();
        let result = run(&points, &[1.0; 8], &MeanShiftParams::new(vec![0.1])).unwrap();
        assert_eq!(result.centers.len(), 3);
        let l: Vec<usize> = result.labels.iter().map(|l| l.unwrap()).collect();
        assert!(l[0] == l[1] && l[1] == l[2] && l[3] == l[4] && l[4] == l[5] && l[6] == l[7]);
        assert!(l[0] != l[3] && l[3] != l[6] && l[0] != l[6]);
        // Larger groups are more intense, so they come first.
        assert_eq!(result.centers[2], vec![3.0]);
    }

    #[test]
    fn intensity_ties_are_broken_by_the_centre_and_do_not_depend_on_order() {
        let x = vec![
            vec![1.0, 1.0],
            vec![2.0, 1.0],
            vec![1.0, 0.0],
            vec![4.0, 7.0],
            vec![3.0, 5.0],
            vec![3.0, 6.0],
        ];
        let params = MeanShiftParams::new(vec![2.3, 2.3]);
        let a = run(&x, &[1.0; 6], &params).unwrap();
        assert_eq!(a.centers.len(), 2);
        // Equal intensity: the centre with the larger coordinates is first (label 0).
        assert_eq!(
            a.labels,
            vec![Some(1), Some(1), Some(1), Some(0), Some(0), Some(0)]
        );
        let shuffled = vec![
            x[3].clone(),
            x[1].clone(),
            x[0].clone(),
            x[2].clone(),
            x[4].clone(),
            x[5].clone(),
        ];
        let b = run(&shuffled, &[1.0; 6], &params).unwrap();
        assert_eq!(
            b.labels,
            vec![Some(0), Some(1), Some(1), Some(1), Some(0), Some(0)]
        );
    }

    #[test]
    fn max_iter_bounds_the_iterations() {
        let (points, _) = three_blobs();
        let params = MeanShiftParams {
            max_iter: 1,
            seeding: Seeding::AllPoints,
            ..MeanShiftParams::new(vec![1.2, 1.2])
        };
        let result = run(&points, &vec![1.0; 300], &params).unwrap();
        assert_eq!(result.iterations, 1);
    }

    #[test]
    fn weights_move_the_mode() {
        // Two nearby points: the mode sits at their weighted mean.
        let points = vec![vec![0.0], vec![1.0]];
        let params = MeanShiftParams {
            seeding: Seeding::Given(vec![vec![0.5]]),
            ..MeanShiftParams::new(vec![2.0])
        };
        let result = run(&points, &[1.0, 3.0], &params).unwrap();
        assert!(
            (result.centers[0][0] - 0.75).abs() < 1e-12,
            "{:?}",
            result.centers
        );
    }

    #[test]
    fn per_dimension_bandwidth_separates_on_the_narrow_axis_only() {
        // Same position, strengths 10 and 50: one cluster at 100 uCi bandwidth, two at 5.
        let points: Vec<Vec<f64>> = (0..40)
            .map(|i| {
                vec![
                    5.0 + 0.01 * (i % 5) as f64,
                    5.0,
                    if i < 20 { 10.0 } else { 50.0 },
                ]
            })
            .collect();
        let wide = run(
            &points,
            &[1.0; 40],
            &MeanShiftParams::new(vec![0.5, 0.5, 100.0]),
        )
        .unwrap();
        let narrow = run(
            &points,
            &[1.0; 40],
            &MeanShiftParams::new(vec![0.5, 0.5, 5.0]),
        )
        .unwrap();
        assert_eq!((wide.centers.len(), narrow.centers.len()), (1, 2));
    }

    #[test]
    fn orphans_are_unlabelled_unless_cluster_all() {
        let points = vec![vec![0.0], vec![0.1], vec![5.0]];
        let params = MeanShiftParams {
            seeding: Seeding::Given(vec![vec![0.0]]),
            cluster_all: false,
            ..MeanShiftParams::new(vec![1.0])
        };
        let result = run(&points, &[1.0; 3], &params).unwrap();
        assert_eq!(result.labels, vec![Some(0), Some(0), None]);
        assert_eq!(result.support(&[1.0; 3]), vec![(2, 2.0)]);
    }

    #[test]
    fn large_inputs_are_binned_and_find_the_same_modes() {
        // 30,000 points (over AGGREGATE_ABOVE) in three blobs: three centres at the blobs.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let noise = Normal::new(0.0, 0.2).unwrap();
        let centers = [[2.0, 2.0], [6.0, 2.0], [4.0, 7.0]];
        let points: Vec<Vec<f64>> = (0..30_000)
            .map(|k| {
                let c = centers[k % 3];
                vec![c[0] + noise.sample(&mut rng), c[1] + noise.sample(&mut rng)]
            })
            .collect();
        assert!(points.len() > AGGREGATE_ABOVE);
        let result = run(
            &points,
            &vec![1.0; points.len()],
            &MeanShiftParams::new(vec![1.0, 1.0]),
        )
        .unwrap();
        assert_eq!(result.centers.len(), 3);
        for c in centers {
            assert!(
                result
                    .centers
                    .iter()
                    .any(|m| (m[0] - c[0]).hypot(m[1] - c[1]) < 0.05),
                "{:?}",
                result.centers
            );
        }
        assert_eq!(result.labels.len(), 30_000);
    }

    #[test]
    fn bad_bandwidth_and_empty_input_are_errors() {
        assert!(matches!(
            run(&[vec![1.0]], &[1.0], &MeanShiftParams::new(vec![0.0])),
            Err(MeanShiftError::BadBandwidth(_))
        ));
        assert!(matches!(
            mean_shift(&[&[]], &[], &MeanShiftParams::new(vec![1.0])),
            Err(MeanShiftError::NoPoints)
        ));
    }

    #[test]
    fn the_mode_index_finds_the_nearest_mode_across_cell_boundaries_and_nothing_beyond_one() {
        let near = vec![(vec![0.95, 0.95, 3.0], 1.0), (vec![1.6, 1.2, 3.0], 1.0)];
        // The same two and far-off ones after them: enough modes for the cell lookup.
        let far = (0..SCAN_MODES_UP_TO).map(|k| (vec![100.0 + 3.0 * k as f64, 0.0, 3.0], 1.0));
        let crowd: Vec<_> = near.iter().cloned().chain(far).collect();
        for modes in [near, crowd] {
            let mut index = ModeIndex::default();
            for (i, m) in modes.iter().enumerate() {
                index.insert(i, &m.0);
            }
            let nearest = |p: &[f64]| index.nearest_within_one(&modes, p);
            // In the diagonal neighbour cell, 0.14 away: found, and the nearer of the two.
            assert_eq!(nearest(&[1.05, 1.05, 3.0]), Some(0));
            assert_eq!(nearest(&[1.5, 1.1, 3.0]), Some(1));
            // Near in x-y but 2 bandwidths away in strength, or 1.2 away in x: none.
            assert_eq!(nearest(&[0.95, 0.95, 5.0]), None);
            assert_eq!(nearest(&[-0.25, 0.95, 3.0]), None);
            assert_eq!(nearest(&[-0.04, 0.95, 3.0]), Some(0));
            assert_eq!(nearest(&[103.5, 0.0, 3.0]), (modes.len() > 2).then_some(3));
        }
    }
}
