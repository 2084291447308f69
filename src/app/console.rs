//! The mission console around a run: the engine on its thread (`session`), the TUI on
//! this one, and the report when the operator is done.

use crate::app::replay::{ReplayOptions, prepare, report_for, write_json};
use crate::error::bad_input;
use crate::report::Report;

/// A console run's outputs, and whether it was cut short (`LoopEnd::cut_short`).
pub struct ConsoleRun {
    pub report: Report,
    pub log_path: Option<String>,
    pub cut_short: bool,
}

impl ConsoleRun {
    /// The report, saying why the run was cut short if it was (`LoopEnd::cut_short`), and
    /// written to `path` when asked.
    fn finish(
        mut report: Report,
        why: Option<&str>,
        path: Option<&std::path::Path>,
        log_path: Option<String>,
    ) -> anyhow::Result<ConsoleRun> {
        if let Some(w) = why {
            report.note_cut_short(w);
        }
        if let Some(path) = path {
            write_json(path, &report)?;
        }
        Ok(ConsoleRun {
            report,
            log_path,
            cut_short: why.is_some(),
        })
    }
}

/// A frame at the console's frame rate: how often the engine publishes a view.
fn frame_time(console: &crate::tui::TuiOptions) -> std::time::Duration {
    std::time::Duration::from_secs_f64(1.0 / console.fps.clamp(1.0, 120.0))
}

/// Run the console over `session` until it ends; the engine thread's result and how the
/// console ended.
fn show(
    session: crate::app::session::Session,
    console: &crate::tui::TuiOptions,
) -> anyhow::Result<(crate::app::session::Finished, crate::tui::LoopEnd)> {
    let shown = crate::tui::run(&session, console);
    let finished = session
        .finish_all()
        .ok_or_else(|| anyhow::anyhow!("the engine thread failed"))?;
    Ok((finished, shown?.end))
}

/// The event log's first lines on rejected input: how many of the input's lines, and the
/// first few by line of `readings_name`.
fn rejection_events(
    readings_name: &str,
    input: &crate::report::InputCounts,
    first: &[crate::readings::file::Rejection],
) -> Vec<crate::app::view::Event> {
    use crate::app::view::Event;
    if input.rejected == 0 {
        return Vec::new();
    }
    let count = format!(
        "input: {} of {} lines rejected",
        input.rejected, input.lines
    );
    // The file's name without its directories: the event pane is narrow.
    let file = std::path::Path::new(readings_name)
        .file_name()
        .map_or(readings_name.into(), |f| f.to_string_lossy());
    let lines = first
        .iter()
        .map(|r| format!("{file} line {}: {}", r.line, r.reason));
    std::iter::once(count)
        .chain(lines)
        .map(|text| Event { t: 0.0, text })
        .collect()
}

/// `radloc replay` in the console: the engine on its thread, the TUI on this one.
pub fn replay(
    opts: &ReplayOptions,
    speed: f64,
    console: &crate::tui::TuiOptions,
) -> anyhow::Result<ConsoleRun> {
    use crate::app::session::{ReplaySetup, Session};
    use crate::app::view::Event;
    if !(speed.is_finite() && speed >= 0.0) {
        return Err(bad_input(format!(
            "--speed must be a non-negative number (got {speed})"
        )));
    }
    if opts.with_commands {
        return Err(bad_input("--with-commands replays headless: add --no-tui"));
    }
    let prep = prepare(opts)?;
    let (recorder, log_warning) =
        crate::app::replay::without_log_on_error(crate::app::replay::open_recorder(&prep, opts));
    let log_path = recorder.as_ref().map(|r| r.path_display());
    let mut events = Vec::new();
    if let Some(w) = log_warning {
        events.push(Event {
            t: 0.0,
            text: format!("warning: {w}"),
        });
    }
    if let Some(p) = &log_path {
        events.push(Event {
            t: 0.0,
            text: format!("logging to {p}"),
        });
    }
    events.extend(rejection_events(
        &prep.readings_name,
        &prep.input,
        &prep.first_rejections,
    ));
    let started = std::time::Instant::now();
    let session = Session::start_replay(ReplaySetup {
        engine: crate::engine::Localizer::new(prep.config.clone()),
        passes: prep.passes.clone(),
        mission: prep.mission.name.clone(),
        truth: prep.truth.clone(),
        map_plan: crate::app::map_fit::MapPlan::of(&prep.mission),
        cps_per_usv_h: prep.mission.detector.preset.map(|p| p.cps_per_usv_h),
        speed: if speed == 0.0 { f64::INFINITY } else { speed },
        rejected: prep.input.rejected,
        events,
        publish_every: frame_time(console),
        recorder,
        schedule: Default::default(),
        ending: crate::app::session::Ending::Console,
    });
    let (finished, end) = show(session, console)?;
    let mut report = report_for(
        &prep,
        &finished.engine,
        started.elapsed().as_secs_f64(),
        finished.map.as_ref(),
    );
    report.warnings.extend(finished.notes);
    let why = end.cut_short(finished.completed, false);
    let run = ConsoleRun::finish(report, why, opts.report.as_deref(), log_path)?;
    let geojson = opts.geojson.as_deref();
    crate::app::geojson::write(geojson, &run.report, &finished.engine, prep.geo.as_ref())?;
    Ok(run)
}

/// `radloc stream` in the console: the same screen as a replay, status LIVE.
pub fn stream(
    opts: &crate::app::stream::StreamOptions,
    console: &crate::tui::TuiOptions,
) -> anyhow::Result<ConsoleRun> {
    use crate::app::session::{LiveSetup, Session};
    use crate::app::view::Event;
    let setup = crate::app::stream::prepare_stream(opts)?;
    let mut events = vec![Event {
        t: 0.0,
        text: format!("listening on {}", setup.inputs.bound),
    }];
    if let Some(w) = &setup.log_warning {
        events.push(Event {
            t: 0.0,
            text: format!("warning: {w}"),
        });
    }
    if let Some(p) = &setup.log_path {
        events.push(Event {
            t: 0.0,
            text: format!("logging to {p}"),
        });
    }
    let started = std::time::Instant::now();
    let (mission, seed, log_path) = (setup.mission.clone(), setup.seed, setup.log_path.clone());
    let session = Session::start_live(LiveSetup {
        live: setup.live,
        inputs: setup.inputs,
        until_idle: opts.until_idle,
        mission: mission.name.clone(),
        truth: mission.truth(seed),
        map_plan: crate::app::map_fit::MapPlan::of(&mission),
        cps_per_usv_h: mission.detector.preset.map(|p| p.cps_per_usv_h),
        events,
        publish_every: frame_time(console),
        ending: crate::app::session::Ending::Console,
    });
    let (finished, end) = show(session, console)?;
    let input = finished.input.clone().unwrap_or_default();
    let mut report = crate::app::stream::stream_report(
        &mission,
        seed,
        &finished.engine,
        input,
        started.elapsed().as_secs_f64(),
        finished.geo(),
        finished.map.as_ref(),
    );
    report.warnings.extend(finished.notes.iter().cloned());
    let why = end.cut_short(finished.completed, true);
    let run = ConsoleRun::finish(report, why, opts.report.as_deref(), log_path)?;
    let geojson = opts.geojson.as_deref();
    crate::app::geojson::write(geojson, &run.report, &finished.engine, finished.geo())?;
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::readings::file::Rejection;

    #[test]
    fn rejected_lines_are_named_by_the_readings_file_they_are_in() {
        let input = crate::report::InputCounts {
            lines: 161,
            rejected: 1,
            ..Default::default()
        };
        let first = [Rejection {
            line: 4,
            reason: "unknown format".into(),
        }];
        let texts: Vec<String> = rejection_events("/site/logs/dirty.ndjson", &input, &first)
            .into_iter()
            .map(|e| e.text)
            .collect();
        assert_eq!(
            texts,
            [
                "input: 1 of 161 lines rejected",
                "dirty.ndjson line 4: unknown format"
            ]
        );
        let none = crate::report::InputCounts::default();
        assert!(rejection_events("dirty.ndjson", &none, &[]).is_empty());
    }
}
