//! Spatial index of particle positions for fusion-range queries.
//!
//! A uniform grid over the area (cells of half the fusion range). Chosen over a k-d tree
//! (kiddo) because every reading moves the particles it touches: the grid re-files them by
//! rewriting only the cells that the reading's query scanned, where a tree would need a
//! rebuild or a remove-and-insert with rebalancing per particle.

/// Particle index by horizontal position.
#[derive(Debug, Clone)]
pub struct GridIndex {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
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
            nx,
            ny,
            cells: vec![Vec::new(); nx * ny],
        };
        for (i, (&x, &y)) in xs.iter().zip(ys).enumerate() {
            let c = index.cell_of(x, y);
            index.cells[c].push(i as u32);
        }
        index
    }

    pub fn cell_size(&self) -> f64 {
        self.cell
    }

    pub fn cell_count(&self) -> usize {
        self.cells.len()
    }

    #[inline]
    fn cell_coords(&self, x: f64, y: f64) -> (usize, usize) {
        let cx = ((x - self.origin[0]) / self.cell).floor();
        let cy = ((y - self.origin[1]) / self.cell).floor();
        let clamp = |v: f64, n: usize| {
            if v.is_nan() || v < 0.0 {
                0
            } else {
                (v as usize).min(n - 1)
            }
        };
        (clamp(cx, self.nx), clamp(cy, self.ny))
    }

    /// Index of the cell holding `(x, y)` (row-major).
    #[inline]
    pub fn cell_of(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_coords(x, y);
        cy * self.nx + cx
    }

    /// The particles `moved` (all found by `within` around `center` and `radius`) have new
    /// positions: re-file them. `mark` is scratch of one flag per particle, all false.
    pub fn refile(
        &mut self,
        xs: &[f64],
        ys: &[f64],
        (center, radius): ([f64; 2], f64),
        moved: &[u32],
        mark: &mut [bool],
    ) {
        for &i in moved {
            mark[i as usize] = true;
        }
        let [x, y] = center;
        let (x0, y0) = self.cell_coords(x - radius, y - radius);
        let (x1, y1) = self.cell_coords(x + radius, y + radius);
        for cy in y0..=y1 {
            for cx in x0..=x1 {
                self.cells[cy * self.nx + cx].retain(|&i| !mark[i as usize]);
            }
        }
        for &i in moved {
            mark[i as usize] = false;
            let c = self.cell_of(xs[i as usize], ys[i as usize]);
            self.cells[c].push(i);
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
            let (ylo, yhi) = (
                self.origin[1] + cy as f64 * self.cell,
                self.origin[1] + (cy + 1) as f64 * self.cell,
            );
            let dy_far = (y - ylo).abs().max((y - yhi).abs());
            for cx in x0..=x1 {
                let members = &self.cells[cy * self.nx + cx];
                let (xlo, xhi) = (
                    self.origin[0] + cx as f64 * self.cell,
                    self.origin[0] + (cx + 1) as f64 * self.cell,
                );
                let dx_far = (x - xlo).abs().max((x - xhi).abs());
                // Border cells may hold particles clamped into them from outside; test those.
                let interior = cx > 0 && cy > 0 && cx + 1 < self.nx && cy + 1 < self.ny;
                if interior && dx_far * dx_far + dy_far * dy_far <= r2 {
                    out.extend_from_slice(members);
                    continue;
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
    fn radius_queries_match_brute_force_after_refiling() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut xs: Vec<f64> = (0..2000).map(|_| rng.random_range(0.0..20.0)).collect();
        let mut ys: Vec<f64> = (0..2000).map(|_| rng.random_range(0.0..20.0)).collect();
        let mut index = GridIndex::build(&xs, &ys, [0.0, 0.0], [20.0, 20.0], 1.5);
        let mut mark = vec![false; 2000];
        let mut moved = Vec::new();
        for &(cx, cy) in &[(5.0, 5.0), (10.0, 12.0), (0.5, 19.0)] {
            index.within(&xs, &ys, cx, cy, 3.0, &mut moved);
            for &i in &moved {
                // Anywhere near the circle, some outside the scanned block.
                xs[i as usize] = (cx + rng.random_range(-4.0..4.0f64)).clamp(0.0, 20.0);
                ys[i as usize] = (cy + rng.random_range(-4.0..4.0f64)).clamp(0.0, 20.0);
            }
            index.refile(&xs, &ys, ([cx, cy], 3.0), &moved, &mut mark);
        }
        assert!(mark.iter().all(|m| !m));
        let mut out = Vec::new();
        for &(x, y) in &[(0.0, 0.0), (10.0, 10.0), (19.9, 3.0), (25.0, 25.0)] {
            index.within(&xs, &ys, x, y, 3.0, &mut out);
            let mut got = out.clone();
            got.sort_unstable();
            assert_eq!(got, brute(&xs, &ys, x, y, 3.0), "query at {x},{y}");
        }
    }
}
