//! Spatial index of particle positions for fusion-range queries.
//!
//! A uniform grid over the area, cell size about the fusion range, with each particle's cell
//! kept up to date as it moves. Chosen over a k-d tree (kiddo) because every reading moves
//! the particles it touches: the grid moves a particle in O(1), a tree would need a rebuild
//! or a remove-and-insert with rebalancing per particle.

/// Particle index by horizontal position.
#[derive(Debug, Clone)]
pub struct GridIndex {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
    /// For particle i: (cell, slot within the cell).
    location: Vec<(u32, u32)>,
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
            location: Vec::with_capacity(xs.len()),
        };
        for (i, (&x, &y)) in xs.iter().zip(ys).enumerate() {
            let c = index.cell_of(x, y);
            index.location.push((c as u32, index.cells[c].len() as u32));
            index.cells[c].push(i as u32);
        }
        index
    }

    pub fn cell_size(&self) -> f64 {
        self.cell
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

    #[inline]
    fn cell_of(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_coords(x, y);
        cy * self.nx + cx
    }

    /// Particle i is now at `(x, y)`.
    pub fn moved(&mut self, i: usize, x: f64, y: f64) {
        let new_cell = self.cell_of(x, y);
        let (old_cell, slot) = self.location[i];
        if old_cell as usize == new_cell {
            return;
        }
        let old = &mut self.cells[old_cell as usize];
        old.swap_remove(slot as usize);
        if let Some(&other) = old.get(slot as usize) {
            self.location[other as usize].1 = slot;
        }
        self.location[i] = (new_cell as u32, self.cells[new_cell].len() as u32);
        self.cells[new_cell].push(i as u32);
    }

    /// Indices of particles within horizontal distance `radius` of `(x, y)`, into `out`.
    pub fn within(&self, xs: &[f64], ys: &[f64], x: f64, y: f64, radius: f64, out: &mut Vec<u32>) {
        out.clear();
        let r2 = radius * radius;
        let (x0, y0) = self.cell_coords(x - radius, y - radius);
        let (x1, y1) = self.cell_coords(x + radius, y + radius);
        for cy in y0..=y1 {
            for cx in x0..=x1 {
                for &i in &self.cells[cy * self.nx + cx] {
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
    fn radius_queries_match_brute_force_after_moves() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut xs: Vec<f64> = (0..2000).map(|_| rng.random_range(0.0..20.0)).collect();
        let mut ys: Vec<f64> = (0..2000).map(|_| rng.random_range(0.0..20.0)).collect();
        let mut index = GridIndex::build(&xs, &ys, [0.0, 0.0], [20.0, 20.0], 3.0);
        for i in (0..2000).step_by(3) {
            xs[i] = rng.random_range(0.0..20.0);
            ys[i] = rng.random_range(0.0..20.0);
            index.moved(i, xs[i], ys[i]);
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
