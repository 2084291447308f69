//! The engine on its own thread: readings and operator commands in, snapshots out.
//!
//! The UI never blocks the engine: it sends `Command`s over a channel and reads the latest
//! `EngineView` from a shared slot whenever it draws. The engine publishes at most every
//! `publish_every`, and at once after a command. Readings come from a feed (`feed`): a
//! recorded survey (replayed at a speed) or a live stream; everything else is the same for
//! both, and for the console and headless runs (`Ending`).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use super::command::Command;
use super::command::speed_label;
use super::drive::Drive;
use super::feed::{LiveFeed, ReadingFeed, Work};
use super::inputs::Inputs;
use super::live::Live;
use super::map_fit::{MapPlan, describe};
use super::view::{Arrival, EngineView, Event, Feed, MAX_PATH, ViewContext};
use crate::engine::Localizer;
use crate::estimate::contamination::{ContaminationMap, Raster};
use crate::estimate::labeling::Status;
use crate::log::recorder::Recorder;
use crate::model::Source;
use crate::readings::Reading;

/// The latest view, and a counter that changes with it.
struct Slot {
    view: Mutex<Arc<EngineView>>,
    version: AtomicU64,
    /// Set once the engine thread has finished its log (see `Closer`).
    closed: ClosedFlag,
}

/// The engine thread's "log finished", which a waiting thread wakes on at once. (Polling it
/// every 5 ms added 2.5 ms on average to every headless run: a quarter of a Table-I replay.)
#[derive(Default)]
struct ClosedFlag {
    set: Mutex<bool>,
    changed: Condvar,
}

impl ClosedFlag {
    fn set(&self) {
        *self.set.lock().unwrap_or_else(|e| e.into_inner()) = true;
        self.changed.notify_all();
    }

    /// Wait up to `wait` for the flag; whether it is set.
    fn wait(&self, wait: Duration) -> bool {
        let set = self.set.lock().unwrap_or_else(|e| e.into_inner());
        let (set, _) = self
            .changed
            .wait_timeout_while(set, wait, |set| !*set)
            .unwrap_or_else(|e| e.into_inner());
        *set
    }
}

/// Ends a session from another thread, for when the console's own thread cannot (stuck
/// writing to a terminal that went away): the engine finishes its log either way.
#[derive(Clone)]
pub struct Closer {
    commands: Sender<Command>,
    slot: Arc<Slot>,
}

impl Closer {
    /// Ask the engine to quit and wait up to `wait` for its log to be finished; true if it was.
    pub fn close(&self, wait: Duration) -> bool {
        let _ = self.commands.send(Command::Quit);
        self.slot.closed.wait(wait)
    }
}

/// Handle to a running engine thread.
pub struct Session {
    commands: Sender<Command>,
    slot: Arc<Slot>,
    handle: Option<JoinHandle<Finished>>,
    /// A headless session's runner, not started: `wait_headless` runs it on the calling
    /// thread, which would only wait (a thread of its own cost a Table-I replay 0.15 ms
    /// of its 5 to start, hand back and join, measured).
    pending: Option<Box<(Runner, Receiver<Command>)>>,
}

/// What the engine thread hands back.
pub struct Finished {
    pub engine: Localizer,
    /// A live session's input tally (lines, rejections by reason, dropped datagrams).
    pub input: Option<crate::report::InputCounts>,
    /// The survey ran to its end (a replay's last reading, a live input's end).
    pub completed: bool,
    /// A live session's readings a second, from its first reading's arrival until the
    /// engine had taken the last one.
    pub sustained_rate: f64,
    /// What the driver has to say in the report (merged time steps, the UDP caveat).
    pub notes: Vec<String>,
    /// A live session's lines and rejections (the first few named).
    pub tally: Option<crate::readings::file::LoadedReadings>,
    /// The contamination map fitted to the final state, when the mission's plan made it due.
    pub map: Option<ContaminationMap>,
}

impl Finished {
    /// The frame geographic readings of a live session were projected into.
    pub fn geo(&self) -> Option<&crate::readings::bgeigie::GeoFrame> {
        self.tally.as_ref().and_then(|t| t.geo.as_ref())
    }
}

/// How a session ends: `Console` when the operator quits (the view stays after the survey
/// is done), `Headless` as soon as the survey is done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    Console,
    Headless,
}

/// How long an idle headless session waits between looks at its commands: it never
/// publishes a view (`Runner::publish`), nobody draws it.
pub const HEADLESS_PUBLISH: Duration = Duration::from_secs(3600);

/// How long a replay at full speed runs readings back to back between looks at the
/// operator's commands, the stop flag and the view (`Runner::work`). Looking after every
/// reading read the clock about eight times a reading: 2 % of a Table I run (measured).
/// Two milliseconds is well inside a frame, so keys answer as fast.
const REPLAY_BATCH: Duration = Duration::from_millis(2);

/// How a replay session starts.
pub struct ReplaySetup {
    pub engine: Localizer,
    pub passes: Vec<Vec<Reading>>,
    pub mission: String,
    pub truth: Option<Vec<Source>>,
    /// When the contamination map is fitted, and what it needs of the mission.
    pub map_plan: MapPlan,
    /// The detector's dose-rate calibration, when its preset gives one (the status line).
    pub cps_per_usv_h: Option<f64>,
    pub speed: f64,
    pub rejected: u64,
    pub events: Vec<Event>,
    pub publish_every: Duration,
    /// Where the run is logged, if it is.
    pub recorder: Option<Recorder>,
    /// Recorded commands to re-apply at their engine steps (`--with-commands`).
    pub schedule: VecDeque<(u64, Command)>,
    pub ending: Ending,
}

/// How a live session starts.
pub struct LiveSetup {
    pub live: Live,
    pub inputs: Inputs,
    pub until_idle: Option<f64>,
    pub mission: String,
    pub truth: Option<Vec<Source>>,
    pub map_plan: MapPlan,
    pub cps_per_usv_h: Option<f64>,
    pub events: Vec<Event>,
    pub publish_every: Duration,
    pub ending: Ending,
}

/// What a session starts from.
struct Start {
    feed: Box<dyn ReadingFeed>,
    log_path: Option<String>,
    mission: String,
    truth: Option<Vec<Source>>,
    map_plan: MapPlan,
    cps_per_usv_h: Option<f64>,
    speed: f64,
    rejected: u64,
    events: Vec<Event>,
    publish_every: Duration,
    ending: Ending,
    /// Run on one of rayon's workers (`on_pool_worker`).
    on_pool: bool,
}

impl Start {
    /// How a replay starts: its drive, on a pool worker when its subsets can fork.
    fn replay(setup: ReplaySetup) -> Start {
        let log_path = setup.recorder.as_ref().map(Recorder::path_display);
        let on_pool = replay_forks(setup.engine.particles().len());
        let drive =
            Drive::new(setup.engine, setup.passes, setup.recorder).with_schedule(setup.schedule);
        Start {
            feed: Box::new(drive),
            log_path,
            mission: setup.mission,
            truth: setup.truth,
            map_plan: setup.map_plan,
            cps_per_usv_h: setup.cps_per_usv_h,
            speed: setup.speed,
            rejected: setup.rejected,
            events: setup.events,
            publish_every: setup.publish_every,
            ending: setup.ending,
            on_pool,
        }
    }
}

/// How often a finished session republishes its view (for the clock in the status line).
const IDLE_PUBLISH: Duration = Duration::from_secs(1);
/// How long a live session waits for input before it looks at the commands again.
const LIVE_WAIT: Duration = Duration::from_millis(5);
/// The window a live feed's arrival rate is measured over.
const ARRIVAL_WINDOW: Duration = Duration::from_secs(10);
/// Events kept for the log panel.
const MAX_EVENTS: usize = 200;
/// Cells of the contamination map as the console gets it: finer than any terminal.
const VIEW_RASTER_CELLS: usize = 250_000;

/// The engine thread's state besides the feed (which owns the engine).
struct Runner {
    feed: Box<dyn ReadingFeed>,
    log_path: Option<String>,
    mission: String,
    truth: Option<Vec<Source>>,
    map_plan: MapPlan,
    cps_per_usv_h: Option<f64>,
    /// The contamination map last fitted, and whether the engine is as it was then.
    map: Option<ContaminationMap>,
    map_fresh: bool,
    /// The map as the console draws it.
    map_raster: Option<Arc<Raster>>,
    speed: f64,
    paused: bool,
    /// Input lines rejected before the run (a replay's file).
    rejected: u64,
    path: VecDeque<Reading>,
    events: VecDeque<Event>,
    slot: Arc<Slot>,
    publish_every: Duration,
    last_publish: Instant,
    busy: Duration,
    busy_readings: usize,
    /// Kinds of warning already written to the event log (see `log_new_warnings`).
    warned: std::collections::BTreeSet<String>,
    /// The latest survey time seen.
    time_s: f64,
    /// When live readings arrived, over the last `ARRIVAL_WINDOW`.
    arrivals: VecDeque<Instant>,
    /// The first live reading's arrival, and the last moment the engine had taken every
    /// reading arrived (for the sustained rate).
    first_arrival: Option<Instant>,
    caught_up: Option<Instant>,
    started: Instant,
    ending: Ending,
    /// Whether it runs on one of rayon's workers (`on_pool_worker`).
    on_pool: bool,
    /// Said once, at once, and again in the report: the log stopped being written.
    log_failure: Option<String>,
    /// The resolved sources the event log has described (`describe_resolved`).
    resolved_seen: Vec<Source>,
}

impl Runner {
    /// A log write that failed since the last look is said now: in the event log, and on
    /// stderr for a headless run (the console's stderr is under its screen).
    fn report_log_failure(&mut self) {
        let Some(text) = self.feed.recorder().and_then(Recorder::take_new_error) else {
            return;
        };
        if self.ending == Ending::Headless {
            crate::error::warn(&format!("warning: {text}"));
        }
        self.event(format!("warning: {text}"));
        self.log_failure = Some(text);
    }

    fn engine(&self) -> &Localizer {
        self.feed.engine()
    }

    fn log(&mut self, text: String) {
        if let Some(rec) = self.feed.recorder() {
            rec.log(2, &text);
        }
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

    fn push_path(&mut self, r: Reading) {
        self.time_s = self.time_s.max(r.t);
        self.path.push_back(r);
        while self.path.len() > MAX_PATH {
            self.path.pop_front();
        }
    }

    /// A live feed's arrival rate and the age of its last reading (`None` for a replay).
    fn arrival(&self) -> Option<Arrival> {
        if !self.feed.is_live() {
            return None;
        }
        let now = Instant::now();
        let recent = self
            .arrivals
            .iter()
            .filter(|t| now.duration_since(**t) <= ARRIVAL_WINDOW)
            .count();
        let window = now.duration_since(self.started).min(ARRIVAL_WINDOW);
        Some(Arrival {
            rate_per_s: recent as f64 / window.as_secs_f64().max(1.0),
            last_age_s: self
                .arrivals
                .back()
                .map(|t| now.duration_since(*t).as_secs_f64()),
        })
    }

    /// A live reading was taken at `now`.
    fn note_arrival(&mut self, now: Instant) {
        self.first_arrival.get_or_insert(now);
        self.arrivals.push_back(now);
        while self
            .arrivals
            .front()
            .is_some_and(|t| now.duration_since(*t) > ARRIVAL_WINDOW)
            && self.arrivals.len() > 1
        {
            self.arrivals.pop_front();
        }
    }

    fn view(&self) -> EngineView {
        let rate = if self.busy.as_secs_f64() > 0.0 {
            self.busy_readings as f64 / self.busy.as_secs_f64()
        } else {
            0.0
        };
        let (feed, rejected) = self.feed.status(self.speed);
        let ctx = ViewContext {
            mission: &self.mission,
            truth: self.truth.as_deref(),
            path: &self.path,
            feed,
            paused: self.paused,
            finished: self.feed.finished(),
            rejected: rejected.max(self.rejected),
            engine_rate: rate,
            events: &self.events,
            log_path: self.log_path.as_deref(),
            time_s: self.time_s,
            arrival: self.arrival(),
            contamination: self.map_raster.clone(),
            cps_per_usv_h: self.cps_per_usv_h,
        };
        EngineView::capture(self.engine(), &ctx)
    }

    /// Put a fresh view in the slot for the console to draw; nobody draws a headless one.
    fn publish(&mut self) {
        if self.ending == Ending::Headless {
            return;
        }
        let view = Arc::new(self.view());
        if let Ok(mut slot) = self.slot.view.lock() {
            *slot = view;
        }
        self.slot.version.fetch_add(1, Ordering::Release);
        self.last_publish = Instant::now();
    }

    /// Write the engine's warnings of a kind not written yet to the event log and the log.
    /// A kind is the text without its numbers: an estimate every 100 readings would otherwise
    /// repeat "counts left unexplained" with each new checksum.
    fn log_new_warnings(&mut self) {
        for w in self.engine().warnings() {
            if self.warned.insert(warning_kind(&w)) {
                self.log(format!("warning: {w}"));
            }
        }
    }

    /// Log sources resolved now that were not when this was last asked
    /// (`Params::new_source_radius_m`).
    fn describe_resolved(&mut self) {
        let now = self.engine().resolved().to_vec();
        let before = std::mem::replace(&mut self.resolved_seen, now);
        let radius = self.engine().params().new_source_radius_m();
        let new: Vec<String> = self
            .engine()
            .resolved_records()
            .iter()
            .filter(|c| {
                c.status == Status::Resolved
                    && before.iter().all(|b| b.distance(&c.source) >= radius)
            })
            .map(|c| {
                format!(
                    "#{} ({:.2}, {:.2}) {:.1} uCi c_k {:.2}",
                    c.id,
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

    /// Record a console-only command (pause, speed, snapshot, quit) in the log.
    fn record(&mut self, name: &str, detail: &str) {
        let at = self.feed.step();
        if let Some(rec) = self.feed.recorder() {
            rec.on_command(name, at, detail, None);
        }
    }

    /// Save a snapshot next to the log, and say where (or why not) in the event log.
    fn snapshot(&mut self) {
        let path: Vec<Reading> = self.path.iter().cloned().collect();
        let ctx = super::snapshot::SnapshotContext {
            mission: &self.mission,
            truth: self.truth.as_deref(),
            path: &path,
        };
        let log = self.log_path.as_deref().map(std::path::Path::new);
        let text = match super::snapshot::save(self.engine(), &ctx, log) {
            Ok((json, svg)) => {
                self.record(Command::Snapshot.name(), &json.display().to_string());
                format!("snapshot: {} and {}", json.display(), svg.display())
            }
            Err(e) => format!("snapshot failed: {e:#}"),
        };
        self.log(text);
    }

    /// Fit the contamination map to the engine as it stands: said in the event log, written
    /// to the log (`/estimator/contamination`), and drawn by the console.
    fn fit_map(&mut self) {
        let started = Instant::now();
        let map = self.map_plan.fit(self.engine());
        let line = describe(map.as_ref(), &self.map_plan, started);
        if let (Some(m), Some(rec)) = (&map, self.feed.recorder()) {
            rec.on_contamination(m);
        }
        self.log(line);
        self.map_raster = map.as_ref().map(|m| Arc::new(m.raster(VIEW_RASTER_CELLS)));
        self.map = map;
        self.map_fresh = true;
    }

    /// Refit the map when the plan makes it due and the engine changed since the last fit.
    fn refresh_map(&mut self) {
        if !self.map_fresh && self.map_plan.due(self.engine()) {
            self.fit_map();
        }
    }

    /// Apply a command; returns false on Quit.
    fn apply(&mut self, cmd: Command) -> bool {
        match cmd {
            Command::Quit => {
                self.record(Command::Quit.name(), "");
                return false;
            }
            Command::SetPaused(p) => {
                self.paused = p;
                self.record(Command::SetPaused(p).name(), "");
                self.log(match (p, self.feed.is_live()) {
                    (true, true) => "view frozen (readings are still taken)".into(),
                    (true, false) => "paused".into(),
                    (false, _) => "resumed".into(),
                });
            }
            Command::SetSpeed(s) => {
                self.speed = s;
                self.record(Command::SetSpeed(s).name(), &speed_label(s));
                self.log(format!("replay speed {}", speed_label(s)));
            }
            Command::Snapshot => self.snapshot(),
            Command::FitMap => {
                self.record(Command::FitMap.name(), "");
                self.fit_map();
            }
            other => {
                for line in self.feed.apply(&other) {
                    self.event(line);
                }
                self.map_fresh = false;
                // A finished survey's map follows what the operator changes.
                if self.feed.finished() && (self.map.is_some() || self.map_plan.due(self.engine()))
                {
                    self.fit_map();
                }
                if matches!(
                    other,
                    Command::Relabel | Command::Refilter | Command::SetParams(_)
                ) {
                    self.describe_resolved();
                }
            }
        }
        true
    }

    /// The feed's next work, with its events; returns whether more input may be waiting,
    /// and how long a replay waits before its next reading. A replay with no wait between
    /// readings takes them back to back for up to `REPLAY_BATCH`, until one ends a time
    /// step, and only then looks at the commands and the view again.
    fn work(&mut self, wait: Duration) -> (bool, Duration) {
        if self.feed.is_live() {
            let work = self.feed.work(wait);
            return self.take(work);
        }
        if self.on_pool {
            // The pool's other workers kept awake for the batch only: a console replay
            // paused, or done and looked at, spins no core.
            crate::filter::awake::with_helpers_awake(|| self.replay_batch(wait))
        } else {
            self.replay_batch(wait)
        }
    }

    /// `work` for a replay: readings back to back for up to `REPLAY_BATCH`.
    fn replay_batch(&mut self, wait: Duration) -> (bool, Duration) {
        let started = Instant::now();
        loop {
            let work = self.feed.work(wait);
            let readings_only =
                !work.estimated && work.events.is_empty() && work.closing.is_empty();
            let (busy, pause) = self.take(work);
            let elapsed = started.elapsed();
            if !readings_only || !pause.is_zero() || self.feed.finished() || elapsed >= REPLAY_BATCH
            {
                // The processing speed a replay's status line shows (a live feed shows its
                // arrival rate instead, and its time includes waiting for input).
                self.busy += elapsed;
                return (busy, pause);
            }
        }
    }

    /// One piece of the feed's work: its readings into the path, its events into the log.
    fn take(&mut self, work: Work) -> (bool, Duration) {
        self.busy_readings += work.readings.len();
        if !work.readings.is_empty() || work.estimated {
            self.map_fresh = false;
        }
        let mut pause = Duration::ZERO;
        for (r, at) in work.readings {
            match at {
                Some(at) => self.note_arrival(at),
                None => pause = Duration::from_secs_f64((r.dwell_s / self.speed).clamp(0.0, 10.0)),
            }
            self.push_path(r);
        }
        for e in work.events {
            self.log(e);
        }
        if work.estimated {
            self.describe_resolved();
            self.log_new_warnings();
        }
        for e in work.closing {
            self.log(e);
        }
        let arrived_since = self
            .arrivals
            .back()
            .is_some_and(|a| self.caught_up.is_none_or(|c| c < *a));
        // Held inputs are the engine's to take yet (the status line's count).
        let held = matches!(self.feed.status(self.speed).0, Feed::Live { held: 1.., .. });
        if arrived_since && !held {
            self.caught_up = Some(Instant::now());
        }
        (work.busy, pause)
    }

    /// Work until the session ends: the survey's end (headless), a Quit, or `stop` raised
    /// (a signal, taken as a Quit). Returns whether `stop` ended it.
    fn run(mut self, commands: Receiver<Command>, stop: Option<&AtomicBool>) -> (Finished, bool) {
        let stopped = self.work_until_done(&commands, stop);
        (self.close(), stopped)
    }

    fn work_until_done(&mut self, commands: &Receiver<Command>, stop: Option<&AtomicBool>) -> bool {
        self.publish();
        let mut due = Instant::now();
        let live = self.feed.is_live();
        // Input was waiting at the last look: look for commands without waiting.
        let mut busy = false;
        // The finished state has been published.
        let mut shown_done = false;
        loop {
            if self.ending == Ending::Headless && self.feed.finished() {
                self.feed.settle();
                return false;
            }
            if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                self.apply(Command::Quit);
                return true;
            }
            let finished = self.feed.finished();
            let idle = finished || (self.paused && !live);
            // A live session waits on its input instead (`ReadingFeed::work`).
            let timeout = if busy || live {
                Duration::ZERO
            } else if idle {
                self.publish_every.min(Duration::from_secs(1))
            } else {
                due.saturating_duration_since(Instant::now())
            };
            match commands.recv_timeout(timeout) {
                Ok(cmd) => {
                    if !self.apply(cmd) {
                        return false;
                    }
                    self.publish();
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => return false,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if live && !finished {
                let wait = if busy { Duration::ZERO } else { LIVE_WAIT };
                busy = self.work(wait).0;
            } else if live {
                // Input over: nothing to wait on but the operator.
                std::thread::sleep(LIVE_WAIT);
            } else if !idle {
                let (_, pause) = self.work(Duration::ZERO);
                due = Instant::now() + pause;
            }
            self.report_log_failure();
            // A paused live view is frozen: readings are taken, the view is not refreshed.
            let frozen = self.paused && live;
            // Once the survey is done the view changes only by commands (published at once)
            // and by the clock in the status line: once a second is enough (measured at 1e5
            // particles: republishing every frame cost 3 % of a core idle).
            let finished = self.feed.finished();
            if finished && !shown_done {
                self.refresh_map();
            }
            let every = if finished && shown_done {
                IDLE_PUBLISH
            } else {
                self.publish_every
            };
            if !frozen && (self.last_publish.elapsed() >= every || finished && !shown_done) {
                self.publish();
                shown_done = finished;
            }
        }
    }

    /// The end of a session: its last estimate, map and log, and the engine handed back.
    fn close(mut self) -> Finished {
        let completed = self.feed.finished();
        let last_arrival = self.arrivals.back().copied();
        let sustained_rate = sustained_rate(
            self.busy_readings,
            self.first_arrival,
            last_arrival,
            self.caught_up,
        );
        // The survey's last estimate (a cut-short one too), then its map, then the log closes.
        self.feed.wind_up();
        self.refresh_map();
        let map = if self.map_plan.due(self.engine()) {
            self.map.take()
        } else {
            None
        };
        // The log is written behind: its last write errors are known once it caught up.
        if let Some(rec) = self.feed.recorder() {
            rec.settle();
        }
        self.report_log_failure();
        let closed = self.feed.close();
        let mut notes = closed.notes;
        match (&closed.log_error, self.log_failure.take()) {
            (_, Some(said)) => notes.push(said),
            (Some(e), None) => {
                let text = format!("the log is incomplete: {e}");
                crate::error::warn(&format!("warning: {text}"));
                notes.push(text);
            }
            (None, None) => {}
        }
        self.slot.closed.set();
        Finished {
            engine: closed.engine,
            input: closed.input,
            completed,
            sustained_rate,
            notes,
            tally: closed.tally,
            map,
        }
    }
}

/// A warning's kind: its text without the numbers in it.
pub fn warning_kind(warning: &str) -> String {
    warning.chars().filter(|c| !c.is_ascii_digit()).collect()
}

/// The view before the first publish. A headless session never publishes, so its
/// placeholder holds no particles.
fn empty_view(
    engine: &Localizer,
    mission: &str,
    truth: Option<&[Source]>,
    feed: Feed,
    ending: Ending,
) -> EngineView {
    let (path, events) = (VecDeque::new(), VecDeque::new());
    let ctx = ViewContext {
        truth,
        ..ViewContext::plain(mission, &path, &events, feed)
    };
    match ending {
        Ending::Headless => EngineView::without_particles(engine, &ctx),
        Ending::Console => EngineView::capture(engine, &ctx),
    }
}

/// Run `work` on one of rayon's workers while this thread waits: from there the filter forks
/// a reading's chunks in a few microseconds, where from any other thread each fork waited
/// for a worker to wake and to be woken back (`filter::chunks::PARALLEL_FROM`). The 1e6
/// survey replay: 1.16-1.22x (two rounds of 4 interleaved runs), the same bits.
///
/// Only when `on_pool`: for a replay whose engine has particles enough for a subset to fork
/// at all (the hop there and back cost a Table-I-size replay, 1,000 particles in 8 ms,
/// about 2 %, measured; an engine re-filtered with more particles later keeps the thread
/// it started on), not for a live stream (`Session::start_live` says why).
fn on_pool_worker<R: Send>(on_pool: bool, work: impl FnOnce() -> R + Send) -> R {
    if on_pool {
        rayon::scope(|_| work())
    } else {
        work()
    }
}

/// Whether a replay of `particles` runs on a pool worker: when a reading's subset can reach
/// the size from which chunks fork there (a smaller engine's subsets never do).
fn replay_forks(particles: usize) -> bool {
    particles >= crate::filter::chunks::PARALLEL_FROM
}

impl Session {
    fn spawn(start: Start) -> Session {
        let (feed, _) = start.feed.status(start.speed);
        let placeholder = empty_view(
            start.feed.engine(),
            &start.mission,
            start.truth.as_deref(),
            feed,
            start.ending,
        );
        let slot = Arc::new(Slot {
            view: Mutex::new(Arc::new(placeholder)),
            version: AtomicU64::new(0),
            closed: ClosedFlag::default(),
        });
        let (tx, rx) = channel();
        let runner = Runner {
            feed: start.feed,
            log_path: start.log_path,
            mission: start.mission,
            truth: start.truth,
            map_plan: start.map_plan,
            cps_per_usv_h: start.cps_per_usv_h,
            map: None,
            map_fresh: false,
            map_raster: None,
            speed: start.speed,
            paused: false,
            rejected: start.rejected,
            path: VecDeque::new(),
            events: start.events.into_iter().collect(),
            slot: slot.clone(),
            publish_every: start.publish_every,
            last_publish: Instant::now(),
            busy: Duration::ZERO,
            busy_readings: 0,
            warned: Default::default(),
            time_s: 0.0,
            arrivals: VecDeque::new(),
            first_arrival: None,
            caught_up: None,
            started: Instant::now(),
            ending: start.ending,
            on_pool: start.on_pool,
            log_failure: None,
            resolved_seen: Vec::new(),
        };
        if runner.ending == Ending::Headless {
            return Session {
                commands: tx,
                slot,
                handle: None,
                pending: Some(Box::new((runner, rx))),
            };
        }
        let handle = std::thread::Builder::new()
            .name("radloc-engine".into())
            .spawn(move || {
                let on_pool = runner.on_pool;
                on_pool_worker(on_pool, || runner.run(rx, None).0)
            })
            .ok();
        Session {
            commands: tx,
            slot,
            handle,
            pending: None,
        }
    }

    /// Start replaying on a new thread; a headless replay runs when `wait_headless` is called.
    pub fn start_replay(setup: ReplaySetup) -> Session {
        Session::spawn(Start::replay(setup))
    }

    /// Start taking a live stream on a new thread; a headless one runs when `wait_headless`
    /// is called.
    pub fn start_live(setup: LiveSetup) -> Session {
        let log_path = setup.live.recorder.as_ref().map(Recorder::path_display);
        let feed = LiveFeed::new(setup.live, setup.inputs, setup.until_idle);
        Session::spawn(Start {
            feed: Box::new(feed),
            log_path,
            mission: setup.mission,
            truth: setup.truth,
            map_plan: setup.map_plan,
            cps_per_usv_h: setup.cps_per_usv_h,
            speed: 1.0,
            rejected: 0,
            events: setup.events,
            publish_every: setup.publish_every,
            ending: setup.ending,
            // A live stream's runner stays on its own thread: its estimates run beside it
            // on the second core, where a chunk forked to a worker sharing that core could
            // wait a scheduler's time slice; and it measured no faster (at 1e5 particles,
            // two rounds of interleaved runs: 1,717 against 1,570 readings/s, then 1,389
            // against 1,498, the spreads overlapping).
            on_pool: false,
        })
    }

    /// Run a headless session (`Ending::Headless`) on this thread to its end, or until `stop`
    /// is raised (a signal, looked at between readings), then take its engine back. Returns
    /// whether it was stopped. A console session, whose runner is on its own thread and
    /// ended by the operator, is ended at once (`finish_all`).
    pub fn wait_headless(mut self, stop: &AtomicBool) -> (Option<Finished>, bool) {
        let Some(pending) = self.pending.take() else {
            return (self.finish_all(), false);
        };
        let (runner, commands) = *pending;
        // A panic in the engine is a bug; as on its own thread, it ends the session with no
        // engine to hand back (the panic has been printed).
        let run = std::panic::AssertUnwindSafe(|| {
            let on_pool = runner.on_pool;
            on_pool_worker(on_pool, || runner.run(commands, Some(stop)))
        });
        match std::panic::catch_unwind(run) {
            Ok((finished, stopped)) => (Some(finished), stopped),
            Err(_) => (None, false),
        }
    }

    /// A handle that can end this session from another thread.
    pub fn closer(&self) -> Closer {
        Closer {
            commands: self.commands.clone(),
            slot: self.slot.clone(),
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
    pub fn finish(self) -> Option<Localizer> {
        self.finish_all().map(|f| f.engine)
    }

    /// Stop the engine thread; the engine and, for live sessions, the input tally.
    pub fn finish_all(mut self) -> Option<Finished> {
        let _ = self.commands.send(Command::Quit);
        if let Some(pending) = self.pending.take() {
            // Never started: it takes the Quit at once.
            let (runner, commands) = *pending;
            return Some(runner.run(commands, None).0);
        }
        self.handle.take().and_then(|h| h.join().ok())
    }
}

/// A live session's readings a second: `readings` from the first one's arrival until the
/// engine had taken the last (`caught_up`), or until it arrived if that is later. Not until
/// it arrived alone: input held for the engine (a re-filter, an estimate, a time step's
/// adoption) arrives as fast as it is sent, and counted so, issue 14's yard streamed at full
/// speed read 11,400-14,900 readings/s, about twice what the engine took.
fn sustained_rate(
    readings: usize,
    first: Option<Instant>,
    last_arrival: Option<Instant>,
    caught_up: Option<Instant>,
) -> f64 {
    match (first, caught_up.max(last_arrival)) {
        (Some(a), Some(b)) if b > a => readings.saturating_sub(1) as f64 / (b - a).as_secs_f64(),
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rate runs to when the engine had taken the last reading, where that came after
    /// its arrival (input held), and to the arrival otherwise.
    #[test]
    fn the_sustained_rate_runs_until_the_engine_has_taken_the_last_reading() {
        let first = Instant::now();
        let (arrived, taken) = (
            first + Duration::from_secs(1),
            first + Duration::from_secs(4),
        );
        let rate = |caught_up| sustained_rate(1_001, Some(first), Some(arrived), caught_up);
        assert_eq!(rate(Some(taken)), 250.0);
        assert_eq!(rate(Some(first + Duration::from_millis(500))), 1_000.0);
        assert_eq!(rate(None), 1_000.0);
        assert_eq!(sustained_rate(1, Some(first), Some(first), None), 0.0);
    }

    #[test]
    fn replays_with_particles_enough_to_fork_go_to_the_pool_and_smaller_ones_stay() {
        use crate::filter::chunks::{PARALLEL_FROM, forks_for};
        // A subset can be as large as the engine: an engine of PARALLEL_FROM particles
        // can fork on a worker, and one particle fewer never can.
        assert!(replay_forks(PARALLEL_FROM) && replay_forks(1_000_000));
        assert!(!replay_forks(PARALLEL_FROM - 1) && !replay_forks(1_000));
        let forks_on_a_worker = |len| rayon::scope(|_| forks_for(len));
        assert!(forks_on_a_worker(PARALLEL_FROM));
        assert!(!forks_on_a_worker(PARALLEL_FROM - 1));
    }

    #[test]
    fn a_runner_that_forks_runs_on_a_pool_worker_and_one_that_cannot_stays_on_its_thread() {
        assert!(on_pool_worker(true, rayon::current_thread_index).is_some());
        assert_eq!(on_pool_worker(false, rayon::current_thread_index), None);
    }

    #[test]
    fn the_closed_flag_wakes_its_waiter_and_times_out_when_unset() {
        let flag = Arc::new(ClosedFlag::default());
        assert!(!flag.wait(Duration::from_millis(1)), "not set yet");
        let setter = {
            let flag = flag.clone();
            std::thread::spawn(move || flag.set())
        };
        // Set from another thread: the waiter is woken, not left to its timeout (a set
        // without the notify would hold it the whole 20 s).
        let started = Instant::now();
        assert!(flag.wait(Duration::from_secs(20)));
        assert!(started.elapsed() < Duration::from_secs(10), "not woken");
        setter.join().expect("the setter finished");
        assert!(flag.wait(Duration::ZERO), "it stays set");
    }

    #[test]
    fn a_warning_is_one_kind_whatever_its_numbers() {
        let a = "counts left unexplained: checksum 925.5 against bg_thresh 166.8; more passes";
        let b = "counts left unexplained: checksum 133.7 against bg_thresh 166.8; more passes";
        assert_eq!(warning_kind(a), warning_kind(b));
        assert_ne!(
            warning_kind(a),
            warning_kind("3 readings treated as outliers")
        );
    }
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
            prior: None,
        };
        ReplaySetup {
            engine: Localizer::new(config),
            passes: group_into_passes(readings),
            mission: "test".into(),
            truth: Some(truth),
            map_plan: MapPlan::automatic(0.0),
            cps_per_usv_h: None,
            speed,
            rejected: 0,
            events: Vec::new(),
            publish_every: Duration::from_millis(5),
            recorder: None,
            schedule: Default::default(),
            ending: Ending::Console,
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

    /// A feed that notes, at each piece of work, how many helpers its thread keeps awake.
    struct AwakeProbe {
        feed: Box<dyn ReadingFeed>,
        most_awake: Arc<std::sync::atomic::AtomicUsize>,
    }

    impl ReadingFeed for AwakeProbe {
        fn engine(&self) -> &Localizer {
            self.feed.engine()
        }
        fn recorder(&mut self) -> Option<&mut Recorder> {
            self.feed.recorder()
        }
        fn finished(&self) -> bool {
            self.feed.finished()
        }
        fn is_live(&self) -> bool {
            self.feed.is_live()
        }
        fn step(&self) -> u64 {
            self.feed.step()
        }
        fn status(&self, speed: f64) -> (Feed, u64) {
            self.feed.status(speed)
        }
        fn apply(&mut self, cmd: &Command) -> Vec<String> {
            self.feed.apply(cmd)
        }
        fn work(&mut self, wait: Duration) -> Work {
            let awake = crate::filter::awake::helpers_awake();
            self.most_awake.fetch_max(awake, Ordering::Relaxed);
            self.feed.work(wait)
        }
        fn settle(&mut self) {
            self.feed.settle()
        }
        fn wind_up(&mut self) {
            self.feed.wind_up()
        }
        fn close(self: Box<Self>) -> crate::app::feed::Closed {
            self.feed.close()
        }
    }

    #[test]
    fn a_replay_that_can_fork_takes_its_readings_with_the_pools_helpers_awake() {
        // The speed of a large replay rests on it: a lone chunk is split only for helpers
        // kept awake (`filter::chunks::Plan`), and nothing else would fail without it.
        let most_awake = |particles: usize| {
            let mut setup = setup(f64::INFINITY);
            let mut params = setup.engine.params().clone();
            params.particles = particles;
            setup.engine = Localizer::new(EngineConfig {
                params,
                ..setup.engine.config().clone()
            });
            let seen = Arc::new(std::sync::atomic::AtomicUsize::new(0));
            let mut start = Start::replay(setup);
            start.feed = Box::new(AwakeProbe {
                feed: start.feed,
                most_awake: seen.clone(),
            });
            let session = Session::spawn(start);
            assert!(wait_for(&session, |v| v.finished).finished);
            session.finish().expect("the engine back");
            seen.load(Ordering::Relaxed)
        };
        let helpers = crate::filter::awake::helpers_for(rayon::current_num_threads());
        assert_eq!(most_awake(crate::filter::chunks::PARALLEL_FROM), helpers);
        // One that cannot fork stays on its own thread, where nothing is kept awake.
        assert_eq!(most_awake(1_000), 0);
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
    fn a_map_asked_for_mid_survey_is_fitted_now_and_only_a_due_one_reaches_the_result() {
        // Paused part-way: the survey is not over, and the plan (automatic) does not make a
        // map due on these well-explained readings.
        let session = Session::start_replay(setup(50.0));
        wait_for(&session, |v| v.stats.readings >= 30);
        session.send(Command::SetPaused(true));
        wait_for(&session, |v| v.paused);
        session.send(Command::FitMap);
        let v = wait_for(&session, |v| v.contamination.is_some());
        assert!(!v.finished);
        assert!(
            v.events
                .iter()
                .any(|e| e.text.starts_with("contamination map: ")),
            "{:?}",
            v.events
        );
        // The operator's map is drawn, but the report's map is the plan's: none here.
        let done = session.finish_all().unwrap();
        assert!(done.map.is_none());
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
        session.send(Command::SetParams(Box::new(p)));
        let v = wait_for(&session, |v| v.params.bandwidth_m == 0.7);
        assert!(
            v.events
                .iter()
                .any(|e| e.text.contains("bandwidth_m 1 -> 0.7")),
            "{:?}",
            v.events
        );
        let mut bad = v.params.clone();
        bad.fusion_range_m = -1.0;
        session.send(Command::SetParams(Box::new(bad)));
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
}
