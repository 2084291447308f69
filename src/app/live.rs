//! Driving the engine from live input: each line decoded as it arrives, time steps ended by
//! `end_pass` events, a change of `pass`, or the operator; an estimate every N readings so
//! candidates appear before the first pass ends.

use crate::engine::Localizer;
use crate::log::recorder::Recorder;
use crate::readings::decode::{Decoded, LineDecoder};
use crate::readings::file::LoadedReadings;
use crate::readings::record::Record;

/// A time step ends with at least this many readings; shorter ones are merged into the next.
pub const MIN_READINGS_PER_STEP: usize = 10;

/// Why time steps were merged, for the report.
pub fn merged_steps_warning(merged: u64) -> String {
    format!(
        "{merged} time steps of fewer than {MIN_READINGS_PER_STEP} readings were merged into the next (each end_pass or pass change can re-filter all history): send end_pass once per pass"
    )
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
    /// An intermediate estimate is due; it runs when the input is idle (`idle`), so it
    /// never holds readings back.
    estimate_pending: bool,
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
            estimate_pending: false,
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
                if self.estimate_every > 0 && self.since_estimate >= self.estimate_every {
                    self.estimate_pending = true;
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

    /// No input is waiting: run the intermediate estimate if one is due. (Measured: run
    /// inline every 100 readings at 1e5 particles it cut ingestion to 81 readings/s.)
    pub fn idle(&mut self) {
        if self.estimate_pending {
            self.estimate();
        }
    }

    fn estimate(&mut self) {
        self.engine.estimate();
        self.since_estimate = 0;
        self.estimate_pending = false;
        if let Some(rec) = self.recorder.as_mut() {
            rec.on_estimate(&self.engine);
        }
    }

    /// End the current time step: estimate when due and, while the checksum is over
    /// `bg_thresh`, start the next iteration by re-filtering everything read so far with
    /// the resolved sources in the likelihood.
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
        if self.engine.estimate_due() {
            self.estimate();
            if self.engine.needs_another_iteration() {
                self.engine.next_iteration();
                self.engine.refilter_history();
            }
        }
    }

    /// The input ended: close the open time step (however short) and estimate on everything.
    pub fn finish(&mut self) {
        if self.in_pass > 0 && self.in_pass < MIN_READINGS_PER_STEP {
            self.in_pass = MIN_READINGS_PER_STEP;
        }
        self.end_time_step();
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
            ..Default::default()
        }
    }

    pub fn finish_log(&mut self) -> Option<String> {
        self.recorder.take().and_then(|r| r.finish().err())
    }
}
