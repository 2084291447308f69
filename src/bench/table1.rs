//! `radloc bench table1`: the paper's Table I, re-run with every method on the same scenes,
//! beside the published values.

use std::fmt::Write as _;

use rayon::prelude::*;
use serde::Serialize;

use super::scene::{Protocol, run, scene, trial_params};
use crate::estimate::labeling::Method;

/// One row of the paper: a source count and a time-step setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowSpec {
    pub sources: usize,
    pub steps: usize,
}

/// Published F1 of a row: (naive, proposed), when the paper has that row.
pub fn published(row: RowSpec) -> Option<Published> {
    let p = |steps_naive, f1_naive, steps, iterations, error, precision, recall, f1| Published {
        naive_steps: steps_naive,
        naive_f1: f1_naive,
        steps,
        iterations,
        error,
        precision,
        recall,
        f1,
    };
    match (row.sources, row.steps) {
        (1, 2) => Some(p(4, 0.980, 2, 1.0, 0.163, 0.99, 0.99, 0.990)),
        (1, 3) => Some(p(4, 0.980, 3, 1.0, 0.147, 0.99, 1.0, 0.995)),
        (2, 3) => Some(p(4, 0.949, 3, 1.11, 0.289, 0.975, 0.975, 0.975)),
        (2, 4) => Some(p(4, 0.949, 4, 1.07, 0.277, 0.995, 0.975, 0.985)),
        (3, 4) => Some(p(4, 0.755, 4, 1.67, 0.742, 0.964, 0.9663, 0.965)),
        (3, 5) => Some(p(5, 0.785, 5, 1.63, 0.748, 0.9766, 0.973, 0.975)),
        (4, 4) => Some(p(5, 0.545, 4, 2.75, 1.214, 0.9629, 0.9408, 0.952)),
        _ => None,
    }
}

/// The paper's numbers for a row (its "proposed" columns, and its naive F1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Published {
    pub naive_steps: usize,
    pub naive_f1: f64,
    pub steps: usize,
    pub iterations: f64,
    pub error: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

/// The paper's rows, and rows beyond it for larger source counts.
pub fn rows_for(sources: &[usize]) -> Vec<RowSpec> {
    let mut rows = Vec::new();
    for &n in sources {
        let steps: &[usize] = match n {
            1 => &[2, 3],
            2 => &[3, 4],
            3 => &[4, 5],
            4 => &[4],
            _ => &[5],
        };
        rows.extend(steps.iter().map(|&s| RowSpec {
            sources: n,
            steps: s,
        }));
    }
    rows
}

/// Means over the runs of one method on one row.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct MethodStats {
    pub runs: usize,
    pub iterations: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Root mean square position error over all matched sources (metres).
    pub position_rmse_m: f64,
    /// Mean relative strength error over matched sources.
    pub strength_rel_error: f64,
    /// The paper's `eps = sqrt(dpos^2 + dstr^2)` with metres and uCi, RMS over matched sources.
    pub paper_error: f64,
    /// Mean wall time of one run (milliseconds).
    pub runtime_ms: f64,
    /// The refit's second opinion on a paper or naive run (`None` for the refit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub second_opinion: Option<OpinionStats>,
}

/// How well the second opinion's warning tells a wrong run from a right one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OpinionStats {
    /// Runs under F1 1, and how many of them it warned about.
    pub wrong: usize,
    pub wrong_warned: usize,
    /// Runs at F1 1, and how many of them it warned about (false alarms).
    pub right: usize,
    pub right_warned: usize,
}

impl OpinionStats {
    const NONE: OpinionStats = OpinionStats {
        wrong: 0,
        wrong_warned: 0,
        right: 0,
        right_warned: 0,
    };

    /// Count one run: whether it was wrong (F1 under 1), and whether the opinion warned.
    fn count(&mut self, wrong: bool, warned: bool) {
        let warned = usize::from(warned);
        if wrong {
            self.wrong += 1;
            self.wrong_warned += warned;
        } else {
            self.right += 1;
            self.right_warned += warned;
        }
    }

    fn add(&mut self, o: &OpinionStats) {
        self.wrong += o.wrong;
        self.wrong_warned += o.wrong_warned;
        self.right += o.right;
        self.right_warned += o.right_warned;
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub sources: usize,
    pub steps: usize,
    pub side_m: f64,
    pub particles: usize,
    pub naive: MethodStats,
    pub paper: MethodStats,
    pub refit: MethodStats,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub published: Option<Published>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    pub runs: usize,
    pub seed: u64,
    pub protocol: Protocol,
    pub rows: Vec<Row>,
}

/// Per-trial accumulators, summed across rayon workers in trial order.
#[derive(Debug, Clone, Default)]
pub(crate) struct Sums {
    runs: usize,
    iterations: f64,
    precision: f64,
    recall: f64,
    f1: f64,
    pos2: f64,
    rel: f64,
    paper2: f64,
    matched: usize,
    runtime_s: f64,
    /// The second opinions made (paper and naive runs).
    opinions: Option<OpinionStats>,
}

impl Sums {
    /// Count one trial that took `runtime_s`.
    pub(crate) fn record(&mut self, t: &super::scene::Trial, runtime_s: f64) {
        self.runtime_s += runtime_s;
        self.runs += 1;
        self.iterations += t.iterations as f64;
        self.precision += t.score.precision;
        self.recall += t.score.recall;
        self.f1 += t.score.f1;
        let m = t.score.matched as f64;
        self.matched += t.score.matched;
        self.pos2 += t.score.position_rmse_m.unwrap_or(0.0).powi(2) * m;
        self.rel += t.score.strength_rel_error.unwrap_or(0.0) * m;
        self.paper2 += t.score.paper_error.unwrap_or(0.0).powi(2) * m;
        if let Some(differs) = t.second_opinion_differs {
            let o = self.opinions.get_or_insert(OpinionStats::NONE);
            o.count(t.score.f1 < 1.0, differs);
        }
    }

    pub(crate) fn finish(&self) -> MethodStats {
        let r = self.runs.max(1) as f64;
        let m = self.matched.max(1) as f64;
        MethodStats {
            runs: self.runs,
            iterations: self.iterations / r,
            precision: self.precision / r,
            recall: self.recall / r,
            f1: self.f1 / r,
            position_rmse_m: (self.pos2 / m).sqrt(),
            strength_rel_error: self.rel / m,
            paper_error: (self.paper2 / m).sqrt(),
            runtime_ms: self.runtime_s * 1e3 / r,
            second_opinion: self.opinions,
        }
    }

    pub(crate) fn add(&mut self, o: &Sums) {
        self.runs += o.runs;
        self.iterations += o.iterations;
        self.precision += o.precision;
        self.recall += o.recall;
        self.f1 += o.f1;
        self.pos2 += o.pos2;
        self.rel += o.rel;
        self.paper2 += o.paper2;
        self.matched += o.matched;
        self.runtime_s += o.runtime_s;
        if let Some(theirs) = &o.opinions {
            self.opinions.get_or_insert(OpinionStats::NONE).add(theirs);
        }
    }
}

const METHODS: [Method; 3] = [Method::Naive, Method::Paper, Method::Refit];

/// One trial: the same scene for all three methods.
fn trial(protocol: &Protocol, row: RowSpec, seed: u64) -> [Sums; 3] {
    let mut out: [Sums; 3] = Default::default();
    let Some((truth, readings)) = scene(protocol, row.sources, row.steps, seed) else {
        return out;
    };
    for (k, method) in METHODS.into_iter().enumerate() {
        let params = trial_params(protocol, &readings, row.steps, method);
        let started = std::time::Instant::now();
        let t = run(protocol, &truth, &readings, params, seed);
        out[k].record(&t, started.elapsed().as_secs_f64());
    }
    out
}

/// Run every row: `runs` scenes each, seeds `seed..seed + runs`, in parallel. `progress` is
/// called once per finished trial.
pub fn run_table(rows: &[RowSpec], runs: usize, seed: u64, progress: &(dyn Fn() + Sync)) -> Table {
    let rows = rows
        .iter()
        .map(|&row| {
            let protocol = Protocol::scaled_for(row.sources);
            let per_trial: Vec<[Sums; 3]> = (0..runs as u64)
                .into_par_iter()
                .map(|i| {
                    let r = trial(&protocol, row, seed + i);
                    progress();
                    r
                })
                .collect();
            let mut totals: [Sums; 3] = Default::default();
            for t in &per_trial {
                for k in 0..3 {
                    totals[k].add(&t[k]);
                }
            }
            Row {
                sources: row.sources,
                steps: row.steps,
                side_m: protocol.side_m,
                particles: protocol.particles,
                naive: totals[0].finish(),
                paper: totals[1].finish(),
                refit: totals[2].finish(),
                published: published(row),
            }
        })
        .collect();
    Table {
        runs,
        seed,
        protocol: Protocol::table1(),
        rows,
    }
}

impl Table {
    /// The table in the paper's layout, with the published values beside.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Table I, re-run: {} scenes per row (seeds {}..{}), same scenes for every method",
            self.runs,
            self.seed,
            self.seed + self.runs as u64 - 1
        );
        let _ = writeln!(
            s,
            "{:<5} {:>5} | {:^25} | {:^30} | {:^30} | {:^22}",
            "srcs",
            "steps",
            "naive (Rao et al.)",
            "paper (as published)",
            "refit (radloc default)",
            "published (proposed)"
        );
        let _ = writeln!(
            s,
            "{:<5} {:>5} | {:>5} {:>5} {:>5} {:>7} | {:>4} {:>5} {:>5} {:>5} {:>7} | {:>4} {:>5} {:>5} {:>5} {:>7} | {:>4} {:>5} {:>5} {:>5}",
            "",
            "",
            "P",
            "R",
            "F1",
            "err m",
            "it",
            "P",
            "R",
            "F1",
            "err m",
            "it",
            "P",
            "R",
            "F1",
            "err m",
            "it",
            "err",
            "F1",
            "nv F1"
        );
        for r in &self.rows {
            let m = |x: &MethodStats, it: bool| {
                let head = if it {
                    format!("{:>4.2} ", x.iterations)
                } else {
                    String::new()
                };
                format!(
                    "{head}{:>5.3} {:>5.3} {:>5.3} {:>7.3}",
                    x.precision, x.recall, x.f1, x.position_rmse_m
                )
            };
            let published = r
                .published
                .map(|p| {
                    format!(
                        "{:>4.2} {:>5.3} {:>5.3} {:>5.3}",
                        p.iterations, p.error, p.f1, p.naive_f1
                    )
                })
                .unwrap_or_else(|| format!("{:>22}", "(beyond the paper)"));
            let _ = writeln!(
                s,
                "{:<5} {:>5} | {} | {} | {} | {}",
                r.sources,
                r.steps,
                m(&r.naive, false),
                m(&r.paper, true),
                m(&r.refit, true),
                published
            );
        }
        let _ = writeln!(s);
        for (name, pick) in [
            (
                "paper",
                (|r: &Row| r.paper.second_opinion) as fn(&Row) -> Option<OpinionStats>,
            ),
            ("naive", |r: &Row| r.naive.second_opinion),
        ] {
            let mut all = OpinionStats::NONE;
            for o in self.rows.iter().filter_map(pick) {
                all.add(&o);
            }
            if all != OpinionStats::NONE {
                let _ = writeln!(
                    s,
                    "Second opinion on the {name} runs (the refit's selection beside their sources): warned on {} of {} runs under F1 1, and on {} of {} at F1 1.",
                    all.wrong_warned, all.wrong, all.right_warned, all.right
                );
            }
        }
        let p = &self.protocol;
        let _ = writeln!(
            s,
            "Scenes: {} m square ({:.0} m for 6, {:.0} m for 8 sources, same reading spacing and particle density), {} m lawnmower, detector at {} m, E = {}, B = {} cps, {} particles; sources >= {} m apart and {} m inside, {}-{} uCi.",
            p.side_m,
            Protocol::scaled_for(6).side_m,
            Protocol::scaled_for(8).side_m,
            p.spacing_m,
            p.height_m,
            p.efficiency,
            p.background_cps,
            p.particles,
            p.min_separation_m,
            p.margin_m,
            p.strength_uci[0],
            p.strength_uci[1]
        );
        let _ = writeln!(
            s,
            "Matching: one-to-one, closest pair first, within {} m. P, R, F1: means over scenes. err m: RMS position error of matched sources, metres. it: mean outer-loop iterations.",
            p.match_radius_m
        );
        let _ = writeln!(
            s,
            "The paper's error eps^2 = dpos^2 + dstr^2 mixes units (its text says cm and uCi); --json gives it as sqrt(dpos_m^2 + dstr_uCi^2) and the relative strength error separately."
        );
        let _ = writeln!(
            s,
            "Published 'nv F1': the paper's naive F1 for that source count (its naive rows used 4-5 time steps)."
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_follow_the_paper_and_extend_it() {
        let rows = rows_for(&[1, 2, 3, 4, 6]);
        let steps: Vec<(usize, usize)> = rows.iter().map(|r| (r.sources, r.steps)).collect();
        assert_eq!(
            steps,
            vec![
                (1, 2),
                (1, 3),
                (2, 3),
                (2, 4),
                (3, 4),
                (3, 5),
                (4, 4),
                (6, 5)
            ]
        );
        assert!(
            published(RowSpec {
                sources: 6,
                steps: 5
            })
            .is_none()
        );
        assert_eq!(
            published(RowSpec {
                sources: 4,
                steps: 4
            })
            .unwrap()
            .f1,
            0.952
        );
    }

    #[test]
    fn the_table_is_deterministic_for_a_seed_and_puts_refit_ahead_of_naive() {
        let rows = [RowSpec {
            sources: 3,
            steps: 4,
        }];
        let a = run_table(&rows, 4, 100, &|| {});
        let b = run_table(&rows, 4, 100, &|| {});
        let strip = |t: &Table| {
            t.rows
                .iter()
                .map(|r| (r.naive.f1, r.paper.f1, r.refit.f1, r.refit.position_rmse_m))
                .collect::<Vec<_>>()
        };
        assert_eq!(strip(&a), strip(&b));
        assert_eq!(a.rows[0].refit.runs, 4);
        assert!(a.rows[0].refit.f1 >= a.rows[0].naive.f1);
        assert!(a.render().contains("0.965"));
    }

    #[test]
    fn the_table_counts_how_often_the_second_opinion_warns_on_wrong_and_right_runs() {
        // 3 sources in 4 steps: the paper's and the naive labelling are wrong on some of
        // 12 scenes (seed 1: F1 0.957 and 0.953 a row over 100).
        let rows = [RowSpec {
            sources: 3,
            steps: 4,
        }];
        let t = run_table(&rows, 12, 1, &|| {});
        let row = &t.rows[0];
        assert_eq!(
            row.refit.second_opinion, None,
            "the refit has no second opinion"
        );
        for o in [row.paper.second_opinion, row.naive.second_opinion] {
            let o = o.expect("made on paper and naive runs");
            assert_eq!(o.wrong + o.right, 12);
            assert!(o.wrong > 0, "no wrong run to warn about: {o:?}");
            assert!(
                o.wrong_warned * 2 > o.wrong,
                "misses most wrong runs: {o:?}"
            );
            assert!(o.right_warned * 10 <= o.right, "false alarms: {o:?}");
        }
        assert!(t.render().contains("Second opinion on the paper runs"));
    }

    #[test]
    fn larger_scenes_keep_the_reading_spacing_and_particle_density() {
        let p6 = Protocol::scaled_for(6);
        let p8 = Protocol::scaled_for(8);
        assert_eq!((p6.side_m, p8.side_m), (24.0, 28.0));
        assert!((p8.particles as f64 / (p8.side_m * p8.side_m) - 2.5).abs() < 0.01);
        assert_eq!(Protocol::scaled_for(3), Protocol::table1());
    }
}
