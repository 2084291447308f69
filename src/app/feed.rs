//! Where a session's readings come from: a recorded survey (`Drive`) or a live stream
//! (`LiveFeed`). The engine thread (`session`) asks a feed for work and hands it the
//! operator's commands; pacing, the view, the event log and the ending are the same for
//! both, so they are written once there.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use super::command::Command;
use super::drive::{Drive, estimate_summary};
use super::inputs::{Input, Inputs};
use super::live::Live;
use super::view::Feed;
use crate::engine::Localizer;
use crate::engine::replay::Progress;
use crate::log::recorder::Recorder;
use crate::readings::Reading;
use crate::readings::file::LoadedReadings;
use crate::report::InputCounts;

/// Inputs handled between two looks at the command channel.
const INPUT_BATCH: usize = 256;
/// "waiting for data" after this long without input.
const WAITING_AFTER: Duration = Duration::from_secs(2);
/// How long a live feed waits for input at most while a time step's end waits for its
/// estimate or its adoption's screen and checksum (`Live::boundary_waiting`).
const BOUNDARY_LOOK: Duration = Duration::from_millis(1);

/// What one piece of work did.
#[derive(Default)]
pub struct Work {
    /// Readings taken, with when they arrived (live feeds).
    pub readings: Vec<(Reading, Option<Instant>)>,
    /// Event-log lines, in order, before the estimate's resolved sources are described.
    pub events: Vec<String>,
    /// An estimate ran (its resolved sources and warnings are described next).
    pub estimated: bool,
    /// Event-log lines after those.
    pub closing: Vec<String>,
    /// More input may be waiting: look again without waiting.
    pub busy: bool,
}

/// What a feed hands back at the end.
pub struct Closed {
    pub engine: Localizer,
    /// The log could not be finished: why.
    pub log_error: Option<String>,
    pub input: Option<InputCounts>,
    /// What the feed has to say in the report (merged time steps, the UDP caveat).
    pub notes: Vec<String>,
    pub tally: Option<LoadedReadings>,
}

/// A source of readings for the engine thread.
pub trait ReadingFeed: Send {
    fn engine(&self) -> &Localizer;
    fn recorder(&mut self) -> Option<&mut Recorder>;
    /// The survey has run to its end.
    fn finished(&self) -> bool;
    /// Readings arrive by themselves (a live feed keeps taking them while the view is
    /// frozen); a replay's are paced by the session.
    fn is_live(&self) -> bool;
    /// The engine step a command is recorded at (`rad.Command.at`).
    fn step(&self) -> u64;
    /// How the status line names the feed (`speed`: the replay speed), and the input lines
    /// rejected so far.
    fn status(&self, speed: f64) -> (Feed, u64);
    /// Apply a command that changes the engine (recorded); the event lines.
    fn apply(&mut self, cmd: &Command) -> Vec<String>;
    /// The next piece of work: one replayed reading, or what a live input delivered,
    /// waiting up to `wait` for it.
    fn work(&mut self, wait: Duration) -> Work;
    /// Apply what is still due before the run ends (a replay's scheduled commands).
    fn settle(&mut self) {}
    /// The run is over: end the last time step and estimate on what was taken if it was cut
    /// short. Called once, before `close`.
    fn wind_up(&mut self);
    /// Finish the log and hand the engine back.
    fn close(self: Box<Self>) -> Closed;
}

impl ReadingFeed for Drive {
    fn engine(&self) -> &Localizer {
        &self.engine
    }

    fn recorder(&mut self) -> Option<&mut Recorder> {
        self.recorder.as_mut()
    }

    fn finished(&self) -> bool {
        self.replay.is_finished()
    }

    fn is_live(&self) -> bool {
        false
    }

    fn step(&self) -> u64 {
        self.ticks
    }

    fn status(&self, speed: f64) -> (Feed, u64) {
        (Feed::Replay { speed }, 0)
    }

    fn apply(&mut self, cmd: &Command) -> Vec<String> {
        Drive::apply(self, cmd)
    }

    fn work(&mut self, _wait: Duration) -> Work {
        let (progress, reading) = self.tick();
        let mut work = Work::default();
        match progress {
            Progress::Assimilated => {
                work.readings.extend(reading.map(|r| (r, None)));
            }
            Progress::StepEnded => {
                let s = self.engine.stats();
                work.events.push(format!(
                    "time step {} ended (iteration {})",
                    s.time_steps, s.iteration
                ));
            }
            Progress::Estimated { more } => {
                work.events.push(estimate_summary(&self.engine, "estimate"));
                work.estimated = true;
                work.closing.push(if more {
                    let it = self.engine.stats().iteration;
                    format!("checksum over bg_thresh: iteration {it} starts")
                } else {
                    "survey done".into()
                });
            }
            Progress::Finished => {}
        }
        work
    }

    fn settle(&mut self) {
        self.apply_due();
    }

    fn wind_up(&mut self) {
        self.estimate_cut_short();
    }

    fn close(mut self: Box<Self>) -> Closed {
        let log_error = self.finish_log();
        Closed {
            engine: self.engine,
            log_error,
            input: None,
            notes: Vec::new(),
            tally: None,
        }
    }
}

/// A live stream and when it last delivered.
pub struct LiveFeed {
    pub live: Live,
    pub inputs: Inputs,
    /// End the stream after this many seconds without input.
    pub until_idle: Option<f64>,
    last_input: Instant,
    ended: bool,
}

impl LiveFeed {
    pub fn new(live: Live, inputs: Inputs, until_idle: Option<f64>) -> LiveFeed {
        LiveFeed {
            live,
            inputs,
            until_idle,
            last_input: Instant::now(),
            ended: false,
        }
    }

    fn end(&mut self, why: &str, work: &mut Work) {
        work.events.extend(self.live.finish());
        self.ended = true;
        work.events.push(why.into());
    }

    /// One input; readings and rejections go into `work`.
    fn take(&mut self, input: Input, work: &mut Work) {
        match input {
            Input::Line {
                source,
                line,
                bytes,
            } => {
                let rejected = self.live.tally.rejected;
                if let Some(r) = self.live.line(&source, line, &bytes) {
                    work.readings.push((r, Some(Instant::now())));
                }
                // The first few bad lines are named; the report counts them all.
                if self.live.tally.rejected > rejected
                    && let Some(rej) = self
                        .live
                        .tally
                        .first_rejections
                        .last()
                        .filter(|_| self.live.tally.rejected <= 5)
                {
                    work.events
                        .push(format!("input {source} line {}: {}", rej.line, rej.reason));
                }
            }
            Input::TooLong { source, line, len } => self.live.too_long(&source, line, len),
            Input::Note { source, text } => work.events.push(format!("{source} {text}")),
            Input::Closed { source, failed } => {
                match failed {
                    Some((line, error)) => {
                        work.events
                            .push(format!("{source} closed on line {line}: {error}"));
                        self.live.read_failed(&source, line, &error);
                    }
                    None => work.events.push(format!("{source} closed")),
                }
                if self.inputs.ends_on_close {
                    self.end("input ended", work);
                }
            }
        }
    }
}

impl ReadingFeed for LiveFeed {
    fn engine(&self) -> &Localizer {
        &self.live.engine
    }

    fn recorder(&mut self) -> Option<&mut Recorder> {
        self.live.recorder.as_mut()
    }

    fn finished(&self) -> bool {
        self.ended
    }

    fn is_live(&self) -> bool {
        true
    }

    fn step(&self) -> u64 {
        self.live.readings
    }

    fn status(&self, _speed: f64) -> (Feed, u64) {
        let waiting = !self.ended && self.last_input.elapsed() >= WAITING_AFTER;
        let feed = Feed::Live {
            waiting,
            held: self.live.held_count(),
            held_for: self.live.held_for(),
        };
        (feed, self.live.tally.rejected)
    }

    fn apply(&mut self, cmd: &Command) -> Vec<String> {
        self.live.command(cmd)
    }

    /// Waits on the input, not on the command channel: a reading is taken the moment it
    /// arrives, and commands are looked at between batches.
    fn work(&mut self, wait: Duration) -> Work {
        let mut work = Work::default();
        if self.ended {
            return work;
        }
        let resolved_before = self.live.engine.resolved().len();
        if self.live.held_full() {
            // The engine is behind a re-filter: input waits in its channel (back-pressure).
            std::thread::sleep(wait.min(Duration::from_millis(5)));
            work.events.extend(self.live.poll());
            return work;
        }
        // A time step's end waiting for its estimate or adoption is looked at sooner: every
        // boundary holds the input for its adoption's screen, and looked at only when the
        // wait for input ran out, issue 14's yard streamed at full speed was taken at
        // 4,400-4,900 readings/s against 5,600-6,600 with the screen in place (6,300-6,700
        // looked at so).
        let wait = if self.live.boundary_waiting() {
            wait.min(BOUNDARY_LOOK)
        } else {
            wait
        };
        let mut next = match self.inputs.rx.recv_timeout(wait) {
            Ok(i) => Some(Ok(i)),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(Err(TryRecvError::Disconnected)),
        };
        for _ in 0..INPUT_BATCH {
            match next.take().unwrap_or_else(|| self.inputs.rx.try_recv()) {
                Ok(input) => {
                    work.busy = true;
                    self.last_input = Instant::now();
                    self.take(input, &mut work);
                }
                Err(TryRecvError::Empty) => break,
                // Every input is gone: the survey ends as it would on a closed input.
                Err(TryRecvError::Disconnected) => {
                    self.end("input ended", &mut work);
                }
            }
            if self.ended {
                break;
            }
        }
        // A re-filter or estimate that finished meanwhile is taken in; input still held
        // that can be taken now is taken at the next look, without waiting for more.
        work.events.extend(self.live.poll());
        work.busy |= self.live.can_take_held();
        if !work.busy
            && !self.ended
            && self
                .until_idle
                .is_some_and(|s| self.last_input.elapsed().as_secs_f64() >= s)
        {
            self.end("input idle: stream ended", &mut work);
        }
        if self.live.engine.resolved().len() != resolved_before {
            work.events
                .push(estimate_summary(&self.live.engine, "estimate"));
            work.estimated = true;
        }
        work
    }

    fn wind_up(&mut self) {
        if !self.ended {
            self.live.finish();
            self.ended = true;
        }
    }

    fn close(mut self: Box<Self>) -> Closed {
        // The sockets close first: their descriptors are free for the log and the report.
        drop(self.inputs.net.take());
        let log_error = self.live.finish_log();
        let counters = &self.inputs.counters;
        let mut input = self
            .live
            .input_counts(counters.udp_dropped.load(Ordering::Relaxed));
        input.connections = counters.accepted.load(Ordering::Relaxed);
        input.connections_refused = counters.refused_full.load(Ordering::Relaxed)
            + counters.refused_token.load(Ordering::Relaxed);
        input.connections_timed_out = counters.idle_closed.load(Ordering::Relaxed);
        input.kernel_dropped = self
            .inputs
            .udp_inode
            .and_then(super::udp_drops::kernel_drops);
        let mut notes = counters.warnings();
        notes.extend(super::stream::no_readings_note(&self.inputs.bound, &input));
        if self.inputs.bound.starts_with("udp://") {
            notes.push(super::stream::udp_note(input.kernel_dropped));
        }
        notes.extend(self.live.warnings());
        let mut tally = std::mem::take(&mut self.live.tally);
        tally.geo = self.live.decoder.geo.clone();
        notes.extend(tally.track_warnings());
        let tally = Some(tally);
        Closed {
            engine: self.live.engine,
            log_error,
            input: Some(input),
            notes,
            tally,
        }
    }
}
