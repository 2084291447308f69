//! Joint refit of candidate sources against every reading, and model selection.
//!
//! The paper's candidates come from single-source particles, so a particle near two sources
//! explains both with an inflated strength (DESIGN.md). Here all candidates are fitted
//! together by Poisson maximum likelihood: Levenberg-Marquardt with Fisher scoring on
//! `(position, strength)` of every source. Then sources are merged when they converge onto
//! each other, and removed one at a time while removing one costs less log-likelihood than
//! `min_gain` (scaled by the estimated dispersion, so model error on real data does not make
//! every ghost look significant).

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::scores::{At, Layout, nll as point_nll, poisson_nll, scores};
use super::sites::Site;
use crate::filter::ParamBounds;
use crate::model::physics;
use crate::model::poisson::MIN_EXPECTED;
use crate::model::{Detector, Geometry, Source};

/// The smallest strength a fitted source may take (uCi); below it the source is dropped.
const MIN_FIT_STRENGTH: f64 = 1e-3;

/// Settings of the joint fit and the selection.
#[derive(Debug, Clone, PartialEq)]
pub struct RefitParams {
    pub geometry: Geometry,
    /// Position bounds (strength window is widened: the fit may leave the prior window).
    pub bounds: ParamBounds,
    pub max_iter: usize,
    /// Minimum log-likelihood gain (per unit dispersion) for a source to stay.
    pub min_gain: f64,
    /// Sources closer than this (metres) are merged into one.
    pub merge_radius_m: f64,
    /// A candidate this close to a model source shares readings with it: it is judged by a
    /// joint refit, not by a fit on top of the model.
    pub interaction_radius_m: f64,
    /// Fit the background rate jointly with the sources (it enters eq. 2 linearly), starting
    /// from the detector's. Off: the detector's background is taken as known.
    pub fit_background: bool,
    /// A weak Gaussian prior `(mean, sd)` on the fitted background (cps). Where every reading
    /// sits in the tails of strong sources the data hardly fix the background, and an
    /// unconstrained fit ran off to 310 cps on the Fig. 5 room; where background readings
    /// exist, they outweigh it.
    pub background_prior: Option<(f64, f64)>,
}

/// Highest background a fit may take (cps): far above any real one, a guard against a
/// diverging step.
const MAX_BACKGROUND_CPS: f64 = 1e9;

/// Test fixture: a 2-D refit over the 20 m square of `sites::grid_survey`, strengths up to
/// 200 uCi, sources merged within 0.5 m, the background known.
#[cfg(test)]
pub fn test_params() -> RefitParams {
    RefitParams {
        geometry: Geometry::Ground,
        bounds: ParamBounds {
            min: vec![0.0, 0.0],
            max: vec![20.0, 20.0],
            strength_min: 1.0,
            strength_max: 200.0,
        },
        max_iter: 100,
        min_gain: 12.0,
        merge_radius_m: 0.5,
        interaction_radius_m: 6.0,
        fit_background: false,
        background_prior: None,
    }
}

/// Negative Poisson log-likelihood (without the `ln m!` constant): `sum I - m ln I`.
pub fn nll(sites: &[Site], detector: Detector, sources: &[Source]) -> f64 {
    nll_with(sites, detector, None, sources)
}

/// Expected counts at each site from fixed sources and background: the baseline that a fit
/// of further sources adds to.
fn baseline(sites: &[Site], detector: Detector, fixed: &[Source]) -> Vec<f64> {
    sites.iter().map(|s| s.expected(detector, fixed)).collect()
}

/// Site `k`'s expected counts from `sources`, on top of `base` (which holds the background)
/// or of the background alone.
fn expected_at(
    site: &Site,
    k: usize,
    detector: Detector,
    base: Option<&[f64]>,
    sources: &[Source],
) -> f64 {
    match base {
        Some(b) => {
            b[k] + site.dwell_s
                * crate::model::physics::sources_rate(site.efficiency, sources, site.position)
        }
        None => site.expected(detector, sources),
    }
}

/// The `sum I - m ln I` of `nll` over sources of any shape (`scores::poisson_nll` says how
/// it is summed).
fn nll_with(sites: &[Site], detector: Detector, base: Option<&[f64]>, sources: &[Source]) -> f64 {
    poisson_nll(sites, |k, s| expected_at(s, k, detector, base, sources))
}

/// Pearson dispersion `sum (m - I)^2 / I / (n - p)`, at least 1.
pub fn dispersion(
    sites: &[Site],
    detector: Detector,
    sources: &[Source],
    params_per_source: usize,
) -> f64 {
    let dof = sites
        .len()
        .saturating_sub(sources.len() * params_per_source)
        .max(1) as f64;
    let chi2: f64 = sites
        .iter()
        .map(|s| {
            let i = s.expected(detector, sources).max(MIN_EXPECTED);
            (s.counts - i).powi(2) / i
        })
        .sum();
    (chi2 / dof).max(1.0)
}

fn to_params(sources: &[Source], geometry: Geometry) -> Vec<f64> {
    let pd = geometry.position_dims();
    let mut theta = Vec::with_capacity(sources.len() * (pd + 1));
    for s in sources {
        for d in 0..pd {
            theta.push(s.position.get(d).copied().unwrap_or(0.0));
        }
        theta.push(s.strength_uci);
    }
    theta
}

pub(crate) fn to_sources(theta: &[f64], geometry: Geometry) -> Vec<Source> {
    let d = geometry.param_dims();
    theta
        .chunks(d)
        .map(|c| Source {
            position: c[..d - 1].to_vec(),
            strength_uci: c[d - 1],
            extent: None,
            dipole: None,
        })
        .collect()
}

/// The refit may take a strength this many times the prior's top (a source stronger than
/// the readings implied); one that reaches it is the model failing, not a measurement.
pub const STRENGTH_CAP_FACTOR: f64 = 10.0;

/// The strongest source the refit returns (uCi), for a prior topping out at
/// `prior_max_uci`.
pub fn strength_cap(prior_max_uci: f64) -> f64 {
    prior_max_uci * STRENGTH_CAP_FACTOR
}

/// A fitted strength at the cap (within 1 %): the point model failed to fit there.
pub fn at_strength_cap(strength_uci: f64, prior_max_uci: f64) -> bool {
    strength_uci >= 0.99 * strength_cap(prior_max_uci)
}

/// The box parameter `a` of `theta` is kept in. `sources` is how many of `theta` are source
/// parameters; a background parameter, when fitted, follows them.
fn limits(a: usize, sources: usize, params: &RefitParams) -> (f64, f64) {
    let d = params.geometry.param_dims();
    if a >= sources {
        (0.0, MAX_BACKGROUND_CPS)
    } else if a % d == d - 1 {
        (MIN_FIT_STRENGTH, strength_cap(params.bounds.strength_max))
    } else {
        let k = a % d;
        (params.bounds.min[k], params.bounds.max[k])
    }
}

/// Keep parameters in their box (`limits`). Not `clamp`, which panics on an empty box: a
/// strength cap under `MIN_FIT_STRENGTH` (`filter.strength_max_uci` under 1e-4) makes one,
/// and the cap wins.
fn project(theta: &mut [f64], sources: usize, params: &RefitParams) {
    for (a, v) in theta.iter_mut().enumerate() {
        let (lo, hi) = limits(a, sources, params);
        *v = v.max(lo).min(hi);
    }
}

/// Hold still, for the next step, each parameter that sits on its bound with the gradient
/// pushing it further out: its row of the system becomes `1 * step = 0`. Projected steps along
/// such a parameter gain next to nothing and shrink the others with them: a vanishing ghost
/// sliding into the area's corner took a fit up to 60 iterations of ~1e-3 each (measured).
fn hold_pushed_out(
    theta: &[f64],
    sources: usize,
    params: &RefitParams,
    fisher: &mut DMatrix<f64>,
    grad: &mut DVector<f64>,
) {
    let p = theta.len();
    for a in 0..p {
        let (lo, hi) = limits(a, sources, params);
        // `grad` is the NLL's: a step goes against it.
        let pushed_out = (theta[a] <= lo && grad[a] > 0.0) || (theta[a] >= hi && grad[a] < 0.0);
        if pushed_out {
            grad[a] = 0.0;
            for b in 0..p {
                fisher[(a, b)] = 0.0;
                fisher[(b, a)] = 0.0;
            }
            fisher[(a, a)] = 1.0;
        }
    }
}

/// A joint fit: the sources, their NLL, and the background rate in force (fitted when
/// `RefitParams::fit_background`, else the detector's).
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub sources: Vec<Source>,
    pub nll: f64,
    pub background_cps: f64,
    /// Standard error of a fitted background (Poisson, from the Fisher information; `None`
    /// when not fitted).
    pub background_sd_cps: Option<f64>,
    /// Levenberg-Marquardt steps taken.
    pub iterations: usize,
}

impl Fit {
    /// The detector with this fit's background.
    pub fn detector(&self, detector: Detector) -> Detector {
        Detector {
            background_cps: self.background_cps,
            ..detector
        }
    }
}

/// Fit all sources (and the background) jointly, starting from `init` and the detector's
/// background.
pub fn fit(sites: &[Site], detector: Detector, init: &[Source], params: &RefitParams) -> Fit {
    fit_with(sites, detector, None, init, params, None)
}

/// How far above a caller's level (in units of the last step's gain) a fit that is only
/// asked whether it ends above that level stops (`fit_with`'s `above`). The fit's gains
/// shrink geometrically once they shrink at all (Fisher scoring converges linearly: each
/// gain 0.2-0.7 of the one before on issue 14's survey), so what is left to gain is a few
/// last gains, not a hundred. Backward elimination's fits without a real source end
/// 10,000-43,000 above their level there; they stopped after 2-3 steps instead of 6-14.
const PLAINLY_ABOVE: f64 = 100.0;

/// Levenberg-Marquardt's damped step: solve `(F + lambda diag F) step = -grad` and raise
/// `lambda` until `evaluate` (which may project the trial into bounds) gives a value under
/// `current`. Returns the accepted parameters and their value, with `lambda` lowered for
/// the next step; `None` when no damping improves on `current`.
pub(crate) fn damped_step(
    theta: &[f64],
    fisher: &DMatrix<f64>,
    grad: &DVector<f64>,
    current: f64,
    lambda: &mut f64,
    evaluate: &mut dyn FnMut(&mut Vec<f64>) -> f64,
) -> Option<(Vec<f64>, f64)> {
    let p = theta.len();
    while *lambda < 1e12 {
        let mut m = fisher.clone();
        for a in 0..p {
            m[(a, a)] += *lambda * fisher[(a, a)].max(1e-12) + 1e-12;
        }
        let Some(step) = m.cholesky().map(|c| c.solve(&(-grad))) else {
            *lambda *= 10.0;
            continue;
        };
        let mut trial: Vec<f64> = theta.iter().zip(step.iter()).map(|(t, s)| t + s).collect();
        let value = evaluate(&mut trial);
        if value < current {
            *lambda = (*lambda * 0.3).max(1e-9);
            return Some((trial, value));
        }
        *lambda *= 5.0;
    }
    None
}

/// Fit point sources `init` on top of `fixed` sources of any shape (held as they are).
/// Returns the fitted points and the NLL of the whole model.
pub fn fit_on_baseline(
    sites: &[Site],
    detector: Detector,
    fixed: &[Source],
    init: &[Source],
    params: &RefitParams,
) -> (Vec<Source>, f64) {
    let base = baseline(sites, detector, fixed);
    let f = fit_with(sites, detector, Some(&base), init, params, None);
    (f.sources, f.nll)
}

/// `fit` on top of a fixed baseline of expected counts per site (`None`: background only).
/// On a baseline the background is part of it, and is not fitted. With `above`, the caller
/// only needs to know whether the NLL ends above that level: the fit stops, unconverged, once
/// it is plainly so (`PLAINLY_ABOVE`), and its NLL is then an upper bound of the converged one.
fn fit_with(
    sites: &[Site],
    detector: Detector,
    base: Option<&[f64]>,
    init: &[Source],
    params: &RefitParams,
    above: Option<f64>,
) -> Fit {
    let geometry = params.geometry;
    let d = geometry.param_dims();
    let pd = geometry.position_dims();
    let fit_background = base.is_none() && params.fit_background;
    let mut theta = to_params(init, geometry);
    let n_source = theta.len();
    if fit_background {
        theta.push(detector.background_cps);
    }
    project(&mut theta, n_source, params);
    let p = theta.len();
    let detector_at = |theta: &[f64]| Detector {
        background_cps: if fit_background {
            theta[n_source]
        } else {
            detector.background_cps
        },
        ..detector
    };
    let prior = params.background_prior.filter(|_| fit_background);
    let layout = Layout {
        per_source: d,
        positions: pd,
        source_values: n_source,
        fit_background,
    };
    let value_at = |theta: &[f64]| {
        let penalty = prior.map_or(0.0, |(mean, sd)| {
            0.5 * ((theta[n_source] - mean) / sd).powi(2)
        });
        let at = At {
            theta,
            background_cps: detector_at(theta).background_cps,
            layout,
        };
        penalty + point_nll(sites, base, at)
    };
    let mut current = value_at(&theta);
    let done = |theta: &[f64], nll: f64, fisher: Option<DMatrix<f64>>, iterations| Fit {
        sources: to_sources(&theta[..n_source], geometry),
        nll,
        background_cps: detector_at(theta).background_cps,
        background_sd_cps: fisher
            .filter(|_| fit_background)
            .and_then(|f| f.cholesky())
            .map(|c| c.inverse()[(n_source, n_source)].max(0.0).sqrt()),
        iterations,
    };
    if p == 0 {
        return done(&theta, current, None, 0);
    }
    let mut last_fisher = None;
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut last_gain = None;
    for _ in 0..params.max_iter {
        iterations += 1;
        let at = At {
            theta: &theta,
            background_cps: detector_at(&theta).background_cps,
            layout,
        };
        let (mut grad, mut fisher) = scores(sites, base, at);
        // Mirrored, so that the matrix is exactly symmetric (`scores` says why it may not be).
        for a in 0..p {
            for b in 0..a {
                fisher[(a, b)] = fisher[(b, a)];
            }
        }
        if let Some((mean, sd)) = prior {
            grad[n_source] += (theta[n_source] - mean) / (sd * sd);
            fisher[(n_source, n_source)] += 1.0 / (sd * sd);
        }
        last_fisher = Some(fisher.clone());
        hold_pushed_out(&theta, n_source, params, &mut fisher, &mut grad);
        let step = damped_step(&theta, &fisher, &grad, current, &mut lambda, &mut |trial| {
            project(trial, n_source, params);
            value_at(trial)
        });
        let Some((trial, value)) = step else { break };
        let gain = current - value;
        theta = trial;
        current = value;
        if gain <= 1e-9 * current.abs().max(1.0) {
            break;
        }
        // Shrinking gains first: a heavily damped early step gains little and is followed
        // by larger ones.
        let shrinking = last_gain.is_some_and(|last| gain < last);
        last_gain = Some(gain);
        if above.is_some_and(|level| shrinking && current - level > PLAINLY_ABOVE * gain) {
            break;
        }
    }
    done(&theta, current, last_fisher, iterations)
}

/// Merge sources closer than `radius` into one (strengths add; position strength-weighted).
fn merge_close(sources: &mut Vec<Source>, radius: f64) -> bool {
    let mut merged = false;
    let mut i = 0;
    while i < sources.len() {
        let mut j = i + 1;
        while j < sources.len() {
            if sources[i].distance(&sources[j]) < radius
                && (sources[i].z() - sources[j].z()).abs() < radius
            {
                let b = sources.remove(j);
                let a = &mut sources[i];
                let total = a.strength_uci + b.strength_uci;
                for (pa, pb) in a.position.iter_mut().zip(&b.position) {
                    *pa = (*pa * a.strength_uci + pb * b.strength_uci) / total;
                }
                a.strength_uci = total;
                merged = true;
            } else {
                j += 1;
            }
        }
        i += 1;
    }
    merged
}

/// The outcome of fitting and selecting.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    pub sources: Vec<Source>,
    /// NLL of the final model.
    pub nll: f64,
    /// Estimated dispersion of the final model (1 = pure Poisson).
    pub dispersion: f64,
    /// Background rate of the final model (cps): fitted, or the detector's.
    pub background_cps: f64,
    /// Its standard error when fitted, widened by the dispersion.
    pub background_sd_cps: Option<f64>,
}

/// Build a model from candidate sources (see `select`), and with `fit_background` fit the
/// background to it: a joint fit of the selected sources and the background, then, when the
/// background moved by more than its standard error, the selection once more on the new
/// background and a last joint fit. The background is held fixed while sources are selected:
/// fitted with an incomplete model, it absorbs the missing sources' counts.
pub fn fit_and_select(
    sites: &[Site],
    detector: Detector,
    init: &[Source],
    params: &RefitParams,
) -> Selection {
    let fixed = RefitParams {
        fit_background: false,
        ..params.clone()
    };
    let mut selection = select(sites, detector, init, &fixed);
    selection = add_at_residual_peaks(sites, detector, selection, &fixed);
    if !params.fit_background {
        return selection;
    }
    let per = params.geometry.param_dims();
    let mut det = detector;
    for round in 0..2 {
        let joint = fit(sites, det, &selection.sources, params);
        let moved = (joint.background_cps - det.background_cps).abs();
        let settled = moved <= joint.background_sd_cps.unwrap_or(0.0);
        det = joint.detector(det);
        selection = Selection {
            dispersion: dispersion(sites, det, &joint.sources, per),
            sources: joint.sources,
            nll: joint.nll,
            background_cps: det.background_cps,
            background_sd_cps: joint.background_sd_cps,
        };
        if settled || round == 1 {
            break;
        }
        let mut pool = selection.sources.clone();
        pool.extend_from_slice(init);
        selection = select(sites, det, &pool, &fixed);
    }
    if let Some(sd) = selection.background_sd_cps.as_mut() {
        *sd *= selection.dispersion.sqrt();
    }
    selection
}

/// Build a model from candidate sources, most important first: forward selection, then
/// backward elimination.
///
/// Each candidate (in the given order) is fitted alone on top of the current model; it joins
/// when it raises the log-likelihood by at least `min_gain` (per unit dispersion), and then
/// the whole model is refitted jointly. Candidates turned down get a second chance once all
/// others are in (the dispersion is lower then). Last, any source whose removal costs less
/// than `min_gain` after a refit is removed. A joint fit of every candidate at once costs
/// O(candidates^2) per site and iteration; this keeps every fit small.
fn select(sites: &[Site], detector: Detector, init: &[Source], params: &RefitParams) -> Selection {
    let (model, value) = forward(sites, detector, init, params);
    let (sources, nll) = backward(sites, detector, model, value, params);
    Selection {
        dispersion: dispersion(sites, detector, &sources, params.geometry.param_dims()),
        sources,
        nll,
        background_cps: detector.background_cps,
        background_sd_cps: None,
    }
}

/// A site whose counts the model under-predicts by this many standard deviations (Poisson,
/// widened by the dispersion) calls for a source near it. Under a correct model the largest
/// of 400 sites is about 3 (at 2, the true model of the unit test has peaks).
const RESIDUAL_PEAK_Z: f64 = 5.0;

/// Sources added at residual peaks per selection at most.
const MAX_RESIDUAL_PEAKS: usize = 4;

/// Offer the selection a source where the readings call for one that no candidate offered,
/// and keep it when the model with it is better by `min_gain` (per unit dispersion).
///
/// Why: a weak source beside a strong one can leave no mode of its own among the particles
/// (each is a single-source hypothesis, and near the pair they settle on the stronger),
/// so the candidates hold one source for two. Its fit sits between them with their summed
/// strength and a low `c_k`, and both went unreported (issue 14's survey, seed 5, at 1e4-3e5
/// particles: 6 of 8 found, where 1e3 particles happened to give both modes).
fn add_at_residual_peaks(
    sites: &[Site],
    detector: Detector,
    mut selection: Selection,
    params: &RefitParams,
) -> Selection {
    for _ in 0..MAX_RESIDUAL_PEAKS {
        let Some(peak) = residual_peak(sites, detector, &selection, params) else {
            break;
        };
        let mut pool = selection.sources.clone();
        pool.push(peak);
        let trial = select(sites, detector, &pool, params);
        let gain = (selection.nll - trial.nll) / trial.dispersion;
        if gain < params.min_gain {
            break;
        }
        selection = trial;
    }
    selection
}

/// A point source under the site that the selection most under-predicts, strong enough to
/// make up the difference there, when that site is a `RESIDUAL_PEAK_Z` peak.
fn residual_peak(
    sites: &[Site],
    detector: Detector,
    selection: &Selection,
    params: &RefitParams,
) -> Option<Source> {
    // The variance at least one count: where next to nothing is expected (no background),
    // a single count is no peak.
    let (site, expected, z) = sites
        .iter()
        .map(|s| {
            let expected = s.expected(detector, &selection.sources);
            let z = (s.counts - expected) / (expected.max(1.0) * selection.dispersion).sqrt();
            (s, expected, z)
        })
        .max_by(|a, b| a.2.total_cmp(&b.2))?;
    if z.is_nan() || z < RESIDUAL_PEAK_Z || site.dwell_s <= 0.0 {
        return None;
    }
    // On the ground below the site, or in a volume 1 m below it: a source at the detector
    // itself would fit any strength.
    let dims = params.geometry.position_dims();
    let mut position: Vec<f64> = site.position[..dims].to_vec();
    if dims == 3 {
        position[2] -= 1.0;
    }
    for (d, v) in position.iter_mut().enumerate() {
        *v = v.max(params.bounds.min[d]).min(params.bounds.max[d]);
    }
    let [px, py, pz] = site.position;
    let sz = position.get(2).copied().unwrap_or(0.0);
    let r2 = physics::distance_sq(px, py, pz, position[0], position[1], sz);
    let excess_cps = (site.counts - expected) / site.dwell_s;
    let strength = physics::strength_for_rate(site.efficiency, excess_cps, r2);
    Some(Source {
        position,
        // Off the fit's floor, where a parameter on its bound would be held (`project`);
        // not `clamp`: the cap may lie under the floor, and then it wins.
        strength_uci: strength
            .max(MIN_FIT_STRENGTH * 10.0)
            .min(strength_cap(params.bounds.strength_max)),
        extent: None,
        dipole: None,
    })
}

/// Forward selection (the background held at the detector's): each candidate in turn joins
/// the model when it raises the log-likelihood by `min_gain` (per unit dispersion), fitted
/// alone on top of the model or, when it shares readings with a model source, jointly with
/// it. Returns the model and its NLL.
fn forward(
    sites: &[Site],
    detector: Detector,
    init: &[Source],
    params: &RefitParams,
) -> (Vec<Source>, f64) {
    let per = params.geometry.param_dims();
    let mut model: Vec<Source> = Vec::new();
    // Where each model source started (its candidate): joint fits restart from there, since
    // a source fitted alone may have slid between two real ones and absorbed both.
    let mut origins: Vec<Source> = Vec::new();
    let mut value = nll(sites, detector, &model);
    let mut queue: Vec<Source> = init.to_vec();
    for round in 0..2 {
        let mut turned_down = Vec::new();
        for candidate in queue {
            if model
                .iter()
                .any(|s| s.distance(&candidate) < params.merge_radius_m)
            {
                continue;
            }
            let base = baseline(sites, detector, &model);
            let alone = fit_with(
                sites,
                detector,
                Some(&base),
                std::slice::from_ref(&candidate),
                params,
                None,
            );
            let mut trial = model.clone();
            trial.extend(alone.sources);
            let mut gain = (value - alone.nll) / dispersion(sites, detector, &trial, per);
            let near = model
                .iter()
                .any(|s| s.distance(&candidate) < params.interaction_radius_m);
            if gain < params.min_gain && near {
                let mut joint_init: Vec<Source> = model
                    .iter()
                    .zip(&origins)
                    .map(|(s, o)| {
                        if s.distance(&candidate) < params.interaction_radius_m {
                            o.clone()
                        } else {
                            s.clone()
                        }
                    })
                    .collect();
                joint_init.push(candidate.clone());
                let joint = fit(sites, detector, &joint_init, params);
                let joint_gain =
                    (value - joint.nll) / dispersion(sites, detector, &joint.sources, per);
                if joint_gain > gain {
                    (gain, trial) = (joint_gain, joint.sources);
                }
            }
            if gain >= params.min_gain {
                origins.push(candidate);
                let mut refit = fit(sites, detector, &trial, params);
                if merge_close(&mut refit.sources, params.merge_radius_m) {
                    refit = fit(sites, detector, &refit.sources, params);
                    origins = refit.sources.clone();
                }
                (model, value) = (refit.sources, refit.nll);
            } else if round == 0 {
                turned_down.push(candidate);
            }
        }
        queue = turned_down;
    }
    (model, value)
}

/// Sites times model sources from which backward elimination fits its models without each
/// source in parallel: the 40 m survey (400 sites, 8 sources) does, 1.03-1.05x on its
/// replay at 1e5 particles (medians of three rounds of 15-25 interleaved runs; these fits
/// were half of the refit there before they stopped early, `PLAINLY_ABOVE`, and its filter
/// leaves the second core idle); a Table-I
/// scene (100 sites, 4 sources) does not, whose fits are shorter than a worker takes to
/// wake on this VM.
const PARALLEL_BACKWARD_FROM: usize = 2_000;

/// Backward elimination: while removing some source (and refitting the rest) costs less than
/// `min_gain` (per unit dispersion), remove the cheapest. Returns the model and its NLL.
fn backward(
    sites: &[Site],
    detector: Detector,
    model: Vec<Source>,
    value: f64,
    params: &RefitParams,
) -> (Vec<Source>, f64) {
    let search = backward_forking_from(
        sites,
        detector,
        model,
        value,
        params,
        PARALLEL_BACKWARD_FROM,
    );
    (search.model, search.nll)
}

/// What backward elimination ends with, and the work it took.
#[derive(Debug, Clone, PartialEq)]
struct Backward {
    model: Vec<Source>,
    nll: f64,
    /// Levenberg-Marquardt steps of all its fits: what stopping the fits that plainly keep
    /// their source saves (`PLAINLY_ABOVE`), which changes no model, only this.
    steps: usize,
}

/// `backward`, its fits in parallel when sites times sources reach `parallel_from`.
fn backward_forking_from(
    sites: &[Site],
    detector: Detector,
    mut model: Vec<Source>,
    mut value: f64,
    params: &RefitParams,
    parallel_from: usize,
) -> Backward {
    let per = params.geometry.param_dims();
    let mut steps = 0;
    loop {
        let before = model.len();
        model.retain(|s| s.strength_uci > MIN_FIT_STRENGTH * 10.0);
        if model.is_empty() {
            let nll = nll(sites, detector, &[]);
            return Backward { model, nll, steps };
        }
        if model.len() != before {
            let kept = fit(sites, detector, &model, params);
            steps += kept.iterations;
            (model, value) = (kept.sources, kept.nll);
        }
        let phi = dispersion(sites, detector, &model, per);
        // A source stays when its removal costs `min_gain` or more: a fit without it that
        // plainly ends above that cost stops there. Such a fit is neither the cheapest
        // removal, when one costs less, nor used, when none does: the model is the same as
        // with every fit converged.
        let keeps_at = value + params.min_gain * phi;
        let without = |j: usize| {
            let mut without = model.clone();
            without.remove(j);
            let refit = fit_with(sites, detector, None, &without, params, Some(keeps_at));
            ((refit.nll - value) / phi, refit)
        };
        // The fits without each source are independent: on both cores when they are large
        // enough to pay for a fork, in order either way (the same result, the first of equal
        // minima).
        let fits: Vec<(f64, Fit)> = if sites.len() * model.len() >= parallel_from {
            (0..model.len()).into_par_iter().map(without).collect()
        } else {
            (0..model.len()).map(without).collect()
        };
        steps += fits.iter().map(|(_, f)| f.iterations).sum::<usize>();
        let weakest = fits.into_iter().min_by(|a, b| a.0.total_cmp(&b.0));
        match weakest {
            Some((gain, refit)) if gain < params.min_gain => {
                (model, value) = (refit.sources, refit.nll)
            }
            _ => {
                return Backward {
                    model,
                    nll: value,
                    steps,
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DET: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    fn noisy_sites(truth: &[Source], passes: usize, seed: u64) -> Vec<Site> {
        crate::estimate::sites::grid_survey(truth, DET, passes, Some(seed))
    }

    fn params() -> RefitParams {
        test_params()
    }

    #[test]
    fn joint_fit_undoes_the_strength_inflation_of_two_close_sources() {
        let truth = [
            Source::ground(8.0, 10.0, 54.0),
            Source::ground(11.4, 10.0, 40.0),
        ];
        let sites = noisy_sites(&truth, 3, 1);
        // Start as the particle filter would: each candidate explains both, strengths inflated.
        let init = [
            Source::ground(8.5, 10.4, 74.0),
            Source::ground(11.0, 9.6, 70.0),
        ];
        let fitted = fit(&sites, DET, &init, &params()).sources;
        for (f, t) in fitted.iter().zip(&truth) {
            assert!(f.distance(t) < 0.15, "{f:?} vs {t:?}");
            assert!(
                (f.strength_uci / t.strength_uci - 1.0).abs() < 0.05,
                "{f:?} vs {t:?}"
            );
        }
    }

    #[test]
    fn the_nll_takes_every_site_with_its_own_baseline() {
        let truth = [
            Source::ground(6.0, 12.0, 40.0),
            Source::ground(14.0, 5.0, 70.0),
        ];
        let sites = noisy_sites(&truth, 2, 9);
        assert!(sites.len() > 64, "more than one block of sites");
        // One source in the baseline, the other fitted on top: the whole model either way.
        let base = baseline(&sites, DET, &truth[..1]);
        let got = nll_with(&sites, DET, Some(&base), &truth[1..]);
        let want: f64 = sites
            .iter()
            .map(|s| {
                let i = s.expected(DET, &truth).max(MIN_EXPECTED);
                i - s.counts * i.ln()
            })
            .sum();
        assert!((got - want).abs() <= 1e-9 * want.abs(), "{got} vs {want}");
    }

    #[test]
    fn a_ghost_pushed_against_its_bounds_is_held_and_the_fit_converges() {
        // One real source; the ghost beside it explains nothing, so the fit drives its
        // strength to the floor and its position into a corner of the area.
        let truth = [Source::ground(10.0, 10.0, 50.0)];
        let sites = noisy_sites(&truth, 3, 4);
        let init = [
            Source::ground(10.3, 9.8, 45.0),
            Source::ground(3.0, 16.0, 0.5),
        ];
        let fitted = fit(&sites, DET, &init, &params());
        assert!(fitted.sources[0].distance(&truth[0]) < 0.1, "{fitted:?}");
        assert!(fitted.sources[1].strength_uci < 0.01, "{fitted:?}");
        // Projected steps along the held parameters took 45 (measured): 4 with them held.
        assert!(fitted.iterations < 15, "{} iterations", fitted.iterations);
    }

    #[test]
    fn a_parameter_is_held_only_on_its_bound_and_pushed_out() {
        let p = params();
        // x at its lower bound, y inside, the strength at its floor.
        let theta = [p.bounds.min[0], 5.0, MIN_FIT_STRENGTH];
        let mut fisher = DMatrix::from_element(3, 3, 2.0);
        // The gradient pushes x out (a step goes against it), y either way, the strength in.
        let mut grad = DVector::from_vec(vec![1.0, 1.0, -1.0]);
        hold_pushed_out(&theta, 3, &p, &mut fisher, &mut grad);
        assert_eq!(grad.as_slice(), &[0.0, 1.0, -1.0]);
        assert_eq!(
            fisher.row(0).iter().copied().collect::<Vec<_>>(),
            vec![1.0, 0.0, 0.0]
        );
        assert_eq!(
            fisher.column(0).iter().copied().collect::<Vec<_>>(),
            vec![1.0, 0.0, 0.0]
        );
        assert_eq!(fisher[(1, 2)], 2.0);
    }

    #[test]
    fn selection_removes_ghosts_and_merges_duplicates() {
        let truth = [
            Source::ground(4.0, 4.0, 30.0),
            Source::ground(15.0, 12.0, 60.0),
        ];
        let sites = noisy_sites(&truth, 2, 2);
        let init = [
            Source::ground(4.2, 3.9, 20.0),
            Source::ground(4.1, 4.3, 15.0), // duplicate of the first
            Source::ground(15.3, 12.2, 60.0),
            Source::ground(18.0, 2.0, 4.0), // background ghost at the edge
            Source::ground(10.0, 17.0, 3.0), // another ghost
        ];
        let sel = fit_and_select(&sites, DET, &init, &params());
        assert_eq!(sel.sources.len(), 2, "{:?}", sel.sources);
        assert!(sel.dispersion < 2.0);
        assert_each_found(&sel.sources, &truth, "");
    }

    #[test]
    fn forward_selection_admits_only_candidates_that_gain_min_gain() {
        let truth = [Source::ground(6.0, 6.0, 40.0)];
        let sites = noisy_sites(&truth, 2, 6);
        let ghost = Source::ground(15.0, 15.0, 0.3);
        let (model, _) = forward(&sites, DET, &[truth[0].clone(), ghost.clone()], &params());
        assert_eq!(model.len(), 1, "{model:?}");
        assert!(model[0].distance(&truth[0]) < 0.2);
        // With min_gain at 0 the same ghost joins: the threshold is what kept it out.
        let lax = RefitParams {
            min_gain: 0.0,
            ..params()
        };
        let (model, _) = forward(&sites, DET, &[truth[0].clone(), ghost], &lax);
        assert_eq!(model.len(), 2, "{model:?}");
    }

    #[test]
    fn backward_elimination_removes_what_costs_less_than_min_gain() {
        let truth = [Source::ground(6.0, 6.0, 40.0)];
        let sites = noisy_sites(&truth, 2, 6);
        let model = vec![truth[0].clone(), Source::ground(15.0, 15.0, 0.3)];
        let start = nll(&sites, DET, &model);
        let (kept, _) = backward(&sites, DET, model, start, &params());
        assert_eq!(kept.len(), 1, "{kept:?}");
    }

    #[test]
    fn a_fit_asked_only_whether_it_ends_above_a_level_stops_once_plainly_above_it() {
        // Two real sources, fitted without the second: the NLL ends far above the model's.
        let truth = [
            Source::ground(5.0, 5.0, 50.0),
            Source::ground(14.0, 13.0, 30.0),
        ];
        let sites = noisy_sites(&truth, 2, 8);
        let without = [Source::ground(5.4, 4.7, 60.0)];
        let converged = fit_with(&sites, DET, None, &without, &params(), None);
        let level = nll(&sites, DET, &truth) + 12.0;
        assert!(converged.nll - level > 1_000.0, "{} {level}", converged.nll);
        let stopped = fit_with(&sites, DET, None, &without, &params(), Some(level));
        assert!(
            stopped.iterations < converged.iterations,
            "{} against {} steps",
            stopped.iterations,
            converged.iterations
        );
        assert!(stopped.nll >= converged.nll && stopped.nll > level);
        // Where the fit ends below the level asked about, it is not stopped: it converges.
        let below = fit_with(
            &sites,
            DET,
            None,
            &without,
            &params(),
            Some(converged.nll + 1.0),
        );
        assert_eq!(below, converged);
    }

    #[test]
    fn backward_elimination_keeps_the_model_it_would_with_every_fit_converged_in_fewer_steps() {
        let truth = [
            Source::ground(5.0, 5.0, 50.0),
            Source::ground(14.0, 13.0, 30.0),
            Source::ground(4.0, 15.0, 20.0),
        ];
        let sites = noisy_sites(&truth, 2, 11);
        // A ghost, and the first source split in two: removing a piece costs little, once
        // the other has moved over to take its counts (a fit of several steps).
        let model = vec![
            Source::ground(4.8, 5.1, 35.0),
            Source::ground(17.0, 3.0, 0.4),
            truth[1].clone(),
            Source::ground(5.5, 4.7, 15.0),
            truth[2].clone(),
        ];
        let start = nll(&sites, DET, &model);
        // Backward elimination with every fit run to convergence, and its steps.
        let (mut want, mut value, mut converged_steps) = (model.clone(), start, 0);
        loop {
            want.retain(|s| s.strength_uci > MIN_FIT_STRENGTH * 10.0);
            let phi = dispersion(&sites, DET, &want, 3);
            let cheapest = (0..want.len())
                .map(|j| {
                    let mut rest = want.clone();
                    rest.remove(j);
                    let refit = fit(&sites, DET, &rest, &params());
                    converged_steps += refit.iterations;
                    ((refit.nll - value) / phi, refit)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            match cheapest {
                Some((cost, refit)) if cost < params().min_gain => {
                    (want, value) = (refit.sources, refit.nll)
                }
                _ => break,
            }
        }
        assert_eq!(want.len(), 3, "the ghost dropped: {want:?}");
        let search = backward_forking_from(&sites, DET, model, start, &params(), usize::MAX);
        assert_eq!((search.model, search.nll), (want, value));
        // The fits without a source it keeps stop once they plainly end above the cost
        // that keeps it (`PLAINLY_ABOVE`): the same model in fewer steps.
        assert!(
            search.steps < converged_steps,
            "{} steps against {converged_steps} with every fit converged",
            search.steps
        );
    }

    #[test]
    fn backward_elimination_forked_drops_the_same_sources_as_in_order_on_any_threads() {
        let truth = [
            Source::ground(5.0, 5.0, 50.0),
            Source::ground(14.0, 13.0, 30.0),
        ];
        let sites = noisy_sites(&truth, 2, 8);
        let model = vec![
            truth[0].clone(),
            Source::ground(17.0, 3.0, 0.4),
            truth[1].clone(),
            Source::ground(3.0, 16.0, 0.3),
        ];
        let start = nll(&sites, DET, &model);
        let run =
            |from: usize| backward_forking_from(&sites, DET, model.clone(), start, &params(), from);
        let in_order = run(usize::MAX);
        let kept = &in_order.model;
        assert_eq!(kept.len(), 2, "the ghosts dropped: {kept:?}");
        assert_each_found(kept, &truth, "");
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            let forked = pool.install(|| run(0));
            assert_eq!(forked, in_order, "{threads} threads");
        }
    }

    /// Every true source has one found within 0.3 m of it.
    fn assert_each_found(found: &[Source], truth: &[Source], context: &str) {
        for t in truth {
            assert!(
                found.iter().any(|s| s.distance(t) < 0.3),
                "{context}: {t:?} missing in {found:?}"
            );
        }
    }

    /// A 30 uCi source 3.2 m from an 87 uCi one (issue 14's survey, seed 5), and the one
    /// candidate the particles gave for both: between them, with their summed strength.
    fn pair_behind_one_candidate() -> ([Source; 2], Source) {
        let truth = [
            Source::ground(10.4, 8.2, 87.0),
            Source::ground(8.8, 10.9, 30.0),
        ];
        (truth, Source::ground(10.2, 8.6, 118.0))
    }

    #[test]
    fn a_weak_source_that_no_candidate_offered_is_found_where_the_counts_call_for_it() {
        let (truth, merged) = pair_behind_one_candidate();
        for seed in 1..=5 {
            let sites = noisy_sites(&truth, 5, seed);
            let sel = fit_and_select(&sites, DET, std::slice::from_ref(&merged), &params());
            assert_eq!(sel.sources.len(), 2, "seed {seed}: {:?}", sel.sources);
            assert_each_found(&sel.sources, &truth, &format!("seed {seed}"));
        }
    }

    #[test]
    fn a_strength_cap_under_the_fits_floor_caps_every_strength_without_a_panic() {
        // `filter.strength_max_uci` = 5e-5 passes the mission's checks; its cap (5e-4) is
        // under `MIN_FIT_STRENGTH`, an empty box for `clamp`, which panicked on it.
        let (truth, merged) = pair_behind_one_candidate();
        let sites = noisy_sites(&truth, 5, 1);
        let mut p = params();
        p.bounds.strength_max = 5e-5;
        let cap = strength_cap(p.bounds.strength_max);
        let sel = fit_and_select(&sites, DET, std::slice::from_ref(&merged), &p);
        let with = Selection {
            sources: vec![],
            ..sel.clone()
        };
        let peak = residual_peak(&sites, DET, &with, &p).expect("the pair's counts are a peak");
        for s in sel.sources.iter().chain([&peak]) {
            assert!(s.strength_uci <= cap, "{s:?} over the cap {cap}");
        }
    }

    #[test]
    fn a_residual_peak_is_called_only_where_the_model_leaves_counts_out() {
        let (truth, _) = pair_behind_one_candidate();
        for seed in 1..=10 {
            let sites = noisy_sites(&truth, 5, seed);
            let with = |sources: &[Source]| Selection {
                dispersion: dispersion(&sites, DET, sources, 3),
                sources: sources.to_vec(),
                nll: nll(&sites, DET, sources),
                background_cps: DET.background_cps,
                background_sd_cps: None,
            };
            assert_eq!(
                residual_peak(&sites, DET, &with(&truth), &params()),
                None,
                "seed {seed}: the true model"
            );
            let peak = residual_peak(&sites, DET, &with(&truth[..1]), &params());
            let peak = peak.unwrap_or_else(|| panic!("seed {seed}: no peak without the weak one"));
            assert!(peak.distance(&truth[1]) < 1.5, "seed {seed}: {peak:?}");
            assert!(
                (10.0..=100.0).contains(&peak.strength_uci),
                "seed {seed}: {peak:?}"
            );
        }
    }

    #[test]
    fn a_real_weak_source_is_kept() {
        let truth = [
            Source::ground(5.0, 5.0, 80.0),
            Source::ground(14.0, 14.0, 5.0),
        ];
        let sites = noisy_sites(&truth, 1, 3);
        let sel = fit_and_select(&sites, DET, &truth, &params());
        assert_eq!(sel.sources.len(), 2, "{:?}", sel.sources);
    }

    #[test]
    fn the_fit_never_makes_the_likelihood_worse() {
        let truth = [Source::ground(7.0, 7.0, 50.0)];
        let sites = noisy_sites(&truth, 1, 4);
        let init = [Source::ground(12.0, 3.0, 5.0)];
        let start = nll(&sites, DET, &init);
        let end = fit(&sites, DET, &init, &params()).nll;
        assert!(end <= start);
    }

    #[test]
    fn the_background_is_fitted_with_the_sources() {
        let truth = [Source::ground(7.0, 7.0, 50.0)];
        let real = Detector {
            background_cps: 6.0,
            ..DET
        };
        let sites = crate::estimate::sites::grid_survey(&truth, real, 4, Some(5));
        let with_background = RefitParams {
            fit_background: true,
            ..params()
        };
        // The mission says 2 cps; the readings say 6.
        let sel = fit_and_select(&sites, DET, &truth, &with_background);
        assert!(
            (sel.background_cps - 6.0).abs() < 0.5,
            "{}",
            sel.background_cps
        );
        let sd = sel.background_sd_cps.unwrap();
        assert!(sd > 0.0 && sd < 0.5, "{sd}");
        assert_eq!(sel.sources.len(), 1, "{:?}", sel.sources);
        assert!((sel.sources[0].strength_uci / 50.0 - 1.0).abs() < 0.05);
        // Held at 2 cps, the fit is worse.
        let fixed = fit_and_select(&sites, DET, &truth, &params());
        assert_eq!(fixed.background_cps, 2.0);
        assert!(fixed.nll > sel.nll);
    }
}
