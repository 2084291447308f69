//! A second opinion on a paper or naive run: the refit's selection over the same clusters
//! and readings, set beside the sources that run's labelling resolved.
//!
//! Why: the paper's labelling scores each candidate alone, and its signed checksum is
//! widened by the model error of every resolved source. A 10-20 uCi source beside a 500 uCi
//! one was lost with nothing said (fresh scenes, seeds 97-99: F1 0.67, the checksum 1,000-
//! 3,600 under a `bg_thresh` of 6,400-7,000), and a source outside the area left ghosts
//! resolved inside it (F1 0.40). The refit, fitting the candidates together, found every
//! source there. It runs once, when the outer loop stops, so a paper run's cost per
//! iteration is the paper's.

use super::Localizer;
use crate::estimate::detectability::detection;
use crate::estimate::labeling::{Cluster, LabelParams, Method, Status, label};
use crate::estimate::sites::Site;
use crate::model::Source;

/// Clusters always in the second opinion's pool, the best-supported, whatever the
/// run's sources explain near them. Table I (seed 1, 900 scenes a method), paper runs
/// under F1 1 warned / runs at F1 1 warned: none, 187/197 and 6/703; 4, 191/197 and 6/703;
/// 8, 191/197 and 4/703. Naive runs: 184, 189 and 197 of 215 warned. The peer scene's
/// paper replay (medians of 15, interleaved, nothing else running): 13.75, 16.91 and
/// 20.07 ms, 11.17 ms without the opinion. A few milliseconds once a run, for the misses.
const BEST_SUPPORTED: usize = 4;

/// Where the refit disagrees with the run's own labelling.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct SecondOpinion {
    /// Sources the refit resolves with none of the run's within a bandwidth.
    pub missed: Vec<Source>,
    /// Sources the run resolved (its number and the source) with nothing in the refit's
    /// model within a bandwidth: the refit explains the readings without them.
    pub unsupported: Vec<(usize, Source)>,
}

impl SecondOpinion {
    pub fn agrees(&self) -> bool {
        self.missed.is_empty() && self.unsupported.is_empty()
    }
}

impl Localizer {
    /// The refit's opinion on the estimate just made from `clusters`, when the run's method
    /// is not the refit and its outer loop has stopped; `None` otherwise.
    pub(super) fn second_opinion_on(
        &self,
        clusters: &[Cluster],
        sites: &[Site],
    ) -> Option<SecondOpinion> {
        if !self.params.second_opinion
            || self.params.method == Method::Refit
            || self.needs_another_iteration()
        {
            return None;
        }
        let params = LabelParams {
            method: Method::Refit,
            ..self.label_params()
        };
        // The pool: the run's sources first (each is then tested beside the rest), the
        // best-supported clusters, and those with counts near them that the run's sources
        // leave unexplained (over Currie's limit). Not every supported cluster: a paper
        // run's last iteration spreads its particles over ground with nothing left to
        // explain, and with all of them the check took 23 ms on a Table-I scene whose paper
        // run takes 11 (measured).
        let detector = self.detector();
        let k = self.params.k;
        let mut by_support: Vec<&Cluster> = clusters
            .iter()
            .filter(|c| c.support >= self.params.min_support())
            .collect();
        by_support.sort_by_key(|c| std::cmp::Reverse(c.support));
        let pool: Vec<Cluster> = by_support
            .into_iter()
            .enumerate()
            .filter(|&(i, c)| {
                i < BEST_SUPPORTED || {
                    let d = detection(&c.source, &self.resolved, sites, detector, k);
                    d.measured_excess >= d.limit
                }
            })
            .map(|(_, c)| c.clone())
            .collect();
        let refit = label(&pool, &self.resolved, sites, detector, &params);
        let radius = self.params.same_source_radius_m();
        let near = |s: &Source, set: &[Source]| set.iter().any(|o| o.distance(s) < radius);
        let missed = refit
            .candidates
            .iter()
            .filter(|c| c.status == Status::Resolved && !near(&c.source, &self.resolved))
            .map(|c| c.source.clone())
            .collect();
        let unsupported = self
            .resolved_records
            .iter()
            .filter(|r| !near(&r.source, &refit.model))
            .map(|r| (r.id, r.source.clone()))
            .collect();
        Some(SecondOpinion {
            missed,
            unsupported,
        })
    }

    /// Whether the second opinion differs from the run's sources; `None` when none was made
    /// (a refit run, or the outer loop still running).
    pub fn second_opinion_differs(&self) -> Option<bool> {
        self.second_opinion.as_ref().map(|o| !o.agrees())
    }

    /// What the second opinion says, one warning per kind of disagreement.
    pub(super) fn second_opinion_warnings(&self) -> Vec<String> {
        let Some(opinion) = self.second_opinion.as_ref().filter(|o| !o.agrees()) else {
            return Vec::new();
        };
        let method = self.params.method.name();
        let mut out = Vec::new();
        let n = opinion.missed.len();
        if n > 0 {
            let list: Vec<String> = opinion
                .missed
                .iter()
                .map(|s| format!("{:.1} uCi at ({})", s.strength_uci, s.position_text()))
                .collect();
            out.push(format!(
                "the refit, fitting the candidates together, resolves {n} source{} this {method} run did not ({}): its labelling scores each candidate alone, and a source whose counts overlap another's (a weak one beside a strong one) is lost that way; set estimate.method = \"refit\" (the default) to report {}",
                if n == 1 { "" } else { "s" },
                list.join("; "),
                if n == 1 { "it" } else { "them" },
            ));
        }
        let n = opinion.unsupported.len();
        if n > 0 {
            let list: Vec<String> = opinion
                .unsupported
                .iter()
                .map(|(id, s)| {
                    format!("#{id} {:.1} uCi at ({})", s.strength_uci, s.position_text())
                })
                .collect();
            out.push(format!(
                "the refit explains the readings without {n} of the sources this {method} run resolved ({}): {} may be {} of another source's counts (a strong neighbour, or a source outside the area); set estimate.method = \"refit\" (the default) and compare",
                list.join("; "),
                if n == 1 { "it" } else { "they" },
                if n == 1 { "a ghost" } else { "ghosts" },
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::tests::engine;
    use crate::estimate::labeling::Candidate;

    #[test]
    fn the_opinion_is_made_once_the_outer_loop_stops_and_never_on_a_refit_run() {
        let (mut refit, passes, _) = engine(2, 4, Method::Refit, 3);
        refit.solve(&passes);
        assert!(refit.second_opinion.is_none());
        let (mut paper, passes, _) = engine(2, 4, Method::Paper, 3);
        paper.solve(&passes);
        assert!(!paper.needs_another_iteration());
        assert!(paper.second_opinion.is_some());
        // A new iteration's particles are not what the opinion was made on.
        paper.next_iteration();
        assert!(paper.second_opinion.is_none());
    }

    #[test]
    fn a_source_resolved_where_nothing_was_measured_is_named_as_a_possible_ghost() {
        let (mut e, passes, truth) = engine(2, 4, Method::Paper, 5);
        e.solve(&passes);
        let opinion = e.second_opinion.clone().expect("made at the end");
        assert!(opinion.agrees(), "{opinion:?}");
        // A ghost 5 m from every true source, resolved as if the labelling had taken it.
        let at = [(2.0, 18.0), (18.0, 2.0), (2.0, 2.0), (18.0, 18.0)]
            .into_iter()
            .map(|(x, y)| Source::ground(x, y, 20.0))
            .find(|g| truth.iter().all(|t| t.distance(g) > 5.0))
            .expect("a corner far from the sources");
        e.resolved.push(at.clone());
        e.resolved_records.push(Candidate {
            id: 99,
            source: at,
            support: 50,
            confidence: 0.9,
            status: Status::Resolved,
            at_boundary: false,
        });
        let (clusters, sites) = (e.clusters(), e.sites());
        e.second_opinion = e.second_opinion_on(&clusters, &sites);
        let opinion = e.second_opinion.clone().expect("made");
        assert_eq!(
            opinion.unsupported.iter().map(|u| u.0).collect::<Vec<_>>(),
            vec![99],
            "{opinion:?}"
        );
        let warnings = e.warnings();
        assert!(
            warnings
                .iter()
                .any(|w| w.contains("without 1 of the sources") && w.contains("#99 20.0 uCi")),
            "{warnings:?}"
        );
    }

    #[test]
    fn the_warnings_name_what_the_refit_adds_and_drops_and_say_to_use_it() {
        let (mut e, _, _) = engine(1, 2, Method::Paper, 1);
        assert!(
            e.second_opinion_warnings().is_empty(),
            "no opinion, no warning"
        );
        e.second_opinion = Some(SecondOpinion::default());
        assert!(
            e.second_opinion_warnings().is_empty(),
            "agreement says nothing"
        );
        e.second_opinion = Some(SecondOpinion {
            missed: vec![Source::ground(15.84, 13.9, 19.8)],
            unsupported: vec![
                (38, Source::ground(15.77, 0.64, 3.8)),
                (15, Source::ground(8.17, 0.74, 3.6)),
            ],
        });
        let w = e.second_opinion_warnings();
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].contains("resolves 1 source this paper run did not (19.8 uCi at (15.84, 13.90))")
        );
        assert!(w[1].contains("without 2 of the sources"));
        assert!(w[1].contains("#38 3.8 uCi at (15.77, 0.64); #15 3.6 uCi at (8.17, 0.74)"));
        assert!(w.iter().all(|w| w.contains("estimate.method = \"refit\"")));
    }
}
