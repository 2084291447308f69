//! `radloc replay` and `radloc simulate`, headless.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use crate::engine::{EngineConfig, Localizer};
use crate::error::bad_input;
use crate::mission::{Mission, ReadingsSource};
use crate::readings::file::{LoadedReadings, load};
use crate::readings::group_into_passes;
use crate::report::{InputCounts, Report, RunFacts};
use crate::score::score;

/// What `replay` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    pub mission: PathBuf,
    pub readings: Option<PathBuf>,
    pub report: Option<PathBuf>,
    pub seed: Option<u64>,
    pub sets: Vec<(String, String)>,
}

/// Load the readings a run uses: `--readings`, the mission's file, or its simulation.
pub fn mission_readings(
    mission: &Mission,
    override_file: Option<&Path>,
    seed: u64,
) -> anyhow::Result<LoadedReadings> {
    let source = match override_file {
        Some(f) => ReadingsSource::File(f.to_path_buf()),
        None => mission.readings.clone().ok_or_else(|| {
            bad_input(format!(
                "{}: no [readings] file and no [simulate] table; pass --readings FILE",
                mission.path.display()
            ))
        })?,
    };
    match source {
        ReadingsSource::File(path) => load(&path, mission.reading_defaults()),
        ReadingsSource::Simulated => {
            let readings = mission
                .simulate(seed)
                .unwrap_or_else(|| Ok(Vec::new()))
                .map_err(|e| bad_input(format!("{}: {e}", mission.path.display())))?;
            let n = readings.len() as u64;
            Ok(LoadedReadings {
                readings,
                lines: n,
                rejected: 0,
                first_rejections: Vec::new(),
            })
        }
    }
}

/// Warn about rejected lines on stderr: how many, and the first few by line number.
pub fn warn_rejections(loaded: &LoadedReadings, name: &str) {
    if loaded.rejected == 0 {
        return;
    }
    let mut err = std::io::stderr().lock();
    for r in &loaded.first_rejections {
        let _ = writeln!(
            err,
            "warning: {name} line {}: {} (skipped)",
            r.line, r.reason
        );
    }
    let more = loaded.rejected - loaded.first_rejections.len() as u64;
    if more > 0 {
        let _ = writeln!(err, "warning: {name}: {more} more bad lines skipped");
    }
}

/// A replay ready to run: the engine's configuration, the readings, and what the report
/// needs besides the engine.
pub struct Prepared {
    pub mission: Mission,
    pub seed: u64,
    pub config: EngineConfig,
    pub passes: Vec<Vec<crate::readings::Reading>>,
    pub input: InputCounts,
    pub truth: Option<Vec<crate::model::Source>>,
    /// The first rejected input lines, for the console's event log.
    pub first_rejections: Vec<crate::readings::file::Rejection>,
}

/// Load the mission and readings, derive the parameters, warn about rejected lines.
pub fn prepare(opts: &ReplayOptions) -> anyhow::Result<Prepared> {
    let mission = Mission::load(&opts.mission, &opts.sets)?;
    let seed = opts.seed.unwrap_or(mission.seed);
    let loaded = mission_readings(&mission, opts.readings.as_deref(), seed)?;
    let name = opts
        .readings
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| mission.path.display().to_string());
    warn_rejections(&loaded, &name);
    let input = InputCounts {
        lines: loaded.lines,
        readings: loaded.readings.len() as u64,
        rejected: loaded.rejected,
    };
    let (area_min, area_max) = mission.area_for(&loaded.readings);
    let first_rejections = loaded.first_rejections.clone();
    let passes = group_into_passes(loaded.readings);
    let all: Vec<_> = passes.iter().flatten().cloned().collect();
    let shape = mission.survey_shape(&all, passes.len());
    let params = mission
        .params(shape)
        .map_err(|e| bad_input(format!("{}: {e}", mission.path.display())))?;
    let config = EngineConfig {
        geometry: mission.geometry,
        area_min,
        area_max,
        detector: mission.detector(),
        params,
        seed,
    };
    let truth = mission.truth(seed);
    Ok(Prepared {
        mission,
        seed,
        config,
        passes,
        input,
        truth,
        first_rejections,
    })
}

/// The report of a run, from the engine's final state.
pub fn report_for(prep: &Prepared, engine: &Localizer, runtime_s: f64) -> Report {
    let outcome = engine.outcome();
    let found: Vec<_> = outcome.resolved.iter().map(|c| c.source.clone()).collect();
    let score = prep
        .truth
        .as_ref()
        .map(|t| score(&found, t, prep.mission.match_radius_m));
    Report::new(RunFacts {
        mission: &prep.mission.name,
        seed: prep.seed,
        params: engine.params(),
        outcome: &outcome,
        passes: prep.passes.len(),
        runtime_s,
        input: prep.input,
        score,
        truth: prep.truth.clone(),
    })
}

/// Run the whole algorithm headless; returns the report (and writes it with `--report`).
pub fn replay(opts: &ReplayOptions) -> anyhow::Result<Report> {
    let prep = prepare(opts)?;
    let started = Instant::now();
    let mut engine = Localizer::new(prep.config.clone());
    engine.solve(&prep.passes);
    let report = report_for(&prep, &engine, started.elapsed().as_secs_f64());
    if let Some(path) = &opts.report {
        write_json(path, &report)?;
    }
    Ok(report)
}

/// Write a value as pretty JSON, atomically (temporary file, then rename).
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value).context("serializing the report")?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text + "\n")
        .map_err(|e| bad_input(format!("{}: cannot write: {e}", path.display())))?;
    std::fs::rename(&tmp, path)
        .map_err(|e| bad_input(format!("{}: cannot write: {e}", path.display())))?;
    Ok(())
}

/// `radloc simulate`: write the mission's simulated readings as NDJSON. Returns (readings, passes).
pub fn simulate_to(
    mission_path: &Path,
    out: &Path,
    seed: Option<u64>,
    sets: &[(String, String)],
) -> anyhow::Result<(usize, usize)> {
    let mission = Mission::load(mission_path, sets)?;
    let seed = seed.unwrap_or(mission.seed);
    let readings = mission
        .simulate(seed)
        .ok_or_else(|| {
            bad_input(format!(
                "{}: no [simulate] table to simulate from",
                mission_path.display()
            ))
        })?
        .map_err(|e| bad_input(format!("{}: {e}", mission_path.display())))?;
    let mut text = String::with_capacity(readings.len() * 80);
    for r in &readings {
        text.push_str(&serde_json::to_string(r).context("serializing a reading")?);
        text.push('\n');
    }
    std::fs::write(out, text)
        .map_err(|e| bad_input(format!("{}: cannot write: {e}", out.display())))?;
    let passes = group_into_passes(readings.clone()).len();
    Ok((readings.len(), passes))
}
