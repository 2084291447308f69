//! Spatial index of particle positions for fusion-range queries.
//!
//! A uniform grid over the area (cells of half the fusion range). Chosen over a k-d tree
//! (kiddo) because every reading moves the particles it touches: the grid takes them out of
//! the cells the reading's query scanned and files them again where they land, where a tree
//! would need a rebuild or a remove-and-insert with rebalancing per particle.

use crate::model::poisson::{floor_below_2_52, whole_to_u32};

/// Particle index by horizontal position.
#[derive(Debug, Clone)]
pub struct GridIndex {
    origin: [f64; 2],
    cell: f64,
    /// `1 / cell`: filing multiplies instead of dividing (two divisions a particle were 2 %
    /// of the update).
    per_metre: f64,
    nx: usize,
    ny: usize,
    /// The last column's and row's numbers as floats, for `cell_coords`' clamp.
    last: [f64; 2],
    cells: Vec<Vec<u32>>,
}

impl GridIndex {
    /// Index points `(xs[i], ys[i])` inside the box `min..max` with cells of about `cell` metres.
    pub fn build(xs: &[f64], ys: &[f64], min: [f64; 2], max: [f64; 2], cell: f64) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            1.0
        };
        // Bound the grid so a tiny cell on a huge area cannot exhaust memory.
        let span = [(max[0] - min[0]).max(cell), (max[1] - min[1]).max(cell)];
        let cell = cell.max((span[0] * span[1] / 4e6).sqrt());
        let nx = ((span[0] / cell).ceil() as usize).max(1);
        let ny = ((span[1] / cell).ceil() as usize).max(1);
        let mut index = GridIndex {
            origin: min,
            cell,
            per_metre: 1.0 / cell,
            nx,
            ny,
            last: [(nx - 1) as f64, (ny - 1) as f64],
            cells: vec![Vec::new(); nx * ny],
        };
        index.refile_all(xs, ys);
        index
    }

    /// Index `(xs[i], ys[i])` anew in the same grid, keeping the cells' allocations: a new
    /// grid allocated every cell again, a fifth of starting an engine (measured, 1,000
    /// particles), and it is rebuilt at every time step.
    pub fn refile_all(&mut self, xs: &[f64], ys: &[f64]) {
        for members in &mut self.cells {
            members.clear();
        }
        for (i, (&x, &y)) in xs.iter().zip(ys).enumerate() {
            let c = self.cell_of(x, y);
            self.cells[c].push(i as u32);
        }
    }

    /// Index a store sorted by cell: cell `c` holds the slots from the previous cell's end
    /// to `ends[c]`. What `refile_all` gives for such a store, without finding each
    /// particle's cell again (measured: the filing after the sort in a third of the time at
    /// 1e5 particles).
    pub fn refile_sorted(&mut self, ends: &[u32]) {
        let mut start = 0;
        for (members, &end) in self.cells.iter_mut().zip(ends) {
            members.clear();
            members.extend(start..end);
            start = end;
        }
    }

    pub fn cell_size(&self) -> f64 {
        self.cell
    }

    pub fn cell_count(&self) -> usize {
        self.cells.len()
    }

    #[inline]
    fn cell_coords(&self, x: f64, y: f64) -> (usize, usize) {
        let cx = (x - self.origin[0]) * self.per_metre;
        let cy = (y - self.origin[1]) * self.per_metre;
        (cell_number(cx, self.last[0]), cell_number(cy, self.last[1]))
    }

    /// Index of the cell holding `(x, y)` (row-major).
    #[inline]
    pub fn cell_of(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_coords(x, y);
        cy * self.nx + cx
    }

    /// Take the particles within `radius` of `(x, y)` out of the index, into `out`: the
    /// subset a reading moves. `file` puts them back at their new positions. (Re-filing by
    /// scanning the cells for the moved ones again cost 14 % of an update at 1e6 particles.)
    pub fn take_within(
        &mut self,
        xs: &[f64],
        ys: &[f64],
        [x, y]: [f64; 2],
        radius: f64,
        out: &mut Vec<u32>,
    ) {
        out.clear();
        let r2 = radius * radius;
        let (x0, y0) = self.cell_coords(x - radius, y - radius);
        let (x1, y1) = self.cell_coords(x + radius, y + radius);
        for cy in y0..=y1 {
            for cx in x0..=x1 {
                let reach = self.reach(cx, cy, [x, y], radius);
                let members = &mut self.cells[cy * self.nx + cx];
                match reach {
                    Reach::Inside => {
                        out.append(members);
                        continue;
                    }
                    Reach::Outside => continue,
                    Reach::Edge => {}
                }
                split_off_within(members, out, |i| {
                    let (dx, dy) = (xs[i as usize] - x, ys[i as usize] - y);
                    dx * dx + dy * dy <= r2
                });
            }
        }
    }

    /// File `slots` in the cells of their positions.
    pub fn file(&mut self, xs: &[f64], ys: &[f64], slots: &[u32]) {
        for &i in slots {
            let c = self.cell_of(xs[i as usize], ys[i as usize]);
            self.cells[c].push(i);
        }
    }

    /// File `slots` in the cells of the positions that rows of `dims` values, x and y
    /// first, give them, row `j` for `slots[j]`: the filing of a resampled subset, from
    /// the drawn rows rather than the store it is written into meanwhile.
    pub fn file_rows(&mut self, rows: &[f64], dims: usize, slots: &[u32]) {
        for (row, &i) in rows.chunks_exact(dims).zip(slots) {
            let c = self.cell_of(row[0], row[1]);
            self.cells[c].push(i);
        }
    }

    /// Whether cell `(cx, cy)` lies wholly within `radius` of `center`, so that every member
    /// is in range without a distance test, or wholly beyond it, so that none is. Border
    /// cells are neither: they may hold particles clamped into them from outside.
    #[inline]
    fn reach(&self, cx: usize, cy: usize, [x, y]: [f64; 2], radius: f64) -> Reach {
        let interior = cx > 0 && cy > 0 && cx + 1 < self.nx && cy + 1 < self.ny;
        if !interior {
            return Reach::Edge;
        }
        // The nearest and farthest distance of the cell's points from the centre, per axis;
        // the nearest a hair short of the edge, where rounding may file a point either side.
        let span = |v: f64, origin: f64, c: usize| {
            let (lo, hi) = (
                origin + c as f64 * self.cell,
                origin + (c + 1) as f64 * self.cell,
            );
            let near = ((lo - v).max(v - hi) - 1e-9 * self.cell).max(0.0);
            (near, (v - lo).abs().max((v - hi).abs()))
        };
        let ((near_x, far_x), (near_y, far_y)) =
            (span(x, self.origin[0], cx), span(y, self.origin[1], cy));
        let r2 = radius * radius;
        if far_x * far_x + far_y * far_y <= r2 {
            Reach::Inside
        } else if near_x * near_x + near_y * near_y > r2 {
            Reach::Outside
        } else {
            Reach::Edge
        }
    }

    /// Indices of particles within horizontal distance `radius` of `(x, y)`, into `out`.
    /// Cells wholly inside the circle are taken without a distance test.
    pub fn within(&self, xs: &[f64], ys: &[f64], x: f64, y: f64, radius: f64, out: &mut Vec<u32>) {
        out.clear();
        let r2 = radius * radius;
        let (x0, y0) = self.cell_coords(x - radius, y - radius);
        let (x1, y1) = self.cell_coords(x + radius, y + radius);
        for cy in y0..=y1 {
            for cx in x0..=x1 {
                let members = &self.cells[cy * self.nx + cx];
                match self.reach(cx, cy, [x, y], radius) {
                    Reach::Inside => {
                        out.extend_from_slice(members);
                        continue;
                    }
                    Reach::Outside => continue,
                    Reach::Edge => {}
                }
                for &i in members {
                    let (dx, dy) = (xs[i as usize] - x, ys[i as usize] - y);
                    if dx * dx + dy * dy <= r2 {
                        out.push(i);
                    }
                }
            }
        }
    }
}

/// How a query's circle meets a cell (`GridIndex::reach`).
enum Reach {
    /// Every member is in range.
    Inside,
    /// No member is.
    Outside,
    /// Each member needs its distance tested.
    Edge,
}

/// `v` truncated to a whole number and clamped to `0..=last` (negatives and NaN to 0), as
/// `(v as i32).clamp(0, last)` gives it, in float arithmetic: a float's `as` cast
/// saturates, in a sequence per value (with the clamp, 13 instructions for a particle's two
/// coordinates at each filing, callgrind).
#[inline(always)]
fn cell_number(v: f64, last: f64) -> usize {
    // `max` first: it takes 0 for NaN. A grid has at most 4e6 cells, so `last < 2^52`.
    whole_to_u32(floor_below_2_52(v.max(0.0).min(last))) as usize
}

/// Move the members for which `taken` holds to the end of `out`, keeping the others: both in
/// their order, as `retain` with a push would, but without a branch on the test. Each member
/// is written to both places and only the cursor of the one it belongs to advances; on a
/// cell the circle's edge crosses the test goes either way about half the time, and the
/// branch mispredicted accordingly (`retain` was 8 % of a replay at 1e5 particles).
fn split_off_within(members: &mut Vec<u32>, out: &mut Vec<u32>, taken: impl Fn(u32) -> bool) {
    let start = out.len();
    out.resize(start + members.len(), 0);
    let (mut next_out, mut kept) = (start, 0);
    for at in 0..members.len() {
        let i = members[at];
        let t = taken(i);
        out[next_out] = i;
        members[kept] = i;
        next_out += usize::from(t);
        kept += usize::from(!t);
    }
    out.truncate(next_out);
    members.truncate(kept);
}

/// Sort particle slots below `bound` ascending: a least-significant-digit radix sort, two
/// or three passes of 11 bits, 3x faster than `sort_unstable` on a 17k-particle subset
/// (measured); `spare` is scratch.
pub fn sort_slots(slots: &mut Vec<u32>, spare: &mut Vec<u32>, bound: usize) {
    const BITS: u32 = 11;
    if slots.len() < 256 {
        slots.sort_unstable();
        return;
    }
    let key_bits = usize::BITS - bound.max(1).leading_zeros();
    spare.clear();
    spare.resize(slots.len(), 0);
    let mut shift = 0;
    while shift < key_bits {
        let mut counts = [0u32; 1 << BITS];
        let digit = |v: u32| ((v >> shift) & ((1 << BITS) - 1)) as usize;
        for &v in slots.iter() {
            counts[digit(v)] += 1;
        }
        let mut at = 0;
        for c in counts.iter_mut() {
            let n = *c;
            *c = at;
            at += n;
        }
        for &v in slots.iter() {
            let d = digit(v);
            spare[counts[d] as usize] = v;
            counts[d] += 1;
        }
        std::mem::swap(slots, spare);
        shift += BITS;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(xs: &[f64], ys: &[f64], x: f64, y: f64, r: f64) -> Vec<u32> {
        (0..xs.len() as u32)
            .filter(|&i| (xs[i as usize] - x).hypot(ys[i as usize] - y) <= r)
            .collect()
    }

    #[test]
    fn positions_off_the_grid_and_nan_go_to_its_border_cells() {
        // 20 m square, 1.5 m cells: 14 x 14.
        let index = GridIndex::build(&[], &[], [0.0, 0.0], [20.0, 20.0], 1.5);
        let last = index.cell_count() - 1;
        assert_eq!(index.cell_of(0.0, 0.0), 0);
        assert_eq!(index.cell_of(1.6, 0.0), 1);
        assert_eq!(index.cell_of(0.0, 1.6), 14);
        assert_eq!(index.cell_of(-0.5, -1e30), 0);
        assert_eq!(index.cell_of(f64::NAN, f64::NAN), 0);
        assert_eq!(index.cell_of(20.0, 20.0), last);
        assert_eq!(index.cell_of(1e30, f64::INFINITY), last);
        assert_eq!(index.cell_of(1e12, -1e12), 13);
    }

    #[test]
    fn a_cell_number_is_the_clamped_truncation_of_its_coordinate() {
        let eps = f64::EPSILON;
        let mut values = vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0, 0.0, 1e300];
        for k in [0.0, 1.0, 2.0, 13.0, 14.0, 15.0, 1e9] {
            values.extend([k, k - 0.5, k + 0.5, k * (1.0 - eps), k * (1.0 + eps), -k]);
        }
        for last in [0usize, 1, 13, 2_000] {
            for &v in &values {
                let cast = (v as i32).clamp(0, last as i32) as usize;
                assert_eq!(cell_number(v, last as f64), cast, "{v} with last {last}");
            }
        }
    }

    #[test]
    fn splitting_a_cell_keeps_both_parts_in_their_order() {
        let mut members: Vec<u32> = (0..40).collect();
        let mut out = vec![100, 101];
        split_off_within(&mut members, &mut out, |i| i % 3 == 0 || i > 35);
        let taken: Vec<u32> = (0..40).filter(|i| i % 3 == 0 || *i > 35).collect();
        let kept: Vec<u32> = (0..40).filter(|i| !(i % 3 == 0 || *i > 35)).collect();
        assert_eq!(out, [vec![100, 101], taken].concat());
        assert_eq!(members, kept);
    }

    #[test]
    fn slots_are_sorted_whatever_their_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut spare = Vec::new();
        for (n, bound) in [
            (10, 50),
            (300, 1 << 11),
            (5_000, 1 << 20),
            (20_000, 3_000_000),
        ] {
            let mut slots: Vec<u32> = (0..n).map(|_| rng.random_range(0..bound as u32)).collect();
            let mut want = slots.clone();
            want.sort_unstable();
            sort_slots(&mut slots, &mut spare, bound);
            assert_eq!(slots, want, "{n} slots below {bound}");
        }
    }

    /// `n` points uniform over a 20 m square, and their index with 1.5 m cells.
    fn indexed(n: usize, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>, GridIndex) {
        let xs: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..20.0)).collect();
        let ys: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..20.0)).collect();
        let index = GridIndex::build(&xs, &ys, [0.0, 0.0], [20.0, 20.0], 1.5);
        (xs, ys, index)
    }

    #[test]
    fn refiling_every_point_indexes_where_they_are_now_and_only_there() {
        let (mut xs, mut ys, mut index) = indexed(1500, &mut ChaCha8Rng::seed_from_u64(6));
        // Every point moves (as after re-sorting the store), then all are filed again.
        xs.reverse();
        ys.iter_mut().for_each(|y| *y = 20.0 - *y);
        index.refile_all(&xs, &ys);
        let mut out = Vec::new();
        for &(x, y) in &[(3.0, 3.0), (10.0, 10.0), (19.9, 0.2)] {
            index.within(&xs, &ys, x, y, 3.0, &mut out);
            out.sort_unstable();
            assert_eq!(out, brute(&xs, &ys, x, y, 3.0), "query at {x},{y}");
        }
    }

    #[test]
    fn radius_queries_match_brute_force_after_taking_and_filing() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut xs, mut ys, mut index) = indexed(2000, &mut rng);
        let mut moved = Vec::new();
        for &(cx, cy) in &[(5.0, 5.0), (10.0, 12.0), (0.5, 19.0)] {
            let mut seen = Vec::new();
            index.within(&xs, &ys, cx, cy, 3.0, &mut seen);
            index.take_within(&xs, &ys, [cx, cy], 3.0, &mut moved);
            let mut taken = moved.clone();
            seen.sort_unstable();
            taken.sort_unstable();
            assert_eq!(taken, seen, "what is taken is what is in range");
            for &i in &moved {
                // Anywhere near the circle, some outside the scanned block.
                xs[i as usize] = (cx + rng.random_range(-4.0..4.0f64)).clamp(0.0, 20.0);
                ys[i as usize] = (cy + rng.random_range(-4.0..4.0f64)).clamp(0.0, 20.0);
            }
            index.file(&xs, &ys, &moved);
        }
        let mut out = Vec::new();
        for &(x, y) in &[(0.0, 0.0), (10.0, 10.0), (19.9, 3.0), (25.0, 25.0)] {
            index.within(&xs, &ys, x, y, 3.0, &mut out);
            let mut got = out.clone();
            got.sort_unstable();
            assert_eq!(got, brute(&xs, &ys, x, y, 3.0), "query at {x},{y}");
        }
    }
}
