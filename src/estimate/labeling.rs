//! From clusters to candidate sources and labels (Alg. 1), for each method.

use serde::{Deserialize, Serialize};

use super::confidence::{ConfidenceParams, confidence};
use super::refit::{RefitParams, fit_and_select};
use super::sites::Site;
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
}

/// Thresholds and settings of the labeling stage.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelParams {
    pub method: Method,
    pub source_thresh_uci: f64,
    pub confidence_thresh: f64,
    pub min_support: usize,
    pub confidence: ConfidenceParams,
    pub refit: RefitParams,
}

/// Label clusters. Returns all candidates (with status) and the resolved sources after this
/// round; `resolved` are the sources resolved before it.
pub fn label(
    clusters: &[Cluster],
    resolved: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> (Vec<Candidate>, Vec<Source>) {
    match params.method {
        Method::Naive => label_naive(clusters, sites, detector, params),
        Method::Paper => label_paper(clusters, resolved, sites, detector, params),
        Method::Refit => label_refit(clusters, resolved, sites, detector, params),
    }
}

fn supported(c: &Cluster, params: &LabelParams) -> bool {
    c.support >= params.min_support
}

fn label_naive(
    clusters: &[Cluster],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> (Vec<Candidate>, Vec<Source>) {
    let mut out = Vec::new();
    let mut resolved = Vec::new();
    for (id, c) in clusters.iter().enumerate() {
        let keep = supported(c, params) && c.source.strength_uci >= params.source_thresh_uci;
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
    (out, resolved)
}

fn label_paper(
    clusters: &[Cluster],
    resolved: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> (Vec<Candidate>, Vec<Source>) {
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
            .any(|r| r.horizontal_distance(&c.source) < params.refit.merge_radius_m);
        let conf = confidence(&c.source, &resolved, sites, detector, &params.confidence);
        let status = if duplicate
            || !supported(c, params)
            || c.source.strength_uci < params.source_thresh_uci
        {
            Status::Rejected
        } else if conf >= params.confidence_thresh {
            resolved.push(c.source.clone());
            Status::Resolved
        } else {
            Status::Candidate
        };
        out.push(c.candidate(id, conf, status));
    }
    (out, resolved)
}

fn label_refit(
    clusters: &[Cluster],
    resolved: &[Source],
    sites: &[Site],
    detector: Detector,
    params: &LabelParams,
) -> (Vec<Candidate>, Vec<Source>) {
    // Resolved sources first, then clusters by support: forward selection takes the most
    // credible first.
    let mut pool: Vec<Source> = resolved.to_vec();
    let mut pooled: Vec<usize> = (0..clusters.len())
        .filter(|&k| supported(&clusters[k], params))
        .collect();
    pooled.sort_by(|&a, &b| {
        clusters[b]
            .support
            .cmp(&clusters[a].support)
            .then(a.cmp(&b))
    });
    pool.extend(pooled.iter().map(|&k| clusters[k].source.clone()));
    let selection = fit_and_select(sites, detector, &pool, &params.refit);
    let support_near = |s: &Source| -> usize {
        clusters
            .iter()
            .filter(|c| {
                c.source.horizontal_distance(s) < params.refit.merge_radius_m.max(1e-9) * 2.0
            })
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
        let status =
            if s.strength_uci >= params.source_thresh_uci && conf >= params.confidence_thresh {
                now_resolved.push(s.clone());
                Status::Resolved
            } else {
                Status::Candidate
            };
        out.push(Candidate {
            id: j,
            source: s.clone(),
            support: support_near(s),
            confidence: conf,
            status,
        });
    }
    // Clusters that the selection did not keep are shown as rejected.
    for &k in &pooled {
        let c = &clusters[k];
        let kept = selection
            .sources
            .iter()
            .any(|s| s.horizontal_distance(&c.source) < params.refit.merge_radius_m);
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
    (out, now_resolved)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::ParamBounds;
    use crate::model::Geometry;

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
            refit: RefitParams {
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
            },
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
        let (cands, resolved) = label(&clusters, &[], &s, DET, &params(Method::Paper));
        assert_eq!(resolved, vec![truth[0].clone()]);
        let status: Vec<Status> = cands.iter().map(|c| c.status).collect();
        // Sorted by support (all equal: input order): true, weak (below source_thresh), wrong.
        assert_eq!(
            status,
            vec![Status::Resolved, Status::Rejected, Status::Candidate]
        );
    }

    #[test]
    fn paper_labeling_skips_duplicates_of_resolved_sources() {
        let truth = [Source::ground(5.0, 5.0, 40.0)];
        let s = sites(&truth);
        let clusters = [cluster(5.1, 5.0, 40.0, 100)];
        let (cands, resolved) = label(&clusters, &truth, &s, DET, &params(Method::Paper));
        assert_eq!(cands[0].status, Status::Rejected);
        assert_eq!(resolved.len(), 1);
    }

    #[test]
    fn naive_labeling_takes_every_supported_cluster() {
        let s = sites(&[Source::ground(5.0, 5.0, 40.0)]);
        let clusters = [
            cluster(5.0, 5.0, 40.0, 100),
            cluster(12.0, 4.0, 40.0, 100),
            cluster(1.0, 1.0, 40.0, 3),
        ];
        let (_, resolved) = label(&clusters, &[], &s, DET, &params(Method::Naive));
        assert_eq!(resolved.len(), 2);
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
        let (_, paper) = label(&clusters, &[], &s, DET, &params(Method::Paper));
        assert!(paper.len() < 2);
        let (cands, resolved) = label(&clusters, &[], &s, DET, &params(Method::Refit));
        assert_eq!(resolved.len(), 2, "{cands:?}");
        for t in &truth {
            assert!(resolved.iter().any(|r| r.horizontal_distance(t) < 0.1));
        }
        assert!(cands.iter().any(|c| c.status == Status::Rejected));
    }
}
