//! `radloc bench init MISSION`: what guided initialization buys (the paper's Fig. 10(b)):
//! the mission's scene with particles drawn uniformly and, when it names a point cloud, from
//! the cloud, at growing particle counts. F1, position error and run time side by side;
//! run it on a 2-D mission and on a 3-D one to see the parameter space grow.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::app::replay::{ReplayOptions, prepare};
use crate::engine::Localizer;
use crate::estimate::labeling::Method;
use crate::score::score;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub particles: usize,
    /// "uniform" or "point-cloud".
    pub init: String,
    pub method: String,
    pub runs: usize,
    pub f1: f64,
    /// RMS 3-D position error of matched sources (metres).
    pub position_rmse_m: f64,
    /// Mean run time (milliseconds) and per reading assimilated (microseconds).
    pub runtime_ms: f64,
    pub us_per_reading: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    pub mission: String,
    /// Parameters per hypothesis: position dimensions and strength.
    pub parameters: usize,
    pub rows: Vec<Row>,
}

/// Run the mission for seeds `seed..seed + runs` at each particle count, with each
/// initialization it allows, under `method`.
pub fn run_table(
    mission: &Path,
    particles: &[usize],
    method: Method,
    runs: usize,
    seed: u64,
    progress: &dyn Fn(),
) -> anyhow::Result<Table> {
    let mut rows = Vec::new();
    let mut name = String::new();
    let mut parameters = 0;
    for &count in particles {
        for guided in [false, true] {
            let (mut f1, mut pos2, mut matched, mut secs, mut readings) = (0.0, 0.0, 0, 0.0, 0);
            let mut ran = 0;
            for s in seed..seed + runs as u64 {
                let prep = prepare(&ReplayOptions {
                    mission: mission.to_path_buf(),
                    seed: Some(s),
                    ..ReplayOptions::default()
                })?;
                if guided && prep.config.prior.is_none() {
                    break;
                }
                name = prep.mission.name.clone();
                parameters = prep.config.geometry.param_dims();
                let mut config = prep.config.clone();
                config.params.particles = count;
                config.params.method = method;
                if !guided {
                    config.prior = None;
                }
                let started = std::time::Instant::now();
                let outcome = Localizer::new(config).solve(&prep.passes);
                secs += started.elapsed().as_secs_f64();
                readings += outcome.stats.assimilated;
                if let Some(truth) = &prep.truth {
                    let found: Vec<_> = outcome.resolved.iter().map(|c| c.source.clone()).collect();
                    let sc = score(&found, truth, prep.mission.match_radius_m);
                    f1 += sc.f1;
                    pos2 += sc.position_rmse_m.unwrap_or(0.0).powi(2) * sc.matched as f64;
                    matched += sc.matched;
                }
                ran += 1;
                progress();
            }
            if ran == 0 {
                continue;
            }
            rows.push(Row {
                particles: count,
                init: if guided { "point-cloud" } else { "uniform" }.into(),
                method: method.name().into(),
                runs: ran,
                f1: f1 / ran as f64,
                position_rmse_m: (pos2 / matched.max(1) as f64).sqrt(),
                runtime_ms: secs * 1e3 / ran as f64,
                us_per_reading: secs * 1e6 / readings.max(1) as f64,
            });
        }
    }
    Ok(Table {
        mission: name,
        parameters,
        rows,
    })
}

impl Table {
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{}: {} parameters per hypothesis; F1, RMS position error and run time",
            self.mission, self.parameters
        );
        let _ = writeln!(
            s,
            "{:>9} {:<12} {:<7} {:>6} {:>9} {:>11} {:>12}",
            "particles", "init", "method", "F1", "err m", "run ms", "us/reading"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:>9} {:<12} {:<7} {:>6.3} {:>9.3} {:>11.1} {:>12.2}",
                r.particles,
                r.init,
                r.method,
                r.f1,
                r.position_rmse_m,
                r.runtime_ms,
                r.us_per_reading
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_office_scene_compares_uniform_and_guided_initialization() {
        let mission = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/office-3d.toml");
        let t = run_table(&mission, &[2000], Method::Refit, 2, 1, &|| {}).unwrap();
        assert_eq!(t.parameters, 4);
        let inits: Vec<&str> = t.rows.iter().map(|r| r.init.as_str()).collect();
        assert_eq!(inits, ["uniform", "point-cloud"]);
        assert!(t.rows.iter().all(|r| r.runs == 2 && r.us_per_reading > 0.0));
        assert_eq!(t.rows[1].f1, 1.0);
        // A 2-D mission without a cloud has uniform rows only.
        let flat = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/table1-2src.toml");
        let t = run_table(&flat, &[1000], Method::Refit, 1, 1, &|| {}).unwrap();
        assert_eq!((t.parameters, t.rows.len()), (3, 1));
    }
}
