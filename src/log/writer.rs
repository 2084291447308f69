//! Writing a run's MCAP log: chunked (zstd), flushed at least every second and right after
//! every operator command, finished properly on exit and on SIGINT/SIGTERM/SIGHUP.

use super::sink::FlushSink;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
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

pub struct Logger {
    writer: mcap::Writer<Sink>,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
    last_flush: Instant,
    path: PathBuf,
    /// Messages written.
    pub messages: u64,
}

impl Logger {
    /// Create the log, with every schema and channel, the run's metadata and the mission.
    pub fn create(path: &Path, meta: &LogMeta<'_>) -> anyhow::Result<Logger> {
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
        Ok(Logger {
            writer,
            channels,
            sequence: 0,
            last_flush: Instant::now(),
            path: path.to_path_buf(),
            messages: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write one message at survey time `t` (seconds). Log errors (a full disk) are
    /// reported once by the caller through the returned error.
    pub fn write(&mut self, topic: &str, t: f64, value: &Value) -> anyhow::Result<()> {
        let Some(&channel_id) = self.channels.get(topic) else {
            anyhow::bail!("no channel {topic}");
        };
        let data = serde_json::to_vec(value).context("encoding a log message")?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: nanos(t),
            publish_time: nanos(t),
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .context("writing the log")?;
        self.messages += 1;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// A metadata record (e.g. the geographic origin, known at the first fix).
    pub fn metadata(&mut self, name: &str, values: BTreeMap<String, String>) -> anyhow::Result<()> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.into(),
                metadata: values,
            })
            .context("writing metadata")
    }

    /// Close the current chunk and push it to the file.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.writer.flush().context("flushing the log")?;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Write the summary and footer.
    pub fn finish(mut self) -> anyhow::Result<()> {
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
