//! `radloc bench clustering`: the paper's three clustering methods side by side, F1 and
//! runtime, on Table I scenes at growing particle counts (the default method, refit).

use std::fmt::Write as _;

use rayon::prelude::*;
use serde::Serialize;

use super::scene::{Protocol, run, scene, trial_params};
use super::table1::{MethodStats, Sums};
use crate::estimate::clustering::Clustering;
use crate::estimate::labeling::Method;

const CLUSTERINGS: [Clustering; 3] = [
    Clustering::MeanShift,
    Clustering::Hierarchical,
    Clustering::ParticleId,
];

/// One source count at one particle count: each clustering's means over the runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub sources: usize,
    pub steps: usize,
    pub particles: usize,
    pub mean_shift: MethodStats,
    pub hierarchical: MethodStats,
    pub particle_id: MethodStats,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    pub runs: usize,
    pub seed: u64,
    pub rows: Vec<Row>,
}

/// Time steps for a source count, as Table I uses them.
fn steps_for(sources: usize) -> usize {
    match sources {
        1 => 3,
        2 | 3 => 4,
        4 => 4,
        _ => 5,
    }
}

/// Run every (sources, particles) pair with all three clusterings on the same scenes.
pub fn run_table(
    sources: &[usize],
    particles: &[usize],
    runs: usize,
    seed: u64,
    progress: &(dyn Fn() + Sync),
) -> Table {
    let mut rows = Vec::new();
    for &n in sources {
        let steps = steps_for(n);
        let protocol = Protocol::scaled_for(n);
        for &count in particles {
            let per_trial: Vec<[Sums; 3]> = (0..runs as u64)
                .into_par_iter()
                .map(|i| {
                    let mut out: [Sums; 3] = Default::default();
                    if let Some((truth, readings)) = scene(&protocol, n, steps, seed + i) {
                        for (k, clustering) in CLUSTERINGS.into_iter().enumerate() {
                            let mut params =
                                trial_params(&protocol, &readings, steps, Method::Refit);
                            params.particles = count;
                            params.clustering = clustering;
                            let started = std::time::Instant::now();
                            let t = run(&protocol, &truth, &readings, params, seed + i);
                            out[k].record(&t, started.elapsed().as_secs_f64());
                        }
                    }
                    progress();
                    out
                })
                .collect();
            let mut totals: [Sums; 3] = Default::default();
            for t in &per_trial {
                for k in 0..3 {
                    totals[k].add(&t[k]);
                }
            }
            rows.push(Row {
                sources: n,
                steps,
                particles: count,
                mean_shift: totals[0].finish(),
                hierarchical: totals[1].finish(),
                particle_id: totals[2].finish(),
            });
        }
    }
    Table { runs, seed, rows }
}

impl Table {
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Clustering methods, refit labeling, {} scenes per row (seeds {}..{}); F1 and mean run time",
            self.runs,
            self.seed,
            self.seed + self.runs as u64 - 1
        );
        let _ = writeln!(
            s,
            "{:<5} {:>9} | {:^18} | {:^18} | {:^18}",
            "srcs", "particles", "mean-shift", "hierarchical", "particle-id"
        );
        for r in &self.rows {
            let cell = |m: &MethodStats| format!("{:.3} {:>9.1} ms", m.f1, m.runtime_ms);
            let _ = writeln!(
                s,
                "{:<5} {:>9} | {:>18} | {:>18} | {:>18}",
                r.sources,
                r.particles,
                cell(&r.mean_shift),
                cell(&r.hierarchical),
                cell(&r.particle_id)
            );
        }
        let _ = writeln!(
            s,
            "Scenes as in `radloc bench table1` (20 m square; 24 m and 28 m for 6 and 8 sources). Run time: one whole run (filter, clustering, refit, labeling), with rayon on all cores."
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_three_clusterings_find_the_sources_of_a_small_table() {
        let t = run_table(&[3], &[1000], 4, 1, &|| {});
        let r = &t.rows[0];
        for (name, m) in [
            ("mean-shift", &r.mean_shift),
            ("hierarchical", &r.hierarchical),
            ("particle-id", &r.particle_id),
        ] {
            assert_eq!(m.runs, 4);
            assert!(m.f1 >= 0.9, "{name}: F1 {}", m.f1);
        }
    }
}
