//! Writing a run's MCAP log: chunked (zstd), flushed at least every second and right after
//! every operator command, finished properly on exit and on SIGINT/SIGTERM/SIGHUP.
//!
//! The file is written on a thread of its own (`Logger` hands it the messages): encoding,
//! compressing and writing a chunk took 1.3-6.5 ms a flush, and an estimate's particle
//! snapshot is flushed at once, so on the ingest thread of a live stream at 1e5 particles
//! each estimate held the input that long (measured on issue 14's survey).

use super::sink::FlushSink;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde_json::Value;

use super::messages::nanos;
use super::schemas::{CHANNELS, SCHEMAS};
use crate::engine::Params;

/// Chunks are closed at this size even between flushes.
const CHUNK_BYTES: u64 = 256 * 1024;
/// A chunk is flushed to disk at least this often, so `kill -9` loses at most about this.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);
/// Messages waiting for the writer thread at most: past this, `Logger::write` waits for it
/// (a disk slower than the input holds the input rather than memory growing).
const QUEUED_AT_MOST: usize = 4096;

/// What the log records about the run itself.
pub struct LogMeta<'a> {
    pub mission_name: &'a str,
    pub seed: u64,
    pub params: &'a Params,
    /// The mission file, attached as `mission.toml`.
    pub mission_text: Option<&'a str>,
}

/// The file under the MCAP writer: chunks held until a flush, then written with a
/// stand-in footer after them (see `sink`).
type Sink = mcap::write::NoSeek<FlushSink>;

/// A run's log: the file is created here, then written by a thread of its own, in the
/// order the messages were handed to it.
pub struct Logger {
    ops: Option<SyncSender<Op>>,
    thread: Option<JoinHandle<anyhow::Result<()>>>,
    /// The writer thread's first error (a full disk) and the survey time of the message it
    /// met it at, for the next call to report.
    failed: Arc<Mutex<Option<Failure>>>,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
    path: PathBuf,
    /// Messages written (handed to the writer thread).
    pub messages: u64,
}

/// What the writer thread is asked to do.
enum Op {
    Message {
        channel_id: u16,
        sequence: u32,
        t: f64,
        value: Value,
    },
    Metadata(String, BTreeMap<String, String>),
    Flush,
    /// Flush, then say so: everything handed over before is in the file (or failed).
    Settle(SyncSender<()>),
}

/// A write that failed on the writer thread.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub error: String,
    /// Survey time (s) of the last message written or tried.
    pub t: f64,
}

impl Logger {
    /// Create the log, with every schema and channel, the run's metadata and the mission,
    /// and start its writer thread.
    pub fn create(path: &Path, meta: &LogMeta<'_>) -> anyhow::Result<Logger> {
        let (file, channels) = LogFile::create(path, meta)?;
        let failed = Arc::new(Mutex::new(None));
        let (ops, inbox) = std::sync::mpsc::sync_channel(QUEUED_AT_MOST);
        let thread = {
            let failed = Arc::clone(&failed);
            std::thread::Builder::new()
                .name("radloc-log".into())
                .spawn(move || write_until_closed(file, &inbox, &failed))
                .context("starting the log's writer thread")?
        };
        Ok(Logger {
            ops: Some(ops),
            thread: Some(thread),
            failed,
            channels,
            sequence: 0,
            path: path.to_path_buf(),
            messages: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The writer thread's first error, if it met one.
    pub fn failure(&self) -> Option<Failure> {
        first_failure(&self.failed)
    }

    /// Wait until everything handed over so far is flushed to the file (or has failed).
    pub fn settle(&mut self) {
        let (done, wait) = std::sync::mpsc::sync_channel(1);
        if self.send(Op::Settle(done)).is_ok() {
            let _ = wait.recv();
        }
    }

    /// Hand `op` to the writer thread; its first error, if it had one.
    fn send(&mut self, op: Op) -> anyhow::Result<()> {
        if let Some(f) = self.failure() {
            anyhow::bail!(f.error);
        }
        let sent = self.ops.as_ref().is_some_and(|ops| ops.send(op).is_ok());
        if !sent {
            anyhow::bail!("the log's writer thread has stopped");
        }
        Ok(())
    }

    /// Write one message at survey time `t` (seconds). Log errors (a full disk) are
    /// reported once by the caller through the returned error (a call after the one that
    /// met them: the file is written behind).
    pub fn write(&mut self, topic: &str, t: f64, value: Value) -> anyhow::Result<()> {
        let Some(&channel_id) = self.channels.get(topic) else {
            anyhow::bail!("no channel {topic}");
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.send(Op::Message {
            channel_id,
            sequence: self.sequence,
            t,
            value,
        })?;
        self.messages += 1;
        Ok(())
    }

    /// A metadata record (e.g. the geographic origin, known at the first fix).
    pub fn metadata(&mut self, name: &str, values: BTreeMap<String, String>) -> anyhow::Result<()> {
        self.send(Op::Metadata(name.into(), values))
    }

    /// Close the current chunk and push it to the file, as soon as what came before it is
    /// written.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.send(Op::Flush)
    }

    /// Write everything handed over, then the summary and footer.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.close()
    }

    /// Let the writer thread write what it holds and finish the file; wait for it.
    fn close(&mut self) -> anyhow::Result<()> {
        self.ops = None;
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(finished)) => finished,
            Some(Err(_)) => anyhow::bail!("the log's writer thread failed"),
            None => Ok(()),
        }
    }
}

impl Drop for Logger {
    /// A log dropped unfinished (an error ended the run) is still finished, with everything
    /// handed over before.
    fn drop(&mut self) {
        let _ = self.close();
    }
}

/// The writer thread: each message in turn, a flush when asked and at least every
/// `FLUSH_EVERY` while data waits, then the summary and footer once the `Logger` is done.
/// After an error it only drains its inbox (the error is kept in `failed`).
fn write_until_closed(
    mut file: LogFile,
    inbox: &Receiver<Op>,
    failed: &Mutex<Option<Failure>>,
) -> anyhow::Result<()> {
    let mut unflushed = false;
    let mut t = 0.0;
    loop {
        let broken = first_failure(failed).is_some();
        let done = match inbox.recv_timeout(FLUSH_EVERY) {
            Ok(Op::Settle(done)) => {
                let flushed = if broken { Ok(()) } else { file.flush() };
                unflushed = false;
                let _ = done.send(());
                flushed
            }
            Ok(op) if !broken => {
                unflushed = !matches!(op, Op::Flush);
                if let Op::Message { t: at, .. } = &op {
                    t = *at;
                }
                file.apply(op)
            }
            Ok(_) => Ok(()),
            Err(RecvTimeoutError::Timeout) if unflushed && !broken => {
                unflushed = false;
                file.flush()
            }
            Err(RecvTimeoutError::Timeout) => Ok(()),
            Err(RecvTimeoutError::Disconnected) => break,
        };
        if let Err(e) = done
            && let Ok(mut f) = failed.lock()
        {
            f.get_or_insert(Failure {
                error: format!("{e:#}"),
                t,
            });
        }
    }
    if let Some(f) = first_failure(failed) {
        anyhow::bail!(f.error);
    }
    file.finish()
}

/// The writer thread's first error, as it left it (a poisoned lock reads as none).
fn first_failure(failed: &Mutex<Option<Failure>>) -> Option<Failure> {
    failed.lock().map_or(None, |f| f.clone())
}

/// The MCAP file itself, written on the writer thread.
struct LogFile {
    writer: mcap::Writer<Sink>,
    last_flush: Instant,
}

impl LogFile {
    /// The file with its schemas, channels, metadata and mission written, and each topic's
    /// channel id (the `Logger` names the channel of each message it hands over).
    fn create(
        path: &Path,
        meta: &LogMeta<'_>,
    ) -> anyhow::Result<(LogFile, HashMap<&'static str, u16>)> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file = File::create(path).map_err(|e| {
            crate::error::bad_input(format!("{}: cannot create log: {e}", path.display()))
        })?;
        // Chunks are built in memory and written whole when they close (at CHUNK_BYTES or a
        // flush), never started in the file and patched later, and every flush ends the file
        // with a stand-in footer (`sink`): after `kill -9` every reader, Python mcap's default
        // `make_reader` included, reads up to the last flush. (Written in place, the open
        // chunk's length is 0xFFFF_FFFF_FFFF_FFFF until it closes, and that reader then
        // recovered nothing.)
        let options = mcap::WriteOptions::new()
            .disable_seeking(true)
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(format!("radloc {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options
            .create(mcap::write::NoSeek::new(FlushSink::new(file)))
            .context("starting the MCAP log")?;
        let mut schema_ids = HashMap::new();
        for (name, text) in SCHEMAS {
            let id = writer
                .add_schema(name, "jsonschema", text.as_bytes())
                .context("writing a schema")?;
            schema_ids.insert(*name, id);
        }
        let mut channels = HashMap::new();
        for (topic, ty) in CHANNELS {
            let id = writer
                .add_channel(schema_ids[ty], topic, "json", &BTreeMap::new())
                .context("writing a channel")?;
            channels.insert(*topic, id);
        }
        let params = serde_json::to_value(meta.params).unwrap_or(Value::Null);
        let mut metadata = BTreeMap::from([
            (
                "radloc_version".to_string(),
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            ("mission".to_string(), meta.mission_name.to_string()),
            ("seed".to_string(), meta.seed.to_string()),
            ("params".to_string(), params.to_string()),
        ]);
        if let Some(obj) = params.as_object() {
            for (k, v) in obj {
                metadata.insert(format!("param.{k}"), v.to_string());
            }
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "radloc".into(),
                metadata,
            })
            .context("writing metadata")?;
        if let Some(text) = meta.mission_text {
            writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: "mission.toml".into(),
                    media_type: "application/toml".into(),
                    data: std::borrow::Cow::Borrowed(text.as_bytes()),
                })
                .context("attaching the mission")?;
        }
        writer.flush().context("flushing the log")?;
        let file = LogFile {
            writer,
            last_flush: Instant::now(),
        };
        Ok((file, channels))
    }

    fn apply(&mut self, op: Op) -> anyhow::Result<()> {
        match op {
            Op::Message {
                channel_id,
                sequence,
                t,
                value,
            } => self.message(channel_id, sequence, t, &value),
            Op::Metadata(name, values) => self
                .writer
                .write_metadata(&mcap::records::Metadata {
                    name,
                    metadata: values,
                })
                .context("writing metadata"),
            Op::Flush => self.flush(),
            Op::Settle(_) => self.flush(),
        }
    }

    fn message(
        &mut self,
        channel_id: u16,
        sequence: u32,
        t: f64,
        value: &Value,
    ) -> anyhow::Result<()> {
        let data = serde_json::to_vec(value).context("encoding a log message")?;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: nanos(t),
            publish_time: nanos(t),
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .context("writing the log")?;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// Close the current chunk and push it to the file.
    fn flush(&mut self) -> anyhow::Result<()> {
        self.writer.flush().context("flushing the log")?;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Write the summary and footer.
    fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish().context("finishing the log")?;
        self.writer
            .into_inner()
            .get_mut()
            .finish()
            .context("finishing the log")?;
        Ok(())
    }
}

/// `logs/<mission>-<UTC time>.mcap`.
pub fn default_path(mission: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    let safe: String = mission
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    PathBuf::from("logs").join(format!(
        "{safe}-{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z.mcap",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::SurveyShape;
    use crate::log::reader::read_log;
    use serde_json::json;

    /// A log at `path` with `messages` readings handed to it.
    fn logger_with(path: &Path, messages: usize) -> Logger {
        let params = Params::derive(SurveyShape::unit_room());
        let meta = LogMeta {
            mission_name: "t",
            seed: 1,
            params: &params,
            mission_text: None,
        };
        let mut log = Logger::create(path, &meta).unwrap();
        for i in 0..messages {
            let v =
                json!({"t": i as f64, "x": 1.0, "y": 2.0, "z": 1.0, "counts": i, "dwell_s": 1.0});
            log.write("/rad/reading", i as f64, v).unwrap();
        }
        log
    }

    fn readings_in(path: &Path) -> (u64, bool) {
        let log = read_log(path, &|_| false).unwrap();
        let n = log.channels.get("/rad/reading").map_or(0, |c| c.count);
        (n, log.complete)
    }

    #[test]
    fn settling_puts_everything_handed_over_in_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let mut log = logger_with(&path, 10);
        log.settle();
        assert_eq!(readings_in(&path), (10, false));
        log.finish().unwrap();
        assert_eq!(readings_in(&path), (10, true));
    }

    #[test]
    fn a_message_nothing_follows_is_in_the_file_after_a_flush_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let log = logger_with(&path, 1);
        std::thread::sleep(FLUSH_EVERY + Duration::from_millis(500));
        assert_eq!(readings_in(&path), (1, false));
        drop(log);
    }

    #[test]
    fn a_log_dropped_unfinished_is_finished_with_what_was_handed_over() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        drop(logger_with(&path, 5));
        assert_eq!(readings_in(&path), (5, true));
    }
}
