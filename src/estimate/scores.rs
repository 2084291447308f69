//! The refit's per-iteration sums over the sites: the score (gradient of the NLL) and the
//! Fisher information of every parameter, at one parameter vector.
//!
//! A survey's joint fits sum these over hundreds of sites for up to thirty parameters, and
//! its forward selection runs the fits one after another, on one core: a third of a 1e5
//! survey replay's last estimate (perf). So the sites are summed in blocks, side by side
//! when the pool's other workers are kept awake (a replay's), and the blocks' sums are
//! added in block order. How the sites are cut depends only on their number and the
//! parameters', so a fit gives the same bits on any number of threads.

use std::ops::Range;

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::sites::Site;
use crate::model::fastmath;
use crate::model::physics::{distance_sq, point_rate_and_gradient, source_rate};
use crate::model::poisson::MIN_EXPECTED;

/// Where a fit's parameters sit: first `source_values` values of sources, `per_source` a
/// source (`positions` of them its position, its strength last), then the background rate
/// when it is fitted.
#[derive(Debug, Clone, Copy)]
pub struct Layout {
    pub per_source: usize,
    pub positions: usize,
    pub source_values: usize,
    pub fit_background: bool,
}

/// The parameters the sums are taken at: `theta` laid out as `layout` says, and the
/// background rate under them where no base holds it.
#[derive(Debug, Clone, Copy)]
pub struct At<'a> {
    pub theta: &'a [f64],
    pub background_cps: f64,
    pub layout: Layout,
}

/// Sites times squared parameters a block holds at least (a site's share of the Fisher
/// information is `p^2` products): the 40 m survey's joint fits (400 sites) are cut from
/// three sources on, a Table-I scene's (100 sites, 4 sources) stay whole. Measured on the
/// survey's last estimate at 1e5 particles, in one process, alternating estimate by
/// estimate (minima of 30): 19.3 ms whole, 18.9 at 50,000, 18.4 at 25,000, 18.2 at 10,000,
/// 17.9 at 5,000 (another round: 20.3, 19.4, 18.8, 18.3, 18.6).
const WORK_PER_BLOCK: usize = 10_000;

/// Blocks a fit's sites are cut into at most: more than a 4-core pool could take at once
/// adds only their sums.
const MAX_BLOCKS: usize = 4;

/// The blocks of `sites` sites for `p` parameters: equal runs of sites, in order.
fn blocks(sites: usize, p: usize) -> Vec<Range<usize>> {
    let count = (sites * p * p / WORK_PER_BLOCK)
        .clamp(1, MAX_BLOCKS)
        .min(sites.max(1));
    (0..count)
        .map(|b| b * sites / count..(b + 1) * sites / count)
        .collect()
}

/// The score and the Fisher information of the NLL over `sites` at `at`: expected counts on
/// top of `base` (per site) or of the background. Entry `(a, b)` and `(b, a)` are the same
/// products in another rounding, so they may differ in the last bit: the refit mirrors the
/// upper triangle.
pub fn scores(sites: &[Site], base: Option<&[f64]>, at: At) -> (DVector<f64>, DMatrix<f64>) {
    let p = at.theta.len();
    let sum = |range: Range<usize>| {
        let base = base.map(|b| &b[range.clone()]);
        block_scores(&sites[range], base, at)
    };
    let ranges = blocks(sites.len(), p);
    let parts: Vec<_> = if ranges.len() > 1 && crate::filter::awake::helpers_awake() > 0 {
        ranges.into_par_iter().map(sum).collect()
    } else {
        ranges.into_iter().map(sum).collect()
    };
    let mut parts = parts.into_iter();
    let first = parts.next();
    let (mut grad, mut fisher) = first.unwrap_or_else(|| (DVector::zeros(p), DMatrix::zeros(p, p)));
    for (g, f) in parts {
        grad += g;
        fisher += f;
    }
    (grad, fisher)
}

/// Sites whose shares of the Fisher information are summed in one matrix product.
const SITES_PER_PRODUCT: usize = 64;

/// `scores` of one block of sites, `base` cut to the same block.
///
/// The Fisher information is `sum_i r_i r_i^T / I_i` over the sites' gradient rows `r_i` of
/// the expected counts `I_i`: summed `SITES_PER_PRODUCT` sites at a time as the product of
/// the rows over their expected counts (columns of `over`) and the rows themselves, which
/// nalgebra hands to `matrixmultiply`'s packed kernel. (Site by site, the triangle's short
/// runs of products were most of a survey's refit.)
fn block_scores(sites: &[Site], base: Option<&[f64]>, at: At) -> (DVector<f64>, DMatrix<f64>) {
    let At {
        theta,
        background_cps,
        layout,
    } = at;
    let Layout {
        per_source: d,
        positions: pd,
        source_values: n_source,
        fit_background,
    } = layout;
    let p = theta.len();
    // Plain slices in the per-site loop: through nalgebra's iterators its element loops
    // were a third of these sums (callgrind).
    let mut grad = vec![0.0; p];
    let mut fisher = DMatrix::<f64>::zeros(p, p);
    let width = SITES_PER_PRODUCT.min(sites.len());
    // Site `i`'s row is row `i` of `rows` (column-major: its values `width` apart) and,
    // over its expected counts, column `i` of `over`.
    let mut rows = DMatrix::<f64>::zeros(width, p);
    let mut over = DMatrix::<f64>::zeros(p, width);
    let mut row = vec![0.0; p];
    for (k, chunk) in sites.chunks(SITES_PER_PRODUCT).enumerate() {
        let first = k * SITES_PER_PRODUCT;
        let (rows_data, over_data) = (rows.as_mut_slice(), over.as_mut_slice());
        for (i, (site, over_i)) in chunk.iter().zip(over_data.chunks_exact_mut(p)).enumerate() {
            let [px, py, pz] = site.position;
            let mut expected = base.map_or(site.dwell_s * background_cps, |b| b[first + i]);
            if fit_background {
                row[n_source] = site.dwell_s;
            }
            for (j, c) in theta[..n_source].chunks(d).enumerate() {
                let diff = [px - c[0], py - c[1], pz - if pd == 3 { c[2] } else { 0.0 }];
                let (rate, g, per_uci) = point_rate_and_gradient(site.efficiency, c[d - 1], diff);
                let dt = site.dwell_s;
                expected += dt * rate;
                let base = j * d;
                for q in 0..pd {
                    row[base + q] = dt * g * diff[q];
                }
                row[base + d - 1] = dt * per_uci;
            }
            let expected = expected.max(MIN_EXPECTED);
            let residual = 1.0 - site.counts / expected;
            for (g, &r) in grad.iter_mut().zip(&row) {
                *g += residual * r;
            }
            for (value, &r) in rows_data[i..].iter_mut().step_by(width).zip(&row) {
                *value = r;
            }
            for (o, &r) in over_i.iter_mut().zip(&row) {
                *o = r / expected;
            }
        }
        let m = chunk.len();
        fisher.gemm(1.0, &over.columns(0, m), &rows.rows(0, m), 1.0);
    }
    (DVector::from_vec(grad), fisher)
}

/// Sites whose expected counts are taken, then their logarithms, in one run of
/// `poisson_nll`.
const SITES_PER_LN_RUN: usize = 64;

/// The NLL `sum I - m ln I` over `sites` (without the `ln m!` constant), `expected(k, site)`
/// giving site `k`'s expected counts `I`. The expected counts of a run of sites are taken
/// first, then their logarithms in one loop the compiler vectorises (libm's `ln`, a call a
/// site, was a sixth of the refit, measured), then the run's terms are added in site order.
pub fn poisson_nll(sites: &[Site], expected_at: impl Fn(usize, &Site) -> f64) -> f64 {
    let (mut expected, mut ln_expected) = ([0.0; SITES_PER_LN_RUN], [0.0; SITES_PER_LN_RUN]);
    let mut total = 0.0;
    for (k, run) in sites.chunks(SITES_PER_LN_RUN).enumerate() {
        let first = k * SITES_PER_LN_RUN;
        for (i, (e, site)) in expected.iter_mut().zip(run).enumerate() {
            *e = expected_at(first + i, site).max(MIN_EXPECTED);
        }
        let n = run.len();
        for (l, e) in ln_expected[..n].iter_mut().zip(&expected[..n]) {
            *l = fastmath::ln(*e);
        }
        for ((e, l), s) in expected.iter().zip(&ln_expected).zip(run) {
            total += e - s.counts * l;
        }
    }
    total
}

/// `poisson_nll` at `at`: what the refit's damped step compares at every trial. The same
/// sums in the same order as `refit::nll` over the point sources `at.theta` holds, to the
/// bit, but read straight from `theta`, without building the sources for each trial (a
/// position `Vec` each) and asking each the general `Source::rate_at`: the damped step took
/// a fifth of a live estimate's time (perf), and this cut its instructions from 33.3 to 19.0
/// million on issue 14's survey at 1e5 particles (callgrind).
pub fn nll(sites: &[Site], base: Option<&[f64]>, at: At) -> f64 {
    let At {
        theta,
        background_cps,
        layout,
    } = at;
    let (d, pd, n_source) = (layout.per_source, layout.positions, layout.source_values);
    let sources = &theta[..n_source];
    poisson_nll(sites, |k, site| {
        let [px, py, pz] = site.position;
        let mut rate = 0.0;
        for c in sources.chunks_exact(d) {
            let cz = if pd == 3 { c[2] } else { 0.0 };
            let r2 = distance_sq(px, py, pz, c[0], c[1], cz);
            rate += source_rate(site.efficiency, c[d - 1], r2);
        }
        // As `Site::expected` and the baseline's sum have it, in the same order.
        match base {
            Some(b) => b[k] + site.dwell_s * rate,
            None => site.dwell_s * (background_cps + rate),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::refit::to_sources;

    #[test]
    fn sites_are_cut_into_equal_runs_in_order_only_when_a_block_has_work_enough() {
        // A Table-I scene's joint fit of 4 sources: one block.
        assert_eq!(blocks(100, 12), vec![0..100]);
        // The 40 m survey's of 8 sources: four runs covering every site once.
        assert_eq!(blocks(400, 24), vec![0..100, 100..200, 200..300, 300..400]);
        assert_eq!(blocks(300, 24), vec![0..75, 75..150, 150..225, 225..300]);
        // Of one or two sources (with the background): one block; of three, three.
        assert_eq!(blocks(400, 3), vec![0..400]);
        assert_eq!(blocks(400, 7), vec![0..400]);
        assert_eq!(blocks(400, 9), vec![0..133, 133..266, 266..400]);
        // Never more blocks than sites, and no site without a block.
        assert_eq!(blocks(0, 24), vec![0..0]);
        assert_eq!(blocks(3, 1_000), vec![0..1, 1..2, 2..3]);
    }

    /// 400 sites on a 2 m grid over the 40 m square, with counts that vary site by site.
    fn survey_sites() -> Vec<Site> {
        (0..400)
            .map(|i| Site {
                position: [(i % 20) as f64 * 2.0, (i / 20) as f64 * 2.0, 1.0],
                counts: (i * 7 % 23) as f64,
                dwell_s: 1.0 + (i % 3) as f64,
                efficiency: 1e-3,
                readings: Vec::new(),
            })
            .collect()
    }

    /// Eight ground sources across the square, and the background rate when `background`.
    fn eight_sources(background: bool) -> Vec<f64> {
        (0..8)
            .flat_map(|j| [3.0 + 4.0 * j as f64, 35.0 - 3.0 * j as f64, 40.0 + j as f64])
            .chain(background.then_some(2.0))
            .collect()
    }

    /// `theta` of eight ground sources (`eight_sources`), with the background rate 2 cps.
    fn at(theta: &[f64], fit_background: bool) -> At<'_> {
        let layout = Layout {
            per_source: 3,
            positions: 2,
            source_values: 24,
            fit_background,
        };
        At {
            theta,
            background_cps: 2.0,
            layout,
        }
    }

    /// The score and the Fisher information straight from their definitions, a site at a
    /// time: `(1 - m / I) dI/dtheta` and `dI/dtheta dI/dtheta^T / I`, with `I` the site's
    /// dwell times (background plus each source's `A eps / r^2` in counts per uCi).
    fn by_definition(sites: &[Site], base: Option<&[f64]>, at: At) -> (DVector<f64>, DMatrix<f64>) {
        let (theta, p) = (at.theta, at.theta.len());
        let (mut grad, mut fisher) = (DVector::zeros(p), DMatrix::zeros(p, p));
        for (n, s) in sites.iter().enumerate() {
            let mut expected = base.map_or(s.dwell_s * at.background_cps, |b| b[n]);
            let mut row = DVector::zeros(p);
            for (j, c) in theta[..24].chunks(3).enumerate() {
                let (dx, dy, dz) = (s.position[0] - c[0], s.position[1] - c[1], s.position[2]);
                let r2 = dx * dx + dy * dy + dz * dz;
                let per_uci = crate::model::physics::BQ_PER_UCI * s.efficiency / r2;
                expected += s.dwell_s * per_uci * c[2];
                // d(A k / r^2)/dx_source = 2 A k dx / r^4.
                row[3 * j] = s.dwell_s * 2.0 * per_uci * c[2] / r2 * dx;
                row[3 * j + 1] = s.dwell_s * 2.0 * per_uci * c[2] / r2 * dy;
                row[3 * j + 2] = s.dwell_s * per_uci;
            }
            if at.layout.fit_background {
                row[24] = s.dwell_s;
            }
            grad += &row * (1.0 - s.counts / expected);
            fisher += &row * row.transpose() / expected;
        }
        (grad, fisher)
    }

    fn assert_close(what: &str, a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            let scale = x.abs().max(y.abs()).max(1e-300);
            assert!((x - y).abs() <= 1e-10 * scale, "{what}: {x} against {y}");
        }
    }

    #[test]
    fn the_sums_are_the_score_and_fisher_information_of_every_site() {
        let sites = survey_sites();
        let theta = eight_sources(true);
        assert!(
            blocks(sites.len(), theta.len()).len() > 1,
            "cut into blocks"
        );
        let (grad, fisher) = scores(&sites, None, at(&theta, true));
        let (want_grad, want_fisher) = by_definition(&sites, None, at(&theta, true));
        assert_close("score", grad.as_slice(), want_grad.as_slice());
        // The upper triangle holds the information; the refit mirrors it.
        for a in 0..theta.len() {
            for b in a..theta.len() {
                assert_close("fisher", &[fisher[(a, b)]], &[want_fisher[(a, b)]]);
            }
        }
    }

    #[test]
    fn a_base_is_read_at_each_blocks_own_sites() {
        let sites = survey_sites();
        let theta = eight_sources(false);
        // A base that differs site by site: a block reading another block's would differ.
        let base: Vec<f64> = (0..sites.len()).map(|i| 1.0 + (i % 13) as f64).collect();
        let (grad, fisher) = scores(&sites, Some(&base), at(&theta, false));
        let (want_grad, want_fisher) = by_definition(&sites, Some(&base), at(&theta, false));
        assert_close("score", grad.as_slice(), want_grad.as_slice());
        assert_close("fisher", &[fisher[(0, 0)]], &[want_fisher[(0, 0)]]);
    }

    #[test]
    fn the_nll_read_from_theta_is_the_nll_of_its_sources_to_the_bit() {
        use crate::estimate::refit;
        use crate::model::Detector;
        use crate::model::Geometry;
        let sites = survey_sites();
        assert!(sites.len() > SITES_PER_LN_RUN, "more than one run of sites");
        let detector = |background_cps| Detector {
            efficiency: 1e-3,
            background_cps,
        };
        // Ground sources, the background as `theta` holds it (fitted) or not.
        for fit_background in [false, true] {
            let theta = eight_sources(fit_background);
            let got = nll(&sites, None, at(&theta, fit_background));
            let want = refit::nll(
                &sites,
                detector(2.0),
                &to_sources(&theta[..24], Geometry::Ground),
            );
            assert_eq!(got.to_bits(), want.to_bits(), "{got} against {want}");
        }
        // Sources in a volume, at their own heights below the detector's 1 m.
        let theta: Vec<f64> = eight_sources(false)
            .chunks(3)
            .enumerate()
            .flat_map(|(j, c)| [c[0], c[1], 0.1 * j as f64, c[2]])
            .collect();
        let volume = At {
            theta: &theta,
            background_cps: 2.0,
            layout: Layout {
                per_source: 4,
                positions: 3,
                source_values: 32,
                fit_background: false,
            },
        };
        let got = nll(&sites, None, volume);
        let want = refit::nll(&sites, detector(2.0), &to_sources(&theta, Geometry::Volume));
        assert_eq!(got.to_bits(), want.to_bits(), "{got} against {want}");
    }

    #[test]
    fn the_nll_on_a_base_reads_each_sites_own_base() {
        use crate::model::Geometry;
        let sites = survey_sites();
        let theta = eight_sources(false);
        let base: Vec<f64> = (0..sites.len()).map(|i| 1.0 + (i % 13) as f64).collect();
        let got = nll(&sites, Some(&base), at(&theta, false));
        // By definition: each site's base plus its dwell times the sources' rates.
        let want: f64 = sites
            .iter()
            .zip(&base)
            .map(|(s, b)| {
                let rate: f64 = to_sources(&theta, Geometry::Ground)
                    .iter()
                    .map(|c| c.rate_at(s.efficiency, s.position))
                    .sum();
                let i = (b + s.dwell_s * rate).max(MIN_EXPECTED);
                i - s.counts * i.ln()
            })
            .sum();
        assert!(
            (got - want).abs() <= 1e-12 * want.abs(),
            "{got} against {want}"
        );
    }

    #[test]
    fn the_sums_are_the_same_bits_on_any_number_of_threads() {
        use crate::filter::awake::{helpers_awake, helpers_for, with_helpers_awake};
        let sites = survey_sites();
        let theta = eight_sources(true);
        // The sums on a pool of `threads`, and whether its blocks could run side by side.
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
            let pool = pool.expect("a pool");
            pool.install(|| {
                with_helpers_awake(|| {
                    let forked = helpers_awake() > 0;
                    (scores(&sites, None, at(&theta, true)), forked)
                })
            })
        };
        let here = scores(&sites, None, at(&theta, true));
        for threads in [1, 2, 4] {
            let (sums, forked) = on(threads);
            assert_eq!(sums, here, "{threads} threads");
            // Where the machine has a second core the blocks do run side by side, so the
            // forked sums are what is compared.
            assert_eq!(forked, helpers_for(threads) > 0, "{threads} threads");
        }
    }
}
