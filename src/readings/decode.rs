//! One input line of any accepted format -> a record. NDJSON and bGeigie are detected per
//! line, so a stream may mix them.

use super::Reading;
use super::bgeigie::{self, BIN_S, GeoFrame};
use super::record::{ReadingDefaults, Record, parse_json_line};

/// What a line is.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    Record(Record),
    /// Blank or a `#` comment.
    Skip,
    Rejected(String),
}

/// Decoder state: defaults, the geographic frame (fixed by the mission or by the first fix)
/// and the reading count (times for readings without `t`).
#[derive(Debug, Clone)]
pub struct LineDecoder {
    pub defaults: ReadingDefaults,
    pub geo: Option<GeoFrame>,
    /// `[geo] origin`, for the frame built at the first geographic reading.
    origin: Option<[f64; 2]>,
    readings: u64,
}

impl LineDecoder {
    pub fn new(defaults: ReadingDefaults, geo_origin: Option<[f64; 2]>) -> Self {
        LineDecoder {
            defaults,
            geo: None,
            origin: geo_origin,
            readings: 0,
        }
    }

    pub fn decode(&mut self, bytes: &[u8]) -> Decoded {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return Decoded::Rejected("not UTF-8".into());
        };
        // A UTF-8 byte-order mark (editors on Windows write one) is not part of the line.
        let text = text.trim_start_matches('\u{feff}').trim();
        if text.is_empty() || text.starts_with('#') {
            return Decoded::Skip;
        }
        let result = if text.starts_with('{') {
            parse_json_line(text, self.defaults, self.readings)
        } else if text.starts_with('$') {
            bgeigie::parse(text).and_then(|s| self.bgeigie_reading(s))
        } else {
            Err("unknown format (neither a JSON object nor a bGeigie sentence)".into())
        };
        match result {
            Ok(record) => {
                if matches!(record, Record::Reading(_)) {
                    self.readings += 1;
                }
                Decoded::Record(record)
            }
            Err(reason) => Decoded::Rejected(reason),
        }
    }

    fn bgeigie_reading(&mut self, s: bgeigie::Sentence) -> Result<Record, String> {
        let frame = match &self.geo {
            Some(f) => f,
            None => self
                .geo
                .insert(GeoFrame::new(self.origin.unwrap_or([s.lat, s.lon]))?),
        };
        let (x, y) = frame.to_local(s.lat, s.lon);
        let distance = x.hypot(y);
        if distance.is_nan() || distance > bgeigie::MAX_LOCAL_EXTENT_M {
            return Err(format!(
                "fix more than {} km from the survey's origin (the first fix or `geo.origin`): a local frame cannot span it; split the log into surveys of at most {} km",
                bgeigie::MAX_LOCAL_EXTENT_M / 1e3,
                bgeigie::MAX_LOCAL_EXTENT_M / 1e3
            ));
        }
        let reading = Reading {
            t: s.t,
            x,
            y,
            z: self.defaults.height_m,
            counts: s.cpb,
            dwell_s: BIN_S,
            pass: None,
            sensor: Some(s.device),
            efficiency: None,
            line: 0,
        };
        super::record::check_plausible(&reading)?;
        Ok(Record::Reading(reading))
    }
}

/// The readings contract's field names: the only quoted text a reason's name keeps.
const FIELD_NAMES: [&str; 10] = [
    "t",
    "x",
    "y",
    "z",
    "counts",
    "dwell_s",
    "pass",
    "sensor",
    "efficiency",
    "event",
];

/// Longest name a rejection reason is counted under (characters).
const MAX_KIND_CHARS: usize = 80;

/// A short, stable name for a rejection reason, for counting by reason: the text before
/// any `:` or `(` detail, with quoted input (anything in backticks but a field name)
/// replaced by `…`, so that the bytes of hostile input never become keys.
pub fn reason_kind(reason: &str) -> String {
    let end = reason.find([':', '(']).unwrap_or(reason.len());
    let mut out = String::new();
    for (i, part) in reason[..end].split('`').enumerate() {
        if i % 2 == 0 {
            out.push_str(part);
        } else {
            let name = FIELD_NAMES.contains(&part);
            out.push('`');
            out.push_str(if name { part } else { "…" });
            out.push('`');
        }
    }
    out.trim().chars().take(MAX_KIND_CHARS).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: ReadingDefaults = ReadingDefaults {
        height_m: 1.0,
        dwell_s: 1.0,
    };

    #[test]
    fn formats_are_detected_per_line_and_the_first_fix_is_the_origin() {
        let mut d = LineDecoder::new(D, None);
        let a = d.decode(
            b"$BNRDD,202,2012-07-23T01:49:07Z,33,4,34,A,4232.4106,N,-8312.4727,W,224.70,A,300,5*7A",
        );
        let Decoded::Record(Record::Reading(r)) = a else {
            panic!("{a:?}")
        };
        assert_eq!((r.x, r.y, r.counts, r.dwell_s), (0.0, 0.0, 4, 5.0));
        let b = d.decode(br#"{"x": 3, "y": 4, "counts": 9}"#);
        assert!(matches!(b, Decoded::Record(Record::Reading(_))));
        assert_eq!(d.decode(b"  # comment"), Decoded::Skip);
        assert!(matches!(d.decode(b"hello"), Decoded::Rejected(r) if r.contains("unknown format")));
        assert!(matches!(d.decode(&[0xff, 0xfe]), Decoded::Rejected(r) if r == "not UTF-8"));
    }

    #[test]
    fn hostile_input_never_becomes_a_reason_key() {
        let long = "x".repeat(50_000);
        assert_eq!(
            reason_kind(&format!("unknown event `{long}`")),
            "unknown event `…`"
        );
        assert_eq!(reason_kind("bad CPM `4x5`"), "bad CPM `…`");
        assert_eq!(reason_kind("missing field `y`"), "missing field `y`");
        assert!(reason_kind(&long).chars().count() <= 80);
    }

    #[test]
    fn a_byte_order_mark_before_the_first_line_is_ignored() {
        let mut d = LineDecoder::new(
            ReadingDefaults {
                height_m: 1.0,
                dwell_s: 1.0,
            },
            None,
        );
        let line = "\u{feff}{\"x\": 1, \"y\": 2, \"counts\": 3}";
        assert!(matches!(
            d.decode(line.as_bytes()),
            Decoded::Record(Record::Reading(_))
        ));
    }

    #[test]
    fn reason_kinds_drop_the_details() {
        assert_eq!(
            reason_kind("bad JSON: expected value at line 1"),
            "bad JSON"
        );
        assert_eq!(
            reason_kind("checksum mismatch (computed 7A, sentence says 7B)"),
            "checksum mismatch"
        );
        assert_eq!(reason_kind("missing field `y`"), "missing field `y`");
    }
}
