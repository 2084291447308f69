//! The engine on its own thread: readings and operator commands in, snapshots out.
//!
//! The UI never blocks the engine: it sends `Command`s over a channel and reads the latest
//! `EngineView` from a shared slot whenever it draws. The engine publishes at most every
//! `publish_every`, and at once after a command.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::drive::Drive;
use super::view::{EngineView, Event, Feed, MAX_PATH, ViewContext};
use crate::engine::replay::Progress;
use crate::engine::{Localizer, Params};
use crate::estimate::labeling::Status;
use crate::log::recorder::Recorder;
use crate::model::Source;
use crate::readings::Reading;

/// What the operator (or a replayed log) asks of the engine.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    SetPaused(bool),
    /// Replay speed factor (`f64::INFINITY`: as fast as the engine goes).
    SetSpeed(f64),
    SetParams(Params),
    /// Cluster and label again now, on the current particles.
    Relabel,
    /// Rebuild the particles from every reading so far, then relabel.
    Refilter,
    /// End the current time step now.
    EndTimeStep,
    Quit,
}

/// The latest view, and a counter that changes with it.
struct Slot {
    view: Mutex<Arc<EngineView>>,
    version: AtomicU64,
}

/// Handle to a running engine thread.
pub struct Session {
    commands: Sender<Command>,
    slot: Arc<Slot>,
    handle: Option<JoinHandle<Localizer>>,
}

/// How a replay session starts.
pub struct ReplaySetup {
    pub engine: Localizer,
    pub passes: Vec<Vec<Reading>>,
    pub mission: String,
    pub truth: Option<Vec<Source>>,
    pub speed: f64,
    pub rejected: u64,
    pub events: Vec<Event>,
    pub publish_every: Duration,
    /// Where the run is logged, if it is.
    pub recorder: Option<Recorder>,
}

/// The engine thread's state besides the engine.
struct Runner {
    drive: Drive,
    log_path: Option<String>,
    mission: String,
    truth: Option<Vec<Source>>,
    speed: f64,
    paused: bool,
    rejected: u64,
    path: VecDeque<Reading>,
    events: VecDeque<Event>,
    slot: Arc<Slot>,
    publish_every: Duration,
    last_publish: Instant,
    busy: Duration,
    busy_readings: usize,
}

/// Events kept for the log panel.
const MAX_EVENTS: usize = 200;

impl Runner {
    fn log(&mut self, text: String) {
        self.drive.log_line(2, &text);
        self.event(text);
    }

    /// An event for the panel only (already in the log).
    fn event(&mut self, text: String) {
        let t = self.path.back().map_or(0.0, |r| r.t);
        self.events.push_back(Event { t, text });
        while self.events.len() > MAX_EVENTS {
            self.events.pop_front();
        }
    }

    fn view(&self) -> EngineView {
        let rate = if self.busy.as_secs_f64() > 0.0 {
            self.busy_readings as f64 / self.busy.as_secs_f64()
        } else {
            0.0
        };
        let ctx = ViewContext {
            mission: &self.mission,
            truth: self.truth.as_deref(),
            path: &self.path,
            feed: Feed::Replay { speed: self.speed },
            paused: self.paused,
            finished: self.drive.replay.is_finished(),
            rejected: self.rejected,
            engine_rate: rate,
            events: &self.events,
            log_path: self.log_path.as_deref(),
        };
        EngineView::capture(&self.drive.engine, &ctx)
    }

    fn publish(&mut self) {
        let view = Arc::new(self.view());
        if let Ok(mut slot) = self.slot.view.lock() {
            *slot = view;
        }
        self.slot.version.fetch_add(1, Ordering::Release);
        self.last_publish = Instant::now();
    }

    /// Log sources resolved now that were not (within one bandwidth) before.
    fn describe_resolved(&mut self, before: &[Source]) {
        let radius = self.drive.engine.params().bandwidth_m;
        let new: Vec<String> = self
            .drive
            .engine
            .resolved_records()
            .iter()
            .filter(|c| {
                c.status == Status::Resolved
                    && before
                        .iter()
                        .all(|b| b.horizontal_distance(&c.source) >= radius)
            })
            .map(|c| {
                format!(
                    "({:.2}, {:.2}) {:.1} uCi c_k {:.2}",
                    c.source.x(),
                    c.source.y(),
                    c.source.strength_uci,
                    c.confidence
                )
            })
            .collect();
        for n in new {
            self.log(format!("resolved {n}"));
        }
    }

    /// Apply a command; returns false on Quit.
    fn apply(&mut self, cmd: Command) -> bool {
        match cmd {
            Command::Quit => {
                self.drive.record("quit", "");
                return false;
            }
            Command::SetPaused(p) => {
                self.paused = p;
                self.drive.record(if p { "pause" } else { "resume" }, "");
                self.log(if p { "paused".into() } else { "resumed".into() });
            }
            Command::SetSpeed(s) => {
                self.speed = s;
                self.drive.record("speed", &speed_label(s));
                self.log(format!("replay speed {}", speed_label(s)));
            }
            other => {
                let before = self.drive.engine.resolved().to_vec();
                for line in self.drive.apply(&other) {
                    self.event(line);
                }
                if matches!(other, Command::Relabel | Command::Refilter) {
                    self.describe_resolved(&before);
                }
            }
        }
        true
    }

    /// One unit of replay work; returns how long to wait before the next.
    fn work(&mut self) -> Duration {
        let before = self.drive.engine.resolved().to_vec();
        let started = Instant::now();
        let (progress, reading) = self.drive.tick();
        self.busy += started.elapsed();
        match progress {
            Progress::Assimilated => {
                self.busy_readings += 1;
                if let Some(r) = reading {
                    let wait = Duration::from_secs_f64((r.dwell_s / self.speed).clamp(0.0, 10.0));
                    self.path.push_back(r);
                    while self.path.len() > MAX_PATH {
                        self.path.pop_front();
                    }
                    return wait;
                }
            }
            Progress::StepEnded => {
                let s = self.drive.engine.stats();
                let text = format!(
                    "time step {} ended (iteration {})",
                    s.time_steps, s.iteration
                );
                self.log(text);
            }
            Progress::Estimated { more } => {
                let text = self.drive.estimate_summary("estimate");
                self.log(text);
                self.describe_resolved(&before);
                if more {
                    let it = self.drive.engine.stats().iteration;
                    self.log(format!("checksum over bg_thresh: iteration {it} starts"));
                } else {
                    self.log("survey done".into());
                }
            }
            Progress::Finished => {}
        }
        Duration::ZERO
    }

    fn run(mut self, commands: Receiver<Command>) -> Localizer {
        self.publish();
        let mut due = Instant::now();
        loop {
            let idle = self.paused || self.drive.replay.is_finished();
            let timeout = if idle {
                self.publish_every
            } else {
                due.saturating_duration_since(Instant::now())
            };
            match commands.recv_timeout(timeout) {
                Ok(cmd) => {
                    if !self.apply(cmd) {
                        break;
                    }
                    self.publish();
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if !idle {
                let wait = self.work();
                due = Instant::now() + wait;
            }
            if self.last_publish.elapsed() >= self.publish_every
                || self.drive.replay.is_finished() && idle
            {
                self.publish();
            }
        }
        if let Some(e) = self.drive.finish_log() {
            eprintln!("radloc: warning: the log is incomplete: {e}");
        }
        self.drive.engine
    }
}

/// `x20`, `max`.
pub fn speed_label(speed: f64) -> String {
    if speed.is_infinite() {
        "max".into()
    } else {
        format!("x{speed}")
    }
}

/// One line per parameter that differs: `name old -> new`.
pub fn param_changes(old: &Params, new: &Params) -> Vec<String> {
    let (Ok(a), Ok(b)) = (serde_json::to_value(old), serde_json::to_value(new)) else {
        return Vec::new();
    };
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return Vec::new();
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, v)| format!("{k} {v} -> {}", b.get(k).cloned().unwrap_or_default()))
        .collect()
}

impl Session {
    /// Start replaying on a new thread.
    pub fn start_replay(setup: ReplaySetup) -> Session {
        let placeholder = {
            let path = VecDeque::new();
            let events = VecDeque::new();
            let ctx = ViewContext {
                mission: &setup.mission,
                truth: setup.truth.as_deref(),
                path: &path,
                feed: Feed::Replay { speed: setup.speed },
                paused: false,
                finished: false,
                rejected: setup.rejected,
                engine_rate: 0.0,
                events: &events,
                log_path: None,
            };
            EngineView::capture(&setup.engine, &ctx)
        };
        let slot = Arc::new(Slot {
            view: Mutex::new(Arc::new(placeholder)),
            version: AtomicU64::new(0),
        });
        let (tx, rx) = channel();
        let log_path = setup.recorder.as_ref().map(Recorder::path_display);
        let runner = Runner {
            drive: Drive::new(setup.engine, setup.passes, setup.recorder),
            log_path,
            mission: setup.mission,
            truth: setup.truth,
            speed: setup.speed,
            paused: false,
            rejected: setup.rejected,
            path: VecDeque::new(),
            events: setup.events.into_iter().collect(),
            slot: slot.clone(),
            publish_every: setup.publish_every,
            last_publish: Instant::now(),
            busy: Duration::ZERO,
            busy_readings: 0,
        };
        let handle = std::thread::Builder::new()
            .name("radloc-engine".into())
            .spawn(move || runner.run(rx))
            .ok();
        Session {
            commands: tx,
            slot,
            handle,
        }
    }

    /// Send a command; false if the engine thread is gone.
    pub fn send(&self, cmd: Command) -> bool {
        self.commands.send(cmd).is_ok()
    }

    /// The latest view and its version (which changes with every publish).
    pub fn latest(&self) -> (u64, Arc<EngineView>) {
        let version = self.slot.version.load(Ordering::Acquire);
        let view = self
            .slot
            .view
            .lock()
            .map(|v| v.clone())
            .unwrap_or_else(|e| e.into_inner().clone());
        (version, view)
    }

    /// Stop the engine thread and take the engine back.
    pub fn finish(mut self) -> Option<Localizer> {
        let _ = self.commands.send(Command::Quit);
        self.handle.take().and_then(|h| h.join().ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::scene::{Protocol, scene, trial_params};
    use crate::engine::EngineConfig;
    use crate::estimate::labeling::Method;
    use crate::model::Geometry;
    use crate::readings::group_into_passes;

    fn setup(speed: f64) -> ReplaySetup {
        let p = Protocol::table1();
        let (truth, readings) = scene(&p, 2, 2, 3).unwrap();
        let params = trial_params(&p, &readings, 2, Method::Refit);
        let config = EngineConfig {
            geometry: Geometry::Ground,
            area_min: vec![0.0, 0.0],
            area_max: vec![20.0, 20.0],
            detector: p.detector(),
            params,
            seed: 3,
        };
        ReplaySetup {
            engine: Localizer::new(config),
            passes: group_into_passes(readings),
            mission: "test".into(),
            truth: Some(truth),
            speed,
            rejected: 0,
            events: Vec::new(),
            publish_every: Duration::from_millis(5),
            recorder: None,
        }
    }

    fn wait_for(session: &Session, what: impl Fn(&EngineView) -> bool) -> Arc<EngineView> {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let (_, v) = session.latest();
            if what(&v) || Instant::now() > deadline {
                return v;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn a_replay_session_runs_to_the_same_result_as_solve() {
        let mut direct = setup(f64::INFINITY);
        let passes = direct.passes.clone();
        let expected = direct.engine.solve(&passes);
        let session = Session::start_replay(setup(f64::INFINITY));
        let v = wait_for(&session, |v| v.finished);
        assert!(v.finished);
        assert_eq!(v.resolved.len(), expected.resolved.len());
        assert!(v.events.iter().any(|e| e.text.starts_with("resolved")));
        let engine = session.finish().unwrap();
        assert_eq!(engine.candidates(), &expected.candidates[..]);
    }

    #[test]
    fn pausing_stops_the_replay_and_commands_still_apply() {
        let session = Session::start_replay(setup(50.0));
        session.send(Command::SetPaused(true));
        let v = wait_for(&session, |v| v.paused);
        let seen = v.stats.readings;
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(session.latest().1.stats.readings, seen);
        let mut p = v.params.clone();
        p.bandwidth_m = 0.7;
        session.send(Command::SetParams(p));
        let v = wait_for(&session, |v| v.params.bandwidth_m == 0.7);
        assert!(
            v.events
                .iter()
                .any(|e| e.text.contains("bandwidth_m 1.0 -> 0.7")),
            "{:?}",
            v.events
        );
        let mut bad = v.params.clone();
        bad.fusion_range_m = -1.0;
        session.send(Command::SetParams(bad));
        let v = wait_for(&session, |v| {
            v.events.iter().any(|e| e.text.starts_with("refused"))
        });
        assert_eq!(v.params.fusion_range_m, 3.0);
        session.send(Command::Relabel);
        let v = wait_for(&session, |v| {
            v.events.iter().any(|e| e.text.starts_with("relabel"))
        });
        assert!(v.events.iter().any(|e| e.text.starts_with("relabel")));
        assert!(session.finish().is_some());
    }

    #[test]
    fn param_changes_name_each_changed_key() {
        let p = setup(1.0).engine.params().clone();
        let mut q = p.clone();
        q.k = 5;
        assert_eq!(param_changes(&p, &q), vec!["k 3 -> 5".to_string()]);
    }
}
