//! Reading a whole readings file (NDJSON or CSV) with per-line rejection.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use std::collections::BTreeMap;

use super::Reading;
use super::decode::{Decoded, LineDecoder, reason_kind};
use super::record::{RawRecord, ReadingDefaults, Record};
use crate::error::bad_input;

/// Longest accepted input line; a longer one is rejected without being held in memory.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

/// A "line" this long without a line end is not text of lines at all (`/dev/zero`, a binary
/// file): reading stops with an error instead of skipping it forever.
pub const MAX_UNTERMINATED_BYTES: usize = 64 * 1024 * 1024;

/// Distinct rejection reasons counted by name; the rest are counted together under
/// `OTHER_REASONS` (a stream of lines each wrong in its own way must not grow the tally).
pub const MAX_REASON_KINDS: usize = 64;
pub const OTHER_REASONS: &str = "other reasons";

/// A named rejection keeps this much of its reason (characters).
pub const MAX_REASON_CHARS: usize = 200;

/// How many rejected lines are named individually in warnings.
pub const NAMED_REJECTIONS: usize = 5;

/// A rejected input line.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub line: u64,
    pub reason: String,
}

/// Everything read from one file.
#[derive(Debug, Clone, Default)]
pub struct LoadedReadings {
    pub readings: Vec<Reading>,
    /// Non-blank, non-comment lines read.
    pub lines: u64,
    pub rejected: u64,
    /// The first `NAMED_REJECTIONS` rejections.
    pub first_rejections: Vec<Rejection>,
    /// Rejections counted by kind of reason.
    pub by_reason: BTreeMap<String, u64>,
    /// The geographic frame positions were projected into, when readings were geographic.
    pub geo: Option<super::bgeigie::GeoFrame>,
    /// Gaps and jumps in the track, in the order the readings came.
    pub track: super::gaps::TrackGaps,
}

impl LoadedReadings {
    /// Gaps and jumps in a geographic track (a GPS's), said as a warning (a simulated or
    /// local-frame survey's passes start over at will: its jumps are not glitches), and
    /// readings out of time order in any track.
    pub fn track_warnings(&self) -> Vec<String> {
        let gaps = self.geo.as_ref().and(self.track.warning());
        gaps.into_iter().chain(self.track.order_warning()).collect()
    }

    /// Count a rejected line.
    pub fn reject(&mut self, line: u64, reason: String) {
        self.rejected += 1;
        let mut kind = reason_kind(&reason);
        if !self.by_reason.contains_key(&kind) && self.by_reason.len() >= MAX_REASON_KINDS {
            kind = OTHER_REASONS.to_string();
        }
        *self.by_reason.entry(kind).or_insert(0) += 1;
        if self.first_rejections.len() < NAMED_REJECTIONS {
            let reason = if reason.chars().count() > MAX_REASON_CHARS {
                let cut: String = reason.chars().take(MAX_REASON_CHARS).collect();
                format!("{cut}…")
            } else {
                reason
            };
            self.first_rejections.push(Rejection { line, reason });
        }
    }

    /// Take a valid record (`end_passes` numbers the passes that `end_pass` events open).
    pub fn accept(&mut self, record: Record, line: u64, end_passes: &mut u32) {
        match record {
            Record::Reading(mut r) => {
                r.line = line;
                if r.pass.is_none() && *end_passes > 0 {
                    r.pass = Some(*end_passes);
                }
                self.track.observe(&r);
                self.readings.push(r);
            }
            Record::EndPass => *end_passes += 1,
        }
    }
}

/// Splits a byte stream into lines of at most `limit` bytes, fed one buffered chunk at a
/// time: the one rule for every line-oriented input (files, stdin, TCP), blocking or async.
/// A longer line is counted and skipped, never buffered.
pub struct LineSplitter {
    limit: usize,
    total: usize,
    too_long: bool,
}

/// What one chunk did to the line being read.
pub enum Split {
    /// The chunk ended inside the line: feed the next one.
    More,
    /// The line ended: `Ok` with its bytes (newline included) in the buffer, or `Err` with
    /// the length of a line over the limit.
    Line(Result<(), usize>),
}

impl LineSplitter {
    pub fn new(limit: usize) -> Self {
        LineSplitter {
            limit,
            total: 0,
            too_long: false,
        }
    }

    /// Take bytes of `chunk` into `buf`; returns how many were used and whether the line ended.
    pub fn feed(&mut self, chunk: &[u8], buf: &mut Vec<u8>) -> std::io::Result<(usize, Split)> {
        if self.total == 0 {
            buf.clear();
        }
        let (take, done) = match chunk.iter().position(|&b| b == b'\n') {
            Some(i) => (i + 1, true),
            None => (chunk.len(), false),
        };
        self.total += take;
        if self.total > MAX_UNTERMINATED_BYTES {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "no line end in {} MB: not a line-oriented readings file",
                    MAX_UNTERMINATED_BYTES >> 20
                ),
            ));
        }
        if !self.too_long {
            if buf.len() + take > self.limit + 1 {
                self.too_long = true;
                buf.clear();
            } else {
                buf.extend_from_slice(&chunk[..take]);
            }
        }
        if done {
            Ok((take, Split::Line(self.finish())))
        } else {
            Ok((take, Split::More))
        }
    }

    /// The input ended: the last line if it had no line end, `None` if there was none.
    pub fn at_end(&mut self) -> Option<Result<(), usize>> {
        (self.total > 0).then(|| self.finish())
    }

    fn finish(&mut self) -> Result<(), usize> {
        let line = if self.too_long {
            Err(self.total)
        } else {
            Ok(())
        };
        self.total = 0;
        self.too_long = false;
        line
    }
}

/// One line of at most `limit` bytes. `Ok(None)` at end of input; `Err(len)` for a line that
/// was longer than the limit (its rest is skipped, never buffered).
pub fn read_bounded_line<R: BufRead>(
    reader: &mut R,
    buf: &mut Vec<u8>,
    limit: usize,
) -> std::io::Result<Option<Result<(), usize>>> {
    let mut splitter = LineSplitter::new(limit);
    buf.clear();
    loop {
        let chunk = reader.fill_buf()?;
        if chunk.is_empty() {
            return Ok(splitter.at_end());
        }
        let (used, split) = splitter.feed(chunk, buf)?;
        reader.consume(used);
        if let Split::Line(line) = split {
            return Ok(Some(line));
        }
    }
}

/// Parse line-oriented input (NDJSON and bGeigie sentences, detected per line).
pub fn parse_lines<R: Read>(
    input: R,
    decoder: &mut LineDecoder,
) -> std::io::Result<LoadedReadings> {
    let mut reader = BufReader::new(input);
    let mut out = LoadedReadings::default();
    let mut buf = Vec::new();
    let mut line_no = 0u64;
    let mut end_passes = 0u32;
    while let Some(line) = read_bounded_line(&mut reader, &mut buf, MAX_LINE_BYTES)? {
        line_no += 1;
        if let Err(len) = line {
            out.lines += 1;
            out.reject(
                line_no,
                format!("line too long ({len} bytes, limit {MAX_LINE_BYTES})"),
            );
            continue;
        }
        match decoder.decode(&buf) {
            Decoded::Skip => {}
            Decoded::Record(record) => {
                out.lines += 1;
                out.accept(record, line_no, &mut end_passes);
            }
            Decoded::Rejected(reason) => {
                out.lines += 1;
                out.reject(line_no, reason);
            }
        }
    }
    out.geo = decoder.geo.clone();
    Ok(out)
}

/// Parse NDJSON (or bGeigie) lines with the mission's defaults and no geographic origin.
pub fn parse_ndjson<R: Read>(
    input: R,
    defaults: ReadingDefaults,
) -> std::io::Result<LoadedReadings> {
    parse_lines(input, &mut LineDecoder::new(defaults, None))
}

/// One CSV line as a record (`trim`med, any number of fields).
fn csv_line(line: &[u8], record: &mut csv::StringRecord) -> Result<(), String> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(line);
    match reader.read_record(record) {
        Ok(true) => Ok(()),
        Ok(false) => {
            record.clear();
            Ok(())
        }
        Err(e) => Err(format!("bad CSV row: {e}")),
    }
}

/// Parse CSV (a header row with the NDJSON field names) from a reader.
///
/// Read a line at a time, each bounded by `MAX_LINE_BYTES` like NDJSON: a field cannot
/// grow without bound, and an unterminated quote costs its own row, not the rest of the
/// file (read as one stream, the `csv` crate lets a quote run on to the end). Readings
/// never need a quoted field across lines, so none is allowed to span one.
pub fn parse_csv<R: Read>(input: R, defaults: ReadingDefaults) -> Result<LoadedReadings, String> {
    let mut reader = BufReader::new(input);
    let mut buf = Vec::new();
    let mut out = LoadedReadings::default();
    let mut headers: Option<csv::StringRecord> = None;
    let mut record = csv::StringRecord::new();
    let mut end_passes = 0u32;
    let mut line_no = 0u64;
    while let Some(line) =
        read_bounded_line(&mut reader, &mut buf, MAX_LINE_BYTES).map_err(|e| e.to_string())?
    {
        line_no += 1;
        let Ok(()) = line else {
            if headers.is_none() {
                return Err(format!("bad CSV header: line {line_no} is too long"));
            }
            out.lines += 1;
            out.reject(
                line_no,
                format!("line too long (limit {MAX_LINE_BYTES} bytes)"),
            );
            continue;
        };
        let text = buf.strip_prefix(b"\xef\xbb\xbf").unwrap_or(&buf);
        if text.first() == Some(&b'#') {
            continue;
        }
        let parsed = csv_line(text, &mut record);
        if parsed.is_ok() && record.iter().all(str::is_empty) {
            continue;
        }
        let Some(head) = &headers else {
            parsed.map_err(|e| format!("bad CSV header: {e}"))?;
            for needed in ["x", "y", "counts"] {
                if !record.iter().any(|h| h == needed) {
                    return Err(format!(
                        "CSV header has no `{needed}` column{}",
                        other_separator(&record)
                    ));
                }
            }
            headers = Some(record.clone());
            continue;
        };
        out.lines += 1;
        let parsed = parsed.and_then(|()| {
            record
                .deserialize::<RawRecord>(Some(head))
                .map_err(|e| format!("bad CSV row: {e}"))
                .and_then(|raw| raw.validate(defaults, out.readings.len() as u64))
        });
        match parsed {
            Ok(rec) => out.accept(rec, line_no, &mut end_passes),
            Err(reason) => out.reject(line_no, reason),
        }
    }
    if headers.is_none() {
        return Err("CSV header has no `x` column (the file is empty)".into());
    }
    Ok(out)
}

/// A header read as one column that another separator would split (a spreadsheet in a
/// locale that writes `;`): say so, or "no `x` column" leaves the user to guess why.
fn other_separator(header: &csv::StringRecord) -> String {
    let [only] = header.iter().collect::<Vec<_>>()[..] else {
        return String::new();
    };
    match [';', '\t', '|'].into_iter().find(|&c| only.contains(c)) {
        Some(c) => format!(
            " (the header `{}` is one column: fields are separated by commas, not {})",
            only.chars().take(60).collect::<String>(),
            if c == '\t' {
                "tabs".to_string()
            } else {
                format!("`{c}`")
            }
        ),
        None => String::new(),
    }
}

/// Load a readings file: `.csv` is CSV; anything else is lines of NDJSON or bGeigie
/// sentences (positions about `geo_origin`, or the first fix). A file that cannot be read,
/// or has no valid reading, is an error naming it.
pub fn load(
    path: &Path,
    defaults: ReadingDefaults,
    geo_origin: Option<[f64; 2]>,
) -> anyhow::Result<LoadedReadings> {
    let name = path.display();
    let file = std::fs::File::open(path)
        .map_err(|e| bad_input(format!("{name}: cannot open readings: {e}")))?;
    let is_csv = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let loaded = if is_csv {
        parse_csv(file, defaults).map_err(|e| bad_input(format!("{name}: {e}")))?
    } else {
        parse_lines(file, &mut LineDecoder::new(defaults, geo_origin))
            .map_err(|e| bad_input(format!("{name}: cannot read: {e}")))?
    };
    if loaded.readings.is_empty() {
        let first = loaded
            .first_rejections
            .first()
            .map(|r| format!("; line {}: {}", r.line, r.reason))
            .unwrap_or_default();
        return Err(bad_input(format!(
            "{name}: no valid reading ({} lines, {} rejected{first})",
            loaded.lines, loaded.rejected
        )));
    }
    Ok(loaded)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejection_reasons_are_bounded_in_kinds_and_length() {
        let mut loaded = LoadedReadings::default();
        for i in 0..500 {
            loaded.reject(
                i,
                format!("reason number {i} with a long tail {}", "z".repeat(10_000)),
            );
        }
        assert_eq!(loaded.rejected, 500);
        assert_eq!(loaded.by_reason.len(), MAX_REASON_KINDS + 1);
        assert_eq!(
            loaded.by_reason[OTHER_REASONS],
            500 - MAX_REASON_KINDS as u64
        );
        assert!(loaded.by_reason.keys().all(|k| k.chars().count() <= 80));
        assert!(
            loaded
                .first_rejections
                .iter()
                .all(|r| r.reason.chars().count() <= MAX_REASON_CHARS + 1)
        );
    }

    const D: ReadingDefaults = ReadingDefaults {
        height_m: 1.0,
        dwell_s: 1.0,
    };

    #[test]
    fn ndjson_with_bad_lines_keeps_the_good_ones_and_names_the_bad() {
        let text = "{\"x\":0,\"y\":0,\"counts\":3}\n\n# comment\n{\"x\":1,\"y\":0,\"counts\":-1}\nnope\n{\"x\":2,\"y\":0,\"counts\":4}\n";
        let got = parse_ndjson(text.as_bytes(), D).unwrap();
        assert_eq!(got.readings.len(), 2);
        assert_eq!((got.lines, got.rejected), (4, 2));
        assert_eq!(got.first_rejections[0].line, 4);
        assert_eq!(got.first_rejections[1].line, 5);
    }

    #[test]
    fn end_pass_events_number_the_passes_that_follow() {
        let text = "{\"x\":0,\"y\":0,\"counts\":3}\n{\"event\":\"end_pass\"}\n{\"x\":0,\"y\":0,\"counts\":3}\n";
        let got = parse_ndjson(text.as_bytes(), D).unwrap();
        assert_eq!(got.readings[0].pass, None);
        assert_eq!(got.readings[1].pass, Some(1));
        assert_eq!(crate::readings::group_into_passes(got.readings).len(), 2);
    }

    #[test]
    fn an_over_long_line_is_rejected_and_the_next_line_still_reads() {
        let long = format!(
            "{{\"x\":0,\"pad\":\"{}\"}}\n",
            "a".repeat(MAX_LINE_BYTES * 2)
        );
        let text = format!("{long}{{\"x\":1,\"y\":0,\"counts\":4}}\n");
        let got = parse_ndjson(text.as_bytes(), D).unwrap();
        assert_eq!(got.readings.len(), 1);
        assert_eq!(got.rejected, 1);
        assert!(got.first_rejections[0].reason.contains("too long"));
    }

    #[test]
    fn bounded_reader_reads_a_last_line_without_newline() {
        let mut r = BufReader::new(&b"abc\ndef"[..]);
        let mut buf = Vec::new();
        assert_eq!(
            read_bounded_line(&mut r, &mut buf, 10).unwrap(),
            Some(Ok(()))
        );
        assert_eq!(buf, b"abc\n");
        assert_eq!(
            read_bounded_line(&mut r, &mut buf, 10).unwrap(),
            Some(Ok(()))
        );
        assert_eq!(buf, b"def");
        assert_eq!(read_bounded_line(&mut r, &mut buf, 10).unwrap(), None);
    }

    #[test]
    fn csv_uses_the_same_column_names_and_rejects_bad_rows() {
        let text = "t,x,y,counts,pass\n0,1,2,10,0\n1,2,2,-4,0\n2,3,2,,0\n3,4,2,7,1\n";
        let got = parse_csv(text.as_bytes(), D).unwrap();
        assert_eq!(got.readings.len(), 2);
        assert_eq!(got.rejected, 2);
        assert_eq!(got.first_rejections[0].line, 3);
        assert_eq!(got.readings[1].pass, Some(1));
    }

    #[test]
    fn a_csv_unterminated_quote_or_huge_field_costs_its_own_row_only() {
        let huge = "9".repeat(MAX_LINE_BYTES * 2);
        let text = format!("x,y,counts\n1,2,3\n4,\"5,6\n{huge},1,1\n7,8,9\n10,11,12\n");
        let got = parse_csv(text.as_bytes(), D).unwrap();
        assert_eq!(got.readings.len(), 3, "{:?}", got.first_rejections);
        assert_eq!(got.rejected, 2);
        assert!(got.first_rejections[1].reason.contains("too long"));
        assert_eq!(got.first_rejections[0].line, 3);
    }

    #[test]
    fn csv_without_a_counts_column_is_an_error() {
        let err = parse_csv("x,y\n1,2\n".as_bytes(), D).unwrap_err();
        assert!(
            err.contains("counts") && !err.contains("separated"),
            "{err}"
        );
    }

    #[test]
    fn a_csv_separated_by_semicolons_or_tabs_is_told_the_separator() {
        for (text, said) in [
            ("t;x;y;counts\n0;1;2;3\n", "not `;`"),
            ("t\tx\ty\tcounts\n0\t1\t2\t3\n", "not tabs"),
        ] {
            let err = parse_csv(text.as_bytes(), D).unwrap_err();
            assert!(err.contains("is one column") && err.contains(said), "{err}");
        }
    }
}
