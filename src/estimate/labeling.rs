//! From clusters to candidate sources and labels (Alg. 1), for each method.

use serde::{Deserialize, Serialize};

use super::confidence::{ConfidenceParams, confidence, confidence_at, local_strength_at};
use super::detectability::detectable;
use super::refit::{RefitParams, fit_and_select};
use super::sites::{Site, nearest};
use crate::model::{Detector, Source};

/// Which localization method runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Rao et al.: fusion-range filter and mean shift once; every supported cluster is a
    /// source. No confidence screening, no feedback, one iteration.
    Naive,
    /// The paper as written: candidates screened by `source_thresh` and `c_k`, resolved
    /// sources fed back into the likelihood, outer loop on the checksum.
    Paper,
    /// The paper plus a joint Poisson refit of all candidates and resolved sources, with model
    /// selection, before `c_k` is taken against the full model. radloc's default.
    #[default]
    Refit,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Naive => "naive",
            Method::Paper => "paper",
            Method::Refit => "refit",
        }
    }
}

/// A cluster of particles: its mode and how many particles (and what weight) support it.
#[derive(Debug, Clone, PartialEq)]
pub struct Cluster {
    pub source: Source,
    pub support: usize,
    pub weight: f64,
}

impl Cluster {
    /// This cluster as candidate `id` with its evaluation.
    fn candidate(&self, id: usize, confidence: f64, status: Status) -> Candidate {
        Candidate {
            id,
            source: self.source.clone(),
            support: self.support,
            confidence,
            status,
            at_boundary: false,
        }
    }
}

/// What became of a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Resolved,
    Candidate,
    Rejected,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Resolved => "resolved",
            Status::Candidate => "candidate",
            Status::Rejected => "rejected",
        }
    }
}

/// A candidate source and its evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub id: usize,
    pub source: Source,
    pub support: usize,
    pub confidence: f64,
    pub status: Status,
    /// At (or beyond) the edge of the survey area: the truth may lie outside, so it is never
    /// reported as a confident interior source.
    pub at_boundary: bool,
}

/// What one labeling round produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Labeling {
    /// Every candidate with its status.
    pub candidates: Vec<Candidate>,
    /// The sources that explain counts from now on (eq. 11 feedback and the checksum): the
    /// resolved ones, and those that passed every test but sit at the area's edge.
    pub model: Vec<Source>,
    /// The background rate the labels were made with (cps): the refit's when it fits one,
    /// with its standard error.
    pub background_cps: f64,
    pub background_sd_cps: Option<f64>,
    /// Supported clusters beyond `MAX_REFIT_CANDIDATES`, left out of the refit.
    pub left_out: usize,
}

/// Most clusters the refit's forward selection considers (the best-supported): each costs
/// a fit over every site, and noisy input can make hundreds (measured: 40,000
/// uniform-random readings left a final estimate running 100-410 s).
pub const MAX_REFIT_CANDIDATES: usize = 48;

/// Thresholds and settings of the labeling stage.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelParams {
    pub method: Method,
    pub source_thresh_uci: f64,
    pub confidence_thresh: f64,
    pub min_support: usize,
    pub confidence: ConfidenceParams,
    pub refit: RefitParams,
    /// The survey area (position bounds); sources within `edge_m` of its edge, or outside it,
    /// are at the boundary.
    pub area_min: Vec<f64>,
    pub area_max: Vec<f64>,
    pub edge_m: f64,
    /// Line sources may explain rows of points (refit method, `source_models` has "line").
    pub lines: bool,
    /// Points may carry a dipole moment (`source_models` has "dipole").
    pub dipoles: bool,
}

impl LabelParams {
    /// Whether a source sits within `edge_m` of the area's edge, or beyond it.
    pub fn at_boundary(&self, s: &Source) -> bool {
        (0..self.area_min.len()).any(|d| {
            let v = s.position.get(d).copied().unwrap_or(0.0);
            v < self.area_min[d] + self.edge_m || v > self.area_max[d] - self.edge_m
        })
    }

    /// Strong enough to report: over `source_thresh`, and detected over what `others`
    /// explain at its nearest readings (see `detectability`); and not at the refit's
    /// strength cap, where the point model has failed to fit (wide-area deposition fitted as
    /// points: four 46-million-uCi "sources" beside the Fukushima coast road). Such a
    /// candidate stays a candidate, and the warnings say why.
    fn reportable(&self, s: &Source, others: &[Source], sites: &[Site], det: Detector) -> bool {
        s.strength_uci >= self.source_thresh_uci
            && !super::refit::at_strength_cap(s.strength_uci, self.refit.bounds.strength_max)
            && detectable(s, others, sites, det, self.confidence.k)
    }
}

/// Label clusters. `resolved` are the sources resolved before this round.
pub fn label(
    clusters: &[Cluster],
    resolved: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> Labeling {
    let (candidates, model, (background_cps, background_sd_cps), left_out) = match params.method {
        Method::Naive => label_naive(clusters, sites, detector, params),
        Method::Paper => label_paper(clusters, resolved, sites, detector, params),
        Method::Refit => label_refit(clusters, resolved, sites, detector, params),
    };
    Labeling {
        candidates,
        model,
        background_cps,
        background_sd_cps,
        left_out,
    }
}

/// Candidates, the model, the background (and its standard error), and how many supported
/// clusters were left out of the refit.
type Labels = (Vec<Candidate>, Vec<Source>, (f64, Option<f64>), usize);

fn supported(c: &Cluster, params: &LabelParams) -> bool {
    c.support >= params.min_support
}

/// The supported clusters other than `id` that are not modes of the same source (further
/// than two merge radii from it): what else explains counts near cluster `id`.
fn other_clusters(clusters: &[Cluster], id: usize, params: &LabelParams) -> Vec<Source> {
    let me = &clusters[id].source;
    clusters
        .iter()
        .enumerate()
        .filter(|(k, c)| {
            *k != id
                && supported(c, params)
                && c.source.distance(me) >= 2.0 * params.refit.merge_radius_m
        })
        .map(|(_, c)| c.source.clone())
        .collect()
}

/// A candidate that passed every test: resolved, or kept in the model but flagged when it
/// sits at the area's edge.
fn accept(c: &mut Candidate, params: &LabelParams, model: &mut Vec<Source>) {
    model.push(c.source.clone());
    if params.at_boundary(&c.source) {
        c.at_boundary = true;
        c.status = Status::Candidate;
    } else {
        c.status = Status::Resolved;
    }
}

fn label_naive(
    clusters: &[Cluster],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> Labels {
    let mut out = Vec::new();
    let mut resolved = Vec::new();
    for (id, c) in clusters.iter().enumerate() {
        // The same support and strength thresholds as the proposed methods, no c_k.
        let others = other_clusters(clusters, id, params);
        let keep = supported(c, params) && params.reportable(&c.source, &others, sites, detector);
        let conf = confidence(&c.source, &[], sites, detector, &params.confidence);
        if keep {
            resolved.push(c.source.clone());
        }
        let status = if keep {
            Status::Resolved
        } else {
            Status::Rejected
        };
        out.push(c.candidate(id, conf, status));
    }
    (out, resolved, (detector.background_cps, None), 0)
}

fn label_paper(
    clusters: &[Cluster],
    resolved: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> Labels {
    let mut resolved = resolved.to_vec();
    let mut out = Vec::new();
    // Best-supported clusters first, so a duplicate of a strong mode is the one dropped.
    let mut order: Vec<usize> = (0..clusters.len()).collect();
    order.sort_by(|&a, &b| {
        clusters[b]
            .support
            .cmp(&clusters[a].support)
            .then(a.cmp(&b))
    });
    for (id, &k) in order.iter().enumerate() {
        let c = &clusters[k];
        let duplicate = resolved
            .iter()
            .any(|r| r.distance(&c.source) < params.refit.merge_radius_m);
        // The smallest change that lets the paper's labeling work (measured in the README):
        // a cluster mode next to another source carries an inflated strength (single-source
        // particles explain both), and c_k of an inflated strength is ~0. Its strength is
        // re-estimated where c_k looks, at its k nearest sites, position held.
        // Both look at the same k nearest sites: the strength moves, the position does not.
        let near = nearest(sites, &c.source, params.confidence.k);
        let mut c = c.clone();
        c.source.strength_uci = local_strength_at(&c.source, &resolved, sites, &near, detector);
        let c = &c;
        let conf = confidence_at(
            &c.source,
            &resolved,
            sites,
            &near,
            detector,
            &params.confidence,
        );
        let mut candidate = c.candidate(id, conf, Status::Candidate);
        // What else explains the counts near it, made only for a cluster that gets that far:
        // a paper-mode estimate has a hundred clusters, most below the support, and making
        // the list for each was quadratic in them.
        let reportable = || {
            let mut others = resolved.clone();
            others.extend(other_clusters(clusters, k, params));
            params.reportable(&c.source, &others, sites, detector)
        };
        if duplicate || !supported(c, params) || !reportable() {
            candidate.status = Status::Rejected;
        } else if conf >= params.confidence_thresh {
            accept(&mut candidate, params, &mut resolved);
        }
        out.push(candidate);
    }
    (out, resolved, (detector.background_cps, None), 0)
}

fn label_refit(
    clusters: &[Cluster],
    resolved: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> Labels {
    // Resolved sources first, then clusters by support: forward selection takes the most
    // credible first. A resolved line re-enters as the row of points it stands for, and is
    // re-derived from them below.
    let mut pool: Vec<Source> = resolved
        .iter()
        .flat_map(|s| super::bulk::as_points(s, params.refit.merge_radius_m))
        .collect();
    let mut pooled: Vec<usize> = (0..clusters.len())
        .filter(|&k| supported(&clusters[k], params))
        .collect();
    pooled.sort_by(|&a, &b| {
        clusters[b]
            .support
            .cmp(&clusters[a].support)
            .then(a.cmp(&b))
    });
    let left_out = pooled.len().saturating_sub(MAX_REFIT_CANDIDATES);
    pooled.truncate(MAX_REFIT_CANDIDATES);
    pool.extend(pooled.iter().map(|&k| clusters[k].source.clone()));
    let mut selection = fit_and_select(sites, detector, &pool, &params.refit);
    // c_k and detectability are taken against the fitted background.
    let detector = Detector {
        background_cps: selection.background_cps,
        ..detector
    };
    if params.lines {
        let points = std::mem::take(&mut selection.sources);
        selection.sources = super::bulk::merge_into_lines(sites, detector, points, &params.refit).0;
    }
    if params.dipoles {
        let sources = std::mem::take(&mut selection.sources);
        selection.sources =
            super::bulk::upgrade_to_dipoles(sites, detector, sources, &params.refit).0;
    }
    let support_near = |s: &Source| -> usize {
        clusters
            .iter()
            .filter(|c| c.source.distance(s) < params.refit.merge_radius_m.max(1e-9) * 2.0)
            .map(|c| c.support)
            .sum()
    };
    let mut out = Vec::new();
    let mut now_resolved = Vec::new();
    for (j, s) in selection.sources.iter().enumerate() {
        let others: Vec<Source> = selection
            .sources
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != j)
            .map(|(_, s)| s.clone())
            .collect();
        let conf = confidence(s, &others, sites, detector, &params.confidence);
        let mut candidate = Candidate {
            id: j,
            source: s.clone(),
            support: support_near(s),
            confidence: conf,
            status: Status::Candidate,
            at_boundary: false,
        };
        if params.reportable(s, &others, sites, detector) && conf >= params.confidence_thresh {
            accept(&mut candidate, params, &mut now_resolved);
        } else {
            candidate.at_boundary = params.at_boundary(s);
        }
        out.push(candidate);
    }
    // Clusters that the selection did not keep are shown as rejected.
    for &k in &pooled {
        let c = &clusters[k];
        let kept = selection
            .sources
            .iter()
            .any(|s| s.distance(&c.source) < params.refit.merge_radius_m);
        if !kept {
            let conf = confidence(
                &c.source,
                &now_resolved,
                sites,
                detector,
                &params.confidence,
            );
            out.push(c.candidate(out.len(), conf, Status::Rejected));
        }
    }
    (
        out,
        now_resolved,
        (detector.background_cps, selection.background_sd_cps),
        left_out,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const DET: Detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };

    fn sites(truth: &[Source]) -> Vec<Site> {
        crate::estimate::sites::grid_survey(truth, DET, 1, None)
    }

    fn params(method: Method) -> LabelParams {
        LabelParams {
            method,
            source_thresh_uci: 5.0,
            confidence_thresh: 0.5,
            min_support: 10,
            confidence: ConfidenceParams {
                k: 3,
                weights: vec![],
                model_error: 0.05,
            },
            refit: crate::estimate::refit::test_params(),
            area_min: vec![0.0, 0.0],
            area_max: vec![20.0, 20.0],
            edge_m: 0.25,
            lines: false,
            dipoles: false,
        }
    }

    fn cluster(x: f64, y: f64, a: f64, support: usize) -> Cluster {
        Cluster {
            source: Source::ground(x, y, a),
            support,
            weight: support as f64,
        }
    }

    #[test]
    fn paper_labeling_applies_source_thresh_then_confidence() {
        let truth = [Source::ground(5.0, 5.0, 40.0)];
        let s = sites(&truth);
        let clusters = [
            cluster(5.0, 5.0, 40.0, 100),
            cluster(15.0, 15.0, 2.0, 100),
            cluster(12.0, 4.0, 40.0, 100),
        ];
        let Labeling {
            candidates: cands,
            model: resolved,
            ..
        } = label(&clusters, &[], &s, DET, &params(Method::Paper));
        assert_eq!(resolved.len(), 1);
        assert!(resolved[0].distance(&truth[0]) < 1e-9);
        // Its strength is taken where c_k looks (exact counts here: the truth).
        assert!(
            (resolved[0].strength_uci - 40.0).abs() < 0.5,
            "{resolved:?}"
        );
        let status: Vec<Status> = cands.iter().map(|c| c.status).collect();
        // Sorted by support (all equal: input order): true, weak (below source_thresh), and
        // wrong (no counts measured there over background: not detected).
        assert_eq!(
            status,
            vec![Status::Resolved, Status::Rejected, Status::Rejected]
        );
        // A detected source under confidence_thresh stays a candidate.
        let strict = LabelParams {
            confidence_thresh: 0.9999,
            ..params(Method::Paper)
        };
        let noisy = crate::estimate::sites::grid_survey(&truth, DET, 1, Some(1));
        let l = label(&clusters[..1], &[], &noisy, DET, &strict);
        assert_eq!(
            l.candidates[0].status,
            Status::Candidate,
            "{:?}",
            l.candidates
        );
    }

    #[test]
    fn paper_labeling_skips_duplicates_of_resolved_sources() {
        let truth = [Source::ground(5.0, 5.0, 40.0)];
        let s = sites(&truth);
        let clusters = [cluster(5.1, 5.0, 40.0, 100)];
        let l = label(&clusters, &truth, &s, DET, &params(Method::Paper));
        assert_eq!(l.candidates[0].status, Status::Rejected);
        assert_eq!(l.model.len(), 1);
    }

    #[test]
    fn naive_labeling_takes_every_supported_detected_cluster_without_c_k() {
        let s = sites(&[Source::ground(5.0, 5.0, 40.0)]);
        let clusters = [
            // Twice the true strength: c_k ~0, which naive does not look at.
            cluster(5.0, 5.0, 80.0, 100),
            // Nothing measured there: not detected.
            cluster(12.0, 4.0, 40.0, 100),
            // Too few particles.
            cluster(1.0, 1.0, 40.0, 3),
        ];
        let l = label(&clusters, &[], &s, DET, &params(Method::Naive));
        assert_eq!(l.model, vec![clusters[0].source.clone()]);
        assert!(l.candidates[0].confidence < 0.01);
    }

    #[test]
    fn the_refit_considers_at_most_its_candidate_limit_and_says_how_many_it_left_out() {
        let truth = [Source::ground(5.0, 5.0, 40.0)];
        let s = sites(&truth);
        let mut clusters = vec![cluster(5.0, 5.0, 40.0, 500)];
        for i in 0..99 {
            let (x, y) = (1.0 + (i % 10) as f64 * 2.0, 1.0 + (i / 10) as f64 * 2.0);
            clusters.push(cluster(x + 0.3, y + 0.3, 0.5, 20 + i));
        }
        let l = label(&clusters, &[], &s, DET, &params(Method::Refit));
        assert_eq!(l.left_out, 100 - MAX_REFIT_CANDIDATES);
        assert!(
            l.model.iter().any(|m| m.distance(&truth[0]) < 0.2),
            "{:?}",
            l.model
        );
    }

    #[test]
    fn refit_labeling_recovers_two_sources_from_inflated_candidates() {
        let truth = [
            Source::ground(8.0, 10.0, 54.0),
            Source::ground(11.4, 10.0, 40.0),
        ];
        let s = sites(&truth);
        let clusters = [
            cluster(8.4, 10.3, 74.0, 80),
            cluster(11.1, 9.7, 70.0, 60),
            cluster(18.0, 1.0, 3.0, 30),
        ];
        // The paper's labeling cannot resolve them: each inflated candidate scores ~0.
        let paper = label(&clusters, &[], &s, DET, &params(Method::Paper)).model;
        assert!(paper.len() < 2);
        let Labeling {
            candidates: cands,
            model: resolved,
            ..
        } = label(&clusters, &[], &s, DET, &params(Method::Refit));
        assert_eq!(resolved.len(), 2, "{cands:?}");
        for t in &truth {
            assert!(resolved.iter().any(|r| r.distance(t) < 0.1));
        }
        assert!(cands.iter().any(|c| c.status == Status::Rejected));
    }

    #[test]
    fn a_source_the_refit_takes_to_its_strength_cap_is_not_resolved() {
        // A source far stronger than the prior allows: the refit can only reach its cap, and
        // a source at the cap is the model failing, not a measurement.
        let truth = [Source::ground(10.0, 10.0, 400.0)];
        let s = sites(&truth);
        // Confidence is not what stops it (a capped fit also scores low there).
        let mut p = LabelParams {
            confidence_thresh: 0.0,
            ..params(Method::Refit)
        };
        let fits = label(&[cluster(10.0, 10.0, 40.0, 80)], &[], &s, DET, &p);
        assert_eq!(fits.model.len(), 1, "{:?}", fits.candidates);
        p.refit.bounds.strength_max = 400.0 / super::super::refit::STRENGTH_CAP_FACTOR / 2.0;
        let capped = label(&[cluster(10.0, 10.0, 40.0, 80)], &[], &s, DET, &p);
        assert!(capped.model.is_empty(), "{:?}", capped.candidates);
        assert_eq!(capped.candidates[0].status, Status::Candidate);
        let strength = capped.candidates[0].source.strength_uci;
        assert!(super::super::refit::at_strength_cap(
            strength,
            p.refit.bounds.strength_max
        ));
    }
}
