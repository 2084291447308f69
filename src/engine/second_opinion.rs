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
use crate::estimate::position_error;
use crate::estimate::sites::Site;
use crate::model::Source;

/// Clusters always in the second opinion's pool, the best-supported, whatever the
/// run's sources explain near them. Table I (seed 1, 900 scenes a method), paper runs
/// under F1 1 warned / runs at F1 1 warned: none, 187/197 and 6/703; 4, 191/197 and 6/703;
/// 8, 191/197 and 4/703. Naive runs: 184, 189 and 197 of 215 warned. The peer scene's
/// paper replay (medians of 15, interleaved, nothing else running): 13.75, 16.91 and
/// 20.07 ms, 11.17 ms without the opinion. A few milliseconds once a run, for the misses.
const BEST_SUPPORTED: usize = 4;

/// "20.0 uCi at (x, y)", as the warnings name a source.
fn strength_and_place(s: &Source) -> String {
    format!("{:.1} uCi at ({})", s.strength_uci, s.position_text())
}

/// Where the refit disagrees with the run's own labelling.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct SecondOpinion {
    /// Sources the refit resolves with none of the run's within a bandwidth.
    pub missed: Vec<Source>,
    /// Sources the run resolved (its number and the source) with nothing in the refit's
    /// model within a bandwidth: the refit explains the readings without them.
    pub unsupported: Vec<(usize, Source)>,
    /// The position error (metres per axis) the readings' scatter about the refit's model
    /// shows (`estimate::position_error`), which a paper or naive run does not read.
    pub position_error_m: Option<f64>,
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
        let pool = self.opinion_pool(clusters, sites);
        let relabel =
            |sites: &[Site]| label(&pool, &self.resolved, sites, self.detector(), &params);
        let mut refit = relabel(sites);
        // Weighed for the position error the refit's model shows, as a refit run is: a
        // naive run that resolved the position-error scene's three sources was warned of
        // three ghosts the unweighed refit split them into.
        let read = self.position_variance_read(sites, &refit);
        let variance = self.position_variance_with(read);
        if variance > 0.0 {
            let detector = self.detector_with(refit.background_cps);
            let geometry = self.config.geometry;
            refit = position_error::relabel_weighed(
                sites, detector, geometry, variance, refit, relabel,
            );
        }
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
            position_error_m: read.map(f64::sqrt),
        })
    }

    /// The clusters the refit takes after the run's sources (which head its pool, so each
    /// is tested beside the rest): the best-supported, and those with counts near them that
    /// the run's sources leave unexplained (over Currie's limit). Not every supported
    /// cluster: a paper run's last iteration spreads its particles over ground with nothing
    /// left to explain, and with all of them the check took 23 ms on a Table-I scene whose
    /// paper run takes 11 (measured).
    fn opinion_pool(&self, clusters: &[Cluster], sites: &[Site]) -> Vec<Cluster> {
        let (detector, k) = (self.detector(), self.params.k);
        let mut by_support: Vec<&Cluster> = clusters
            .iter()
            .filter(|c| c.support >= self.params.min_support())
            .collect();
        by_support.sort_by_key(|c| std::cmp::Reverse(c.support));
        by_support
            .into_iter()
            .enumerate()
            .filter(|&(i, c)| {
                i < BEST_SUPPORTED || {
                    let d = detection(&c.source, &self.resolved, sites, detector, k);
                    d.measured_excess >= d.limit
                }
            })
            .map(|(_, c)| c.clone())
            .collect()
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
            let list: Vec<String> = opinion.missed.iter().map(strength_and_place).collect();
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
                .map(|(id, s)| format!("#{id} {}", strength_and_place(s)))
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
    fn no_opinion_is_made_while_the_outer_loop_will_run_again() {
        // An estimate after the first of four passes of a 4-source scene: the checksum is
        // over bg_thresh, so Alg. 1 runs again and the run's sources are not its last word.
        let (mut e, passes, _) = engine(4, 4, Method::Paper, 2);
        for r in &passes[0] {
            e.observe(r);
        }
        e.end_time_step(true);
        e.estimate();
        assert!(e.needs_another_iteration(), "{:?}", e.stats());
        assert!(e.second_opinion.is_none());
    }

    #[test]
    fn the_pool_takes_the_best_supported_and_the_weak_clusters_with_counts_left_unexplained() {
        // The run resolved the strong source only. The clusters: five well-supported ones
        // where nothing was measured, then the weak source's, with the least support.
        let (mut e, passes, truth) = engine(2, 4, Method::Paper, 5);
        e.solve(&passes);
        let (strong, weak) = if truth[0].strength_uci >= truth[1].strength_uci {
            (&truth[0], &truth[1])
        } else {
            (&truth[1], &truth[0])
        };
        e.resolved = vec![strong.clone()];
        let cluster = |source: Source, support| Cluster {
            source,
            support,
            weight: support as f64,
        };
        let far: Vec<Source> = (0..25)
            .map(|i| Source::ground(2.0 + 4.0 * (i % 5) as f64, 2.0 + 4.0 * (i / 5) as f64, 20.0))
            .filter(|g| truth.iter().all(|t| t.distance(g) > 5.0))
            .take(BEST_SUPPORTED + 1)
            .collect();
        assert_eq!(far.len(), BEST_SUPPORTED + 1);
        let mut clusters: Vec<Cluster> = far
            .iter()
            .enumerate()
            .map(|(i, g)| cluster(g.clone(), 500 - i))
            .collect();
        clusters.push(cluster(weak.clone(), e.params.min_support()));
        // Beside the weak source too, but one particle short of a cluster that counts.
        let short = Source::ground(weak.x() + 0.2, weak.y(), weak.strength_uci);
        clusters.push(cluster(short.clone(), e.params.min_support() - 1));
        let pool = e.opinion_pool(&clusters, &e.sites());
        let pooled = |s: &Source| pool.iter().any(|c| c.source == *s);
        assert!(far[..BEST_SUPPORTED].iter().all(pooled), "{pool:?}");
        assert!(
            !pooled(&far[BEST_SUPPORTED]),
            "nothing left to explain there"
        );
        assert!(pooled(weak), "the weak source's counts are unexplained");
        assert!(!pooled(&short), "under min_support");
        // And the opinion made from it names the weak source.
        let opinion = e.second_opinion_on(&clusters, &e.sites()).expect("made");
        assert!(
            opinion.missed.iter().any(|m| m.distance(weak) < 0.5),
            "{weak:?} not in {opinion:?}"
        );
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
            position_error_m: None,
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
