//! What goes into the log, and when: every reading and rejection, the pose and path, the
//! estimator's state (at most twice a second of survey time, and after every estimate:
//! its particles too, but for a live stream's estimates shown before adoption, and adopted
//! ones when no snapshot is due), and every operator action.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::messages as msg;
use super::writer::{Failure, Logger};
use crate::app::view::DensityGrid;
use crate::engine::{Localizer, Params};

/// Particle and heatmap snapshots: at most 2 Hz of wall-clock time and at most one per 2 s of
/// survey time (plus one per estimate, `on_estimate`); the path: at most 1 Hz wall clock,
/// one per 5 s of survey time. Both caps matter: a live survey is paced by survey time, a
/// headless replay runs hours of survey time in milliseconds. Measured on the Table I
/// 4-source run: one snapshot per 1 s reading made 13 MB per 1,000 readings and a 50x
/// slower run.
const SNAPSHOT_EVERY_S: f64 = 2.0;
const SNAPSHOT_WALL: Duration = Duration::from_millis(500);
const PATH_EVERY_S: f64 = 5.0;
const PATH_WALL: Duration = Duration::from_secs(1);
/// Heatmap cells per side.
const HEATMAP_CELLS: usize = 64;
/// Cells of `/estimator/contamination` at most (8 bytes each: 8 MB, base64 11 MB).
const CONTAMINATION_CELLS: usize = 1_000_000;
/// Poses kept for `/robot/path`.
const PATH_POSES: usize = 500;

pub struct Recorder {
    logger: Logger,
    max_points: usize,
    now: f64,
    last_snapshot: Option<(f64, Instant)>,
    last_path: Option<(f64, Instant)>,
    path: VecDeque<crate::readings::Reading>,
    /// The first write error and the survey time it came at, kept so a full disk is
    /// reported once, not per reading.
    failure: Option<Failure>,
    /// The error has not been reported yet (`take_new_error`).
    unreported: bool,
    /// The frame of geographic readings, once known: `/robot/fix` and the `geo` metadata.
    geo: Option<crate::readings::bgeigie::GeoFrame>,
}

impl Recorder {
    pub fn new(logger: Logger, max_points: usize) -> Recorder {
        Recorder {
            logger,
            max_points: max_points.max(1),
            now: 0.0,
            last_snapshot: None,
            last_path: None,
            path: VecDeque::new(),
            failure: None,
            unreported: false,
            geo: None,
        }
    }

    /// The readings are geographic, in `frame`: record its origin (metadata `geo`) and log
    /// each reading's fix from now on. Later calls change nothing.
    pub fn set_geo(&mut self, frame: &crate::readings::bgeigie::GeoFrame) {
        if self.geo.is_some() || self.failure.is_some() {
            return;
        }
        self.geo = Some(frame.clone());
        let values = std::collections::BTreeMap::from([
            ("origin_lat".to_string(), frame.origin[0].to_string()),
            ("origin_lon".to_string(), frame.origin[1].to_string()),
            (
                "projection".to_string(),
                "transverse Mercator on WGS84 about the origin, metres east and north".to_string(),
            ),
        ]);
        if let Err(e) = self.logger.metadata("geo", values) {
            self.fail(format!("{e:#}"));
        }
    }

    pub fn path_display(&self) -> String {
        self.logger.path().display().to_string()
    }

    pub fn messages(&self) -> u64 {
        self.logger.messages
    }

    fn put(&mut self, topic: &str, value: Value) {
        if self.failure.is_some() {
            return;
        }
        if let Err(e) = self.logger.write(topic, self.now, value) {
            self.fail(format!("{e:#}"));
        }
    }

    fn flush(&mut self) {
        if self.failure.is_none()
            && let Err(e) = self.logger.flush()
        {
            self.fail(format!("{e:#}"));
        }
    }

    /// A write failed: with the writer thread's own error and time when it met one (this
    /// call only found it stopped).
    fn fail(&mut self, why: String) {
        let failure = self.logger.failure().unwrap_or(Failure {
            error: why,
            t: self.now,
        });
        self.keep_first(failure);
    }

    fn keep_first(&mut self, failure: Failure) {
        if self.failure.is_none() {
            self.failure = Some(failure);
            self.unreported = true;
        }
    }

    /// Wait until everything recorded so far is in the file (the writer thread is behind):
    /// before the last look for a write error.
    pub fn settle(&mut self) {
        self.logger.settle();
    }

    /// The write error, the first time it is asked for after it happened: the session says
    /// so at once (a full disk mid-run), not only at the end.
    pub fn take_new_error(&mut self) -> Option<String> {
        // The file is written behind: an error met there since is this one.
        if let Some(f) = self.logger.failure() {
            self.keep_first(f);
        }
        if !std::mem::take(&mut self.unreported) {
            return None;
        }
        self.failure.as_ref().map(|Failure { error, t }| {
            format!(
                "the log {} stopped being written at t = {t:.0} s ({error}): the run goes on without it, the result is not affected",
                self.logger.path().display(),
            )
        })
    }

    pub fn rejected(&mut self, source: &str, line: u64, reason: &str) {
        self.put("/rad/rejected", msg::rejected(source, line, reason));
    }

    pub fn log(&mut self, level: u8, text: &str) {
        let v = msg::log_line(self.now, level, text);
        self.put("/console/log", v);
    }

    fn snapshot(&mut self, engine: &Localizer) {
        let c = engine.config();
        let (min, max) = (
            [c.area_min[0], c.area_min[1]],
            [c.area_max[0], c.area_max[1]],
        );
        let store = engine.particles();
        let v = msg::particles(self.now, store, self.max_points);
        self.put("/estimator/particles", v);
        let grid = DensityGrid::build(
            store.column(0),
            store.column(1),
            store.weights(),
            min,
            max,
            HEATMAP_CELLS,
            HEATMAP_CELLS,
        );
        let v = msg::heatmap(self.now, &grid, min, max);
        self.put("/estimator/heatmap", v);
        self.last_snapshot = Some((self.now, Instant::now()));
    }

    /// The contamination map was fitted.
    pub fn on_contamination(&mut self, map: &crate::estimate::contamination::ContaminationMap) {
        let v = msg::contamination(self.now, &map.raster(CONTAMINATION_CELLS));
        self.put("/estimator/contamination", v);
    }

    /// A reading was assimilated (`new`: it is evidence, not a re-filter of one).
    pub fn on_reading(&mut self, r: &crate::readings::Reading, new: bool, engine: &Localizer) {
        self.now = self.now.max(r.t);
        if new {
            self.put("/rad/reading", msg::reading(r));
        }
        self.put("/robot/pose", msg::robot_pose(r));
        if new && let Some(fix) = self.geo.as_ref().map(|g| msg::location_fix(r, g)) {
            self.put("/robot/fix", fix);
        }
        self.path.push_back(r.clone());
        while self.path.len() > PATH_POSES {
            self.path.pop_front();
        }
        if due(self.now, self.last_path, PATH_EVERY_S, PATH_WALL) {
            let v = msg::robot_path(self.now, self.path.iter());
            self.put("/robot/path", v);
            self.last_path = Some((self.now, Instant::now()));
        }
        self.snapshot_if_due(engine);
    }

    /// A particle snapshot, when one is due (`SNAPSHOT_EVERY_S`, `SNAPSHOT_WALL`).
    fn snapshot_if_due(&mut self, engine: &Localizer) {
        if due(
            self.now,
            self.last_snapshot,
            SNAPSHOT_EVERY_S,
            SNAPSHOT_WALL,
        ) {
            self.snapshot(engine);
        }
    }

    pub fn on_stats(&mut self, engine: &Localizer) {
        self.put("/estimator/stats", msg::stats(engine.stats()));
    }

    /// An estimate ran: candidates, resolved sources, stats and the particles behind them.
    pub fn on_estimate(&mut self, engine: &Localizer) {
        self.estimate_messages(engine);
        self.snapshot(engine);
        // A result is on disk the moment it exists: after the survey's last estimate nothing
        // else may be written to trigger the timed flush, and a dropped session must not
        // take the result with it.
        self.flush();
    }

    /// A live stream's estimate adopted at a time-step boundary: as `on_estimate`, but its
    /// particles only when a snapshot is due (`SNAPSHOT_EVERY_S`, `SNAPSHOT_WALL`). A stream
    /// read at full speed adopts an estimate every 50-100 ms, and each snapshot held the
    /// ingest 1.0-2.1 ms at 1e5 particles; at a survey's own pace every adoption is due.
    pub fn on_adopted_estimate(&mut self, engine: &Localizer) {
        self.estimate_messages(engine);
        self.snapshot_if_due(engine);
        self.flush();
    }

    /// A live stream's estimate shown before it is adopted (or never adopted: a provisional
    /// one): its candidates and stats, without a particle snapshot. Its particles are
    /// logged on the snapshot schedule and at its adoption (`on_adopted_estimate`): at 1e5
    /// particles a snapshot held the ingest 1.2-2.1 ms, and these come every 100 readings.
    pub fn on_shown_estimate(&mut self, engine: &Localizer) {
        self.estimate_messages(engine);
        self.flush();
    }

    fn estimate_messages(&mut self, engine: &Localizer) {
        let v = msg::scene(
            self.now,
            engine.candidates(),
            engine.params().marker_size_m(),
        );
        self.put("/estimator/candidates", v);
        self.put(
            "/estimator/candidates_raw",
            msg::candidates_raw(engine.stats(), engine.candidates()),
        );
        self.put(
            "/estimator/resolved",
            msg::resolved(engine.resolved_records()),
        );
        self.on_stats(engine);
    }

    /// An operator command (`name` as in rad.Command), applied at engine step `at`.
    pub fn on_command(&mut self, name: &str, at: u64, detail: &str, params: Option<&Params>) {
        let mut v = json!({"command": name, "at": at, "detail": detail});
        if let Some(p) = params {
            v["params"] = serde_json::to_value(p).unwrap_or(Value::Null);
        }
        self.put("/console/commands", v);
        self.flush();
    }

    /// Parameter changes, one message per key.
    pub fn on_params(&mut self, old: &Params, new: &Params, at: u64) {
        let (Ok(a), Ok(b)) = (serde_json::to_value(old), serde_json::to_value(new)) else {
            return;
        };
        if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
            for (k, v) in a {
                let n = b.get(k).cloned().unwrap_or(Value::Null);
                if &n != v {
                    let m = msg::param_change(k, v, &n, at as usize);
                    self.put("/console/params", m);
                }
            }
        }
    }

    /// Finish the file (summary and footer). Returns the first error, if any.
    pub fn finish(self) -> Result<(), String> {
        if let Some(f) = self.failure {
            return Err(f.error);
        }
        self.logger.finish().map_err(|e| format!("{e:#}"))
    }
}

/// Whether a message last written at survey time and wall-clock instant `last` is due again
/// at survey time `now`: `survey` seconds and `wall` later, both.
fn due(now: f64, last: Option<(f64, Instant)>, survey: f64, wall: Duration) -> bool {
    last.is_none_or(|(t, at)| now - t >= survey && at.elapsed() >= wall)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::reader::read_log;
    use crate::log::writer::LogMeta;

    #[test]
    fn a_live_estimate_logs_its_particles_when_adopted_and_a_snapshot_is_due() {
        let opts = crate::app::replay::ReplayOptions {
            mission: "missions/table1-1src.toml".into(),
            ..Default::default()
        };
        let prep = crate::app::replay::prepare(&opts).unwrap();
        let mut engine = Localizer::new(prep.config.clone());
        for r in &prep.passes[0] {
            engine.observe(r);
        }
        engine.estimate();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let meta = LogMeta {
            mission_name: "t",
            seed: 1,
            params: engine.params(),
            mission_text: None,
        };
        let mut rec = Recorder::new(Logger::create(&path, &meta).unwrap(), 100);
        let counts = |rec: &mut Recorder| {
            rec.settle();
            let log = read_log(&path, &|_| false).unwrap();
            let n = |topic: &str| log.channels.get(topic).map_or(0, |c| c.count);
            (n("/estimator/candidates"), n("/estimator/particles"))
        };
        // Shown: candidates only. Adopted: with the particles, the first snapshot being due.
        rec.on_shown_estimate(&engine);
        assert_eq!(counts(&mut rec), (1, 0));
        rec.on_adopted_estimate(&engine);
        assert_eq!(counts(&mut rec), (2, 1));
        // Adopted again at once (a stream read at full speed): no snapshot is due yet.
        rec.on_adopted_estimate(&engine);
        assert_eq!(counts(&mut rec), (3, 1));
        // Any other estimate (a replay's, the last one) always logs its particles.
        rec.on_estimate(&engine);
        assert_eq!(counts(&mut rec), (4, 2));
    }
}
