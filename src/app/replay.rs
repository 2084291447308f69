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

/// Where a run's log goes.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum LogTarget {
    /// `logs/<mission>-<UTC time>.mcap`.
    #[default]
    Default,
    File(PathBuf),
    Off,
}

/// What `replay` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// A mission file, or an MCAP log (its attached mission and recorded readings).
    pub mission: PathBuf,
    /// Readings: NDJSON, CSV, or an MCAP log's `/rad/reading`.
    pub readings: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// `--geojson`: the survey and result as GeoJSON.
    pub geojson: Option<PathBuf>,
    pub seed: Option<u64>,
    pub sets: Vec<(String, String)>,
    pub log: LogTarget,
    /// Particles per `/estimator/particles` message at most.
    pub log_points: usize,
    /// Re-apply the operator commands recorded in the log being replayed.
    pub with_commands: bool,
}

fn is_mcap(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// Readings recorded in a log's `/rad/reading` channel.
fn log_readings(
    path: &Path,
    log: &crate::log::reader::LogContents,
) -> anyhow::Result<LoadedReadings> {
    let mut out = LoadedReadings::default();
    for (i, m) in log
        .messages
        .iter()
        .filter(|m| m.topic == "/rad/reading")
        .enumerate()
    {
        out.lines += 1;
        match serde_json::from_slice::<crate::readings::Reading>(&m.data) {
            Ok(r) => out.readings.push(r),
            Err(e) => {
                out.rejected += 1;
                if out.first_rejections.len() < crate::readings::file::NAMED_REJECTIONS {
                    out.first_rejections.push(crate::readings::file::Rejection {
                        line: i as u64 + 1,
                        reason: format!("bad rad.Reading: {e}"),
                    });
                }
            }
        }
    }
    if out.readings.is_empty() {
        return Err(bad_input(format!(
            "{}: the log has no readings on /rad/reading",
            path.display()
        )));
    }
    Ok(out)
}

/// Operator commands recorded in a log, as a schedule `(engine step, command)`.
pub fn recorded_commands(
    log: &crate::log::reader::LogContents,
) -> std::collections::VecDeque<(u64, crate::app::command::Command)> {
    use crate::app::command::Command;
    let mut out = std::collections::VecDeque::new();
    for m in log
        .messages
        .iter()
        .filter(|m| m.topic == "/console/commands")
    {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data) else {
            continue;
        };
        let at = v["at"].as_u64().unwrap_or(0);
        let params = serde_json::from_value::<crate::engine::Params>(v["params"].clone()).ok();
        let Some(cmd) = v["command"]
            .as_str()
            .and_then(|name| Command::replayable(name, params))
        else {
            continue;
        };
        out.push_back((at, cmd));
    }
    out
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
        ReadingsSource::File(path) => load(&path, mission.reading_defaults(), mission.geo_origin),
        ReadingsSource::Simulated => {
            let readings = mission
                .simulate(seed)
                .unwrap_or_else(|| Ok(Vec::new()))
                .map_err(|e| bad_input(format!("{}: {e}", mission.path.display())))?;
            let n = readings.len() as u64;
            Ok(LoadedReadings {
                readings,
                lines: n,
                ..LoadedReadings::default()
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
    /// The mission file's text, attached to the log.
    pub mission_text: String,
    /// Commands to re-apply (`--with-commands`).
    pub schedule: std::collections::VecDeque<(u64, crate::app::command::Command)>,
    pub seed: u64,
    pub config: EngineConfig,
    pub passes: Vec<Vec<crate::readings::Reading>>,
    pub input: InputCounts,
    pub truth: Option<Vec<crate::model::Source>>,
    /// The first rejected input lines, for the console's event log.
    pub first_rejections: Vec<crate::readings::file::Rejection>,
    /// The file those lines are in (the mission's, when it simulates its readings).
    pub readings_name: String,
    /// What the report must say about the input besides rejected lines (a truncated log).
    pub input_warnings: Vec<String>,
    /// The frame geographic readings were projected into (lat/lon in the report).
    pub geo: Option<crate::readings::bgeigie::GeoFrame>,
}

/// Geographic readings must fall inside a metric `[area]` when the mission has one: the
/// area is metres about `geo.origin` (or the first fix), and one written for another site
/// (or in degrees) would leave the particles where no reading is.
fn check_geographic_area(mission: &Mission, loaded: &LoadedReadings) -> anyhow::Result<()> {
    let (Some(frame), Some((min, max))) = (&loaded.geo, &mission.area) else {
        return Ok(());
    };
    let outside = loaded
        .readings
        .iter()
        .filter(|r| !(min[0]..=max[0]).contains(&r.x) || !(min[1]..=max[1]).contains(&r.y))
        .count();
    if outside == 0 {
        return Ok(());
    }
    Err(bad_input(format!(
        "{}: `area` does not contain {outside} of the {} geographic readings: it is in metres east and north of {:?} (`geo.origin`, else the first fix), not degrees; widen it, or remove [area] to take the readings' extent",
        mission.path.display(),
        loaded.readings.len(),
        frame.origin
    )))
}

/// Load the mission and readings, derive the parameters, warn about rejected lines.
pub fn prepare(opts: &ReplayOptions) -> anyhow::Result<Prepared> {
    use crate::log::reader::read_log;
    let wanted = |t: &str| t == "/rad/reading" || t == "/console/commands";
    // A log as the mission: its attached mission file, and its readings unless overridden.
    let mission_log = if is_mcap(&opts.mission) {
        Some(read_log(&opts.mission, &wanted)?)
    } else {
        None
    };
    let (mission_text, mission_path) = match &mission_log {
        Some(log) => {
            let text = log.attachment("mission.toml").ok_or_else(|| {
                bad_input(format!(
                    "{}: the log has no attached mission; replay it as `radloc replay MISSION --readings {}`",
                    opts.mission.display(),
                    opts.mission.display()
                ))
            })?;
            (
                String::from_utf8_lossy(text).into_owned(),
                opts.mission.with_extension("mission.toml"),
            )
        }
        None => {
            let text = crate::mission::read_mission_text(&opts.mission)?;
            (text, opts.mission.clone())
        }
    };
    let mission = Mission::from_text(&mission_path, &mission_text, &opts.sets)?;
    let seed = opts.seed.unwrap_or(mission.seed);
    let readings_log = match &opts.readings {
        Some(r) if is_mcap(r) => Some((r.clone(), read_log(r, &wanted)?)),
        Some(_) => None,
        None => mission_log.map(|l| (opts.mission.clone(), l)),
    };
    let loaded = match &readings_log {
        Some((path, log)) => log_readings(path, log)?,
        None => mission_readings(&mission, opts.readings.as_deref(), seed)?,
    };
    let mut input_warnings = Vec::new();
    if let Some((path, log)) = &readings_log
        && !log.complete
    {
        let w = format!(
            "{} is truncated ({}): this replays the {} readings it holds, not the whole run",
            path.display(),
            log.stopped.as_deref().unwrap_or("no footer"),
            loaded.readings.len()
        );
        crate::error::warn(&format!("warning: {w}"));
        input_warnings.push(w);
    }
    let schedule = match (&readings_log, opts.with_commands) {
        (Some((_, log)), true) => recorded_commands(log),
        (None, true) => {
            return Err(bad_input(
                "--with-commands needs a log to replay (MISSION or --readings as .mcap)",
            ));
        }
        _ => Default::default(),
    };
    // The file whose lines the rejections and the track's gaps count: the mission's own
    // `[readings] file` is named, not the mission (its line 112 is no reading).
    let name = match (&readings_log, &opts.readings, &mission.readings) {
        (Some((path, _)), _, _) | (None, Some(path), _) => path.display().to_string(),
        (None, None, Some(ReadingsSource::File(path))) => path.display().to_string(),
        (None, None, _) => mission.path.display().to_string(),
    };
    warn_rejections(&loaded, &name);
    check_geographic_area(&mission, &loaded)?;
    for w in loaded.track_warnings() {
        crate::error::warn(&format!("warning: {name}: {w}"));
        input_warnings.push(w);
    }
    let input = InputCounts {
        lines: loaded.lines,
        readings: loaded.readings.len() as u64,
        rejected: loaded.rejected,
        rejected_by_reason: loaded.by_reason.clone(),
        dropped: 0,
        ..Default::default()
    };
    let (area_min, area_max) = mission.area_for(&loaded.readings);
    let first_rejections = loaded.first_rejections.clone();
    let geo = loaded.geo.clone();
    let passes = group_into_passes(loaded.readings);
    let all: Vec<_> = passes.iter().flatten().cloned().collect();
    let prior = mission.particle_prior(&all);
    let shape = mission.survey_shape(&all, passes.len(), prior.as_deref());
    let params = mission
        .params(shape)
        .map_err(|e| bad_input(format!("{}: {e}", mission.path.display())))?;
    mission
        .check_cloud_frame(&all)
        .map_err(|e| bad_input(format!("{}: {e}", mission.path.display())))?;
    let config = EngineConfig {
        geometry: mission.geometry,
        area_min,
        area_max,
        detector: mission.detector(),
        params,
        seed,
        prior,
    };
    let truth = mission.truth(seed);
    Ok(Prepared {
        mission,
        mission_text,
        schedule,
        seed,
        config,
        passes,
        input,
        truth,
        first_rejections,
        readings_name: name,
        input_warnings,
        geo,
    })
}

/// `map`: the contamination map the session fitted, if it did (`Finished::map`).
pub fn report_for(
    prep: &Prepared,
    engine: &Localizer,
    runtime_s: f64,
    map: Option<&crate::estimate::contamination::ContaminationMap>,
) -> Report {
    let outcome = engine.outcome();
    let found: Vec<_> = outcome.resolved.iter().map(|c| c.source.clone()).collect();
    let score = prep
        .truth
        .as_ref()
        .map(|t| score(&found, t, prep.mission.match_radius_m));
    let mut report = Report::new(RunFacts {
        mission: &prep.mission.name,
        seed: prep.seed,
        params: engine.params(),
        outcome: &outcome,
        passes: prep.passes.len(),
        runtime_s,
        input: prep.input.clone(),
        score,
        truth: prep.truth.clone(),
        warnings: prep
            .input_warnings
            .iter()
            .cloned()
            .chain(engine.warnings())
            .collect(),
    });
    if let Some(map) = map {
        report.set_map(map, prep.mission.map == crate::mission::MapMode::Always);
    }
    report.locate(prep.geo.as_ref(), prep.mission.detector.preset);
    report
}

/// Open the run's log (unless `--no-log`), and record the input's rejected lines.
pub fn open_recorder(
    prep: &Prepared,
    opts: &ReplayOptions,
) -> anyhow::Result<Option<crate::log::recorder::Recorder>> {
    let meta = crate::log::writer::LogMeta {
        mission_name: &prep.mission.name,
        seed: prep.seed,
        params: &prep.config.params,
        mission_text: Some(&prep.mission_text),
    };
    let Some(mut rec) = open_log(&opts.log, &meta, opts.log_points)? else {
        return Ok(None);
    };
    for r in &prep.first_rejections {
        rec.rejected(&prep.readings_name, r.line, &r.reason);
    }
    if let Some(frame) = &prep.geo {
        rec.set_geo(frame);
    }
    Ok(Some(rec))
}

/// A log that cannot be opened costs the log, never the result: the warning (said on
/// stderr at once, and kept for the report), and no recorder.
pub fn without_log_on_error<T>(opened: anyhow::Result<Option<T>>) -> (Option<T>, Option<String>) {
    match opened {
        Ok(r) => (r, None),
        Err(e) => {
            let w = format!(
                "the log could not be written ({e:#}): the run went on without one; check --log or the logs/ folder"
            );
            crate::error::warn(&format!("warning: {w}"));
            (None, Some(w))
        }
    }
}

/// Open a run's log where `target` says (`None` for `--no-log`).
pub fn open_log(
    target: &LogTarget,
    meta: &crate::log::writer::LogMeta<'_>,
    points: usize,
) -> anyhow::Result<Option<crate::log::recorder::Recorder>> {
    use crate::log::writer::{Logger, default_path};
    let path = match target {
        LogTarget::Off => return Ok(None),
        LogTarget::File(p) => p.clone(),
        LogTarget::Default => default_path(meta.mission_name),
    };
    Ok(Some(crate::log::recorder::Recorder::new(
        Logger::create(&path, meta)?,
        points.max(1),
    )))
}

/// How a headless run ended.
pub struct HeadlessRun {
    pub report: Report,
    pub log_path: Option<String>,
    /// A signal stopped it before the end.
    pub interrupted: bool,
}

/// Run the whole algorithm headless, logging, with the console's session runner on this
/// thread (`Session`, `Ending::Headless`); SIGINT, SIGTERM and SIGHUP stop it between readings,
/// and the log is still finished properly.
pub fn replay_logged(opts: &ReplayOptions) -> anyhow::Result<HeadlessRun> {
    use crate::app::session::{Ending, HEADLESS_PUBLISH, ReplaySetup, Session};
    let prep = prepare(opts)?;
    let (recorder, log_warning) = without_log_on_error(open_recorder(&prep, opts));
    let log_path = recorder.as_ref().map(|r| r.path_display());
    let stop = crate::app::signals::stop_flag()?;
    let started = Instant::now();
    let session = Session::start_replay(ReplaySetup {
        engine: Localizer::new(prep.config.clone()),
        passes: prep.passes.clone(),
        mission: prep.mission.name.clone(),
        truth: prep.truth.clone(),
        map_plan: crate::app::map_fit::MapPlan::of(&prep.mission),
        cps_per_usv_h: prep.mission.detector.preset.map(|p| p.cps_per_usv_h),
        speed: f64::INFINITY,
        rejected: prep.input.rejected,
        events: Vec::new(),
        publish_every: HEADLESS_PUBLISH,
        recorder,
        schedule: prep.schedule.clone(),
        ending: Ending::Headless,
    });
    let (finished, interrupted) = session.wait_headless(&stop);
    let finished = finished.ok_or_else(|| anyhow::anyhow!("the engine thread failed"))?;
    let mut report = report_for(
        &prep,
        &finished.engine,
        started.elapsed().as_secs_f64(),
        finished.map.as_ref(),
    );
    report.warnings.extend(log_warning);
    report.warnings.extend(finished.notes);
    if interrupted {
        report.note_cut_short("stopped by a signal");
    }
    if let Some(path) = &opts.report {
        write_json(path, &report)?;
    }
    let geojson = opts.geojson.as_deref();
    crate::app::geojson::write(geojson, &report, &finished.engine, prep.geo.as_ref())?;
    Ok(HeadlessRun {
        report,
        log_path,
        interrupted,
    })
}

/// Run the whole algorithm headless without a log; returns the report.
pub fn replay(opts: &ReplayOptions) -> anyhow::Result<Report> {
    let opts = ReplayOptions {
        log: LogTarget::Off,
        ..opts.clone()
    };
    replay_logged(&opts).map(|r| r.report)
}

/// Write a value as pretty JSON, atomically (temporary file, then rename).
///
/// Only a regular file (or a new one) is replaced that way, through a symlink's target. A
/// FIFO, a device or `/dev/stdout` is written in place: renaming over it would replace the
/// node itself (as root, system-wide).
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value).context("serializing the report")? + "\n";
    let cannot = |e: std::io::Error| bad_input(format!("{}: cannot write: {e}", path.display()));
    let target = match std::fs::canonicalize(path) {
        Ok(real) => real,
        Err(_) => path.to_path_buf(),
    };
    if let Ok(meta) = std::fs::metadata(&target)
        && !meta.is_file()
    {
        if meta.is_dir() {
            return Err(bad_input(format!(
                "{}: is a directory, not a report file",
                path.display()
            )));
        }
        use std::io::Write as _;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(&target)
            .map_err(cannot)?;
        return f.write_all(text.as_bytes()).map_err(cannot);
    }
    let mut tmp = target.clone().into_os_string();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, text).map_err(cannot)?;
    std::fs::rename(&tmp, &target).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        cannot(e)
    })?;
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
