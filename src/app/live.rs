//! Driving the engine from live input: each line decoded as it arrives, time steps ended by
//! `end_pass` events, a change of `pass`, or the operator; an estimate every N readings so
//! candidates appear before the first pass ends.
//!
//! Estimates run beside the ingest, on a snapshot (`EstimateJob`): the one due at the end of
//! a time step is shown when done and adopted at the next time-step boundary (its feedback
//! and the outer loop's decision take effect there), the ones every N readings are only
//! shown. Where results
//! take effect depends only on the input, so a recorded input gives the same sources on any
//! machine (`engine::deferred`). The cost on the ingest thread is a snapshot (the sample of
//! particles clustering takes, and the evidence) and, at a boundary, waiting for an estimate
//! still running.

use std::time::{Duration, Instant};

use crate::app::estimate_job::EstimateJob;
use crate::engine::Localizer;
use crate::log::recorder::Recorder;
use crate::readings::decode::{Decoded, LineDecoder};
use crate::readings::file::LoadedReadings;
use crate::readings::record::Record;

/// A time step ends with at least this many readings; shorter ones are merged into the next.
pub const MIN_READINGS_PER_STEP: usize = 10;

/// A re-filter that held the input longer than this is said in the report.
pub const SLOW_REFILTER: Duration = Duration::from_secs(1);

/// What a long outer-loop re-filter did to the input, for the report.
pub fn slow_refilter_warning(longest: Duration) -> String {
    format!(
        "an outer-loop iteration re-filtered every reading in place and held the input for {:.1} s (readings queued meanwhile, UDP ones may have been dropped): fewer particles (filter.particles) or a lower estimate.max_iterations keep a live survey flowing",
        longest.as_secs_f64()
    )
}

/// Why time steps were merged, for the report.
pub fn merged_steps_warning(merged: u64) -> String {
    format!(
        "{merged} time steps of fewer than {MIN_READINGS_PER_STEP} readings were merged into the next (each end_pass or pass change can re-filter all history): send end_pass once per pass"
    )
}

/// The estimate started at a time-step boundary, until the next boundary adopts it.
enum Committed {
    Running(EstimateJob),
    /// Done and already shown.
    Shown(Box<Localizer>),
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
    /// The estimate started every `estimate_every` readings, shown when it is done unless a
    /// committed one started meanwhile (`committed_started` when it started).
    provisional: Option<(EstimateJob, u64)>,
    committed_started: u64,
    /// The longest the ingest waited on estimates at once (snapshot, wait, adoption), until
    /// the input ended (after that nothing waits).
    pub longest_estimate_pause: Duration,
    /// The longest an outer-loop iteration's re-filter of all history held the ingest: it
    /// still runs in place.
    pub longest_refilter_pause: Duration,
    input_ended: bool,
    /// Time steps shorter than `MIN_READINGS_PER_STEP` that were merged into the next.
    pub merged_steps: u64,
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
            committed_started: 0,
            longest_estimate_pause: Duration::ZERO,
            longest_refilter_pause: Duration::ZERO,
            input_ended: false,
            merged_steps: 0,
        }
    }

    /// One input line from `source` (its line number there).
    pub fn line(&mut self, source: &str, line_no: u64, bytes: &[u8]) {
        match self.decoder.decode(bytes) {
            Decoded::Skip => {}
            Decoded::Rejected(reason) => self.reject(source, line_no, reason),
            Decoded::Record(Record::EndPass) => {
                self.tally.lines += 1;
                self.end_time_step();
            }
            Decoded::Record(Record::Reading(r)) => {
                self.tally.lines += 1;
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
                self.engine.observe(&r);
                self.tally.track.observe(&r);
                self.readings += 1;
                self.in_pass += 1;
                self.since_estimate += 1;
                if let Some(rec) = self.recorder.as_mut() {
                    if let Some(frame) = &self.decoder.geo {
                        rec.set_geo(frame);
                    }
                    rec.on_reading(&r, true, &self.engine);
                }
                // One estimate running beside the ingest at a time: the second core is its.
                // (Shown only, so that this depends on timing changes no result.)
                let committed_running = matches!(
                    &self.committed,
                    Some(Committed::Running(job)) if !job.is_finished()
                );
                if self.estimate_every > 0
                    && self.since_estimate >= self.estimate_every
                    && !committed_running
                    && self.provisional.is_none()
                {
                    let job = self.start_estimate();
                    self.provisional = Some((job, self.committed_started));
                }
            }
        }
    }

    /// A line too long to read.
    pub fn too_long(&mut self, source: &str, line_no: u64, len: usize) {
        self.reject(source, line_no, format!("line too long ({len} bytes)"));
    }

    fn reject(&mut self, source: &str, line_no: u64, reason: String) {
        self.tally.lines += 1;
        if let Some(rec) = self.recorder.as_mut() {
            rec.rejected(source, line_no, &reason);
        }
        self.tally.reject(line_no, reason);
    }

    /// Show the estimates that are done: the committed one (kept for its boundary), or the
    /// provisional one unless a committed one started since (it is stale: dropped).
    pub fn poll(&mut self) {
        if let Some(Committed::Running(job)) = self
            .committed
            .take_if(|c| matches!(c, Committed::Running(job) if job.is_finished()))
        {
            let done = job.wait();
            self.engine.show_provisional(&done);
            self.committed = Some(Committed::Shown(Box::new(done)));
            if let Some(rec) = self.recorder.as_mut() {
                rec.on_estimate(&self.engine);
            }
        }
        if !self
            .provisional
            .as_ref()
            .is_some_and(|(job, _)| job.is_finished())
        {
            return;
        }
        if let Some((job, commits)) = self.provisional.take() {
            let done = job.wait();
            if commits == self.committed_started {
                self.engine.show_provisional(&done);
                if let Some(rec) = self.recorder.as_mut() {
                    rec.on_estimate(&self.engine);
                }
            }
        }
    }

    /// Start an estimate beside the ingest on a snapshot of the engine (timed: the snapshot
    /// holds the ingest).
    fn start_estimate(&mut self) -> EstimateJob {
        let started = Instant::now();
        let job = EstimateJob::start(&self.engine);
        self.since_estimate = 0;
        self.paused(started);
        job
    }

    fn paused(&mut self, since: Instant) {
        if self.input_ended {
            return;
        }
        self.longest_estimate_pause = self.longest_estimate_pause.max(since.elapsed());
    }

    /// An estimate in place (the input has ended: nothing waits on it).
    fn estimate(&mut self) {
        self.engine.estimate();
        self.since_estimate = 0;
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_estimate(&self.engine);
        }
    }

    /// Adopt the estimate started at the previous boundary (waiting for it if it still
    /// runs) and, while the checksum is over `bg_thresh`, start the next iteration by
    /// re-filtering everything read so far with the resolved sources in the likelihood.
    fn adopt_committed(&mut self) {
        let Some(committed) = self.committed.take() else {
            return;
        };
        let started = Instant::now();
        let done = match committed {
            Committed::Running(job) => job.wait(),
            Committed::Shown(done) => *done,
        };
        self.engine.adopt_estimate(done);
        self.paused(started);
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_estimate(&self.engine);
        }
        if self.engine.needs_another_iteration() {
            let started = Instant::now();
            self.engine.next_iteration();
            self.engine.refilter_history();
            if !self.input_ended {
                self.longest_refilter_pause = self.longest_refilter_pause.max(started.elapsed());
            }
        }
    }

    /// End the current time step: adopt the estimate of the previous boundary, and start
    /// one beside the ingest when due.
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
        self.adopt_committed();
        if self.engine.estimate_due() {
            let job = self.start_estimate();
            self.committed = Some(Committed::Running(job));
            self.committed_started += 1;
        }
    }

    /// The input ended: close the open time step (however short) and estimate on everything.
    pub fn finish(&mut self) {
        self.input_ended = true;
        if self.in_pass > 0 && self.in_pass < MIN_READINGS_PER_STEP {
            self.in_pass = MIN_READINGS_PER_STEP;
        }
        self.end_time_step();
        self.adopt_committed();
        if let Some((job, _)) = self.provisional.take() {
            job.wait();
        }
        if self.readings > 0 {
            self.estimate();
        }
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
            ..Default::default()
        }
    }

    pub fn finish_log(&mut self) -> Option<String> {
        self.recorder.take().and_then(|r| r.finish().err())
    }
}
