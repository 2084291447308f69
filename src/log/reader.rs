//! Reading MCAP logs, including ones whose writer died (no summary, no footer, a torn last
//! chunk): everything up to the last complete chunk is returned, with where reading stopped.
//!
//! Uses mcap's sans-io linear reader with a record length limit: without one, a length field
//! torn in half can ask for an absurd allocation or panic inside the reader.

use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::error::bad_input;

/// The first 8 bytes of every MCAP file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Bytes read from the file per request.
const READ_CHUNK: usize = 1 << 20;

/// Largest record accepted (a chunk is 256 KiB when radloc writes it; other writers vary).
const RECORD_LIMIT: usize = 256 * 1024 * 1024;

#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub topic: String,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Per-channel totals.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChannelInfo {
    pub schema: String,
    pub count: u64,
    pub first_time: Option<u64>,
    pub last_time: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct LogContents {
    /// Messages of the topics asked for, in file order.
    pub messages: Vec<Message>,
    pub channels: BTreeMap<String, ChannelInfo>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Attachments: name and bytes.
    pub attachments: Vec<(String, Vec<u8>)>,
    /// Whether the file ended with a footer (the writer finished it).
    pub complete: bool,
    /// Where and why reading stopped early.
    pub stopped: Option<String>,
    pub bytes: u64,
}

impl LogContents {
    pub fn attachment(&self, name: &str) -> Option<&[u8]> {
        self.attachments
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, d)| d.as_slice())
    }
}

fn ends_with_magic(file: &mut std::fs::File) -> bool {
    use std::io::{Seek, SeekFrom};
    let mut tail = [0u8; 8];
    file.seek(SeekFrom::End(-8)).is_ok() && file.read_exact(&mut tail).is_ok() && tail == *MAGIC
}

/// Read a log; keep the bodies of messages whose topic `keep` accepts.
pub fn read_log(path: &Path, keep: &dyn Fn(&str) -> bool) -> anyhow::Result<LogContents> {
    let name = path.display();
    let mut file = std::fs::File::open(path)
        .map_err(|e| bad_input(format!("{name}: cannot open log: {e}")))?;
    let mut magic = [0u8; 8];
    if file.read_exact(&mut magic).is_err() || magic != *MAGIC {
        return Err(bad_input(format!(
            "{name}: not an MCAP file (it does not start with the MCAP magic)"
        )));
    }
    file.rewind()
        .map_err(|e| bad_input(format!("{name}: cannot read: {e}")))?;
    let options = LinearReaderOptions::default()
        .with_record_length_limit(RECORD_LIMIT)
        .with_validate_chunk_crcs(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut out = LogContents::default();
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (String, String)> = BTreeMap::new();
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                out.stopped = Some(format!("after {} bytes: {e}", out.bytes));
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(n) => {
                // At most a MiB at a time: a record that declares gigabytes (a corrupt or
                // hostile file) costs only the bytes the file really has (found by fuzzing:
                // a declared length made this allocate 4 GB at once).
                let buf = reader.insert(n.clamp(4096, READ_CHUNK));
                let read = match file.read(buf) {
                    Ok(r) => r,
                    Err(e) => return Err(bad_input(format!("{name}: cannot read: {e}"))),
                };
                reader.notify_read(read);
                out.bytes += read as u64;
            }
            LinearReadEvent::Record { data, opcode } => {
                if !super::guard::lengths_fit(opcode, data) {
                    out.stopped = Some(format!(
                        "after {} bytes: bad record: a length field runs past the record (opcode {opcode:#04x})",
                        out.bytes
                    ));
                    break;
                }
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        out.stopped = Some(format!("after {} bytes: bad record: {e}", out.bytes));
                        break;
                    }
                };
                match record {
                    Record::Schema { header, .. } => {
                        schemas.insert(header.id, header.name);
                    }
                    Record::Channel(c) => {
                        let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                        out.channels
                            .entry(c.topic.clone())
                            .or_insert_with(|| ChannelInfo {
                                schema: schema.clone(),
                                ..ChannelInfo::default()
                            });
                        channels.insert(c.id, (c.topic, schema));
                    }
                    Record::Message { header, data } => {
                        let Some((topic, _)) = channels.get(&header.channel_id) else {
                            continue;
                        };
                        if let Some(info) = out.channels.get_mut(topic) {
                            info.count += 1;
                            info.first_time = Some(
                                info.first_time
                                    .map_or(header.log_time, |t| t.min(header.log_time)),
                            );
                            info.last_time = Some(
                                info.last_time
                                    .map_or(header.log_time, |t| t.max(header.log_time)),
                            );
                        }
                        if keep(topic) {
                            out.messages.push(Message {
                                topic: topic.clone(),
                                log_time: header.log_time,
                                data: data.into_owned(),
                            });
                        }
                    }
                    Record::Metadata(m) => out.metadata.push((m.name, m.metadata)),
                    Record::Attachment { header, data, .. } => {
                        out.attachments.push((header.name, data.into_owned()))
                    }
                    // A footer without a summary is the stand-in a flush leaves: the writer
                    // stopped after it (a crash) and never wrote the real one.
                    Record::Footer(f) if super::sink::is_stand_in_footer(f.summary_start) => {
                        out.stopped = Some(format!(
                            "after {} bytes: the writer stopped after its last flush and never finished the log",
                            out.bytes
                        ));
                        break;
                    }
                    Record::Footer(_) => out.complete = true,
                    _ => {}
                }
            }
        }
    }
    // A footer without the closing magic after it is a file cut in its last bytes.
    if out.complete && !ends_with_magic(&mut file) {
        out.complete = false;
        out.stopped = Some(format!(
            "after {} bytes: the file ends without its closing magic",
            out.bytes
        ));
    }
    if !out.complete && out.stopped.is_none() {
        out.stopped = Some(format!(
            "after {} bytes: the file ends without a footer",
            out.bytes
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{Params, SurveyShape};
    use crate::log::writer::{LogMeta, Logger};
    use serde_json::json;

    fn write_log(path: &Path, messages: usize) {
        let params = Params::derive(SurveyShape::unit_room());
        let meta = LogMeta {
            mission_name: "t",
            seed: 1,
            params: &params,
            mission_text: Some("name = \"t\""),
        };
        let mut log = Logger::create(path, &meta).unwrap();
        for i in 0..messages {
            let v =
                json!({"t": i as f64, "x": 1.0, "y": 2.0, "z": 1.0, "counts": i, "dwell_s": 1.0});
            log.write("/rad/reading", i as f64, v).unwrap();
            if i % 50 == 49 {
                log.flush().unwrap();
            }
        }
        log.finish().unwrap();
    }

    #[test]
    fn a_complete_log_reads_back_every_message() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        write_log(&path, 300);
        let log = read_log(&path, &|t| t == "/rad/reading").unwrap();
        assert!(log.complete && log.stopped.is_none());
        assert_eq!(log.channels["/rad/reading"].count, 300);
        assert_eq!(log.messages.len(), 300);
        assert_eq!(log.attachment("mission.toml"), Some(&b"name = \"t\""[..]));
        assert_eq!(log.metadata[0].1["seed"], "1");
    }

    #[test]
    fn a_truncated_log_reads_up_to_its_last_complete_chunk_at_every_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        write_log(&path, 300);
        let bytes = std::fs::read(&path).unwrap();
        let cut_path = dir.path().join("cut.mcap");
        let mut last = 0;
        for cut in (8..bytes.len()).step_by(97) {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            let log = read_log(&cut_path, &|_| false).unwrap();
            assert!(!log.complete, "cut at {cut}");
            assert!(log.stopped.is_some());
            let n = log.channels.get("/rad/reading").map_or(0, |c| c.count);
            assert!(n >= last, "cut at {cut}: {n} < {last}");
            assert_eq!(n % 50, 0, "only whole chunks are read (cut at {cut}: {n})");
            last = n;
        }
        assert!(last >= 250);
    }

    #[test]
    fn a_file_that_is_not_an_mcap_is_bad_input() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"this is not an mcap file at all").unwrap();
        let err = read_log(&path, &|_| true).unwrap_err();
        assert!(err.to_string().contains("not an MCAP"), "{err}");
    }
}
