//! One reading's effect on the particles: fusion-range reweighting (eq. 9 and 11), resampling
//! within the same subset with Gaussian jitter, and, once per time step, random re-injection.

use rand::{Rng, RngExt};

use super::chunks::{Jitter as ChunkJitter, Likelihood, Plan, Scratch};
use super::index::GridIndex;
use super::init::ParamBounds;
use super::init::PriorSampler;
use super::store::{ParticleStore, PermuteSpare};
use crate::model::Geometry;
use crate::model::poisson::LnFactorial;

/// Particles from which a reading's subset is sorted by slot before it is gathered. Measured
/// on the 40 m survey (`filter_update_40m`, replays of `survey40-8src`): without the sort
/// 1.07x at 1e5 particles, the same at 3e5, 0.94x at 1e6 and 0.84x at 6e5.
const SORT_SLOTS_FROM: usize = 250_000;

/// What one reading tells the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub position: [f64; 3],
    pub counts: f64,
    pub dwell_s: f64,
    pub efficiency: f64,
    /// Rate already explained at this position: background plus resolved sources (eq. 11), cps.
    pub known_rate_cps: f64,
}

/// Resampling noise: zero-mean Gaussian on each position coordinate (metres) and log-normal
/// on the strength (relative), so a 2 uCi and a 200 uCi hypothesis move by the same share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    pub position_m: f64,
    pub strength_rel: f64,
}

/// How a reading is assimilated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateSettings {
    pub fusion_range_m: f64,
    pub jitter: Jitter,
    /// Relative model error: `ln p*` is divided by `1 + alpha^2 I`, as in `c_k`.
    pub model_error: f64,
    /// Resample the subset only when its effective sample size falls below this share of
    /// its size (1 = after every reading, as the paper describes).
    pub resample_below_ess: f64,
}

/// The particle set with its spatial index and the buffers the update reuses.
#[derive(Debug, Clone)]
pub struct ParticleFilter {
    geometry: Geometry,
    bounds: ParamBounds,
    store: ParticleStore,
    index: GridIndex,
    ln_fact: &'static LnFactorial,
    subset: Vec<u32>,
    spare_slots: Vec<u32>,
    scratch: Scratch,
    /// How the current reading's subset is cut for parallel work (kept, as `scratch`).
    plan: Plan,
    /// Buffers of the time step's re-sort, kept: allocated anew they were fresh pages
    /// every time step.
    sort_scratch: SortScratch,
    /// Where re-injected particles are drawn from: the same prior as the initial ones (guided
    /// initialization), or uniformly over the bounds.
    prior: Option<std::sync::Arc<super::init::PositionPrior>>,
    /// The ID the next re-injected particle gets: never one in use before, so that
    /// particle-ID clustering sees it as a new lineage.
    next_id: u32,
}

impl ParticleFilter {
    /// Wrap particles; the index cell is the fusion range.
    pub fn new(
        store: ParticleStore,
        geometry: Geometry,
        bounds: ParamBounds,
        fusion_range_m: f64,
    ) -> Self {
        // The grid without its members: the spatial sort below files every particle (filed
        // here too, they were filed twice; a third of making a filter, measured at 1e5).
        let index = Self::grid_for(&bounds, fusion_range_m);
        let next_id = store.ids().iter().max().map_or(0, |m| m.saturating_add(1));
        let mut filter = ParticleFilter {
            geometry,
            bounds,
            store,
            index,
            ln_fact: LnFactorial::shared(),
            subset: Vec::new(),
            spare_slots: Vec::new(),
            scratch: Scratch::default(),
            plan: Plan::default(),
            sort_scratch: SortScratch::default(),
            prior: None,
            next_id,
        };
        filter.sort_spatially();
        filter
    }

    /// No particles and a one-cell index: the filter of an estimate snapshot, which
    /// clusters points it holds itself (`engine::deferred`).
    pub fn empty(geometry: Geometry, bounds: ParamBounds) -> Self {
        let store = ParticleStore::new(geometry.param_dims());
        let span = (bounds.max[0] - bounds.min[0]).max(bounds.max[1] - bounds.min[1]);
        let one_cell = 2.0 * span.max(1.0);
        ParticleFilter::new(store, geometry, bounds, one_cell)
    }

    /// Re-inject from `prior` instead of uniformly.
    pub fn with_prior(mut self, prior: Option<std::sync::Arc<super::init::PositionPrior>>) -> Self {
        self.prior = prior;
        self
    }

    /// Store particles in grid-cell order, so a fusion-range subset is a few runs of
    /// contiguous memory instead of scattered cache misses (3x faster at 1e6 particles,
    /// measured). Resampling moves particles between cells, so this is redone per time step.
    pub fn sort_spatially(&mut self) {
        let SortScratch {
            cells,
            start,
            order,
            spare,
        } = &mut self.sort_scratch;
        let (xs, ys) = (self.store.column(0), self.store.column(1));
        cells.clear();
        // Cell numbers fit in `u32`: a grid has at most 4e6 cells.
        let numbers = xs
            .iter()
            .zip(ys)
            .map(|(&x, &y)| self.index.cell_of(x, y) as u32);
        cells.extend(numbers);
        start.clear();
        start.resize(self.index.cell_count() + 1, 0);
        for &c in cells.iter() {
            start[c as usize + 1] += 1;
        }
        for c in 0..self.index.cell_count() {
            start[c + 1] += start[c];
        }
        order.clear();
        order.resize(cells.len(), 0);
        for (i, &c) in cells.iter().enumerate() {
            order[start[c as usize] as usize] = i as u32;
            start[c as usize] += 1;
        }
        self.store.permute(order, spare);
        // Each cell's count was added to its start above: `start[c]` is now its end.
        self.index.refile_sorted(&start[..self.index.cell_count()]);
    }

    /// Grid cells of half the fusion range: a query scans ~2x the circle's area rather
    /// than ~4x with cells as wide as the range.
    fn index_for(store: &ParticleStore, bounds: &ParamBounds, fusion_range_m: f64) -> GridIndex {
        let mut index = Self::grid_for(bounds, fusion_range_m);
        index.refile_all(store.column(0), store.column(1));
        index
    }

    /// `index_for`'s grid with no particle filed.
    fn grid_for(bounds: &ParamBounds, fusion_range_m: f64) -> GridIndex {
        let cell = 0.5 * fusion_range_m;
        GridIndex::build(
            &[],
            &[],
            [bounds.min[0], bounds.min[1]],
            [bounds.max[0], bounds.max[1]],
            cell,
        )
    }

    pub fn store(&self) -> &ParticleStore {
        &self.store
    }

    pub fn geometry(&self) -> Geometry {
        self.geometry
    }

    pub fn bounds(&self) -> &ParamBounds {
        &self.bounds
    }

    /// Scale weights to sum to one.
    pub fn normalize(&mut self) {
        self.store.normalize();
    }

    /// Re-index when the fusion range changed enough for the grid to be a poor fit.
    pub fn fit_index_to(&mut self, fusion_range_m: f64) {
        let cell = 2.0 * self.index.cell_size();
        if fusion_range_m > 0.0 && !(0.5 * cell..=2.0 * cell).contains(&fusion_range_m) {
            self.index = Self::index_for(&self.store, &self.bounds, fusion_range_m);
        }
    }

    /// Particles within the fusion range of a position (horizontal distance).
    pub fn in_range(&self, position: [f64; 3], fusion_range_m: f64, out: &mut Vec<u32>) {
        self.index.within(
            self.store.column(0),
            self.store.column(1),
            position[0],
            position[1],
            fusion_range_m,
            out,
        );
    }

    /// Assimilate one reading: weigh the particles in its fusion range by `p*` (eq. 9/11),
    /// then resample that subset in place. The subset keeps its total weight, so regions the
    /// reading does not reach are untouched and the particle density carries the posterior.
    /// Returns the subset size (0: the reading changed nothing).
    pub fn assimilate<R: Rng + ?Sized>(
        &mut self,
        obs: &Observation,
        settings: &UpdateSettings,
        rng: &mut R,
    ) -> usize {
        let mut subset = std::mem::take(&mut self.subset);
        let (xs, ys) = (self.store.column(0), self.store.column(1));
        let center = [obs.position[0], obs.position[1]];
        self.index
            .take_within(xs, ys, center, settings.fusion_range_m, &mut subset);
        // Ascending slots turn the column reads and writes below into forward scans: that
        // pays once the columns outgrow the caches, and costs more than it saves before.
        if self.store.len() >= SORT_SLOTS_FROM {
            super::index::sort_slots(&mut subset, &mut self.spare_slots, self.store.len());
        }
        let n = subset.len();
        if n > 0 && !self.update_subset(&subset, obs, settings, rng) {
            // Back in the index where they were: the update did not move them.
            let (xs, ys) = (self.store.column(0), self.store.column(1));
            self.index.file(xs, ys, &subset);
        }
        self.subset = subset;
        n
    }

    /// Weigh the subset and resample it when due. Returns whether it was resampled, in which
    /// case its members are already filed in the index at their new positions.
    fn update_subset<R: Rng + ?Sized>(
        &mut self,
        subset: &[u32],
        obs: &Observation,
        settings: &UpdateSettings,
        rng: &mut R,
    ) -> bool {
        let strength = self.geometry.strength_index();
        let likelihood = Likelihood {
            position: obs.position,
            counts: obs.counts,
            ln_m_factorial: self.ln_fact.get(obs.counts),
            dwell_s: obs.dwell_s,
            efficiency: obs.efficiency,
            known_rate_cps: obs.known_rate_cps,
            alpha2: settings.model_error * settings.model_error,
            ln_fact: self.ln_fact,
            strength,
            height: (self.geometry == Geometry::Volume).then_some(2),
        };
        self.plan.cut_for(subset.len());
        let plan = &self.plan;
        let Some(totals) = self.scratch.weigh(&self.store, subset, &likelihood, plan) else {
            return false;
        };
        // The subset keeps its total weight: the particle density carries the posterior.
        // (Multiplying it by the likelihood instead let the mass flow to background ghosts;
        // measured worse.)
        let n = subset.len();
        let ess = totals.sum * totals.sum / totals.sum2;
        if ess >= settings.resample_below_ess * n as f64 {
            let weights = self.store.weights_mut();
            for (j, &i) in subset.iter().enumerate() {
                weights[i as usize] = totals.mass * self.scratch.weight(j) / totals.sum;
            }
            return false;
        }
        let jitter = ChunkJitter {
            bounds: &self.bounds,
            positions: self.geometry.position_dims(),
            strength,
            position_m: settings.jitter.position_m,
            strength_rel: settings.jitter.strength_rel,
        };
        let u = rng.random_range(0.0..1.0);
        let seed = rng.next_u64();
        self.scratch.resample(totals.sum, u, seed, &jitter, plan);
        let new_weight = totals.mass / n as f64;
        // The new particles into their slots and into the index's cells: the index files
        // them from the drawn rows, so the two are independent and, with a helper awake,
        // run side by side. The filing is the shorter, so its side writes the last column
        // too (the scatter alone was 5 % of a 1e5 replay's samples, the filing 3 %, perf).
        let (store, index, scratch) = (&mut self.store, &mut self.index, &self.scratch);
        let dims = store.dims();
        let (columns, weights, ids) = store.parts_mut();
        let (first, last) = columns.split_at_mut(dims - 1);
        super::awake::join(
            || {
                let drawn = (scratch.drawn(), scratch.drawn_ids(), new_weight);
                // The two geometries' shapes as constants (rows of 3 and 4 values).
                // (`first` holds `dims - 1` columns: the conversion says which shape.)
                if let Ok(first) = <&mut [Vec<f64>; 2]>::try_from(&mut *first) {
                    scatter_fixed::<3, 2>(first, ids, weights, subset, drawn);
                } else if let Ok(first) = <&mut [Vec<f64>; 3]>::try_from(&mut *first) {
                    scatter_fixed::<4, 3>(first, ids, weights, subset, drawn);
                } else {
                    scatter_columns(first, 0, dims, subset, scratch.drawn());
                    for (&slot, &id) in subset.iter().zip(scratch.drawn_ids()) {
                        ids[slot as usize] = id;
                        weights[slot as usize] = new_weight;
                    }
                }
            },
            || {
                index.file_rows(scratch.drawn(), dims, subset);
                scatter_columns(last, dims - 1, dims, subset, scratch.drawn());
            },
        );
        true
    }

    /// Replace `fraction` of the particles, picked at random, by uniform draws with the mean
    /// weight, so a source the filter has lost (or that appeared later) can still be found.
    pub fn reinject<R: Rng + ?Sized>(&mut self, fraction: f64, rng: &mut R) -> usize {
        let n = self.store.len();
        let count = ((fraction.clamp(0.0, 1.0) * n as f64).round() as usize).min(n);
        if count == 0 {
            return 0;
        }
        // Built once per call: drawing from the prior needs its cumulative weights.
        let sampler = self.prior.as_deref().and_then(PriorSampler::new);
        let mean_weight = self.store.total_weight() / n as f64;
        let mut p = vec![0.0; self.store.dims()];
        for _ in 0..count {
            let i = rng.random_range(0..n);
            self.store.params_into(i, &mut p);
            match &sampler {
                Some(s) => s.draw(self.geometry, &self.bounds, rng, &mut p),
                None => self.bounds.sample_uniform(self.geometry, rng, &mut p),
            }
            for (d, &v) in p.iter().enumerate() {
                self.store.set(d, i, v);
            }
            self.store.set_id(i, self.next_id);
            self.next_id = self.next_id.wrapping_add(1);
            self.store.weights_mut()[i] = mean_weight;
        }
        // Re-injected particles land anywhere: re-sort, which also rebuilds the index.
        self.sort_spatially();
        count
    }
}

/// What `ParticleFilter::sort_spatially` works in: each particle's cell, the cells' first
/// places, the new order, and the permutation's buffers.
#[derive(Debug, Clone, Default)]
struct SortScratch {
    cells: Vec<u32>,
    start: Vec<u32>,
    order: Vec<u32>,
    spare: PermuteSpare,
}

/// Write value `first + k` of each resampled particle's row (`dims` values) into its slot of
/// `columns[k]`, a column at a time: one pass per column over the subset (with the
/// dimensions as the inner loop over the `Vec`s, the slot loop's bounds checks and index
/// arithmetic were 9 % of a replay at 1e5 particles, measured; `scatter_fixed` runs them
/// inner on slices cut to one length, for the two geometries' rows).
fn scatter_columns(
    columns: &mut [Vec<f64>],
    first: usize,
    dims: usize,
    subset: &[u32],
    drawn: &[f64],
) {
    for (k, column) in columns.iter_mut().enumerate() {
        let d = first + k;
        // As a slice: writing through the `Vec`, each store read its length back (the
        // store might have changed it, as far as the compiler knew).
        let column = column.as_mut_slice();
        match dims {
            3 => scatter_column::<3>(column, subset, drawn, d),
            4 => scatter_column::<4>(column, subset, drawn, d),
            _ => {
                for (&slot, &v) in subset.iter().zip(drawn.iter().skip(d).step_by(dims)) {
                    column[slot as usize] = v;
                }
            }
        }
    }
}

/// The first `FIRST` values of each drawn row of `DIMS` values, its parent's id and the
/// subset's new weight, into the row's slot of `columns`, `ids` and `weights`, in one pass:
/// every slice cut to the weights' length, so that one test of a slot against it checks
/// every store. In a pass a column and one for the ids and weights, each store tested it
/// again: the write-back 254 -> 199 million instructions on the 40 m survey at 1e5
/// (callgrind, one thread), the same bits.
#[inline(always)]
fn scatter_fixed<const DIMS: usize, const FIRST: usize>(
    columns: &mut [Vec<f64>; FIRST],
    ids: &mut [u32],
    weights: &mut [f64],
    subset: &[u32],
    (drawn, drawn_ids, new_weight): (&[f64], &[u32], f64),
) {
    let n = weights.len();
    let mut columns = columns.each_mut().map(|c| &mut c[..n]);
    let ids = &mut ids[..n];
    for ((&slot, row), &id) in subset.iter().zip(drawn.chunks_exact(DIMS)).zip(drawn_ids) {
        let slot = slot as usize;
        for (column, &v) in columns.iter_mut().zip(row) {
            column[slot] = v;
        }
        ids[slot] = id;
        weights[slot] = new_weight;
    }
}

/// Value `d` of each drawn row of `DIMS` values into its slot of `column`: rows of a known
/// length, so the row's offset is a constant step.
#[inline(always)]
fn scatter_column<const DIMS: usize>(column: &mut [f64], subset: &[u32], drawn: &[f64], d: usize) {
    for (&slot, row) in subset.iter().zip(drawn.chunks_exact(DIMS)) {
        column[slot as usize] = row[d];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::init::uniform;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn setup(n: usize) -> (ParticleFilter, ChaCha8Rng) {
        setup_on(n, 20.0)
    }

    /// `n` uniform particles on a square of `side` metres, fusion range 3 m.
    fn setup_on(n: usize, side: f64) -> (ParticleFilter, ChaCha8Rng) {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let bounds = ParamBounds {
            min: vec![0.0, 0.0],
            max: vec![side, side],
            strength_min: 1.0,
            strength_max: 200.0,
        };
        let store = uniform(n, Geometry::Ground, &bounds, &mut rng);
        (
            ParticleFilter::new(store, Geometry::Ground, bounds, 3.0),
            rng,
        )
    }

    const SETTINGS: UpdateSettings = UpdateSettings {
        fusion_range_m: 3.0,
        jitter: Jitter {
            position_m: 0.1,
            strength_rel: 0.05,
        },
        model_error: 0.0,
        resample_below_ess: 1.0,
    };

    fn obs(x: f64, y: f64, counts: f64) -> Observation {
        Observation {
            position: [x, y, 1.0],
            counts,
            dwell_s: 1.0,
            efficiency: 1e-3,
            known_rate_cps: 2.0,
        }
    }

    #[test]
    fn a_reading_far_from_every_particle_changes_nothing() {
        let (mut f, mut rng) = setup(500);
        let before = f.store().clone();
        assert_eq!(
            f.assimilate(&obs(100.0, 100.0, 500.0), &SETTINGS, &mut rng),
            0
        );
        assert_eq!(f.store(), &before);
    }

    #[test]
    fn only_particles_inside_the_fusion_range_change_and_total_weight_is_kept() {
        let (mut f, mut rng) = setup(2000);
        let before = f.store().clone();
        let touched = f.assimilate(&obs(5.0, 5.0, 900.0), &SETTINGS, &mut rng);
        assert!(touched > 50);
        let mut changed = 0;
        for i in 0..before.len() {
            let moved = (0..3).any(|d| before.get(d, i) != f.store().get(d, i));
            if moved {
                changed += 1;
                // A new particle descends from a parent in range, so it stays near the range.
                let d = (before.get(0, i) - 5.0).hypot(before.get(1, i) - 5.0);
                assert!(d <= 3.0 + 1e-9, "particle {i} moved but was {d} m away");
            }
        }
        assert!(changed > 0 && changed <= touched);
        assert!((f.store().total_weight() - before.total_weight()).abs() < 1e-9);
    }

    #[test]
    fn a_resampled_subset_shares_its_mass_equally_and_its_particles_carry_parents_ids() {
        let (mut f, mut rng) = setup(2000);
        // Unequal weights, so that equal shares after the reading are the resampling's.
        for (i, w) in f.store.weights_mut().iter_mut().enumerate() {
            *w = (1 + i % 7) as f64;
        }
        f.normalize();
        let before = f.store().clone();
        let mut in_range = Vec::new();
        f.in_range([5.0, 5.0, 1.0], SETTINGS.fusion_range_m, &mut in_range);
        let mass: f64 = in_range.iter().map(|&i| before.weights()[i as usize]).sum();
        let touched = f.assimilate(&obs(5.0, 5.0, 900.0), &SETTINGS, &mut rng);
        assert!(touched > 50 && touched == in_range.len());
        let share = mass / touched as f64;
        let parents: std::collections::BTreeSet<u32> =
            in_range.iter().map(|&i| before.ids()[i as usize]).collect();
        for &i in &in_range {
            let (w, id) = (f.store().weights()[i as usize], f.store().ids()[i as usize]);
            assert!(
                (w - share).abs() <= 1e-12 * share,
                "slot {i}: {w} against {share}"
            );
            assert!(
                parents.contains(&id),
                "slot {i}: id {id} from outside the subset"
            );
        }
        // The strongest hypotheses took over: fewer lineages than slots.
        let lineages: std::collections::BTreeSet<u32> = in_range
            .iter()
            .map(|&i| f.store().ids()[i as usize])
            .collect();
        assert!(lineages.len() < in_range.len());
    }

    #[test]
    fn a_subset_left_unresampled_keeps_its_particles_and_takes_posterior_weights() {
        // Never resampling (`resample_below_ess` 0): the particles in range stay where they
        // are, and their weights become prior x p*, scaled to the subset's prior mass.
        let (mut f, mut rng) = setup(2000);
        let before = f.store().clone();
        let settings = UpdateSettings {
            resample_below_ess: 0.0,
            ..SETTINGS
        };
        let reading = obs(5.0, 5.0, 900.0);
        let mut in_range = Vec::new();
        f.in_range(reading.position, 3.0, &mut in_range);
        assert_eq!(f.assimilate(&reading, &settings, &mut rng), in_range.len());
        for d in 0..3 {
            assert_eq!(f.store().column(d), before.column(d), "column {d} moved");
        }
        let table = LnFactorial::shared();
        let ln_p: Vec<f64> = in_range
            .iter()
            .map(|&i| {
                let i = i as usize;
                let r2 = (before.get(0, i) - 5.0).powi(2) + (before.get(1, i) - 5.0).powi(2) + 1.0;
                let mean = 2.0 + crate::model::physics::source_rate(1e-3, before.get(2, i), r2);
                crate::model::poisson::ln_pstar_fast(900.0, table.get(900.0), mean, table)
            })
            .collect();
        let max = ln_p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let posterior: Vec<f64> = in_range
            .iter()
            .zip(&ln_p)
            .map(|(&i, &l)| before.weights()[i as usize] * (l - max).exp())
            .collect();
        let (mass, sum): (f64, f64) = (
            in_range.iter().map(|&i| before.weights()[i as usize]).sum(),
            posterior.iter().sum(),
        );
        for (&i, &p) in in_range.iter().zip(&posterior) {
            let (got, want) = (f.store().weights()[i as usize], mass * p / sum);
            assert!(
                (got - want).abs() <= 1e-15 + 1e-9 * want,
                "particle {i}: {got} vs {want}"
            );
        }
        let outside = (0..before.len()).filter(|i| !in_range.contains(&(*i as u32)));
        for i in outside {
            assert_eq!(f.store().weights()[i], before.weights()[i], "particle {i}");
        }
    }

    #[test]
    fn after_resampled_readings_the_index_finds_exactly_the_particles_in_range() {
        // Resampling moves the subset's particles: the index must have filed each where it
        // now is, or later readings weigh the wrong ones.
        let (mut f, mut rng) = setup_on(6_000, 10.0);
        for (x, y, counts) in [(5.0, 5.0, 300.0), (3.0, 6.0, 80.0), (6.5, 4.0, 150.0)] {
            assert!(f.assimilate(&obs(x, y, counts), &SETTINGS, &mut rng) > 0);
        }
        let s = f.store();
        for (x, y, r) in [
            (5.0, 5.0, 3.0),
            (2.0, 8.0, 1.5),
            (7.0, 3.0, 2.5),
            (9.5, 0.5, 1.0),
        ] {
            let mut found = Vec::new();
            f.in_range([x, y, 1.0], r, &mut found);
            found.sort_unstable();
            let truly: Vec<u32> = (0..s.len() as u32)
                .filter(|&i| {
                    let (dx, dy) = (s.get(0, i as usize) - x, s.get(1, i as usize) - y);
                    dx * dx + dy * dy <= r * r
                })
                .collect();
            assert_eq!(found, truly, "within {r} m of ({x}, {y})");
        }
    }

    #[test]
    fn repeated_readings_pull_particles_towards_the_true_source() {
        // Source of 50 uCi at (10, 10); readings around it with exact expected counts.
        let (mut f, mut rng) = setup(4000);
        let truth = crate::model::Source::ground(10.0, 10.0, 50.0);
        let det = crate::model::Detector {
            efficiency: 1e-3,
            background_cps: 2.0,
        };
        for _pass in 0..6 {
            for gx in 0..10 {
                for gy in 0..10 {
                    let p = [1.0 + 2.0 * gx as f64, 1.0 + 2.0 * gy as f64, 1.0];
                    let counts =
                        crate::model::physics::expected_rate(det, std::slice::from_ref(&truth), p)
                            .round();
                    f.assimilate(&obs(p[0], p[1], counts), &SETTINGS, &mut rng);
                }
            }
        }
        let s = f.store();
        let near = (0..s.len())
            .filter(|&i| (s.get(0, i) - 10.0).hypot(s.get(1, i) - 10.0) < 1.0)
            .count();
        assert!(
            near > s.len() / 10,
            "only {near} of {} particles within 1 m",
            s.len()
        );
    }

    /// The store after three readings on `particles` on a 10 m square, and the readings'
    /// subset sizes.
    fn three_readings(particles: usize) -> (ParticleStore, Vec<usize>) {
        let (mut f, mut rng) = setup_on(particles, 10.0);
        let mut sizes = Vec::new();
        for (x, y, counts) in [(5.0, 5.0, 300.0), (5.5, 5.0, 280.0), (6.0, 5.5, 150.0)] {
            sizes.push(f.assimilate(&obs(x, y, counts), &SETTINGS, &mut rng));
        }
        (f.store().clone(), sizes)
    }

    /// `three_readings` on a worker of a pool of `threads`.
    fn three_readings_in_a_pool(particles: usize, threads: usize) -> (ParticleStore, Vec<usize>) {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        pool.install(|| three_readings(particles))
    }

    #[test]
    fn a_dense_update_gives_the_same_bits_on_any_number_of_threads() {
        // 300,000 particles on a 10 m square: ~85,000 in each 3 m range, past the size at
        // which the chunks run on all cores from any thread.
        let (one, sizes) = three_readings_in_a_pool(300_000, 1);
        assert!(
            sizes.iter().all(|&n| n > 65_536),
            "{sizes:?}: not the parallel path"
        );
        let (three, _) = three_readings_in_a_pool(300_000, 3);
        assert!(one == three, "1 and 3 threads differ");
    }

    #[test]
    fn a_subset_of_a_few_chunks_gives_the_same_bits_forked_or_not_on_any_number_of_threads() {
        // 80,000 particles: ~22,600 in each range, eleven or twelve chunks, which fork when
        // the filter runs on a pool worker (as a replay's runner does).
        let (one, sizes) = three_readings_in_a_pool(80_000, 1);
        assert!(
            sizes
                .iter()
                .all(|&n| (super::super::chunks::PARALLEL_FROM..65_536).contains(&n)),
            "{sizes:?}: not a subset of a few chunks"
        );
        for threads in [2, 3] {
            let (other, _) = three_readings_in_a_pool(80_000, threads);
            assert!(one == other, "1 and {threads} threads differ");
        }
        // Outside a pool such subsets are not forked: the chunks one after another on this
        // thread give the same bits as the chunks claimed by the pool's threads.
        let (serial, _) = three_readings(80_000);
        assert!(one == serial, "forked and unforked differ");
    }

    #[test]
    fn a_lone_chunk_split_with_a_helper_awake_gives_the_bits_it_gives_whole() {
        // 5,000 particles on a 10 m square: ~1,400 in each 3 m range, one chunk, which a
        // replay's runner cuts in two when the pool's other worker is kept awake. The
        // pieces, and the index filed from the drawn rows beside the scatter, change no bit.
        let (whole, sizes) = three_readings(5_000);
        assert!(
            sizes
                .iter()
                .all(|&n| (1_024..super::super::chunks::CHUNK).contains(&n)),
            "{sizes:?}: not a lone chunk worth cutting"
        );
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("a thread pool");
        let (split, helpers) = pool.install(|| {
            crate::filter::awake::with_helpers_awake(|| {
                (
                    three_readings(5_000).0,
                    crate::filter::awake::helpers_awake(),
                )
            })
        });
        assert_eq!(helpers, crate::filter::awake::cores().min(2) - 1);
        assert!(split == whole, "split and whole differ");
    }

    #[test]
    fn reinjection_replaces_the_requested_share() {
        let (mut f, mut rng) = setup(1000);
        let before: Vec<u32> = f.store().ids().to_vec();
        assert_eq!(f.reinject(0.05, &mut rng), 50);
        // Re-injected particles get fresh ids (>= n); picks may repeat, so 40-50 of them.
        let fresh = f.store().ids().iter().filter(|&&id| id >= 1000).count();
        assert!((40..=50).contains(&fresh), "{fresh}");
        assert_eq!(before.iter().filter(|&&id| id >= 1000).count(), 0);
        // A second round never reuses an ID of the first: every lineage is new.
        f.reinject(0.05, &mut rng);
        let mut ids: Vec<u32> = f
            .store()
            .ids()
            .iter()
            .copied()
            .filter(|&id| id >= 1000)
            .collect();
        let total = ids.len();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), total);
        assert!(ids.iter().any(|&id| id >= 1050), "{ids:?}");
        assert!((f.store().total_weight() - 1.0).abs() < 1e-9);
        assert_eq!(f.reinject(0.0, &mut rng), 0);
    }
}
