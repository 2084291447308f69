//! Particles as a struct of arrays: one column per parameter, plus weights and ids.
//!
//! The number of parameters is a property of the store (set from the model's `Geometry`), so
//! loops run over columns and nothing assumes `(x, y, A)`.

/// A set of single-source hypotheses with weights.
#[derive(Debug, Clone, PartialEq)]
pub struct ParticleStore {
    /// `columns[d][i]` is parameter d of particle i.
    columns: Vec<Vec<f64>>,
    weights: Vec<f64>,
    /// Id of the initial particle this one descends from (particle-id clustering, plots).
    ids: Vec<u32>,
}

impl ParticleStore {
    /// An empty store for parameter vectors of length `dims`.
    pub fn new(dims: usize) -> Self {
        ParticleStore {
            columns: vec![Vec::new(); dims],
            weights: Vec::new(),
            ids: Vec::new(),
        }
    }

    /// The same with room for `n` particles: a store grown a push at a time copied itself
    /// over again as it doubled (a fifth of the page faults of a 1e5-particle replay).
    pub fn with_capacity(dims: usize, n: usize) -> Self {
        ParticleStore {
            columns: (0..dims).map(|_| Vec::with_capacity(n)).collect(),
            weights: Vec::with_capacity(n),
            ids: Vec::with_capacity(n),
        }
    }

    pub fn dims(&self) -> usize {
        self.columns.len()
    }

    pub fn len(&self) -> usize {
        self.weights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }

    /// Append one particle; `params.len()` must equal `dims()`.
    pub fn push(&mut self, params: &[f64], weight: f64, id: u32) {
        debug_assert_eq!(params.len(), self.dims());
        for (col, &v) in self.columns.iter_mut().zip(params) {
            col.push(v);
        }
        self.weights.push(weight);
        self.ids.push(id);
    }

    pub fn column(&self, d: usize) -> &[f64] {
        &self.columns[d]
    }

    /// Every parameter column, in order.
    pub fn columns(&self) -> &[Vec<f64>] {
        &self.columns
    }

    /// The parameter columns, the weights and the ids at once, to write a particle's
    /// fields in one pass.
    pub fn parts_mut(&mut self) -> (&mut [Vec<f64>], &mut [f64], &mut [u32]) {
        (&mut self.columns, &mut self.weights, &mut self.ids)
    }

    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    pub fn weights_mut(&mut self) -> &mut [f64] {
        &mut self.weights
    }

    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Parameter d of particle i.
    #[inline]
    pub fn get(&self, d: usize, i: usize) -> f64 {
        self.columns[d][i]
    }

    #[inline]
    pub fn set(&mut self, d: usize, i: usize, v: f64) {
        self.columns[d][i] = v;
    }

    pub fn set_id(&mut self, i: usize, id: u32) {
        self.ids[i] = id;
    }

    /// Copy particle i's parameters into `out`.
    pub fn params_into(&self, i: usize, out: &mut [f64]) {
        for (o, col) in out.iter_mut().zip(&self.columns) {
            *o = col[i];
        }
    }

    /// Reorder particles: new position k holds old particle `order[k]`. Each column is
    /// written into `spare`'s buffers and swapped with them, so a store re-sorted at every
    /// time step reuses two allocations instead of making one a column (fresh pages for
    /// each were a twentieth of a survey replay at 1e5 particles, measured).
    pub fn permute(&mut self, order: &[u32], spare: &mut PermuteSpare) {
        debug_assert_eq!(order.len(), self.len());
        for col in self.columns.iter_mut().chain([&mut self.weights]) {
            spare.values.clear();
            spare.values.extend(order.iter().map(|&i| col[i as usize]));
            std::mem::swap(col, &mut spare.values);
        }
        spare.ids.clear();
        spare
            .ids
            .extend(order.iter().map(|&i| self.ids[i as usize]));
        std::mem::swap(&mut self.ids, &mut spare.ids);
    }

    /// Scale weights to sum to one (no-op when they sum to zero).
    pub fn normalize(&mut self) {
        let total: f64 = self.weights.iter().sum();
        if total > 0.0 && total.is_finite() {
            self.weights.iter_mut().for_each(|w| *w /= total);
        }
    }

    pub fn total_weight(&self) -> f64 {
        self.weights.iter().sum()
    }

    /// Bytes of particle data held (for memory accounting in benchmarks and the TUI).
    pub fn heap_bytes(&self) -> usize {
        let per = self.dims() * 8 + 8 + 4;
        self.len() * per
    }
}

/// The buffers `ParticleStore::permute` writes into, kept by whoever permutes often.
#[derive(Debug, Clone, Default)]
pub struct PermuteSpare {
    values: Vec<f64>,
    ids: Vec<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_keeps_columns_of_any_dimension() {
        let mut s = ParticleStore::new(4);
        s.push(&[1.0, 2.0, 3.0, 4.0], 0.5, 0);
        s.push(&[5.0, 6.0, 7.0, 8.0], 1.5, 1);
        assert_eq!((s.len(), s.dims()), (2, 4));
        assert_eq!(s.column(3), &[4.0, 8.0]);
        let mut p = [0.0; 4];
        s.params_into(1, &mut p);
        assert_eq!(p, [5.0, 6.0, 7.0, 8.0]);
        s.normalize();
        assert_eq!(s.weights(), &[0.25, 0.75]);
        s.permute(&[1, 0], &mut PermuteSpare::default());
        assert_eq!(s.column(0), &[5.0, 1.0]);
        assert_eq!((s.weights(), s.ids()), (&[0.75, 0.25][..], &[1, 0][..]));
    }
}
