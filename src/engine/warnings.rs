//! When a result should not be trusted as it stands: each condition, and what to do about it.
//!
//! One list feeds the report's `warnings`, the headless summary and the console's event log.

use super::Localizer;
use super::params::SourceModel;
use crate::estimate::labeling::{Candidate, Method, Status};

/// Outlier lines named in a warning at most; the rest are counted.
const NAMED_OUTLIERS: usize = 8;

/// What zeros that should not be there mean and what to do, in both warnings that see
/// them (the zeros the outlier screen took out, and the count of those left in).
const DROPOUT_ADVICE: &str = "a detector channel that drops out (stuck at 0, a loose connector, a lock-up) reads sources weaker than they are or misses them; check the detector, and survey again where it read 0";

/// A fitted background further than this from the mission's (relative) is reported.
const BACKGROUND_TOLERANCE: f64 = 0.3;

/// Fewer particles than this within one fusion range (over the prior's area) leave sources
/// unfound. Measured on the 40 m survey (8 sources, 5 passes): the refit found all eight on
/// 10 of 10 seeds at 5 a range and on 5 of 5 at 1.8, and lost most at 0.7 (F1 0.00-1.00,
/// 4 seeds); on 14 field-like scenes (`scripts/make_scenes.py`, seeds 977 and 1231) it kept
/// F1 1.00 at 2 a range. The paper's labelling, which scores each cluster alone, needs
/// more: F1 0.78-1.00 at 5.3 a range on the same survey, 0.94-1.00 at 17.7. (One bound of
/// 30 for both warned the shipped 40 m survey, 17.7 a range and F1 1.00 with the refit.)
fn min_particles_per_fusion_range(method: Method) -> f64 {
    match method {
        Method::Refit => 5.0,
        Method::Paper | Method::Naive => 30.0,
    }
}

impl Localizer {
    /// Every condition under which the current result should not be trusted as it stands.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let stale: Vec<&str> = self.stale_filter_keys().collect();
        if !stale.is_empty() {
            out.push(format!(
                "filter parameters changed during the survey ({}): the readings taken before were fused with the old values; re-filter (console key R) to apply them to the whole survey",
                stale.join(", ")
            ));
        }
        out.extend(self.evidence_note());
        let stats = self.stats();
        let p = self.params();
        if stats.outliers > 0 {
            let lines: Vec<String> = self
                .outlier_readings()
                .take(NAMED_OUTLIERS)
                .map(|r| {
                    if r.line > 0 {
                        format!("line {}", r.line)
                    } else {
                        format!("t = {}", r.t)
                    }
                })
                .collect();
            let more = stats.outliers.saturating_sub(lines.len());
            let (readings, outliers, each) = if stats.outliers == 1 {
                ("reading", "an outlier", "it")
            } else {
                ("readings", "outliers", "each")
            };
            // Zeros the screen took out are a channel dropping out: say so here, as the
            // count of zeros left in (`dropout_note`) no longer tells once they are out.
            let zeros = self.outlier_readings().filter(|r| r.counts == 0).count();
            let dropping_out = if zeros >= 2 {
                format!(
                    "; {zeros} of them read 0 counts where their neighbours read a source: {}",
                    self.dropout_advice()
                )
            } else {
                String::new()
            };
            out.push(format!(
                "{} {readings} treated as {outliers} and left out ({}{}): {each} contradicts its neighbours beyond what any source can produce; check the detector for spikes or a stuck channel{dropping_out}",
                stats.outliers,
                lines.join(", "),
                if more > 0 { format!(" and {more} more") } else { String::new() }
            ));
        }
        out.extend(self.dropout_note());
        out.extend(self.position_error_note());
        if stats.candidates_left_out > 0 {
            out.push(format!(
                "{} more particle clusters than the refit considers ({}): only the best-supported were fitted; noisy input or too few passes, check the readings",
                stats.candidates_left_out,
                crate::estimate::labeling::MAX_REFIT_CANDIDATES
            ));
        }
        let mission_bg = self.config().detector.background_cps;
        let fitted = stats.background_cps;
        let difference = (fitted - mission_bg).abs();
        // Only a difference the data can tell: over 3 standard errors of the fit (the tails
        // of a strong source cover the whole area and can leave the background loose).
        let significant = stats
            .background_sd_cps
            .is_some_and(|sd| difference > 3.0 * sd);
        if difference > BACKGROUND_TOLERANCE * mission_bg.max(0.1) && significant {
            out.push(format!(
                "fitted background {fitted:.3} cps (+- {:.3}) differs from the mission's {mission_bg:.3} cps by more than {:.0} %: if the site's background is {fitted:.3} cps, set [detector] background_cps to it",
                stats.background_sd_cps.unwrap_or(0.0),
                BACKGROUND_TOLERANCE * 100.0
            ));
        }
        for c in self.candidates() {
            if c.at_boundary && c.status != Status::Rejected && c.confidence >= p.confidence_thresh
            {
                out.push(format!(
                    "a {:.1} uCi source at ({}) is at the edge of the area: it may lie outside it; widen [area] past it to localize it",
                    c.source.strength_uci,
                    c.source.position_text()
                ));
            }
        }
        // Confident candidates under source_thresh: the default threshold is what one
        // reading detects, and many readings together see weaker sources.
        let under = self.open_candidates(|c| {
            c.confidence >= p.confidence_thresh && c.source.strength_uci < p.source_thresh_uci
        });
        if !under.is_empty() {
            out.push(format!(
                "{} candidate{} fit the readings (c_k over {}) but {} under estimate.source_thresh_uci {:.1} uCi, so not reported as sources ({}): if {} real, lower estimate.source_thresh_uci below {}",
                under.len(),
                if under.len() == 1 { "" } else { "s" },
                p.confidence_thresh,
                if under.len() == 1 { "is" } else { "are" },
                p.source_thresh_uci,
                under.join("; "),
                if under.len() == 1 { "it is" } else { "they are" },
                if under.len() == 1 { "its strength" } else { "their strengths" },
            ));
        }
        out.extend(self.empty_result_note());
        out.extend(self.row_of_points_note());
        use crate::estimate::refit::{at_strength_cap, strength_cap};
        let cap = strength_cap(p.strength_max_uci);
        let capped = self
            .candidates()
            .iter()
            .filter(|c| {
                c.status != Status::Rejected
                    && at_strength_cap(c.source.strength_uci, p.strength_max_uci)
            })
            .count();
        if capped > 0 {
            out.push(format!(
                "{capped} candidate{} at the strength cap ({cap:.1} uCi), not resolved: the point model does not fit {}; suspect a distributed source (read the contamination map: estimate.method = \"map\"), or raise filter.strength_max_uci if a source that strong is possible",
                if capped == 1 { " is" } else { "s are" },
                if capped == 1 { "it" } else { "them" },
            ));
        }
        out.extend(self.second_opinion_warnings());
        if stats.estimates > 0 && stats.checksum > stats.bg_thresh {
            out.push(format!(
                "counts left unexplained: checksum {:.1} against bg_thresh {:.1}; {}",
                stats.checksum,
                stats.bg_thresh,
                self.unexplained_advice()
            ));
        }
        let (min, max) = (&self.config().area_min, &self.config().area_max);
        let area: f64 = self
            .config()
            .prior
            .as_ref()
            .and_then(|p| p.area_m2)
            .unwrap_or_else(|| (0..min.len().min(2)).map(|d| max[d] - min[d]).product());
        let per_range =
            p.particles as f64 * std::f64::consts::PI * p.fusion_range_m.powi(2) / area.max(1e-9);
        let least = min_particles_per_fusion_range(p.method);
        if per_range < least {
            let needed = (p.particles as f64 * least / per_range).ceil();
            // Advice that cannot be followed is no advice: past the particle limit, say so.
            let fix = if needed <= crate::engine::params::MAX_PARTICLES as f64 {
                format!(
                    "raise filter.particles to {needed:.0} or more, widen filter.fusion_range_m, or"
                )
            } else {
                format!(
                    "it would take {needed:.0} particles, more than radloc holds ({}): widen filter.fusion_range_m or",
                    crate::engine::params::MAX_PARTICLES
                )
            };
            out.push(format!(
                "only {per_range:.1} particles per fusion range over this area (this method needs {least:.0} or more to find every source): {fix} survey a smaller area"
            ));
        }
        out
    }
}

impl Localizer {
    /// What to do about counts left unexplained. The paper's labelling scores each candidate
    /// alone, beside the sources already resolved; single-source particles near a source
    /// that is not resolved yet also explain its neighbour's counts, so a candidate there
    /// sits off its source and scores a low `c_k`, and when every candidate does, nothing
    /// is ever resolved. More particles then make it worse, not better (the office room:
    /// paper-mode F1 0.67-1.00 at 2,000 particles, 0.00 at 20,000 and 50,000 on seeds 1-3,
    /// where the refit finds both sources at every count), so the advice is the refit.
    fn unexplained_advice(&self) -> String {
        let p = self.params();
        let unresolved = self.open_candidates(|c| c.confidence < p.confidence_thresh);
        let refit_agrees = self.second_opinion_differs() == Some(false);
        if p.method == Method::Paper && !unresolved.is_empty() && !refit_agrees {
            return format!(
                "{} candidate{} passed every test but c_k, under confidence_thresh {} ({}): the paper's labelling scores each candidate alone, and one beside a source not yet resolved is pulled off its own by that source's counts; set estimate.method = \"refit\", which fits the candidates together",
                unresolved.len(),
                if unresolved.len() == 1 { "" } else { "s" },
                p.confidence_thresh,
                unresolved.join("; "),
            );
        }
        // A second opinion that agrees has already run the refit: it found nothing more.
        let refit = match p.method {
            Method::Refit => "",
            _ if refit_agrees => {
                "; the refit's second opinion, on the same readings, found no more sources either"
            }
            _ => {
                "; the refit (estimate.method = \"refit\") finds sources this method's labelling misses"
            }
        };
        format!(
            "there may be sources not found yet (more passes, more particles) or a distributed source the point model does not fit{refit}"
        )
    }

    /// Three or more point sources resolved in a row, with lines not among the models: a
    /// wall, a pipe or a row of drums comes out as a row of points (the Fig. 7 wall with
    /// points only: three points along it, F1 0.67; with lines, one source, F1 1.00), so
    /// say how to try a line. A row: a middle source between two others, each within
    /// `ROW_GAP` fusion ranges of it, and off the line through them by under `ROW_OFF`
    /// bandwidths.
    fn row_of_points_note(&self) -> Option<String> {
        let p = self.params();
        if p.source_models.contains(&SourceModel::Line) {
            return None;
        }
        let points: Vec<&Candidate> = self
            .resolved_records()
            .iter()
            .filter(|c| c.source.extent.is_none())
            .collect();
        let row = points.iter().find_map(|m| {
            let neighbours: Vec<&Candidate> = points
                .iter()
                .copied()
                .filter(|o| {
                    !std::ptr::eq(*o, *m)
                        && o.source.distance(&m.source) <= ROW_GAP * p.fusion_range_m
                })
                .collect();
            neighbours.iter().enumerate().find_map(|(k, a)| {
                let off = ROW_OFF * p.bandwidth_m;
                neighbours[k + 1..]
                    .iter()
                    .find(|b| {
                        between(
                            &a.source.position,
                            &m.source.position,
                            &b.source.position,
                            off,
                        )
                    })
                    .map(|b| [a.id, m.id, b.id])
            })
        })?;
        let numbers: Vec<String> = row.iter().map(usize::to_string).collect();
        Some(format!(
            "resolved sources {} lie in a row, as one bulk source (a wall, a pipe, a row of drums) does when the model has only points; to test for one, set estimate.source_models = [\"point\", \"line\"] (the refit keeps a line only where it explains the readings better)",
            numbers.join(", ")
        ))
    }

    /// An estimate that resolved nothing rules out only sources over the reporting
    /// threshold: on a drive whose readings lie 140 m apart that is over a curie (the
    /// Safecast drives: 260 uCi to 1.3 Ci), so "0 sources" must not read as "a clean site".
    fn empty_result_note(&self) -> Option<String> {
        if self.stats().estimates == 0 || !self.resolved().is_empty() {
            return None;
        }
        Some(format!(
            "no source resolved, and only sources of estimate.source_thresh_uci {:.1} uCi or more are reported (by default the weakest that one reading detects from the worst place between the survey's lines): this result rules out no weaker source, nor one far from the track; to look for weaker sources lower estimate.source_thresh_uci (a candidate must still fit the readings), or survey lower, slower or along closer lines",
            self.params().source_thresh_uci
        ))
    }

    /// Far more readings of 0 counts than the model expects: a channel that drops out (stuck
    /// at 0, a loose connector, a lock-up) reads low, and the outlier screen catches only the
    /// zeros next to a source, where they contradict their neighbours; between sources a
    /// zero is as likely as background allows, and only their number tells.
    fn dropout_note(&self) -> Option<String> {
        let z = self.stats().zeros;
        if !z.beyond_poisson() {
            return None;
        }
        let sd = z.variance.sqrt();
        // The zeros counted: those the screen took out have a warning of their own.
        let lines: Vec<String> = self
            .evidence
            .kept_recent()
            .filter(|r| r.counts == 0 && r.line > 0)
            .take(NAMED_OUTLIERS)
            .map(|r| format!("line {}", r.line))
            .collect();
        let named = if lines.is_empty() {
            String::new()
        } else {
            format!(" (the first: {})", lines.join(", "))
        };
        let expected = if z.expected < 0.05 {
            "next to none".to_string()
        } else {
            format!("{:.1} (+- {sd:.1})", z.expected)
        };
        Some(format!(
            "{} readings read 0 counts where the background, the sources found and their neighbouring readings expect {expected}{named}: {}",
            z.seen,
            self.dropout_advice()
        ))
    }

    /// Readings that scatter about the fit near the sources, where a position error moves
    /// the counts most, as positions off by some distance would (`estimate::position_error`):
    /// the fit takes the scatter for sources, and splits or drops real ones.
    fn position_error_note(&self) -> Option<String> {
        let stated = self.params().position_error_m;
        // Read by the run's own fit (a refit run), or by the refit's second opinion on a
        // paper or naive run, whose labelling weighs only a stated error.
        let (sd, weighing) = match (self.stats().position_error_m, &self.second_opinion) {
            (Some(sd), _) => {
                // A stated error is the fit's own when larger (`Localizer::position_variance`).
                let state_it = if stated < sd {
                    "; if the positions' accuracy is known, set estimate.position_error_m to it (a scatter read among ghosts reads low)"
                } else {
                    ""
                };
                let weighed = sd.max(stated);
                (
                    sd,
                    format!(
                        "The fit weighs the readings for {weighed:.2} m, trusting their counts less where they change fastest with position{state_it}"
                    ),
                )
            }
            (None, Some(opinion)) => (
                opinion.position_error_m?,
                "The refit's second opinion read it; this run's labelling weighs only a stated error: set estimate.method = \"refit\" (the default), or estimate.position_error_m to the positions' accuracy".to_string(),
            ),
            (None, None) => return None,
        };
        Some(format!(
            "the readings scatter about the fitted sources as if their positions were off by about {sd:.2} m (counting noise alone cannot: the scatter grows where the counts change fastest with position, beside the sources): a position error (GPS, odometry, a clock offset between the detector and the positions) makes ghosts beside real sources or leaves them unresolved, and the strengths rough. {weighing}; better, give the readings better positions (RTK GPS, a surveyed track, the clocks synchronised), or survey higher, where a position error moves the counts less"
        ))
    }

    /// `DROPOUT_ADVICE`, and what the fit made of the zeros when it weighed them.
    fn dropout_advice(&self) -> String {
        match self.stats().dropout_share {
            Some(share) => format!(
                "{DROPOUT_ADVICE} (the fit took {:.0} % of the readings as dropped out, and counted each 0 left in by its odds of being a real count)",
                100.0 * share
            ),
            None => DROPOUT_ADVICE.to_string(),
        }
    }

    /// Candidates left open (neither resolved nor rejected) inside the area for which `keep`
    /// holds, as "#id strength, c_k" for a warning.
    fn open_candidates(&self, keep: impl Fn(&Candidate) -> bool) -> Vec<String> {
        self.candidates()
            .iter()
            .filter(|c| c.status == Status::Candidate && !c.at_boundary && keep(c))
            .map(|c| {
                format!(
                    "#{} {:.1} uCi, c_k {:.2}",
                    c.id, c.source.strength_uci, c.confidence
                )
            })
            .collect()
    }
}

/// Gaps between the points a line source comes out as, in fusion ranges: 0.9-1.4 measured
/// (the Fig. 7 wall, a fresh 8 m line). Point sources a row of three at 2 ranges did
/// happen (`table1-4src` seed 27: 5.8 and 3.9 m apart, 3 m range), so no wider.
const ROW_GAP: f64 = 1.5;

/// How far off the line through its neighbours a middle point may be, in bandwidths (the
/// lines measured: under 0.05).
const ROW_OFF: f64 = 0.25;

/// Whether `m` lies between `a` and `b` (its projection inside the segment) and within
/// `off` of the line through them.
fn between(a: &[f64], m: &[f64], b: &[f64], off: f64) -> bool {
    let (mut along, mut len2, mut from_a2) = (0.0, 0.0, 0.0);
    for ((&a, &m), &b) in a.iter().zip(m).zip(b) {
        along += (b - a) * (m - a);
        len2 += (b - a) * (b - a);
        from_a2 += (m - a) * (m - a);
    }
    // `m`'s squared distance from the line: its distance from `a` less the part along it.
    len2 > 0.0 && (0.0..=len2).contains(&along) && from_a2 - along * along / len2 <= off * off
}

#[cfg(test)]
pub(super) mod tests {
    use super::between;
    use crate::engine::{EngineConfig, Localizer, Params, SurveyShape};
    use crate::model::{Detector, Geometry};

    #[test]
    fn a_point_is_between_two_others_only_inside_their_segment_and_near_its_line() {
        let (a, b) = ([0.0, 0.0], [4.0, 0.0]);
        assert!(between(&a, &[2.0, 0.2], &b, 0.25));
        assert!(!between(&a, &[2.0, 0.3], &b, 0.25), "off the line");
        assert!(!between(&a, &[5.0, 0.0], &b, 0.25), "beyond an end");
        assert!(!between(&a, &[-0.1, 0.0], &b, 0.25), "before the start");
        assert!(between(
            &[0.0, 0.0, 0.0],
            &[1.0, 1.0, 1.1],
            &[2.0, 2.0, 2.0],
            0.25
        ));
        assert!(!between(&a, &a, &a, 1.0), "no segment");
    }

    fn engine(side_m: f64, particles: usize) -> Localizer {
        let mut params = Params::derive(SurveyShape {
            area_m2: side_m * side_m,
            spacing_m: 2.0,
            peak_excess_cps: Some(1000.0),
            ..SurveyShape::unit_room()
        });
        params.particles = particles;
        Localizer::new(EngineConfig {
            geometry: Geometry::Ground,
            area_min: vec![0.0, 0.0],
            area_max: vec![side_m, side_m],
            detector: Detector {
                efficiency: 1e-3,
                background_cps: 2.0,
            },
            params,
            seed: 1,
            prior: None,
        })
    }

    /// The first warning that mentions `needle`.
    fn warning(e: &Localizer, needle: &str) -> Option<String> {
        e.warnings().into_iter().find(|w| w.contains(needle))
    }

    #[test]
    fn readings_whose_positions_are_off_are_said_with_the_error_they_show() {
        use crate::engine::tests::{engine, positions_off};
        use crate::estimate::labeling::Method;
        // A Table I scene of three sources, its positions said off by a normal of `sd`.
        let solved = |sd: f64| {
            let (mut e, passes, _) = engine(3, 4, Method::Refit, 21);
            let passes = if sd > 0.0 {
                positions_off(passes, sd, 5)
            } else {
                passes
            };
            e.solve(&passes);
            e
        };
        let exact = solved(0.0);
        assert_eq!(exact.stats().position_error_m, None);
        assert_eq!(warning(&exact, "positions were off"), None);
        let off = solved(0.2);
        let sd = off.stats().position_error_m.expect("0.2 m stands out");
        assert!((0.1..0.4).contains(&sd), "{sd}");
        let w = warning(&off, "positions were off").expect("said");
        assert!(
            w.contains(&format!("off by about {sd:.2} m")) && w.contains("RTK GPS"),
            "{w}"
        );
    }

    #[test]
    fn counts_left_unexplained_point_a_paper_run_to_the_refit_and_a_refit_run_to_more_data() {
        use crate::estimate::labeling::Method;
        let advice = |method| {
            let mut e = engine(20.0, 1000);
            let mut params = e.params().clone();
            params.method = method;
            e.set_params(params).expect("valid parameters");
            e.unexplained_advice()
        };
        for method in [Method::Paper, Method::Naive] {
            let a = advice(method);
            assert!(a.contains("estimate.method = \"refit\""), "{method:?}: {a}");
            assert!(a.contains("more passes"), "{method:?}: {a}");
        }
        let a = advice(Method::Refit);
        assert!(!a.contains("estimate.method"), "{a}");
        assert!(a.contains("more passes, more particles"), "{a}");
        // A paper run whose second opinion agreed: the refit found nothing more.
        let mut e = engine(20.0, 1000);
        let mut params = e.params().clone();
        params.method = Method::Naive;
        e.set_params(params).expect("valid parameters");
        e.second_opinion = Some(Default::default());
        let a = e.unexplained_advice();
        assert!(!a.contains("finds sources this method"), "{a}");
        assert!(a.contains("second opinion"), "{a}");
        // A paper run's open candidate under c_k points to the refit, unless the refit's
        // second opinion agreed with the run.
        let mut params = e.params().clone();
        params.method = Method::Paper;
        e.set_params(params).expect("valid parameters");
        e.candidates = vec![crate::estimate::labeling::Candidate {
            id: 3,
            source: crate::model::Source::ground(5.0, 5.0, 40.0),
            support: 50,
            confidence: 0.1,
            status: crate::estimate::labeling::Status::Candidate,
            at_boundary: false,
        }];
        e.second_opinion = None;
        let a = e.unexplained_advice();
        assert!(
            a.contains("#3 40.0 uCi, c_k 0.10") && a.contains("refit"),
            "{a}"
        );
        e.second_opinion = Some(Default::default());
        let a = e.unexplained_advice();
        assert!(!a.contains("#3") && a.contains("second opinion"), "{a}");
    }

    #[test]
    fn an_empty_result_names_the_reporting_threshold_and_a_found_source_silences_it() {
        let note = |e: &Localizer| warning(e, "no source resolved");
        let mut e = engine(20.0, 1000);
        // Before any estimate there is no result to qualify.
        assert_eq!(note(&e), None);
        e.stats.estimates = 1;
        let w = note(&e).expect("an estimate that resolved nothing");
        let thresh = format!(
            "estimate.source_thresh_uci {:.1} uCi",
            e.params().source_thresh_uci
        );
        assert!(
            w.contains(&thresh) && w.contains("lower estimate.source_thresh_uci"),
            "{w}"
        );
        e.resolved
            .push(crate::model::Source::ground(5.0, 5.0, 40.0));
        assert_eq!(note(&e), None);
    }

    /// An engine that took readings of `counts[k]` every 0.09 m along a line, 5 s each
    /// (line k + 1), and its checksum and zero tally after them.
    pub(in crate::engine) fn read(counts: &[u64]) -> Localizer {
        let mut e = engine(20.0, 200);
        for (k, &c) in counts.iter().enumerate() {
            let mut r = crate::readings::Reading::new(
                5.0 * k as f64,
                [0.5 + 0.09 * k as f64, 10.0, 1.0],
                c,
                5.0,
            );
            r.line = k as u64 + 1;
            e.observe(&r);
        }
        e.update_checksum();
        e
    }

    #[test]
    fn zeros_the_model_and_the_neighbours_do_not_expect_are_said_as_a_channel_dropping_out() {
        let dropout = |e: &Localizer| warning(e, "read 0 counts");
        // Background 2 cps over 5 s: 10 counts a reading, and every fifth reads 0.
        let stuck: Vec<u64> = (0..200).map(|k| if k % 5 == 2 { 0 } else { 10 }).collect();
        let e = read(&stuck);
        assert_eq!(e.stats().zeros.seen, 40);
        let w = dropout(&e).expect("40 zeros where next to none are expected");
        assert!(
            w.starts_with("40 readings read 0 counts where the background, the sources found and their neighbouring readings expect 0.1")
                && w.contains("(the first: line 3, line 8, line 13"),
            "{w}"
        );
        // A stretch where the background is far under the model's (0.5 counts a reading):
        // its zeros are what its neighbours expect, though the model expects none.
        let varying: Vec<u64> = (0..200)
            .map(|k| if k < 100 { (k % 2) as u64 } else { 10 })
            .collect();
        let e = read(&varying);
        let z = e.stats().zeros;
        assert_eq!(z.seen, 50);
        assert!(z.expected > 45.0, "{z:?}");
        assert_eq!(dropout(&e), None);
        // Zeros as counting noise allows, none.
        assert_eq!(dropout(&read(&[10; 200])), None);
    }

    #[test]
    fn too_few_particles_per_fusion_range_is_said_with_advice_that_can_be_followed() {
        let sparse = |e: &Localizer| warning(e, "particles per fusion range");
        assert_eq!(sparse(&engine(20.0, 1000)), None);
        // 17.7 a fusion range on a 40 m square (the shipped survey): enough for the refit,
        // not for the paper's labelling.
        let mut e = engine(40.0, 1000);
        assert_eq!(sparse(&e), None);
        let mut params = e.params().clone();
        params.method = crate::estimate::labeling::Method::Paper;
        e.set_params(params).expect("valid parameters");
        let w = sparse(&e).expect("a paper run at 17.7 a fusion range");
        assert!(
            w.contains("only 17.7 particles") && w.contains("needs 30"),
            "{w}"
        );
        let w = sparse(&engine(200.0, 1000)).expect("a 200 m square with 1000 particles");
        assert!(w.contains("raise filter.particles to"), "{w}");
        let w = sparse(&engine(20_000.0, 1000)).expect("a 20 km square");
        assert!(w.contains("more than radloc holds"), "{w}");
        assert!(!w.contains("raise filter.particles"), "{w}");
    }
}
