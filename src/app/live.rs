//! Driving the engine from live input: each line decoded as it arrives, time steps ended by
//! `end_pass` events, a change of `pass`, or the operator; an estimate every N readings so
//! candidates appear before the first pass ends.
//!
//! Estimates run beside the ingest, on a snapshot (`EngineJob`): the one due at the end of
//! a time step is shown when done and adopted at the next time-step boundary (its feedback
//! and the outer loop's decision take effect there), the ones every N readings are only
//! shown. An outer-loop iteration's re-filter of all history runs beside the ingest too, on
//! a copy of the engine: what arrives meanwhile is recorded and counted at once, and held;
//! the re-filtered engine then takes it in order (a few milliseconds at a time, so the
//! console and the sockets keep up). Where results take effect depends only on the input,
//! so a recorded input gives the same sources on any machine (`engine::deferred`). The cost
//! on the ingest thread is a snapshot (the sample of particles clustering takes, and the
//! evidence; a whole copy for a re-filter) and, at a boundary, the adoption. A boundary whose
//! estimate is still running does not wait for it: the input after it is recorded, counted
//! and held as for a re-filter, and the engine takes it, in order, once the estimate is
//! adopted.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::app::command::Command;
use crate::app::drive::{apply_engine_command, estimate_summary};
use crate::app::engine_job::{AdoptionJob, EngineJob, Urgency};
use crate::app::view::HeldFor;
use crate::engine::{AdoptionChecked, Evidence, Localizer};
use crate::log::recorder::Recorder;
use crate::readings::Reading;
use crate::readings::decode::{Decoded, LineDecoder};
use crate::readings::file::LoadedReadings;
use crate::readings::record::Record;

/// A time step ends with at least this many readings; shorter ones are merged into the next.
pub const MIN_READINGS_PER_STEP: usize = 10;

/// A re-filter longer than this is said in the report: the sources shown lagged the input.
const SLOW_REFILTER: Duration = Duration::from_secs(1);

/// Inputs held for a running re-filter at most (a reading is ~200 bytes). Past it the input
/// is left waiting in its channel, which pushes back on the senders as a slow engine does.
pub const MAX_HELD: usize = 100_000;

/// Input is held no longer than this at a time to catch up: the console and the sockets
/// are served between slices.
const CATCH_UP_SLICE: Duration = Duration::from_millis(10);

/// What a long re-filter (the outer loop's or the operator's) did to the results, for the
/// report.
fn slow_refilter_warning(longest: Duration, most_held: usize) -> String {
    format!(
        "a re-filter of every reading (an outer-loop iteration, or the operator's R) ran beside the input for {:.1} s; up to {most_held} inputs waited for it, so the sources shown lagged the input meanwhile: fewer particles (filter.particles) or a lower estimate.max_iterations keep a live survey current",
        longest.as_secs_f64()
    )
}

/// An estimate longer than this past its time step's end (input held for it meanwhile) is
/// said in the report, as a re-filter is.
const SLOW_OVERRUN: Duration = Duration::from_secs(1);

/// What a long overrun of a time step's estimate did to the results, for the report.
fn slow_overrun_warning(longest: Duration, most_held: usize) -> String {
    format!(
        "a time step's estimate ran {:.1} s past the next time step's end; up to {most_held} inputs waited for it, so the sources shown lagged the input meanwhile: fewer particles (filter.particles), longer time steps (end_pass less often) or a higher estimate.steps_per_estimate keep a live survey current",
        longest.as_secs_f64()
    )
}

/// Why time steps were merged, for the report.
fn merged_steps_warning(merged: u64) -> String {
    format!(
        "{merged} time steps of fewer than {MIN_READINGS_PER_STEP} readings were merged into the next (each end_pass or pass change can re-filter all history): send end_pass once per pass"
    )
}

/// The estimate started at a time-step boundary, until the next boundary adopts it.
enum Committed {
    Running(EngineJob),
    /// Done and already shown.
    Shown(Box<Localizer>),
}

/// Why all history is re-filtered.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Refilter {
    /// The outer loop's next iteration.
    NextIteration,
    /// The operator's `R`.
    Operator,
}

/// A time step's end not crossed yet, while input may still come: its committed estimate
/// still runs, or the outlier screen and checksum its adoption begins with run beside the
/// ingest.
struct Boundary {
    /// When the time step ended.
    since: Instant,
    /// Whether the estimate was still running then (an overrun, reported).
    estimate_late: bool,
    /// Started once the estimate is done (`AdoptionJob`).
    adoption: Option<AdoptionJob>,
}

/// Input that came while the engine re-filtered, kept in order for it.
enum Held {
    Record(Record),
    /// An operator's command, given after this many readings.
    Command(Command, u64),
}

pub struct Live {
    pub engine: Localizer,
    pub decoder: LineDecoder,
    pub recorder: Option<Recorder>,
    /// Lines, rejections (by reason, first few named); readings are counted in `readings`.
    pub tally: LoadedReadings,
    pub readings: u64,
    /// Run an estimate every this many readings (0: only at the end of time steps).
    pub estimate_every: usize,
    current_pass: Option<u32>,
    in_pass: usize,
    since_estimate: usize,
    /// The estimate started at the last time-step boundary: shown as soon as it is done,
    /// adopted at the next boundary.
    committed: Option<Committed>,
    /// The estimate started every `estimate_every` readings, shown when it is done unless
    /// newer results came meanwhile (`superseded` when it started).
    provisional: Option<(EngineJob, u64)>,
    /// Counts the starts of work whose results supersede a running provisional estimate's:
    /// a committed estimate, a re-filter.
    superseded: u64,
    /// A re-filter of all history running beside the ingest, and what for.
    refilter: Option<(EngineJob, Refilter)>,
    /// A time step ended while its committed estimate still ran, or while the outlier
    /// screen and checksum its adoption begins with run: the boundary is crossed (the
    /// estimate adopted, the next one started) once both are done.
    boundary_waits: Option<Boundary>,
    /// What arrived while a re-filter ran or a boundary waited (or while that is being
    /// caught up), in order.
    held: VecDeque<Held>,
    /// The longest the ingest waited on estimates at once (snapshot, adoption), until the
    /// input ended (after that nothing waits).
    longest_estimate_pause: Duration,
    /// The longest the ingest waited to start a re-filter (the engine's copy).
    longest_refilter_pause: Duration,
    /// The longest re-filter beside the ingest, and the most inputs held at once.
    longest_refilter: Duration,
    /// The longest a boundary waited for its estimate, and the most inputs held for one.
    longest_overrun: Duration,
    most_held_overrun: usize,
    most_held: usize,
    input_ended: bool,
    /// Time steps shorter than `MIN_READINGS_PER_STEP` that were merged into the next.
    merged_steps: u64,
    /// A re-filter longer than this is warned of (`SLOW_REFILTER`; tests lower it).
    slow_refilter: Duration,
    /// And an estimate's overrun (`SLOW_OVERRUN`).
    slow_overrun: Duration,
}

impl Live {
    pub fn new(
        engine: Localizer,
        decoder: LineDecoder,
        recorder: Option<Recorder>,
        estimate_every: usize,
    ) -> Live {
        Live {
            engine,
            decoder,
            recorder,
            tally: LoadedReadings::default(),
            readings: 0,
            estimate_every,
            current_pass: None,
            in_pass: 0,
            since_estimate: 0,
            committed: None,
            provisional: None,
            superseded: 0,
            refilter: None,
            boundary_waits: None,
            held: VecDeque::new(),
            longest_estimate_pause: Duration::ZERO,
            longest_refilter_pause: Duration::ZERO,
            longest_refilter: Duration::ZERO,
            longest_overrun: Duration::ZERO,
            most_held_overrun: 0,
            most_held: 0,
            input_ended: false,
            merged_steps: 0,
            slow_refilter: SLOW_REFILTER,
            slow_overrun: SLOW_OVERRUN,
        }
    }

    /// One input line from `source` (its line number there). Returns the reading it
    /// carried, if any. A reading is counted and recorded as it arrives; the engine takes
    /// it now, or after the re-filter running when it came.
    pub fn line(&mut self, source: &str, line_no: u64, bytes: &[u8]) -> Option<Reading> {
        let record = match self.decoder.decode(bytes) {
            Decoded::Skip => return None,
            Decoded::Rejected(reason) => {
                self.reject(source, line_no, reason);
                return None;
            }
            Decoded::Record(mut record) => {
                // Its line there, as a file's readings carry theirs, for the warnings that
                // name readings (track gaps, outliers), as rejections are named.
                if let Record::Reading(r) = &mut record {
                    r.line = line_no;
                }
                record
            }
        };
        self.tally.lines += 1;
        let arrived = match &record {
            Record::Reading(r) => {
                self.tally.track.observe(r);
                self.readings += 1;
                if let Some(rec) = self.recorder.as_mut() {
                    if let Some(frame) = &self.decoder.geo {
                        rec.set_geo(frame);
                    }
                    rec.on_reading(r, true, &self.engine);
                }
                Some(r.clone())
            }
            Record::EndPass => None,
        };
        if self.busy() {
            self.hold(Held::Record(record));
        } else {
            self.assimilate(record);
        }
        arrived
    }

    /// Whether the engine is busy with a re-filter or a boundary waiting for its estimate,
    /// or still taking in what arrived meanwhile: new input waits behind it.
    fn busy(&self) -> bool {
        self.refilter.is_some() || self.boundary_waits.is_some() || !self.held.is_empty()
    }

    /// Whether held input can be taken in now (nothing it waits for still runs): the
    /// caller should look again at once rather than wait for more input.
    pub fn can_take_held(&self) -> bool {
        !self.held.is_empty() && self.refilter.is_none() && self.boundary_waits.is_none()
    }

    /// Whether a time step's end waits for its estimate or its adoption's screen and
    /// checksum: work of a few milliseconds, so the caller should look again soon.
    pub fn boundary_waiting(&self) -> bool {
        self.boundary_waits.is_some()
    }

    /// Whether as much input is held as may be: take no more until some is caught up.
    pub fn held_full(&self) -> bool {
        self.held.len() >= MAX_HELD
    }

    /// Inputs waiting for the engine, for the console.
    pub fn held_count(&self) -> usize {
        self.held.len()
    }

    /// What they wait for, for the console.
    pub fn held_for(&self) -> HeldFor {
        if self.refilter.is_some() {
            HeldFor::Refilter
        } else if self.boundary_waits.is_some() {
            HeldFor::Estimate
        } else {
            HeldFor::CatchUp
        }
    }

    fn hold(&mut self, held: Held) {
        self.held.push_back(held);
        self.most_held = self.most_held.max(self.held.len());
    }

    /// The engine's part of a record: time-step ends, the reading itself, and the
    /// estimates every `estimate_every` readings.
    fn assimilate(&mut self, record: Record) {
        let r = match record {
            Record::EndPass => return self.end_time_step(),
            Record::Reading(r) => r,
        };
        if r.pass.is_some()
            && self.current_pass.is_some()
            && r.pass != self.current_pass
            && self.in_pass > 0
        {
            self.end_time_step();
        }
        if r.pass.is_some() {
            self.current_pass = r.pass;
        }
        if self.refilter.is_some() || self.boundary_waits.is_some() {
            // That time step's end started a re-filter, or waits for its estimate: the
            // reading waits for it.
            self.held.push_front(Held::Record(Record::Reading(r)));
            return;
        }
        self.engine.observe(&r);
        self.in_pass += 1;
        self.since_estimate += 1;
        // One estimate running beside the ingest at a time: the second core is its.
        // (Shown only, so that this depends on timing changes no result.)
        if self.estimate_every > 0
            && self.since_estimate >= self.estimate_every
            && self.committed_done()
            && self.provisional.is_none()
        {
            let (job, took) = self.start_estimate(Urgency::ShownOnly, None);
            self.paused(took);
            self.provisional = Some((job, self.superseded));
        }
    }

    /// An operator's command. One that changes the engine waits its turn behind the input
    /// held for a re-filter, as if it came right after it.
    pub fn command(&mut self, cmd: &Command) -> Vec<String> {
        let at = self.readings;
        if self.busy() {
            self.hold(Held::Command(cmd.clone(), at));
            let what = match self.held_for() {
                HeldFor::Estimate => "the last time step's estimate",
                HeldFor::Refilter | HeldFor::CatchUp => "the re-filter of the history",
            };
            return vec![format!(
                "{}: waits for {what} ({} inputs before it)",
                cmd.name(),
                self.held.len() - 1
            )];
        }
        self.apply_command(cmd, at)
    }

    /// Apply a command given after `at` readings. The operator's re-filter runs beside the
    /// ingest while input may still come, like the outer loop's.
    fn apply_command(&mut self, cmd: &Command, at: u64) -> Vec<String> {
        if *cmd == Command::Refilter && !self.input_ended {
            if let Some(rec) = self.recorder.as_mut() {
                rec.on_command(cmd.name(), at, "", None);
            }
            self.start_refilter(Refilter::Operator);
            return vec![format!(
                "refilter: {} readings, beside the input",
                self.engine.stats().readings
            )];
        }
        let (lines, end_step) =
            apply_engine_command(&mut self.engine, self.recorder.as_mut(), at, cmd);
        if end_step {
            self.end_time_step();
        }
        if let Some(rec) = self.recorder.as_mut() {
            for line in &lines {
                rec.log(2, line);
            }
        }
        lines
    }

    /// A line too long to read.
    pub fn too_long(&mut self, source: &str, line_no: u64, len: usize) {
        self.reject(source, line_no, format!("line too long ({len} bytes)"));
    }

    /// An input that ended on a read error: the line it cut short is lost, and nothing
    /// after it was read, which the rejection tally (and so the report) says.
    pub fn read_failed(&mut self, source: &str, line_no: u64, error: &str) {
        self.reject(
            source,
            line_no,
            format!("read failed ({error}): this input was closed there, and no more of it read"),
        );
    }

    fn reject(&mut self, source: &str, line_no: u64, reason: String) {
        self.tally.lines += 1;
        if let Some(rec) = self.recorder.as_mut() {
            rec.rejected(source, line_no, &reason);
        }
        self.tally.reject(line_no, reason);
    }

    /// Take in what is done beside the ingest: a finished re-filter and, a slice at a time,
    /// the input held for it; then the estimates that are done. Returns lines for the
    /// console's event log.
    pub fn poll(&mut self) -> Vec<String> {
        let mut events = Vec::new();
        self.catch_up(Some(CATCH_UP_SLICE), &mut events);
        self.show_done_estimates();
        events
    }

    /// Cross a waiting boundary whose estimate is done, adopt a finished re-filter, then
    /// assimilate the input held for them in order until `slice` is spent (`None`: all of
    /// it, waiting for estimates and re-filters to finish).
    fn catch_up(&mut self, slice: Option<Duration>, events: &mut Vec<String>) {
        let started = Instant::now();
        loop {
            if self.boundary_waits.is_some() && !self.cross_when_ready(slice.is_none()) {
                return;
            }
            if let Some((job, why)) = self
                .refilter
                .take_if(|(j, _)| slice.is_none() || j.is_finished())
            {
                events.extend(self.adopt_refilter(job, why));
            }
            if self.refilter.is_some() {
                return;
            }
            let Some(held) = self.held.pop_front() else {
                return;
            };
            match held {
                Held::Record(record) => self.assimilate(record),
                Held::Command(cmd, at) => events.extend(self.apply_command(&cmd, at)),
            }
            if slice.is_some_and(|s| started.elapsed() >= s) {
                return;
            }
        }
    }

    /// The re-filtered engine replaces the one shown; returns the lines that say so (also
    /// logged).
    fn adopt_refilter(&mut self, job: EngineJob, why: Refilter) -> Vec<String> {
        let took = job.elapsed();
        self.engine = job.wait();
        self.longest_refilter = self.longest_refilter.max(took);
        let what = match why {
            Refilter::NextIteration => {
                format!("outer loop: iteration {}", self.engine.stats().iteration)
            }
            Refilter::Operator => "refilter".to_string(),
        };
        let mut lines = vec![format!(
            "{what}: {} readings re-filtered in {:.0} ms beside the input; {} inputs held meanwhile",
            self.engine.stats().readings,
            took.as_secs_f64() * 1e3,
            self.held.len()
        )];
        // The operator's re-filter ends with a relabel (`EngineJob::refilter`).
        if why == Refilter::Operator {
            lines.push(estimate_summary(&self.engine, "relabel"));
        }
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_stats(&self.engine);
            if why == Refilter::Operator {
                rec.on_estimate(&self.engine);
            }
            for line in &lines {
                rec.log(2, line);
            }
        }
        lines
    }

    /// Show the estimates that are done: the committed one (kept for its boundary), or the
    /// provisional one unless newer results came since it started (it is stale: dropped).
    fn show_done_estimates(&mut self) {
        if let Some(Committed::Running(job)) = self
            .committed
            .take_if(|c| matches!(c, Committed::Running(job) if job.is_finished()))
        {
            let done = job.wait();
            self.engine.show_provisional(&done);
            self.committed = Some(Committed::Shown(Box::new(done)));
            if let Some(rec) = self.recorder.as_mut() {
                rec.on_shown_estimate(&self.engine);
            }
        }
        if !self
            .provisional
            .as_ref()
            .is_some_and(|(job, _)| job.is_finished())
        {
            return;
        }
        if let Some((job, started_at)) = self.provisional.take() {
            let done = job.wait();
            if started_at == self.superseded {
                self.engine.show_provisional(&done);
                if let Some(rec) = self.recorder.as_mut() {
                    rec.on_shown_estimate(&self.engine);
                }
            }
        }
    }

    /// Start an estimate beside the ingest on a snapshot of the engine, as urgent as its
    /// result; returns it and how long the snapshot held the ingest.
    fn start_estimate(
        &mut self,
        urgency: Urgency,
        evidence: Option<Evidence>,
    ) -> (EngineJob, Duration) {
        let started = Instant::now();
        // A copy of the evidence the adoption's work was done on spares the snapshot one
        // (0.6 ms at 20,000 readings, more beside a busy estimate).
        let job = match evidence {
            Some(evidence) => EngineJob::estimate_from(&self.engine, evidence, urgency),
            None => EngineJob::estimate(&self.engine, urgency),
        };
        self.since_estimate = 0;
        (job, started.elapsed())
    }

    /// The ingest waited `pause` on estimates at once.
    fn paused(&mut self, pause: Duration) {
        if self.input_ended {
            return;
        }
        self.longest_estimate_pause = self.longest_estimate_pause.max(pause);
    }

    /// An estimate in place (the input has ended: nothing waits on it).
    fn estimate(&mut self) {
        self.engine.estimate();
        self.since_estimate = 0;
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_estimate(&self.engine);
        }
    }

    /// Whether the waiting boundary can be crossed now, and with what outlier flags and
    /// checksum: once its estimate is done, its adoption's screen and checksum are started
    /// beside the ingest, and looked for at the next look. `wait`: wait for the estimate
    /// (the adoption then works them out in place, as nothing is taken meanwhile).
    fn boundary_ready(&mut self, wait: bool) -> Option<Option<AdoptionChecked>> {
        let estimate_done = self.committed_done();
        let held = self.held.len();
        let boundary = self.boundary_waits.as_mut()?;
        if let Some(job) = &boundary.adoption {
            if !wait && !job.is_finished() {
                return None;
            }
            return Some(boundary.adoption.take().map(AdoptionJob::wait));
        }
        if !estimate_done && !wait {
            return None;
        }
        if boundary.estimate_late {
            boundary.estimate_late = false;
            self.longest_overrun = self.longest_overrun.max(boundary.since.elapsed());
            self.most_held_overrun = self.most_held_overrun.max(held);
        }
        if wait {
            return Some(None);
        }
        // The estimate is done: shown (as a look would show it), then its adoption's work.
        self.show_done_estimates();
        let Some(Committed::Shown(done)) = &self.committed else {
            return Some(None);
        };
        let job = AdoptionJob::start(&self.engine, done);
        if let Some(boundary) = self.boundary_waits.as_mut() {
            boundary.adoption = Some(job);
        }
        None
    }

    /// Cross the waiting boundary if it is ready (`boundary_ready`); whether it was.
    fn cross_when_ready(&mut self, wait: bool) -> bool {
        let Some(checked) = self.boundary_ready(wait) else {
            return false;
        };
        self.boundary_waits = None;
        self.cross_boundary(checked);
        true
    }

    /// Whether the estimate started at the previous boundary is done (or there is none).
    fn committed_done(&self) -> bool {
        !matches!(&self.committed, Some(Committed::Running(job)) if !job.is_finished())
    }

    /// Adopt the estimate started at the previous boundary (waiting for it if it still
    /// runs: only once the input has ended, as a boundary waits with the input held
    /// otherwise) and, while the checksum is over `bg_thresh`, start the next iteration by
    /// re-filtering everything read so far with the resolved sources in the likelihood:
    /// beside the ingest while input may still come, in place once it has ended. Returns
    /// how long the adoption held the ingest (the re-filter's start is timed on its own).
    fn adopt_committed(
        &mut self,
        checked: Option<AdoptionChecked>,
    ) -> (Duration, Option<Evidence>) {
        let Some(committed) = self.committed.take() else {
            return (Duration::ZERO, None);
        };
        let done = match committed {
            Committed::Running(job) => job.wait(),
            Committed::Shown(done) => *done,
        };
        let started = Instant::now();
        let evidence = match checked {
            Some(checked) => self.engine.adopt_checked_estimate(done, checked),
            None => {
                self.engine.adopt_estimate(done);
                None
            }
        };
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_adopted_estimate(&self.engine);
        }
        let waited = started.elapsed();
        if !self.engine.needs_another_iteration() {
            return (waited, evidence);
        }
        if self.input_ended {
            self.engine.next_iteration();
            self.engine.refilter_history();
            return (waited, None);
        }
        self.start_refilter(Refilter::NextIteration);
        (waited, None)
    }

    /// Start re-filtering all history beside the ingest, on a copy of the engine (timed:
    /// the copy holds the ingest).
    fn start_refilter(&mut self, why: Refilter) {
        let started = Instant::now();
        let job = match why {
            Refilter::NextIteration => EngineJob::next_iteration(&self.engine),
            Refilter::Operator => EngineJob::refilter(&self.engine),
        };
        self.refilter = Some((job, why));
        self.superseded += 1;
        self.longest_refilter_pause = self.longest_refilter_pause.max(started.elapsed());
    }

    /// End the current time step: adopt the estimate of the previous boundary, and start
    /// one beside the ingest when due; or, while that estimate still runs and input may
    /// come, hold the input until it is done (`catch_up` crosses the boundary then).
    pub fn end_time_step(&mut self) {
        if self.in_pass == 0 {
            return;
        }
        // Every time step may re-filter all history (a new iteration): a pass of a handful
        // of readings is merged into the next rather than paid for (measured: 4,000 readings
        // each followed by end_pass took 45-52 s against 0.04 s).
        if self.in_pass < MIN_READINGS_PER_STEP {
            self.merged_steps += 1;
            return;
        }
        self.engine.end_time_step(true);
        self.in_pass = 0;
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_stats(&self.engine);
        }
        // The input after a boundary is held, not waited on, while its estimate finishes
        // and then while the adoption's outlier screen and checksum run beside the ingest
        // (`boundary_ready`): waiting held the ingest for as long as the estimate overran
        // (issue 14's survey cut into time steps of 100 readings: 25-53 ms in every run),
        // and the screen and checksum over every recent reading 49-51 ms at 20,000 readings
        // (the survey read for 50 passes). The engine takes the same steps in the same
        // order.
        if !self.input_ended && self.committed.is_some() {
            self.boundary_waits = Some(Boundary {
                since: Instant::now(),
                estimate_late: !self.committed_done(),
                adoption: None,
            });
            self.cross_when_ready(false);
            return;
        }
        self.cross_boundary(None);
    }

    /// Adopt the previous boundary's estimate (with the outlier flags and checksum worked
    /// out beside the ingest, when they were) and start the next one when due.
    fn cross_boundary(&mut self, checked: Option<AdoptionChecked>) {
        // The adoption and the next snapshot hold the ingest one after the other: one pause.
        let (mut pause, evidence) = self.adopt_committed(checked);
        // A re-filter starts a new iteration, with no time step behind it: nothing is due
        // (the engine shown meanwhile still counts the old iteration's steps).
        if self.refilter.is_none() && self.engine.estimate_due() {
            let (job, snapshot) = self.start_estimate(Urgency::Counts, evidence);
            pause += snapshot;
            self.committed = Some(Committed::Running(job));
            self.superseded += 1;
        }
        self.paused(pause);
    }

    /// The input ended: close the open time step (however short) and estimate on everything.
    pub fn finish(&mut self) -> Vec<String> {
        let mut events = Vec::new();
        // Ended before the held input is caught up: nothing waits on that any more, so its
        // boundaries are not pauses of the ingest (counted as such, a stream that ended
        // with thousands of readings held reported the screens and re-filters taken in
        // place then: 45-60 ms on issue 14's survey read for 50 passes).
        self.input_ended = true;
        self.catch_up(None, &mut events);
        if self.in_pass > 0 && self.in_pass < MIN_READINGS_PER_STEP {
            self.in_pass = MIN_READINGS_PER_STEP;
        }
        self.end_time_step();
        self.adopt_committed(None);
        if let Some((job, _)) = self.provisional.take() {
            job.wait();
        }
        if self.readings > 0 {
            self.estimate();
        }
        events
    }

    /// What the report must say about how the input was taken: merged time steps, and
    /// re-filters long enough that the sources shown lagged the input.
    pub fn warnings(&self) -> Vec<String> {
        let mut notes = Vec::new();
        if self.merged_steps > 0 {
            notes.push(merged_steps_warning(self.merged_steps));
        }
        if self.longest_refilter > self.slow_refilter {
            notes.push(slow_refilter_warning(self.longest_refilter, self.most_held));
        }
        if self.longest_overrun > self.slow_overrun {
            notes.push(slow_overrun_warning(
                self.longest_overrun,
                self.most_held_overrun,
            ));
        }
        notes
    }

    /// The input tally for the report, with the datagrams the inputs dropped.
    pub fn input_counts(&self, dropped: u64) -> crate::report::InputCounts {
        crate::report::InputCounts {
            lines: self.tally.lines,
            readings: self.readings,
            rejected: self.tally.rejected,
            rejected_by_reason: self.tally.by_reason.clone(),
            dropped,
            longest_estimate_pause_ms: Some(self.longest_estimate_pause.as_secs_f64() * 1e3),
            longest_refilter_pause_ms: (!self.longest_refilter_pause.is_zero())
                .then_some(self.longest_refilter_pause.as_secs_f64() * 1e3),
            longest_refilter_ms: (!self.longest_refilter.is_zero())
                .then_some(self.longest_refilter.as_secs_f64() * 1e3),
            longest_estimate_overrun_ms: (!self.longest_overrun.is_zero())
                .then_some(self.longest_overrun.as_secs_f64() * 1e3),
            most_held: (self.most_held > 0).then_some(self.most_held as u64),
            ..Default::default()
        }
    }

    pub fn finish_log(&mut self) -> Option<String> {
        self.recorder.take().and_then(|r| r.finish().err())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::stream::live_engine;
    use crate::mission::Mission;

    /// Table I's four-source scene (`missions/table1-4src.toml`) sent twice (passes 0-3,
    /// then 4-7) to the paper method, so that its outer loop's second iteration re-filters
    /// while readings still come.
    fn twice_surveyed() -> (Live, Vec<Vec<u8>>) {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/table1-4src.toml");
        let text = std::fs::read_to_string(&path).expect("the shipped mission");
        let paper = [("estimate.method".to_string(), "\"paper\"".to_string())];
        let mission = Mission::from_text(&path, &text, &paper).expect("a valid mission");
        let readings = mission
            .simulate(mission.seed)
            .expect("a simulated survey")
            .expect("simulated readings");
        let engine = live_engine(&mission, mission.seed).expect("an engine");
        let decoder = LineDecoder::new(mission.reading_defaults(), None);
        let live = Live::new(engine, decoder, None, 40);
        let lines = (0..2u32)
            .flat_map(|repeat| {
                readings.iter().map(move |r| {
                    let mut r = r.clone();
                    r.pass = r.pass.map(|p| p + 4 * repeat);
                    serde_json::to_vec(&r).expect("a reading serialises")
                })
            })
            .collect();
        (live, lines)
    }

    /// What the engine found, as the report gives it.
    fn found(live: &Live) -> (Vec<crate::model::Source>, usize, usize) {
        let e = &live.engine;
        (
            e.resolved().to_vec(),
            e.stats().readings,
            e.stats().iteration,
        )
    }

    /// The same input taken in three ways gives the same sources: each re-filter run in
    /// place, beside the input and looked at between lines, and beside the input but never
    /// looked at until it ends (everything after the first re-filter held).
    #[test]
    fn input_held_for_a_refilter_is_taken_in_order_by_the_refiltered_engine() {
        let run = |how: &str| {
            let (mut live, lines) = twice_surveyed();
            // Past the input's end every re-filter runs in place, on the spot: that path,
            // taken from the start, is the reference.
            live.input_ended = how == "in place";
            for (i, line) in lines.iter().enumerate() {
                live.line("test", i as u64 + 1, line);
                if how == "polled" {
                    live.poll();
                }
            }
            let most_held = live.most_held;
            live.finish();
            (found(&live), most_held)
        };
        let (in_place, _) = run("in place");
        assert!(in_place.2 >= 2, "no second iteration: {in_place:?}");
        assert!(!in_place.0.is_empty());
        let (polled, _) = run("polled");
        let (held, most_held) = run("held");
        assert!(most_held > 100, "{most_held} inputs held");
        assert_eq!(polled, in_place);
        assert_eq!(held, in_place);
    }

    /// A time step that ends while the estimate it adopts still runs holds the input after
    /// it (the ingest used to wait there, for as long as the estimate overran), commands
    /// included, and the engine takes it in order once the estimate is done: the same
    /// sources as when every estimate is done in time.
    #[test]
    fn a_boundary_whose_estimate_still_runs_holds_the_input_and_takes_it_in_order() {
        // Held back for at most this long: were the boundary to wait for it, the test
        // would find nothing held, rather than hang.
        const AT_MOST: Duration = Duration::from_secs(20);
        let run = |hold_back: bool| {
            let (mut live, lines) = twice_surveyed();
            live.slow_overrun = Duration::ZERO;
            let (open, gate) = std::sync::mpsc::channel();
            let mut gate = Some(gate);
            let (mut started_on, mut held, mut said) = (None, None, Vec::new());
            for (i, line) in lines.iter().enumerate() {
                live.line("test", i as u64 + 1, line);
                // The first committed estimate (three passes in, on line 301) is held back
                // past the next pass's end (line 401).
                if started_on.is_none() && matches!(live.committed, Some(Committed::Running(_))) {
                    started_on = Some(i);
                    if let Some(gate) = gate.take().filter(|_| hold_back)
                        && let Some(Committed::Running(job)) = live.committed.take()
                    {
                        live.committed = Some(Committed::Running(job.held_back(gate, AT_MOST)));
                    }
                }
                let after = started_on.map(|s| i - s);
                if after == Some(120) {
                    said = live.command(&Command::Relabel);
                }
                if after == Some(150) && hold_back {
                    let waiting = (live.held_count(), live.held_for());
                    let _ = open.send(());
                    // Once the estimate is done, the next look crosses the boundary.
                    let deadline = Instant::now() + AT_MOST;
                    while live.held_for() == HeldFor::Estimate && Instant::now() < deadline {
                        std::thread::yield_now();
                        live.poll();
                    }
                    held = Some((waiting, live.held_for() != HeldFor::Estimate));
                }
                live.poll();
            }
            live.finish();
            let overrun = live.input_counts(0).longest_estimate_overrun_ms;
            let said = [said, live.warnings()].concat();
            (found(&live), (started_on, held, overrun.is_some()), said)
        };
        let (in_time, _, _) = run(false);
        let (held_back, held, said) = run(true);
        // Lines 401-451 and the relabel after line 421.
        // (Held for the estimate, not for a re-filter its adoption started.)
        assert_eq!(
            held,
            (Some(300), Some(((52, HeldFor::Estimate), true)), true)
        );
        assert_eq!(
            said[0],
            "relabel: waits for the last time step's estimate (21 inputs before it)"
        );
        // How long it overran, and that the sources shown lagged (any overrun, here).
        assert_eq!(said.len(), 2, "{said:?}");
        assert!(
            said[1].starts_with("a time step's estimate ran "),
            "{}",
            said[1]
        );
        assert!(
            said[1].contains("up to 52 inputs waited for it"),
            "{}",
            said[1]
        );
        assert_eq!(held_back, in_time);
        assert!(held_back.2 >= 2, "no second iteration: {held_back:?}");
    }

    /// A time step's end whose estimate is done holds the input after it while the outlier
    /// screen its adoption begins with runs beside the ingest (on the ingest it took 47 ms
    /// at 20,000 readings), and crosses with that screen's flags once it is done: the same
    /// sources as when every screen is done at once.
    #[test]
    fn a_boundary_holds_the_input_while_its_adoption_screen_runs_beside() {
        const AT_MOST: Duration = Duration::from_secs(20);
        let run = |hold_back: bool| {
            let (mut live, lines) = twice_surveyed();
            let (open, gate) = std::sync::mpsc::channel();
            let mut gate = Some(gate);
            let (mut gated_on, mut held) = (None, None);
            for (i, line) in lines.iter().enumerate() {
                // Every estimate done before the next line: each boundary starts a screen.
                let deadline = Instant::now() + AT_MOST;
                while !live.committed_done() && Instant::now() < deadline {
                    std::thread::yield_now();
                }
                live.line("test", i as u64 + 1, line);
                if let Some(boundary) = live.boundary_waits.as_mut()
                    && let Some(screen) = boundary.adoption.take()
                {
                    boundary.adoption = Some(match gate.take().filter(|_| hold_back) {
                        Some(gate) => {
                            gated_on = Some(i);
                            screen.held_back(gate, AT_MOST)
                        }
                        None => screen,
                    });
                }
                if gated_on.is_some_and(|g| i == g + 30) {
                    held = Some((live.held_count(), live.held_for()));
                    // Looked at again soon, but nothing can be taken yet.
                    assert!(live.boundary_waiting() && !live.can_take_held());
                    let _ = open.send(());
                    let deadline = Instant::now() + AT_MOST;
                    while live.boundary_waits.is_some() && Instant::now() < deadline {
                        std::thread::yield_now();
                        live.poll();
                    }
                    assert!(!live.boundary_waiting());
                    let free = live.refilter.is_none();
                    assert_eq!(live.can_take_held(), free && live.held_count() > 0);
                }
                live.poll();
            }
            live.finish();
            (found(&live), gated_on, held)
        };
        let (at_once, _, _) = run(false);
        let (held_back, gated_on, held) = run(true);
        // The second boundary (the first with an estimate to adopt): the reading that
        // ended its time step and the 30 after it.
        assert_eq!(gated_on, Some(400));
        assert_eq!(held, Some((31, HeldFor::Estimate)));
        assert_eq!(held_back, at_once);
        assert!(held_back.2 >= 2, "no second iteration: {held_back:?}");
    }

    /// The estimates started every `estimate_every` readings are only shown, so they run
    /// below the ingest; the one a time step's end starts is adopted, and counts.
    #[test]
    fn provisional_estimates_are_shown_only_and_the_committed_one_counts() {
        let (mut live, lines) = twice_surveyed();
        let (mut provisional, mut committed) = (Vec::new(), Vec::new());
        for (i, line) in lines.iter().enumerate() {
            live.line("test", i as u64 + 1, line);
            if let Some((job, _)) = &live.provisional {
                provisional.push(job.urgency());
            }
            if let Some(Committed::Running(job)) = &live.committed {
                committed.push(job.urgency());
            }
        }
        live.finish();
        assert!(!provisional.is_empty() && !committed.is_empty());
        assert!(provisional.iter().all(|u| *u == Urgency::ShownOnly));
        assert!(committed.iter().all(|u| *u == Urgency::Counts));
    }

    /// The operator's `R` mid-survey re-filters beside the input, and the input that comes
    /// meanwhile is taken afterwards: the sources are those of a re-filter in place.
    #[test]
    fn the_operators_refilter_runs_beside_the_input_with_the_result_of_one_in_place() {
        let run = |in_place: bool| {
            let (mut live, lines) = twice_surveyed();
            live.input_ended = in_place;
            let mut said = Vec::new();
            for (i, line) in lines[..400].iter().enumerate() {
                if i == 200 {
                    said = live.command(&Command::Refilter);
                }
                live.line("test", i as u64 + 1, line);
            }
            let most_held = live.most_held;
            let events = live.finish();
            (found(&live), said, most_held, events)
        };
        let (reference, said, _, _) = run(true);
        assert!(said[0].starts_with("refilter: 200 readings in"), "{said:?}");
        let (beside, said, most_held, events) = run(false);
        assert_eq!(said, ["refilter: 200 readings, beside the input"]);
        assert!(most_held >= 100, "{most_held} inputs held");
        assert!(
            events.iter().any(|e| e.starts_with("relabel")),
            "{events:?}"
        );
        assert_eq!(beside, reference);
    }

    /// A gap in the track is named by the input line of the reading after it, as a
    /// file's is (it said "line 0" for every stream), and so is a step back in time.
    #[test]
    fn a_gap_and_a_step_back_in_time_in_a_streamed_track_name_their_input_lines() {
        let (mut live, _) = twice_surveyed();
        let lines = [
            r#"{"t": 0, "x": 1, "y": 1, "counts": 5}"#,
            r#"{"t": 1, "x": 2, "y": 1, "counts": 5}"#,
            "not a reading",
            r#"{"t": 900, "x": 400, "y": 1, "counts": 5}"#,
            r#"{"t": 899, "x": 401, "y": 1, "counts": 5}"#,
        ];
        for (i, line) in lines.iter().enumerate() {
            live.line("stdin", i as u64 + 1, line.as_bytes());
        }
        assert_eq!(live.tally.track.gaps, 1);
        assert_eq!(live.tally.track.longest_gap.map(|(_, line)| line), Some(4));
        let said = live.tally.track_warnings();
        assert!(
            said.iter()
                .any(|w| w.contains("(first at line 5: t = 899 after 900)")),
            "{said:?}"
        );
    }

    /// A re-filter past the limit is said, with how many inputs waited and what to do;
    /// under it nothing is said.
    #[test]
    fn a_slow_refilter_is_warned_of_with_what_to_do() {
        let run = |limit: Duration| {
            let (mut live, lines) = twice_surveyed();
            live.slow_refilter = limit;
            // Each boundary crossed as the input comes, as the stream's loop looks between
            // lines: a re-filter that starts only once the input has ended runs in place.
            for (i, line) in lines.iter().enumerate() {
                line_then_cross(&mut live, i, line);
            }
            live.finish();
            live.warnings()
        };
        // This survey's re-filter takes milliseconds: under the 1 s limit.
        assert_eq!(run(SLOW_REFILTER), Vec::<String>::new());
        let said = run(Duration::ZERO);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].contains("inputs waited for it"), "{}", said[0]);
        assert!(
            said[0].contains("fewer particles (filter.particles)"),
            "{}",
            said[0]
        );
    }

    /// Input still held when the input ends is taken with the input ended: nothing waits
    /// on it any more, so its re-filters run in place and none of its work is reported as
    /// the ingest waiting (it was: a stream that ended with thousands of readings held
    /// reported their in-place screens as 45-60 ms pauses). The sources are the same.
    #[test]
    fn input_held_when_the_input_ends_is_taken_in_place_and_not_reported_as_waits() {
        let (mut reference, lines) = twice_surveyed();
        reference.input_ended = true;
        let (mut held, _) = twice_surveyed();
        for (i, line) in lines.iter().enumerate() {
            reference.line("test", i as u64 + 1, line);
            // Never looked at: from the second boundary on, everything is held.
            held.line("test", i as u64 + 1, line);
        }
        assert!(held.held_count() > 300, "{} held", held.held_count());
        reference.finish();
        held.finish();
        let counts = held.input_counts(0);
        assert_eq!(counts.longest_refilter_ms, None);
        assert_eq!(counts.longest_refilter_pause_ms, None);
        assert_eq!(found(&held), found(&reference));
        assert!(found(&held).2 >= 2, "no second iteration");
    }

    /// One line, and, when it ends a time step, that boundary crossed as soon as its
    /// estimate and adoption's work are done: a re-filter the adoption starts then runs
    /// from this line on, however long they took.
    fn line_then_cross(live: &mut Live, i: usize, line: &[u8]) {
        live.line("test", i as u64 + 1, line);
        let deadline = Instant::now() + Duration::from_secs(20);
        while live.boundary_waits.is_some() {
            assert!(
                Instant::now() < deadline,
                "line {}: the boundary never crossed",
                i + 1
            );
            std::thread::yield_now();
            // Crossed here, not by a look: a look also adopts a re-filter that is done,
            // and on a loaded machine the one its crossing started could be done before
            // it got there (CI failed so: the command below then found nothing running).
            if live.cross_when_ready(false) && live.refilter.is_none() {
                // The reading that began the next time step, held meanwhile.
                live.poll();
            }
        }
    }

    /// A command given while a re-filter runs waits behind the readings that came before
    /// it, and is applied once they are in, before the ones after it: the sources are
    /// those of the same command applied on the spot with every re-filter in place.
    #[test]
    fn a_command_during_a_refilter_waits_for_the_input_before_it() {
        // Where the first re-filter starts: the command goes in right after that line.
        let (mut probe, lines) = twice_surveyed();
        let at = lines
            .iter()
            .enumerate()
            .position(|(i, line)| {
                line_then_cross(&mut probe, i, line);
                probe.refilter.is_some()
            })
            .expect("a re-filter mid-input");
        let run = |in_place: bool| {
            let (mut live, lines) = twice_surveyed();
            live.input_ended = in_place;
            let mut said = Vec::new();
            for (i, line) in lines.iter().enumerate() {
                line_then_cross(&mut live, i, line);
                if i == at {
                    said = live.command(&Command::Relabel);
                }
            }
            let events = live.finish();
            (found(&live), said, events)
        };
        let (reference, said, _) = run(true);
        assert!(said[0].starts_with("relabel"), "{said:?}");
        let (held, said, events) = run(false);
        assert!(said[0].contains("waits for the re-filter"), "{said:?}");
        assert!(
            events.iter().any(|e| e.starts_with("relabel")),
            "{events:?}"
        );
        assert_eq!(held, reference);
    }
}
