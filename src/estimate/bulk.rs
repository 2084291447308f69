//! Bulk sources: whether evidence that the point refit split into several points along a
//! row is better explained by one uniform line source (the paper's Fig. 7, a wall).
//!
//! Each pair of selected point sources within `LINK_RADII` interaction radii seeds a line
//! through both, extended half a merge radius past each; the points within a merge radius
//! of that segment are the ones it would replace. The line (its two ends and its total
//! strength) is fitted by Poisson maximum likelihood on top of the other sources, which are
//! then refitted on top of it. It replaces its points when the model gets better by more
//! than the parameters it saves cost: `PENALTY_PER_PARAMETER` NLL units each, a point
//! costing 3 (x, y, strength) and a 2-D line 5.
//!
//! The paper's own bulk model, the multipole form of eq. 13 (a monopole and a dipole
//! moment: 5 parameters in 2-D), is tried on each remaining point the same way
//! (`upgrade_to_dipoles`).

use nalgebra::{DMatrix, DVector};

use super::refit::{RefitParams, damped_step, fit_on_baseline, nll};
use super::sites::Site;
use crate::model::poisson::MIN_EXPECTED;
use crate::model::{Detector, Source};

/// How far apart (in interaction radii) two points may be to seed a line.
const LINK_RADII: f64 = 1.0;

/// A line must beat the points it replaces by this many NLL units per parameter it adds
/// (negative when it saves parameters: a line of 5 replacing 3 points of 3 each saves 4).
/// One third of `min_gain` per parameter, the same price the point selection pays.
fn penalty_per_parameter(params: &RefitParams) -> f64 {
    params.min_gain / 3.0
}

/// Parameters of a line: both ends (position dims each) and the total strength.
fn line_params(line: &Source) -> Vec<f64> {
    let (a, b) = line
        .ends()
        .unwrap_or((line.position.clone(), line.position.clone()));
    let mut theta = a;
    theta.extend(b);
    theta.push(line.strength_uci);
    theta
}

fn line_from(theta: &[f64], dims: usize) -> Source {
    Source::line(
        &theta[..dims],
        &theta[dims..2 * dims],
        theta[2 * dims].max(1e-6),
    )
}

/// Expected counts at each site from background, `fixed` and `line`.
fn expected(sites: &[Site], base: &[f64], line: &Source) -> Vec<f64> {
    sites
        .iter()
        .zip(base)
        .map(|(s, b)| b + s.dwell_s * line.rate_at(s.efficiency, s.position))
        .collect()
}

fn nll_of(sites: &[Site], expected: &[f64]) -> f64 {
    sites
        .iter()
        .zip(expected)
        .map(|(s, &i)| {
            let i = i.max(MIN_EXPECTED);
            i - s.counts * i.ln()
        })
        .sum()
}

/// Fit a line's ends and strength on top of `base` (expected counts per site from everything
/// else).
fn fit_line(sites: &[Site], base: &[f64], init: &Source) -> (Source, f64) {
    let dims = init.position.len();
    let p = 2 * dims + 1;
    fit_shape(sites, base, line_params(init), p - 1, &|t| {
        line_from(t, dims)
    })
}

/// Poisson maximum likelihood for one source of any shape, given as a parameter vector and
/// how to read a source from it (`strength_at` indexes the strength, kept positive), on top of
/// `base`: Levenberg-Marquardt with Fisher scoring on a numerical Jacobian. Returns the
/// fitted source and the NLL of the whole model.
pub(crate) fn fit_shape(
    sites: &[Site],
    base: &[f64],
    mut theta: Vec<f64>,
    strength_at: usize,
    source: &dyn Fn(&[f64]) -> Source,
) -> (Source, f64) {
    let p = theta.len();
    let mut current = nll_of(sites, &expected(sites, base, &source(&theta)));
    let mut lambda = 1e-3;
    for _ in 0..80 {
        let now = expected(sites, base, &source(&theta));
        let mut jac = DMatrix::<f64>::zeros(sites.len(), p);
        for k in 0..p {
            let step = if k == strength_at {
                1e-4 * theta[k].abs().max(1e-3)
            } else {
                1e-4
            };
            let mut t = theta.clone();
            t[k] += step;
            let moved = expected(sites, base, &source(&t));
            for i in 0..sites.len() {
                jac[(i, k)] = (moved[i] - now[i]) / step;
            }
        }
        let mut grad = DVector::<f64>::zeros(p);
        let mut fisher = DMatrix::<f64>::zeros(p, p);
        for (i, s) in sites.iter().enumerate() {
            let e = now[i].max(MIN_EXPECTED);
            let residual = 1.0 - s.counts / e;
            for a in 0..p {
                grad[a] += residual * jac[(i, a)];
                for b in 0..p {
                    fisher[(a, b)] += jac[(i, a)] * jac[(i, b)] / e;
                }
            }
        }
        let step = damped_step(&theta, &fisher, &grad, current, &mut lambda, &mut |trial| {
            trial[strength_at] = trial[strength_at].max(1e-6);
            nll_of(sites, &expected(sites, base, &source(trial)))
        });
        let Some((trial, value)) = step else { break };
        let improved = current - value > 1e-9 * current.abs().max(1.0);
        theta = trial;
        current = value;
        if !improved {
            break;
        }
    }
    (source(&theta), current)
}

/// Try the paper's multipole form (eq. 13) on each point source: position, monopole and a
/// dipole moment fitted on top of the other sources. A point becomes a dipole when the NLL
/// falls by more than the `dims` parameters the moment adds cost. Returns the model and NLL.
pub fn upgrade_to_dipoles(
    sites: &[Site],
    detector: Detector,
    mut model: Vec<Source>,
    params: &RefitParams,
) -> (Vec<Source>, f64) {
    let mut value = nll(sites, detector, &model);
    let per_param = penalty_per_parameter(params);
    for i in 0..model.len() {
        if !model[i].is_point() {
            continue;
        }
        let dims = model[i].position.len();
        let others: Vec<Source> = (0..model.len())
            .filter(|&k| k != i)
            .map(|k| model[k].clone())
            .collect();
        let base: Vec<f64> = sites
            .iter()
            .map(|s| s.expected(detector, &others))
            .collect();
        let mut theta = model[i].position.clone();
        theta.push(model[i].strength_uci);
        theta.extend(std::iter::repeat_n(0.0, dims));
        let read = |t: &[f64]| Source {
            position: t[..dims].to_vec(),
            strength_uci: t[dims].max(1e-6),
            extent: None,
            dipole: Some(t[dims + 1..].to_vec()),
        };
        let (dipole, trial) = fit_shape(sites, &base, theta, dims, &read);
        if value - trial > per_param * dims as f64 {
            model[i] = dipole;
            value = trial;
        }
    }
    (model, value)
}

/// A source as points: a point as itself, a line as points at most `spacing` apart along it
/// sharing its strength.
pub fn as_points(s: &Source, spacing: f64) -> Vec<Source> {
    let Some((a, b)) = s.ends() else {
        // A dipole re-enters as its monopole.
        return vec![Source {
            dipole: None,
            ..s.clone()
        }];
    };
    let len = a
        .iter()
        .zip(&b)
        .map(|(p, q)| (p - q).powi(2))
        .sum::<f64>()
        .sqrt();
    let n = ((len / spacing.max(1e-3)).ceil() as usize).clamp(1, 64) + 1;
    (0..n)
        .map(|k| {
            let t = k as f64 / (n - 1) as f64;
            Source {
                position: a.iter().zip(&b).map(|(p, q)| p + t * (q - p)).collect(),
                strength_uci: s.strength_uci / n as f64,
                extent: None,
                dipole: None,
            }
        })
        .collect()
}

/// Distance from point `q` to the segment of `line`.
fn distance_to_segment(line: &Source, q: &Source) -> f64 {
    let Some((a, b)) = line.ends() else {
        return line.distance(q);
    };
    let ab: Vec<f64> = a.iter().zip(&b).map(|(x, y)| y - x).collect();
    let aq: Vec<f64> = a.iter().zip(&q.position).map(|(x, y)| y - x).collect();
    let len2: f64 = ab.iter().map(|v| v * v).sum();
    let t = if len2 > 0.0 {
        (ab.iter().zip(&aq).map(|(u, v)| u * v).sum::<f64>() / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ab.iter()
        .zip(&aq)
        .map(|(u, v)| (v - t * u).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Replace rows of point sources in `model` by line sources while that pays (see the module
/// doc). A line already made may grow by a point beyond either end the same way. Returns
/// the new model and its NLL.
pub fn merge_into_lines(
    sites: &[Site],
    detector: Detector,
    mut model: Vec<Source>,
    params: &RefitParams,
) -> (Vec<Source>, f64) {
    let mut value = nll(sites, detector, &model);
    let per_param = penalty_per_parameter(params);
    let link = LINK_RADII * params.interaction_radius_m;
    loop {
        // Seeds: (start, end, sources it replaces besides the points along it).
        let mut seeds: Vec<(Vec<f64>, Vec<f64>, Vec<usize>)> = Vec::new();
        let points: Vec<usize> = (0..model.len())
            .filter(|&i| model[i].extent.is_none())
            .collect();
        for (x, &i) in points.iter().enumerate() {
            for &j in &points[x + 1..] {
                if model[i].distance(&model[j]) <= link {
                    seeds.push((model[i].position.clone(), model[j].position.clone(), vec![]));
                }
            }
        }
        for (l, line) in model.iter().enumerate() {
            let Some((a, b)) = line.ends() else { continue };
            for &j in &points {
                let p = &model[j].position;
                let dist = |e: &Vec<f64>| {
                    e.iter()
                        .zip(p)
                        .map(|(u, v)| (u - v).powi(2))
                        .sum::<f64>()
                        .sqrt()
                };
                // Grow from the far end through the point.
                let far = if dist(&a) < dist(&b) { &b } else { &a };
                if dist(&a).min(dist(&b)) <= link {
                    seeds.push((far.clone(), p.clone(), vec![l]));
                }
            }
        }
        let mut best: Option<(f64, Vec<Source>, f64)> = None;
        for (start, end, also) in seeds {
            let dir: Vec<f64> = start.iter().zip(&end).map(|(a, b)| b - a).collect();
            let len = dir.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
            let pad = 0.5 * params.merge_radius_m / len;
            let a: Vec<f64> = start.iter().zip(&dir).map(|(p, d)| p - pad * d).collect();
            let b: Vec<f64> = end.iter().zip(&dir).map(|(p, d)| p + pad * d).collect();
            let seed = Source::line(&a, &b, 0.0);
            let mut replaced: Vec<usize> = points
                .iter()
                .copied()
                .filter(|&k| distance_to_segment(&seed, &model[k]) < params.merge_radius_m)
                .collect();
            replaced.extend(also);
            let total: f64 = replaced.iter().map(|&k| model[k].strength_uci).sum();
            let rest: Vec<Source> = (0..model.len())
                .filter(|k| !replaced.contains(k))
                .map(|k| model[k].clone())
                .collect();
            let base: Vec<f64> = sites.iter().map(|s| s.expected(detector, &rest)).collect();
            let (line, _) = fit_line(sites, &base, &Source::line(&a, &b, total));
            // The other sources refitted on top of the line.
            let (rest_points, rest_lines): (Vec<Source>, Vec<Source>) =
                rest.into_iter().partition(|s| s.is_point());
            let mut fixed = rest_lines;
            fixed.push(line);
            let (refit_rest, trial_value) =
                fit_on_baseline(sites, detector, &fixed, &rest_points, params);
            let dims = seed.position.len();
            let cost = |s: &Source| {
                if s.extent.is_some() {
                    2 * dims + 1
                } else {
                    dims + 1
                }
            };
            let saved = replaced.iter().map(|&k| cost(&model[k])).sum::<usize>() as f64
                - (2 * dims + 1) as f64;
            let gain = value - trial_value + per_param * saved;
            if gain > 0.0 && best.as_ref().is_none_or(|b| gain > b.0) {
                let mut next = refit_rest;
                next.extend(fixed);
                best = Some((gain, next, trial_value));
            }
        }
        match best {
            Some((_, next, next_value)) => (model, value) = (next, next_value),
            None => return (model, value),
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

    fn params() -> RefitParams {
        let mut p = crate::estimate::refit::test_params();
        p.bounds.strength_max = 500.0;
        p.max_iter = 60;
        p.merge_radius_m = 1.0;
        p
    }

    #[test]
    fn three_points_along_a_wall_become_one_line_with_its_ends() {
        let wall = Source::line(&[4.0, 12.0], &[10.0, 12.0], 150.0);
        let sites =
            crate::estimate::sites::grid_survey(std::slice::from_ref(&wall), DET, 4, Some(7));
        // What the point refit makes of it: three points along the wall.
        let points = vec![
            Source::ground(4.8, 12.0, 50.0),
            Source::ground(7.9, 12.0, 90.0),
            Source::ground(10.5, 12.0, 9.0),
        ];
        let (model, _) = merge_into_lines(&sites, DET, points, &params());
        assert_eq!(model.len(), 1, "{model:?}");
        let (a, b) = model[0].ends().expect("a line");
        let (lo, hi) = if a[0] < b[0] { (a, b) } else { (b, a) };
        assert!(
            (lo[0] - 4.0).abs() < 1.0 && (hi[0] - 10.0).abs() < 1.0,
            "{lo:?} {hi:?}"
        );
        assert!(
            (model[0].strength_uci / 150.0 - 1.0).abs() < 0.25,
            "{}",
            model[0].strength_uci
        );
    }

    #[test]
    fn a_dipole_takes_the_asymmetry_of_two_close_unequal_sources_and_a_lone_point_stays_one() {
        // 60 and 15 uCi 0.8 m apart: one point explains them badly, a monopole with a dipole
        // moment pointing to the stronger one better.
        let pair = [
            Source::ground(9.6, 9.0, 60.0),
            Source::ground(10.4, 9.0, 15.0),
        ];
        let sites = crate::estimate::sites::grid_survey(&pair, DET, 4, Some(9));
        let point = vec![Source::ground(9.8, 9.0, 75.0)];
        let (model, _) = upgrade_to_dipoles(&sites, DET, point, &params());
        assert_eq!(model[0].kind(), "dipole", "{model:?}");
        // It fits the pair better than the best single point does.
        let point_fit =
            crate::estimate::refit::fit(&sites, DET, &[Source::ground(9.8, 9.0, 75.0)], &params());
        assert!(
            nll(&sites, DET, &model) < point_fit.nll - 4.0,
            "dipole {} vs point {}",
            nll(&sites, DET, &model),
            point_fit.nll
        );
        // A true point source gains nothing from a moment.
        let single = [Source::ground(6.0, 6.0, 40.0)];
        let sites = crate::estimate::sites::grid_survey(&single, DET, 4, Some(10));
        let (model, _) = upgrade_to_dipoles(&sites, DET, single.to_vec(), &params());
        assert_eq!(model[0].kind(), "point", "{model:?}");
    }

    #[test]
    fn two_real_points_are_not_joined_into_a_line() {
        let truth = [
            Source::ground(6.0, 6.0, 40.0),
            Source::ground(10.0, 6.0, 30.0),
        ];
        let sites = crate::estimate::sites::grid_survey(&truth, DET, 4, Some(8));
        let (model, _) = merge_into_lines(&sites, DET, truth.to_vec(), &params());
        assert!(model.iter().all(|s| s.extent.is_none()), "{model:?}");
        assert_eq!(model.len(), 2);
    }
}
