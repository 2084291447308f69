//! Stepping an engine over a recorded survey, with its log: shared by the console session
//! and the headless replay, so both record the same things the same way.

use std::collections::VecDeque;

use crate::app::command::{Command, param_changes};
use crate::engine::Localizer;
use crate::engine::replay::{Progress, Replay};
use crate::log::recorder::Recorder;
use crate::readings::Reading;

pub struct Drive {
    pub engine: Localizer,
    pub replay: Replay,
    pub recorder: Option<Recorder>,
    /// Calls to `tick` so far: where recorded commands are placed (`rad.Command.at`).
    pub ticks: u64,
    /// Recorded commands still to apply, at their ticks (`--with-commands`).
    schedule: VecDeque<(u64, Command)>,
}

impl Drive {
    pub fn new(engine: Localizer, passes: Vec<Vec<Reading>>, recorder: Option<Recorder>) -> Drive {
        Drive {
            engine,
            replay: Replay::new(passes),
            recorder,
            ticks: 0,
            schedule: VecDeque::new(),
        }
    }

    /// Apply the scheduled commands due by now (also after the last tick: an operator's
    /// relabel once the survey was done is recorded there).
    pub fn apply_due(&mut self) {
        while self
            .schedule
            .front()
            .is_some_and(|(at, _)| *at <= self.ticks)
        {
            if let Some((_, cmd)) = self.schedule.pop_front() {
                self.apply(&cmd);
            }
        }
    }

    /// Re-apply these recorded commands at their ticks.
    pub fn with_schedule(mut self, schedule: VecDeque<(u64, Command)>) -> Drive {
        self.schedule = schedule;
        self
    }

    /// One step of the replay, recorded, after the scheduled commands now due. Returns what
    /// it did, and the reading it took.
    pub fn tick(&mut self) -> (Progress, Option<Reading>) {
        self.apply_due();
        let upcoming = self.replay.upcoming().cloned();
        let new = self.replay.upcoming_is_new();
        let progress = self.replay.advance(&mut self.engine);
        self.ticks += 1;
        let reading = if progress == Progress::Assimilated {
            upcoming
        } else {
            None
        };
        if let Some(rec) = self.recorder.as_mut() {
            match progress {
                Progress::Assimilated => {
                    if let Some(r) = &reading {
                        rec.on_reading(r, new, &self.engine);
                    }
                }
                Progress::StepEnded => rec.on_stats(&self.engine),
                Progress::Estimated { .. } => rec.on_estimate(&self.engine),
                Progress::Finished => {}
            }
        }
        (progress, reading)
    }

    /// Write a line to the log's `/console/log`.
    pub fn log_line(&mut self, level: u8, text: &str) {
        if let Some(rec) = self.recorder.as_mut() {
            rec.log(level, text);
        }
    }

    /// Apply a command that changes the engine, and record it. Returns the event lines.
    pub fn apply(&mut self, cmd: &Command) -> Vec<String> {
        let (lines, end_step) =
            apply_engine_command(&mut self.engine, self.recorder.as_mut(), self.ticks, cmd);
        if end_step {
            self.replay.end_step_now();
        }
        for l in &lines {
            self.log_line(2, l);
        }
        lines
    }

    /// A replay stopped before its end: estimate on the readings taken, so the log and the
    /// report hold the latest result rather than the last scheduled one (or none).
    pub fn estimate_cut_short(&mut self) {
        if self.replay.is_finished() || self.engine.stats().readings == 0 {
            return;
        }
        self.engine.estimate();
        let line = estimate_summary(&self.engine, "cut short, estimate on the readings taken");
        self.log_line(2, &line);
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_estimate(&self.engine);
        }
    }

    /// Finish the log; the error text if it could not be written.
    pub fn finish_log(&mut self) -> Option<String> {
        self.recorder.take().and_then(|r| r.finish().err())
    }
}

/// `relabel: 5 candidates, 3 resolved; checksum ...`.
pub fn estimate_summary(engine: &Localizer, what: &str) -> String {
    let s = engine.stats();
    format!(
        "{what}: {} candidates, {} resolved; checksum {:.1} / bg_thresh {:.1}",
        engine.candidates().len(),
        engine.resolved().len(),
        s.checksum,
        s.bg_thresh
    )
}

/// Apply an operator command that changes the engine (parameters, relabel, re-filter, end
/// of time step) and record it at engine step `at`. Returns the event lines, and whether the
/// caller must end the current time step (replays and live feeds do that differently).
pub fn apply_engine_command(
    engine: &mut Localizer,
    mut recorder: Option<&mut Recorder>,
    at: u64,
    cmd: &Command,
) -> (Vec<String>, bool) {
    let mut lines = Vec::new();
    let mut end_step = false;
    match cmd {
        Command::SetParams(p) => {
            let old = engine.params().clone();
            match engine.set_params(p.as_ref().clone()) {
                Ok(()) => {
                    lines = param_changes(&old, engine.params());
                    if let Some(rec) = recorder.as_deref_mut() {
                        rec.on_command(cmd.name(), at, &lines.join("; "), Some(engine.params()));
                        rec.on_params(&old, engine.params(), at);
                    }
                    let changed = crate::engine::params::changed_keys(&old, engine.params());
                    let (filter, estimate): (Vec<_>, Vec<_>) = changed
                        .iter()
                        .partition(|k| crate::engine::params::FILTER_KEYS.contains(&k.as_str()));
                    // Thresholds, bandwidths and the rest act on the particles as they are:
                    // estimating again is cheap, so the table never shows a stale labeling.
                    if !estimate.is_empty() && engine.stats().readings > 0 {
                        engine.estimate();
                        lines.push(estimate_summary(engine, "relabel"));
                        if let Some(rec) = recorder.as_deref_mut() {
                            rec.on_estimate(engine);
                        }
                    }
                    if !filter.is_empty() && engine.stats().readings > 0 {
                        lines.push(format!(
                            "{} applies to new readings; press R to re-filter the survey with it",
                            filter
                                .iter()
                                .map(|k| k.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ));
                    }
                }
                Err(why) => lines.push(format!("refused: {why}")),
            }
        }
        Command::Relabel => {
            engine.estimate();
            lines.push(estimate_summary(engine, "relabel"));
            if let Some(rec) = recorder.as_deref_mut() {
                rec.on_command(cmd.name(), at, "", None);
                rec.on_estimate(engine);
            }
        }
        Command::Refilter => {
            let started = std::time::Instant::now();
            engine.refilter_history();
            engine.estimate();
            lines.push(format!(
                "refilter: {} readings in {:.0} ms",
                engine.stats().readings,
                started.elapsed().as_secs_f64() * 1e3
            ));
            lines.push(estimate_summary(engine, "relabel"));
            if let Some(rec) = recorder.as_deref_mut() {
                rec.on_command(cmd.name(), at, "", None);
                rec.on_estimate(engine);
            }
        }
        Command::EndTimeStep => {
            end_step = true;
            lines.push("time step ended by operator".into());
            if let Some(rec) = recorder {
                rec.on_command(cmd.name(), at, "", None);
            }
        }
        Command::SetPaused(_)
        | Command::SetSpeed(_)
        | Command::Snapshot
        | Command::FitMap
        | Command::Quit => {}
    }
    (lines, end_step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::command::Command;
    use crate::estimate::labeling::Status;
    use crate::tui::testing::solved_fig5;

    fn resolved(engine: &Localizer) -> usize {
        engine
            .candidates()
            .iter()
            .filter(|c| c.status == Status::Resolved)
            .count()
    }

    #[test]
    fn a_threshold_change_relabels_at_once() {
        let mut engine = solved_fig5();
        assert!(resolved(&engine) > 0);
        let mut p = engine.params().clone();
        p.confidence_thresh = 0.999_999;
        let (lines, _) =
            apply_engine_command(&mut engine, None, 0, &Command::SetParams(Box::new(p)));
        assert_eq!(resolved(&engine), 0, "{lines:?}");
        assert!(lines.iter().any(|l| l.starts_with("relabel")), "{lines:?}");
    }

    #[test]
    fn a_filter_change_says_it_needs_a_refilter_until_one_runs() {
        let mut engine = solved_fig5();
        let mut p = engine.params().clone();
        p.fusion_range_m *= 2.0;
        let (lines, _) =
            apply_engine_command(&mut engine, None, 0, &Command::SetParams(Box::new(p)));
        assert!(lines.iter().any(|l| l.contains("press R")), "{lines:?}");
        let stale = |e: &Localizer| e.warnings().iter().any(|w| w.contains("re-filter"));
        assert!(stale(&engine));
        apply_engine_command(&mut engine, None, 0, &Command::Refilter);
        assert!(!stale(&engine));
    }
}
