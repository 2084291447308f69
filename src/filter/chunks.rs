//! The per-particle work of one reading, cut into fixed chunks: gathering and weighing the
//! fusion-range subset, the posterior weights with their running sums, and systematic
//! resampling with jitter.
//!
//! Chunks are the unit of random streams, and their blocks (`BLOCK` members) the unit of
//! sums. Neither size depends on the thread count, each chunk draws its jitter from its own
//! random stream, and partial sums are combined in block order, so a run gives the same
//! bits on 1, 2 or 64 threads. The unit of parallel work is a piece (`Plan`): a chunk
//! whole, or, with the pool's other workers kept awake (`super::awake`), the part of a
//! thread's run of blocks that lies in one chunk, which draws the normals the chunk would
//! have drawn there.

use multiversion::multiversion;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::awake;
use super::init::ParamBounds;
use super::normals::Normals;
use super::store::ParticleStore;
use crate::model::fastmath;
use crate::model::physics::{distance_sq, source_rate};
use crate::model::poisson::{
    LnFactorial, MIN_EXPECTED, floor_positive, ln_pstar_given_ln_mean, whole_to_u32,
};

/// Particles per chunk: large enough that a chunk's fork and RNG set-up are noise, small
/// enough that a dense subset (1e4-1e5 particles) splits over every core.
pub const CHUNK: usize = 2048;

/// Subsets at least this large run their chunks on all cores, when the caller is one of
/// rayon's workers with none of the others kept awake; smaller ones on the calling thread.
/// (A replay's runner keeps them awake, and shares out any subset of two runs: `Plan`.)
/// The chunks, and so the results, are the same either way. Inside the pool a fork costs a
/// few microseconds, and the caller works through the chunks itself meanwhile
/// (`per_piece`). Not from two chunks: on this VM the second vCPU sleeps through a
/// reading's serial part and can wake later than a 7,000-particle reading lasts, and the
/// filter alone on such readings measured 0.92-0.95x in the pool (medians; the 1e6 survey
/// replay, 18,000 a reading, 1.16-1.22x).
pub const PARALLEL_FROM: usize = 8 * CHUNK;

/// The same from a thread outside the pool, where a fork hands the work over to a worker
/// and sleeps until it is done: on this 2-core VM each of those wake-ups took 20-150 us
/// (two halves of 50 us of work, after 200 us of serial work, took 121 us against 61 us
/// inside the pool, measured), which cancelled the gain (0.98x at 17,000 particles a
/// reading, 1.02x at 70,000).
const PARALLEL_OUTSIDE_POOL_FROM: usize = 32 * CHUNK;

/// Whether a subset of `len` particles is worth forking for, from this thread, with no
/// other worker kept awake.
pub fn forks_for(len: usize) -> bool {
    let from = if rayon::current_thread_index().is_some() {
        PARALLEL_FROM
    } else {
        PARALLEL_OUTSIDE_POOL_FROM
    };
    len >= from
}

/// Rows per block inside a chunk: the vectorised loops run over stack arrays this long.
const BLOCK: usize = 64;

/// One reading, as the weighing needs it: `ln p*(m | I) / (1 + alpha^2 I)` per particle.
pub struct Likelihood<'a> {
    pub position: [f64; 3],
    pub counts: f64,
    /// `ln m!`, once per reading.
    pub ln_m_factorial: f64,
    pub dwell_s: f64,
    pub efficiency: f64,
    /// Rate already explained at the position (background and resolved sources), cps.
    pub known_rate_cps: f64,
    pub alpha2: f64,
    pub ln_fact: &'a LnFactorial,
    /// Column of the strength, and of the height when particles have one.
    pub strength: usize,
    pub height: Option<usize>,
}

impl Likelihood<'_> {
    /// Each row's squared distance from the reading and its strength: rows of `dims`
    /// values, the height (if any) and the strength in the columns given.
    #[inline(always)]
    fn distances(
        &self,
        rows: &[f64],
        dims: usize,
        height: Option<usize>,
        strength: usize,
        (r2, strengths): (&mut [f64; BLOCK], &mut [f64; BLOCK]),
    ) {
        let [px, py, pz] = self.position;
        for ((r, a), row) in r2.iter_mut().zip(strengths).zip(rows.chunks_exact(dims)) {
            let sz = height.map_or(0.0, |d| row[d]);
            *r = distance_sq(px, py, pz, row[0], row[1], sz);
            *a = row[strength];
        }
    }

    /// `ln p*` of a block of particles (`rows`, `dims` values each) into `out`. The means
    /// are made first, then their logarithms in one vectorised loop, then the rest.
    #[inline(always)]
    fn ln_weights(&self, rows: &[f64], dims: usize, out: &mut [f64]) {
        let n = out.len();
        // The squared distances and strengths out of the rows first, then the means in a
        // loop of their own, which vectorises its division (as one loop over the rows it
        // ran a lane at a time: the division was most of the weighing's first loop).
        let mut r2 = [0.0; BLOCK];
        let mut strength = [0.0; BLOCK];
        // The geometries' row shapes as constants, so the row loop (inlined) knows its
        // stride and whether there is a height (it tested the height column's `Option`
        // every row).
        let at = (&mut r2, &mut strength);
        match (dims, self.height, self.strength) {
            (3, None, 2) => self.distances(rows, 3, None, 2, at),
            (4, Some(2), 3) => self.distances(rows, 4, Some(2), 3, at),
            (d, h, a) => self.distances(rows, d, h, a, at),
        }
        let mut mean = [0.0; BLOCK];
        for ((m, &r), &a) in mean[..n].iter_mut().zip(&r2[..n]).zip(&strength[..n]) {
            let rate = self.known_rate_cps + source_rate(self.efficiency, a, r);
            *m = (self.dwell_s * rate).max(MIN_EXPECTED);
        }
        let mut ln_mean = [0.0; BLOCK];
        for (l, &m) in ln_mean[..n].iter_mut().zip(&mean[..n]) {
            *l = fastmath::ln(m);
        }
        // `ln_pstar_given_ln_mean` in three loops, so that the arithmetic has no branch and
        // vectorises: the modes and their table rows (held inside the table), the table
        // lookups, the rest. A mean past the table then takes the exact function. (As one
        // loop, with `get`'s branch, it ran a lane at a time: a fifth of the weighing.)
        let table = self.ln_fact.table();
        let last = (table.len() - 1) as f64;
        let mut mode = [0.0; BLOCK];
        let mut row = [0u32; BLOCK];
        let mut ln_mode_factorial = [0.0; BLOCK];
        let mut beyond = false;
        for ((f, r), &m) in mode[..n].iter_mut().zip(&mut row[..n]).zip(&mean[..n]) {
            *f = floor_positive(m);
            beyond |= *f > last;
            *r = whole_to_u32(f.min(last));
        }
        for (v, &r) in ln_mode_factorial[..n].iter_mut().zip(&row[..n]) {
            *v = table[r as usize];
        }
        let terms = mean[..n].iter().zip(&ln_mean[..n]).zip(&mode[..n]);
        for ((o, ((&m, &l), &f)), &lf) in out.iter_mut().zip(terms).zip(&ln_mode_factorial[..n]) {
            let ln_p = ((self.counts - f) * l - self.ln_m_factorial + lf).min(0.0);
            *o = ln_p / (1.0 + self.alpha2 * m);
        }
        if beyond {
            for ((o, &m), &l) in out.iter_mut().zip(&mean[..n]).zip(&ln_mean[..n]) {
                if floor_positive(m) > last {
                    let ln_p = ln_pstar_given_ln_mean(
                        self.counts,
                        self.ln_m_factorial,
                        m,
                        l,
                        self.ln_fact,
                    );
                    *o = ln_p / (1.0 + self.alpha2 * m);
                }
            }
        }
    }
}

/// A subset member's weights.
#[derive(Debug, Clone, Copy, Default)]
pub struct Member {
    /// Its weight before the reading.
    pub prior: f64,
    /// The linear posterior weight `prior p*`, divided by the largest `p*` of its block.
    pub weight: f64,
    /// Sum of the block's posterior weights up to and including this one.
    pub running: f64,
    /// The particle's id (its lineage), for the particles resampled from it.
    pub id: u32,
}

/// Sums over the subset (or one block of it) after weighing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Totals {
    /// The largest `ln p*`: the scale of `sum` and `sum2` is `exp(-max)`.
    pub max: f64,
    /// Prior weight of the subset: what it keeps after the reading.
    pub mass: f64,
    /// Sum of the linear posterior weights, and of their squares (for the ESS).
    pub sum: f64,
    pub sum2: f64,
}

impl Totals {
    const EMPTY: Totals = Totals {
        max: f64::NEG_INFINITY,
        mass: 0.0,
        sum: 0.0,
        sum2: 0.0,
    };
}

/// What a resampled particle comes from and how it moves.
pub struct Jitter<'a> {
    pub bounds: &'a ParamBounds,
    /// Position columns get Gaussian noise of `position_m`, the strength log-normal noise
    /// of `strength_rel`; later columns are copied.
    pub positions: usize,
    pub strength: usize,
    pub position_m: f64,
    pub strength_rel: f64,
}

/// Buffers of one reading's subset, reused across readings. The per-member buffers only
/// grow: the subset's first `len` members are this reading's. (Resized to each subset,
/// a large one after a small one zero-filled the difference first: 3 % of a 1e5 replay's
/// instructions, callgrind.)
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    dims: usize,
    /// Members in the current subset.
    len: usize,
    /// Parameters of the subset's particles, `dims` per particle, in subset order.
    params: Vec<f64>,
    members: Vec<Member>,
    /// Per block: the factor from its weights to the subset's scale, and the posterior
    /// weight of all earlier blocks on that scale.
    scales: Vec<f64>,
    offsets: Vec<f64>,
    /// The resampled particles (`dims` each) and their parents' ids (`drawn`, `drawn_ids`).
    drawn: Vec<f64>,
    drawn_ids: Vec<u32>,
    /// Each block's sums after weighing (kept: a new list was an allocation a reading).
    block_totals: Vec<Totals>,
    /// Each piece's blocks' sums (kept, as `block_totals`).
    piece_totals: Vec<PieceTotals>,
    /// Member k's cumulative posterior weight on the subset's scale, for resampling's
    /// parent search: one flat list read in order, where working it out per step (its
    /// block's offset and scale looked up, bounds-checked) was half of that search.
    cumulative: Vec<f64>,
}

impl Scratch {
    /// Copy the subset's parameters, weights and ids in and weigh each member by the
    /// reading: one pass over the particles. `None` when no member has a usable weight.
    /// `plan` is the subset's (`Plan::cut_for`), as `resample` takes it after.
    pub fn weigh(
        &mut self,
        store: &ParticleStore,
        subset: &[u32],
        lik: &Likelihood,
        plan: &Plan,
    ) -> Option<Totals> {
        let (dims, n) = (store.dims(), subset.len());
        self.dims = dims;
        self.len = n;
        grow_to(&mut self.params, n * dims);
        grow_to(&mut self.members, n);
        let (priors, ids, columns) = (store.weights(), store.ids(), store.columns());
        let mut pieces = std::mem::take(&mut self.piece_totals);
        per_piece(
            &mut self.params[..n * dims],
            dims,
            &mut self.members[..n],
            plan,
            &mut pieces,
            |piece, rows, members| {
                let slots = &subset[piece.start..];
                let store = (columns, priors, ids);
                // The two geometries' row lengths as constants: the gather (inlined)
                // unrolls for them.
                match dims {
                    3 => gather_fixed::<3>(store, slots, rows, members),
                    4 => gather_fixed::<4>(store, slots, rows, members),
                    _ => {
                        gather_rows(columns, slots, rows);
                        for (member, &slot) in members.iter_mut().zip(slots) {
                            member.prior = priors[slot as usize];
                            member.id = ids[slot as usize];
                        }
                    }
                }
                weigh_piece(rows, dims, members, lik)
            },
        );
        // Each block was weighed on the scale of its own largest `ln p*`: bring them to the
        // subset's largest, summing in block order.
        let blocks = &mut self.block_totals;
        blocks.clear();
        for piece in &pieces {
            blocks.extend_from_slice(piece.blocks());
        }
        self.piece_totals = pieces;
        let max = blocks
            .iter()
            .map(|t| t.max)
            .fold(f64::NEG_INFINITY, f64::max);
        if !max.is_finite() {
            return None;
        }
        self.scales.clear();
        self.offsets.clear();
        let mut total = Totals {
            max,
            ..Totals::EMPTY
        };
        for t in blocks.iter() {
            let scale = (t.max - max).exp();
            self.scales.push(scale);
            self.offsets.push(total.sum);
            total.mass += t.mass;
            total.sum += t.sum * scale;
            total.sum2 += t.sum2 * scale * scale;
        }
        (total.sum > 0.0).then_some(total)
    }

    /// Member j's posterior weight on the subset's scale.
    #[inline]
    pub fn weight(&self, j: usize) -> f64 {
        self.members[j].weight * self.scales[j / BLOCK]
    }

    /// Sum of the posterior weights of members `0..=k`, for every k, into `cumulative`.
    fn fill_cumulative(&mut self) {
        self.cumulative.clear();
        let chunks = self.members[..self.len]
            .chunks(BLOCK)
            .zip(&self.scales)
            .zip(&self.offsets);
        for ((members, &scale), &offset) in chunks {
            let sums = members.iter().map(|m| offset + m.running * scale);
            self.cumulative.extend(sums);
        }
    }

    /// Systematic resampling after `weigh` (weights summing to `total`): new particle j
    /// descends from the member whose cumulative weight first reaches `(u + j) total / n`,
    /// jittered. Fills `drawn` and `drawn_ids`.
    pub fn resample(&mut self, total: f64, u: f64, seed: u64, jitter: &Jitter, plan: &Plan) {
        let (n, dims) = (self.len, self.dims);
        let step = total / n as f64;
        self.fill_cumulative();
        let mut drawn = std::mem::take(&mut self.drawn);
        let mut drawn_ids = std::mem::take(&mut self.drawn_ids);
        grow_to(&mut drawn, n * dims);
        grow_to(&mut drawn_ids, n);
        let (params, members) = (&self.params[..n * dims], &self.members[..n]);
        let cumulative = &self.cumulative[..n];
        // The last member takes every target past the total (rounding).
        let last = n.saturating_sub(1);
        let noise_per_block = (jitter.positions + 1) * BLOCK;
        per_piece(
            &mut drawn[..n * dims],
            dims,
            &mut drawn_ids[..n],
            plan,
            &mut Vec::new(),
            |piece, rows, out_ids| {
                // The chunk's stream, past the normals of the chunk's blocks before this
                // piece: a piece draws what it would have drawn in a chunk done whole.
                let mut normals = chunk_normals(seed, piece.chunk);
                let blocks_before = (piece.start - piece.chunk * CHUNK) / BLOCK;
                normals.skip(blocks_before * noise_per_block);
                let first = piece.start;
                let target = (u + first as f64) * step;
                let mut k = cumulative.partition_point(|&w| w < target).min(last);
                let mut parents = [0usize; BLOCK];
                let mut j = first as f64;
                let blocks = rows.chunks_mut(BLOCK * dims).zip(out_ids.chunks_mut(BLOCK));
                for (rows, out_ids) in blocks {
                    let parents = &mut parents[..out_ids.len()];
                    for (parent, id) in parents.iter_mut().zip(out_ids) {
                        // `j as f64` counted in a float (exact below 2^53): a usize has no
                        // one-instruction conversion before AVX-512.
                        let target = (u + j) * step;
                        j += 1.0;
                        while k < last && cumulative[k] < target {
                            k += 1;
                        }
                        *parent = k;
                        *id = members[k].id;
                    }
                    jitter_block(jitter, params, dims, parents, rows, &mut normals);
                }
            },
        );
        self.drawn = drawn;
        self.drawn_ids = drawn_ids;
    }

    /// The resampled particles, `dims` values each, in subset order (after `resample`).
    pub fn drawn(&self) -> &[f64] {
        &self.drawn[..self.len * self.dims]
    }

    /// The ids of the resampled particles' parents (after `resample`).
    pub fn drawn_ids(&self) -> &[u32] {
        &self.drawn_ids[..self.len]
    }
}

/// Lengthen `buffer` to at least `len`, never shortening it: what the reading leaves past
/// its subset is not read.
fn grow_to<T: Clone + Default>(buffer: &mut Vec<T>, len: usize) {
    if buffer.len() < len {
        buffer.resize(len, T::default());
    }
}

/// Rows of one value per column for `slots`, from the store's columns. Inlined, so that a
/// caller passing a fixed number of columns gets the row as a few loads and stores (with
/// the count read at run time the inner loop was a third of the gather, measured at 1e5).
#[inline(always)]
fn gather_rows(columns: &[Vec<f64>], slots: &[u32], rows: &mut [f64]) {
    for (row, &slot) in rows.chunks_exact_mut(columns.len()).zip(slots) {
        for (v, column) in row.iter_mut().zip(columns) {
            *v = column[slot as usize];
        }
    }
}

/// `gather_rows` for rows of `N` values, with each member's prior weight and id, from the
/// columns taken as slices first: through the `Vec`s, each load read its column's pointer
/// and length back (a seventh of the gather, measured at 1e5). All are cut to the weights'
/// length and read in one pass, so that one test of a slot against that length checks all
/// five loads, where in two passes each load tested it again: the weighing 357 -> 316
/// million instructions on the 40 m survey at 1e5 (callgrind, one thread), the same bits.
#[inline(always)]
fn gather_fixed<const N: usize>(
    (columns, priors, ids): (&[Vec<f64>], &[f64], &[u32]),
    slots: &[u32],
    rows: &mut [f64],
    members: &mut [Member],
) {
    let n = priors.len();
    let columns: [&[f64]; N] = std::array::from_fn(|d| &columns[d][..n]);
    let ids = &ids[..n];
    let each = rows.chunks_exact_mut(N).zip(members.iter_mut()).zip(slots);
    for ((row, member), &slot) in each {
        let slot = slot as usize;
        for (v, column) in row.iter_mut().zip(&columns) {
            *v = column[slot];
        }
        member.prior = priors[slot];
        member.id = ids[slot];
    }
}

/// The sums of a piece's blocks, in order: a piece lies in one chunk, so it has at most
/// `CHUNK / BLOCK` blocks (returned by value, as a list was an allocation a piece).
#[derive(Debug, Clone, Copy)]
struct PieceTotals {
    len: usize,
    blocks: [Totals; CHUNK / BLOCK],
}

impl Default for PieceTotals {
    fn default() -> Self {
        PieceTotals {
            len: 0,
            blocks: [Totals::EMPTY; CHUNK / BLOCK],
        }
    }
}

impl PieceTotals {
    fn blocks(&self) -> &[Totals] {
        &self.blocks[..self.len]
    }
}

/// Weigh a piece's members, whose rows are gathered, block by block: each block's `ln p*`,
/// then its linear weights `prior exp(ln p* - max)` on the scale of the block's largest
/// `ln p*`, their running sums, and its totals. The block, not the chunk, is the unit of
/// these sums so that a piece finishes its own blocks on its own thread, while the
/// block's values are still in cache: a chunk's scale waited for all its pieces, and a
/// chunk cut in two (a reading at 1e5 particles) was then finished on the runner alone.
/// Compiled also for AVX2 and AVX-512, chosen at run time (AVX2: the weighing 21 -> 16 ns
/// a particle at 1e5, measured; AVX-512 the same within noise). No fused multiply-add is
/// ever formed, so every variant gives the same bits.
#[multiversion(targets("x86_64+avx+avx2+avx512f", "x86_64+avx+avx2"))]
fn weigh_piece(rows: &[f64], dims: usize, members: &mut [Member], lik: &Likelihood) -> PieceTotals {
    // A block's values pass through stack arrays for the vectorised loops (a buffer the
    // chunk's length was an allocation a reading).
    debug_assert!(members.len() <= CHUNK, "a piece lies in one chunk");
    let mut out = PieceTotals::default();
    let mut ln_w = [0.0; BLOCK];
    let mut factor = [0.0; BLOCK];
    let blocks = rows.chunks(BLOCK * dims).zip(members.chunks_mut(BLOCK));
    for ((rows, members), t) in blocks.zip(&mut out.blocks) {
        let n = members.len();
        let (ln_w, factor) = (&mut ln_w[..n], &mut factor[..n]);
        lik.ln_weights(rows, dims, ln_w);
        let max = ln_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        *t = finish_block(members, ln_w, factor, max);
        out.len += 1;
    }
    out
}

/// A block's linear weights `prior exp(ln p* - max)` (`max` its largest `ln p*`), their
/// running sums, and its totals; `factor` is scratch of the block's length.
#[inline(always)]
fn finish_block(members: &mut [Member], ln_w: &[f64], factor: &mut [f64], max: f64) -> Totals {
    let mut t = Totals {
        max,
        ..Totals::EMPTY
    };
    if !max.is_finite() {
        // No usable weight: the block adds nothing, and keeps no `ln p*` in its weights.
        for m in members.iter_mut() {
            m.weight = 0.0;
            m.running = 0.0;
        }
        return t;
    }
    for (f, &l) in factor.iter_mut().zip(ln_w) {
        *f = fastmath::exp(l - max);
    }
    for (m, &f) in members.iter_mut().zip(&*factor) {
        t.mass += m.prior;
        m.weight = m.prior * f;
        t.sum += m.weight;
        t.sum2 += m.weight * m.weight;
        m.running = t.sum;
    }
    t
}

/// New particles from `parents` (indices of rows in `params`) into `out`, `dims` each, moved
/// by `jitter`. Compiled also for AVX2 and AVX-512 and chosen at run time: the normals are
/// drawn eight streams at a time (`normals`).
#[multiversion(targets("x86_64+avx+avx2+avx512f", "x86_64+avx+avx2"))]
fn jitter_block(
    jitter: &Jitter,
    params: &[f64],
    dims: usize,
    parents: &[usize],
    out: &mut [f64],
    normals: &mut Normals,
) {
    // One normal per position column and one for the strength, per particle.
    let per = jitter.positions + 1;
    let mut noise = [0.0; MAX_NOISE];
    let noise = &mut noise[..per * parents.len()];
    normals.fill(noise);
    let mut factor = [0.0; BLOCK];
    let factor = &mut factor[..parents.len()];
    // The geometries' shapes as constants, so that `move_rows` (inlined) gets loops of
    // known length, unrolled, for them: with the column count read at run time the
    // per-column loop was a fifth of the jitter (measured, 1e5 particles).
    let positions = jitter.positions;
    match (positions, dims) {
        (2, 3) => move_rows(jitter, 2, 3, params, parents, out, noise, factor),
        (3, 4) => move_rows(jitter, 3, 4, params, parents, out, noise, factor),
        _ => move_rows(jitter, positions, dims, params, parents, out, noise, factor),
    }
    for f in factor.iter_mut() {
        *f = fastmath::exp(*f);
    }
    let b = jitter.bounds;
    for (row, &f) in out.chunks_exact_mut(dims).zip(&*factor) {
        row[jitter.strength] = b.clamp_strength(row[jitter.strength] * f);
    }
}

/// Each new row: its parent's positions moved by a normal each and reflected into the
/// bounds, the strength's log-normal factor's exponent into `factor` (the strength itself
/// is scaled after, in one vectorised pass), later columns copied. `positions` columns of
/// position, `dims` in all, the strength right after the positions.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn move_rows(
    jitter: &Jitter,
    positions: usize,
    dims: usize,
    params: &[f64],
    parents: &[usize],
    out: &mut [f64],
    noise: &[f64],
    factor: &mut [f64],
) {
    // The bounds as slices of the positions' length, taken once: read through their `Vec`s
    // each row loaded the pointers again and checked the index.
    let (lo, hi) = (
        &jitter.bounds.min[..positions],
        &jitter.bounds.max[..positions],
    );
    for (((row, &k), f), noise) in out
        .chunks_exact_mut(dims)
        .zip(parents)
        .zip(factor.iter_mut())
        .zip(noise.chunks_exact(positions + 1))
    {
        let parent = &params[k * dims..(k + 1) * dims];
        for d in 0..positions {
            row[d] = reflect(parent[d] + jitter.position_m * noise[d], lo[d], hi[d]);
        }
        *f = jitter.strength_rel * noise[positions];
        row[positions..].copy_from_slice(&parent[positions..]);
    }
}

/// Normals a block's jitter takes at most: three positions and a strength per particle.
const MAX_NOISE: usize = 4 * BLOCK;

/// The jitter normals of chunk `c` of a reading whose seed is `seed` (`normals` says why
/// they are drawn in bulk). Seeded through SplitMix64 from the pair, so neighbouring chunks
/// and readings get unrelated streams.
fn chunk_normals(seed: u64, c: usize) -> Normals {
    Normals::new(seed ^ (c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// Mirror a coordinate that jitter pushed outside `lo..hi` back inside (clamping would pile
/// particles up on the border).
pub fn reflect(v: f64, lo: f64, hi: f64) -> f64 {
    let v = if v < lo {
        2.0 * lo - v
    } else if v > hi {
        2.0 * hi - v
    } else {
        v
    };
    v.clamp(lo, hi)
}

/// How a subset's members are cut into pieces. With the pool's other workers kept awake
/// (`awake`), the subset is shared out in equal runs of whole blocks, one a thread, and
/// each run is cut where a chunk ends, so that a piece lies in one chunk.
/// Otherwise each chunk is a piece, claimed by whichever thread is free. Work done piece by
/// piece gives the bits it gives done chunk by chunk: a piece's work is per member, and
/// what is summed is summed per block, in order, after.
///
/// Why equal runs: with each chunk a piece, a subset of two chunks (2,049-4,096 members,
/// a tenth of the 40 m survey's readings at 1e5 particles) went to two threads as 2,048
/// members and the rest, and the first piece of a reading's fork held 1.5 times the
/// members of the second on average (measured).
#[derive(Debug, Clone, Default)]
pub struct Plan {
    pub pieces: Vec<Piece>,
    /// Where each thread's run of pieces ends (an index into `pieces`), when the pieces are
    /// shared out in runs; empty when they are claimed one by one.
    pub runs: Vec<usize>,
    /// Whether the pieces run on the pool's threads rather than one after another here.
    pub forks: bool,
}

/// Members `start..start + len` of a subset, all in chunk `chunk`, starting on a block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Piece {
    pub chunk: usize,
    pub start: usize,
    pub len: usize,
}

/// The least a thread's run holds: a hand-over to a worker kept awake takes about a
/// microsecond (`super::awake`), and 128 members take 3-5 us of each phase. Half the 40 m
/// survey's readings at 1e5 particles have fewer than 1,024 members in range, which at 512
/// a run stayed on one core: survey40 at 1e5, 24 interleaved replays each, medians 0.1987 s
/// at 128, 0.2028 at 256, 0.2066 at 512 (0.2209 against 0.2231 s at 64 and 128).
const PIECE_MIN: usize = 2 * BLOCK;

impl Plan {
    /// The plan for a subset of `len` members with `helpers` other threads awake.
    pub fn new(len: usize, helpers: usize) -> Plan {
        let mut plan = Plan::default();
        plan.recut(len, helpers);
        plan
    }

    /// Cut anew for a subset of `len` members on this thread, keeping the lists (a plan is
    /// made every reading).
    pub fn cut_for(&mut self, len: usize) {
        self.recut(len, awake::helpers_awake());
    }

    fn recut(&mut self, len: usize, helpers: usize) {
        self.pieces.clear();
        self.runs.clear();
        if helpers == 0 {
            // One run, which `push_run` cuts into its chunks.
            self.push_run(0, len);
            self.forks = self.pieces.len() > 1 && forks_for(len);
            return;
        }
        let runs = (helpers + 1).min(len / PIECE_MIN).max(1);
        let blocks = len.div_ceil(BLOCK);
        for run in 0..runs {
            let (from, to) = (blocks * run / runs, blocks * (run + 1) / runs);
            let (from, to) = (from * BLOCK, (to * BLOCK).min(len));
            self.push_run(from, to - from);
            self.runs.push(self.pieces.len());
        }
        self.forks = runs > 1;
    }

    /// Members `start..start + len` as pieces, cut where a chunk ends.
    fn push_run(&mut self, start: usize, len: usize) {
        let end = start + len;
        let mut at = start;
        while at < end {
            let chunk = at / CHUNK;
            let to = end.min((chunk + 1) * CHUNK);
            self.pieces.push(Piece {
                chunk,
                start: at,
                len: to - at,
            });
            at = to;
        }
    }
}

/// `f(piece, a_rows, b_rows)` over `a` (`per_a` items a row) and `b` (one a row), cut into
/// the plan's pieces; results into `out`, in piece order.
fn per_piece<A: Send, B: Send, R: Send + Default>(
    a: &mut [A],
    per_a: usize,
    b: &mut [B],
    plan: &Plan,
    out: &mut Vec<R>,
    f: impl Fn(Piece, &mut [A], &mut [B]) -> R + Sync,
) {
    out.clear();
    out.resize_with(plan.pieces.len(), R::default);
    let rows = Rows {
        a,
        per_a: per_a.max(1),
        b,
        out,
    };
    if !plan.forks {
        rows.run(&plan.pieces, &f);
    } else if !plan.runs.is_empty() {
        rows.per_run(plan, &f);
    } else {
        rows.claimed(plan, &f);
    }
}

/// What `per_piece` cuts: rows of `a` (`per_a` items each) and of `b` (one each), and a
/// result slot a piece, starting where the first of the pieces they are cut for starts.
struct Rows<'s, A, B, R> {
    a: &'s mut [A],
    per_a: usize,
    b: &'s mut [B],
    out: &'s mut [R],
}

impl<'s, A: Send, B: Send, R: Send> Rows<'s, A, B, R> {
    /// `f` over `pieces` one after another, here.
    fn run(self, pieces: &[Piece], f: &impl Fn(Piece, &mut [A], &mut [B]) -> R) {
        for (piece, rows) in self.into_pieces(pieces) {
            rows.finish(piece, f);
        }
    }

    /// The rows of one piece: its result into its slot.
    fn finish(self, piece: Piece, f: &impl Fn(Piece, &mut [A], &mut [B]) -> R) {
        if let [slot] = self.out {
            *slot = f(piece, self.a, self.b);
        }
    }

    /// Each of `pieces` with its rows and result slot, split off the front in order.
    fn into_pieces(mut self, pieces: &[Piece]) -> impl Iterator<Item = (Piece, Self)> {
        pieces
            .iter()
            .map(move |&piece| (piece, self.split_off(std::slice::from_ref(&piece))))
    }

    /// The rows and result slots of the first `pieces`, split off the front.
    fn split_off(&mut self, pieces: &[Piece]) -> Rows<'s, A, B, R> {
        let members: usize = pieces.iter().map(|p| p.len).sum();
        let (a, rest_a) = std::mem::take(&mut self.a).split_at_mut(members * self.per_a);
        let (b, rest_b) = std::mem::take(&mut self.b).split_at_mut(members);
        let (out, rest_out) = std::mem::take(&mut self.out).split_at_mut(pieces.len());
        (self.a, self.b, self.out) = (rest_a, rest_b, rest_out);
        Rows {
            a,
            per_a: self.per_a,
            b,
            out,
        }
    }

    /// Each of the plan's runs of pieces on a thread of its own, the first here. Two runs,
    /// the case on a 2-core machine, go through `join`, which hands the second over without
    /// a spawn's allocation; more through a scope.
    fn per_run(mut self, plan: &Plan, f: &(impl Fn(Piece, &mut [A], &mut [B]) -> R + Sync)) {
        let mut from = 0;
        let mut runs = plan.runs.iter().map(|&end| {
            let pieces = &plan.pieces[from..end];
            from = end;
            (self.split_off(pieces), pieces)
        });
        let Some((first, first_pieces)) = runs.next() else {
            return;
        };
        if plan.runs.len() == 2 {
            if let Some((second, second_pieces)) = runs.next() {
                rayon::join(
                    || first.run(first_pieces, f),
                    || second.run(second_pieces, f),
                );
            }
            return;
        }
        rayon::scope(|s| {
            for (rows, pieces) in runs {
                s.spawn(move |_| rows.run(pieces, f));
            }
            first.run(first_pieces, f);
        });
    }

    /// The plan's pieces, claimed one at a time by whichever of the pool's threads is free,
    /// so that a worker that wakes late takes fewer of them. (Split as rayon's iterators
    /// split, a thief takes half of what is left at once; on this VM a second vCPU that
    /// woke late then held the reading until it had done that half.)
    fn claimed(self, plan: &Plan, f: &(impl Fn(Piece, &mut [A], &mut [B]) -> R + Sync)) {
        let parts: Vec<Mutex<Option<(Piece, Self)>>> = self
            .into_pieces(&plan.pieces)
            .map(|part| Mutex::new(Some(part)))
            .collect();
        let next = AtomicUsize::new(0);
        let claim_until_done = || {
            loop {
                let c = next.fetch_add(1, Ordering::Relaxed);
                let Some(part) = parts.get(c) else {
                    break;
                };
                if let Some((piece, rows)) = part.lock().ok().and_then(|mut p| p.take()) {
                    rows.finish(piece, f);
                }
            }
        };
        // A claimer on every other thread of the pool; one that finds nothing left ends.
        let others = rayon::current_num_threads().saturating_sub(1);
        let helpers = others.min(parts.len().saturating_sub(1));
        rayon::scope(|s| {
            for _ in 0..helpers {
                s.spawn(|_| claim_until_done());
            }
            claim_until_done();
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::init::uniform;
    use crate::model::Geometry;
    use crate::model::poisson::ln_pstar_fast;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn bounds() -> ParamBounds {
        ParamBounds {
            min: vec![0.0, 0.0],
            max: vec![10.0, 10.0],
            strength_min: 1.0,
            strength_max: 200.0,
        }
    }

    /// A ground reading at `(x, y)` (detector at 1 m) of `counts`, the tests' detector.
    fn ground_reading(
        table: &LnFactorial,
        [x, y]: [f64; 2],
        counts: f64,
        alpha2: f64,
    ) -> Likelihood<'_> {
        Likelihood {
            position: [x, y, 1.0],
            counts,
            ln_m_factorial: table.get(counts),
            dwell_s: 1.0,
            efficiency: 1e-3,
            known_rate_cps: 2.0,
            alpha2,
            ln_fact: table,
            strength: 2,
            height: None,
        }
    }

    /// The jitter of ground particles (x, y, strength) within `b`.
    fn ground_jitter(b: &ParamBounds, position_m: f64, strength_rel: f64) -> Jitter<'_> {
        Jitter {
            bounds: b,
            positions: 2,
            strength: 2,
            position_m,
            strength_rel,
        }
    }

    /// 5,000 particles: three chunks of 32 blocks, so the per-block scales are exercised.
    fn weighed(table: &LnFactorial) -> (ParticleStore, Vec<u32>, Scratch, Totals, Likelihood<'_>) {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut store = uniform(5_000, Geometry::Ground, &bounds(), &mut rng);
        for (i, w) in store.weights_mut().iter_mut().enumerate() {
            *w = 1.0 + (i % 7) as f64;
        }
        let lik = ground_reading(table, [4.0, 6.0], 140.0, 0.01);
        let subset: Vec<u32> = (0..5_000).collect();
        let mut scratch = Scratch::default();
        let totals = scratch
            .weigh(&store, &subset, &lik, &Plan::new(subset.len(), 0))
            .expect("usable weights");
        (store, subset, scratch, totals, lik)
    }

    /// Each member's weight, normalised, equals `exact`'s, normalised, to ~1e-9.
    fn assert_normalised_weights_are(scratch: &Scratch, totals: &Totals, exact: &[f64]) {
        let exact_sum: f64 = exact.iter().sum();
        for (j, &e) in exact.iter().enumerate() {
            let got = scratch.weight(j) / totals.sum;
            assert!(
                (got - e / exact_sum).abs() <= 1e-12 + 1e-9 * e / exact_sum,
                "member {j}: {got} vs {}",
                e / exact_sum
            );
        }
    }

    #[test]
    fn weights_are_prior_times_pstar_across_chunks() {
        let table = LnFactorial::new(1 << 12);
        let (store, _, scratch, totals, lik) = weighed(&table);
        let exact: Vec<f64> = (0..store.len())
            .map(|i| {
                let r2 = (store.get(0, i) - 4.0).powi(2) + (store.get(1, i) - 6.0).powi(2) + 1.0;
                let mean = 2.0 + source_rate(1e-3, store.get(2, i), r2);
                let ln_p = ln_pstar_fast(140.0, lik.ln_m_factorial, mean, &table);
                store.weights()[i] * (ln_p / (1.0 + 0.01 * mean)).exp()
            })
            .collect();
        assert_normalised_weights_are(&scratch, &totals, &exact);
        assert!((totals.mass - store.total_weight()).abs() < 1e-9);
    }

    #[test]
    fn a_volume_reading_weighs_each_particle_by_its_distance_in_three_dimensions() {
        // Particles (x, y, z, strength) in a 6 m tall room, the detector at 1.5 m: those
        // right under or above it differ only in height, so a weighing that dropped the
        // height column would give them the same weight.
        let table = LnFactorial::new(1 << 12);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let b = ParamBounds {
            min: vec![0.0, 0.0, 0.0],
            max: vec![10.0, 10.0, 6.0],
            strength_min: 1.0,
            strength_max: 200.0,
        };
        let store = uniform(3_000, Geometry::Volume, &b, &mut rng);
        let lik = Likelihood {
            position: [4.0, 6.0, 1.5],
            height: Some(2),
            strength: 3,
            ..ground_reading(&table, [4.0, 6.0], 90.0, 0.01)
        };
        let subset: Vec<u32> = (0..3_000).collect();
        let mut scratch = Scratch::default();
        let totals = scratch
            .weigh(&store, &subset, &lik, &Plan::new(subset.len(), 0))
            .expect("usable weights");
        let exact: Vec<f64> = (0..store.len())
            .map(|i| {
                let (dx, dy, dz) = (
                    store.get(0, i) - 4.0,
                    store.get(1, i) - 6.0,
                    store.get(2, i) - 1.5,
                );
                let r2 = (dx * dx + dy * dy + dz * dz).max(crate::model::physics::MIN_DISTANCE_SQ);
                let mean = 2.0 + source_rate(1e-3, store.get(3, i), r2);
                let ln_p = ln_pstar_fast(90.0, lik.ln_m_factorial, mean, &table);
                store.weights()[i] * (ln_p / (1.0 + 0.01 * mean)).exp()
            })
            .collect();
        assert_normalised_weights_are(&scratch, &totals, &exact);
    }

    #[test]
    fn means_past_the_ln_factorial_table_are_weighed_exactly() {
        // Right under the detector (1 m), 37 cps per uCi: means of 7,400 to 44,000 counts,
        // most past the 16,384-row table, around a count of 20,000.
        let table = LnFactorial::new(1 << 14);
        let mut store = ParticleStore::new(3);
        // The table's last row (a mean of 16,383.5) and the first past it (16,384.5), in a
        // block of 64 whose other means are in the table.
        for (i, mean) in [(0, 16_383.5), (1, 16_384.5)] {
            store.push(&[4.0, 6.0, (mean - 2.0) / 37.0], 1.0, i);
        }
        for i in 2..300 {
            let strength = if i < 64 {
                200.0 + i as f64
            } else {
                4.0 * i as f64
            };
            store.push(&[4.0, 6.0, strength], 1.0, i);
        }
        let lik = ground_reading(&table, [4.0, 6.0], 20_000.0, 0.0);
        let subset: Vec<u32> = (0..300).collect();
        let mut scratch = Scratch::default();
        let plan = Plan::new(subset.len(), 0);
        let totals = scratch.weigh(&store, &subset, &lik, &plan).expect("usable");
        let ln_p = |i: usize| {
            let mean = 2.0 + source_rate(1e-3, store.get(2, i), 1.0);
            ln_pstar_fast(20_000.0, lik.ln_m_factorial, mean, &table)
        };
        let best = (0..300).map(ln_p).fold(f64::NEG_INFINITY, f64::max);
        for i in 0..300 {
            let want = (ln_p(i) - best).exp();
            let got = scratch.weight(i) * (totals.max - best).exp();
            // Relative: most of these weights are tiny, and a wrong row is a factor of e^9.7.
            // (The weighing's `exp` gives 0 below e^-708, where the standard one is subnormal.)
            let tolerance = if want < 1e-300 { 1e-300 } else { 1e-9 * want };
            assert!((got - want).abs() <= tolerance, "{i}: {got:e} vs {want:e}");
        }
    }

    #[test]
    fn systematic_resampling_copies_each_member_by_its_weight() {
        let table = LnFactorial::new(1 << 12);
        let (store, subset, mut scratch, totals, _) = weighed(&table);
        let b = bounds();
        let plan = Plan::new(subset.len(), 0);
        scratch.resample(totals.sum, 0.37, 11, &ground_jitter(&b, 0.0, 0.0), &plan);
        let n = subset.len();
        let mut copies = vec![0usize; n];
        for (j, &id) in scratch.drawn_ids().iter().enumerate() {
            copies[id as usize] += 1;
            let row = &scratch.drawn()[j * 3..j * 3 + 3];
            let parent: Vec<f64> = (0..3).map(|d| store.get(d, id as usize)).collect();
            assert_eq!(row, &parent[..], "a still jitter copies the parent");
        }
        // Systematic resampling: each member gets n w / W copies, rounded either way.
        for (k, &c) in copies.iter().enumerate() {
            let expected = n as f64 * scratch.weight(k) / totals.sum;
            assert!(
                (c as f64 - expected).abs() < 1.0 + 1e-9,
                "member {k}: {c} copies, expected {expected:.3}"
            );
        }
        assert_eq!(copies.iter().sum::<usize>(), n);
    }

    #[test]
    fn the_jitter_moves_each_parameter_by_its_own_independent_noise() {
        // 6,000 copies of one particle in the middle of the area: every new particle is the
        // parent plus its jitter, which must be N(0, 0.1 m) on x and y and a log-normal
        // factor of sigma 0.05 on the strength, the three uncorrelated.
        let table = LnFactorial::new(1 << 12);
        let mut store = ParticleStore::new(3);
        for i in 0..6_000 {
            store.push(&[5.0, 5.0, 50.0], 1.0, i);
        }
        let lik = ground_reading(&table, [5.0, 5.0], 1_850.0, 0.0);
        let subset: Vec<u32> = (0..6_000).collect();
        let mut scratch = Scratch::default();
        let plan = Plan::new(subset.len(), 0);
        let totals = scratch.weigh(&store, &subset, &lik, &plan).expect("usable");
        let b = bounds();
        scratch.resample(totals.sum, 0.5, 3, &ground_jitter(&b, 0.1, 0.05), &plan);
        let n = 6_000.0;
        let column = |d: usize| -> Vec<f64> {
            let values = scratch.drawn().chunks_exact(3).map(|row| row[d]);
            if d == 2 {
                values.map(|a| (a / 50.0).ln()).collect()
            } else {
                values.map(|v| v - 5.0).collect()
            }
        };
        let moves = [column(0), column(1), column(2)];
        let sd = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        for (d, want) in [(0, 0.1), (1, 0.1), (2, 0.05)] {
            let got = sd(&moves[d]);
            assert!(
                (got / want - 1.0).abs() < 0.05,
                "column {d}: sd {got}, want {want}"
            );
        }
        for (a, c) in [(0, 1), (0, 2), (1, 2)] {
            let cov = moves[a]
                .iter()
                .zip(&moves[c])
                .map(|(x, y)| x * y)
                .sum::<f64>()
                / n;
            let corr = cov / (sd(&moves[a]) * sd(&moves[c]));
            assert!(corr.abs() < 0.05, "columns {a} and {c} correlate: {corr}");
        }
    }

    #[test]
    fn a_subset_forks_from_eight_chunks_on_a_pool_worker_and_from_thirty_two_elsewhere() {
        // This test's thread is not one of rayon's workers.
        assert!(!forks_for(PARALLEL_FROM));
        assert!(!forks_for(PARALLEL_OUTSIDE_POOL_FROM - 1));
        assert!(forks_for(PARALLEL_OUTSIDE_POOL_FROM));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("a thread pool");
        pool.install(|| {
            assert!(!forks_for(PARALLEL_FROM - 1));
            assert!(forks_for(PARALLEL_FROM));
        });
        assert_eq!(PARALLEL_FROM, 8 * CHUNK);
    }

    #[test]
    fn a_plan_shares_a_subset_out_in_equal_runs_of_blocks_only_for_helpers_awake() {
        let piece = |chunk, start, len| Piece { chunk, start, len };
        let whole = Plan::new(1_800, 0);
        assert_eq!(whole.pieces, [piece(0, 0, 1_800)]);
        assert!(whole.runs.is_empty() && !whole.forks);
        // One helper: two runs, cut on a block (29 blocks: 14 and 15).
        let halves = Plan::new(1_800, 1);
        let want = [
            piece(0, 0, 14 * BLOCK),
            piece(0, 14 * BLOCK, 1_800 - 14 * BLOCK),
        ];
        assert_eq!(halves.pieces, want);
        assert_eq!(halves.runs, [1, 2]);
        assert!(halves.forks);
        // Two chunks, 2,048 and 452 members: runs of 20 blocks each, the second cut where
        // the first chunk ends (each chunk a run gave one thread 2,048 and the other 452).
        let uneven = Plan::new(2_500, 1);
        let want = [
            piece(0, 0, 1_280),
            piece(0, 1_280, CHUNK - 1_280),
            piece(1, CHUNK, 2_500 - CHUNK),
        ];
        assert_eq!(uneven.pieces, want);
        assert_eq!(uneven.runs, [1, 3]);
        // Too small to be worth a cut: one run, here.
        let small = Plan::new(2 * PIECE_MIN - 1, 1);
        assert_eq!(small.pieces.len(), 1);
        assert!(!small.forks);
        // No helper awake: each chunk a piece, to be claimed.
        let chunks = Plan::new(2 * CHUNK + 5, 0);
        let starts: Vec<usize> = chunks.pieces.iter().map(|p| p.start).collect();
        assert_eq!(starts, [0, CHUNK, 2 * CHUNK]);
        assert!(chunks.runs.is_empty());
        // Every plan covers its subset once, in order, each piece inside one chunk, and its
        // runs (one a thread at most) differ by a block at most.
        for (len, helpers) in [
            (1_800, 2),
            (3_000, 3),
            (2_049, 1),
            (700, 1),
            (64, 3),
            (17_000, 1),
        ] {
            let plan = Plan::new(len, helpers);
            let mut next = 0;
            for p in &plan.pieces {
                assert_eq!(p.start, next, "{len}, {helpers}");
                assert_eq!(p.start / CHUNK, p.chunk);
                assert_eq!((p.start + p.len - 1) / CHUNK, p.chunk);
                assert_eq!((p.start % CHUNK) % BLOCK, 0);
                next += p.len;
            }
            assert_eq!(next, len);
            assert!(plan.runs.len() <= helpers + 1);
            let mut from = 0;
            let runs: Vec<usize> = plan
                .runs
                .iter()
                .map(|&end| {
                    let members = plan.pieces[from..end].iter().map(|p| p.len).sum();
                    from = end;
                    members
                })
                .collect();
            assert_eq!(from, plan.pieces.len(), "{len}, {helpers}");
            let (least, most) = (runs.iter().min(), runs.iter().max());
            assert!(
                most.zip(least).is_some_and(|(m, l)| m - l <= BLOCK),
                "{runs:?}"
            );
        }
    }

    #[test]
    fn a_scratch_used_for_a_larger_subset_before_gives_what_a_fresh_one_gives() {
        // The buffers only grow: after 5,000 members, a subset of 700 must neither read
        // nor hand back anything the larger one left past its 700th member.
        let table = LnFactorial::new(1 << 12);
        let (store, _, mut used, _, lik) = weighed(&table);
        let b = bounds();
        let jitter = ground_jitter(&b, 0.2, 0.1);
        let big = Plan::new(5_000, 0);
        let all = used.weigh(&store, &(0..5_000).collect::<Vec<u32>>(), &lik, &big);
        used.resample(all.expect("usable").sum, 0.3, 9, &jitter, &big);
        let subset: Vec<u32> = (0..700).map(|i| i * 7).collect();
        // Cut in two, as with a helper awake: the chunk's sums then come after the pieces.
        let plan = Plan::new(subset.len(), 1);
        assert_eq!(plan.pieces.len(), 2);
        let mut fresh = Scratch::default();
        let mut results = Vec::new();
        for scratch in [&mut used, &mut fresh] {
            let totals = scratch.weigh(&store, &subset, &lik, &plan).expect("usable");
            scratch.resample(totals.sum, 0.61, 5, &jitter, &plan);
            let weights: Vec<f64> = (0..subset.len()).map(|j| scratch.weight(j)).collect();
            results.push((
                totals,
                weights,
                scratch.drawn().to_vec(),
                scratch.drawn_ids().to_vec(),
            ));
        }
        assert_eq!(results[0].2.len(), 700 * 3);
        assert!(
            results[0] == results[1],
            "a reused scratch differs from a fresh one"
        );
    }

    #[test]
    fn a_chunk_weighed_and_resampled_in_pieces_gives_the_bits_it_gives_whole() {
        // 1,900 members, one chunk: whole, and in two and three pieces (a helper's plan,
        // forked onto rayon's pool), with jitter, so each piece's normals are its own. The
        // best-fitting particle (right under the detector, with the strength that explains
        // the counts: 37 cps a uCi there) first, then last, in the subset: the chunk's
        // largest `ln p*` in its first piece, then its last, so that a scale taken from any
        // one piece is wrong in one of the two.
        let table = LnFactorial::new(1 << 12);
        let lik = ground_reading(&table, [4.0, 6.0], 140.0, 0.01);
        let subset: Vec<u32> = (0..1_900).rev().collect();
        let b = bounds();
        for best in [1_899, 0] {
            let mut rng = ChaCha8Rng::seed_from_u64(21);
            let mut store = uniform(1_900, Geometry::Ground, &b, &mut rng);
            for (d, v) in [4.0, 6.0, 138.0 / 37.0].into_iter().enumerate() {
                store.set(d, best, v);
            }
            let run = |helpers: usize| {
                let plan = Plan::new(subset.len(), helpers);
                let mut scratch = Scratch::default();
                let totals = scratch
                    .weigh(&store, &subset, &lik, &plan)
                    .expect("usable weights");
                scratch.resample(totals.sum, 0.61, 5, &ground_jitter(&b, 0.2, 0.1), &plan);
                (
                    plan.pieces.len(),
                    totals,
                    scratch.drawn().to_vec(),
                    scratch.drawn_ids().to_vec(),
                )
            };
            let (one, whole, drawn, ids) = run(0);
            assert_eq!(one, 1);
            for helpers in [1, 2] {
                let (pieces, totals, other_drawn, other_ids) = run(helpers);
                assert_eq!(pieces, helpers + 1);
                assert_eq!(totals, whole, "{pieces} pieces, best at {best}");
                assert!(
                    other_drawn == drawn,
                    "{pieces} pieces, best at {best}: drawn"
                );
                assert_eq!(other_ids, ids, "{pieces} pieces, best at {best}");
            }
        }
    }

    #[test]
    fn reflect_keeps_values_inside() {
        assert_eq!(reflect(-0.5, 0.0, 10.0), 0.5);
        assert_eq!(reflect(10.5, 0.0, 10.0), 9.5);
        assert_eq!(reflect(-50.0, 0.0, 10.0), 10.0);
    }
}
