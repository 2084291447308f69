//! One input line -> a validated `Reading`, or the reason it was rejected.
//!
//! NDJSON and CSV rows share this: both deserialize into `RawRecord`, then `validate` applies
//! the readings contract of DESIGN.md.

use serde::Deserialize;

use super::Reading;

/// Defaults that the mission supplies for fields a reading may omit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadingDefaults {
    pub height_m: f64,
    pub dwell_s: f64,
}

/// A record as written, before validation. Unknown fields are ignored so that producers can
/// add fields without breaking older radloc versions.
#[derive(Debug, Deserialize)]
pub struct RawRecord {
    pub t: Option<f64>,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub z: Option<f64>,
    pub counts: Option<f64>,
    pub dwell_s: Option<f64>,
    pub pass: Option<f64>,
    pub sensor: Option<String>,
    pub efficiency: Option<f64>,
    /// Control lines such as `{"event": "end_pass"}`.
    pub event: Option<String>,
}

/// What a valid line says.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Reading(Reading),
    /// `{"event": "end_pass"}`: the current time step is over.
    EndPass,
}

/// Longest `sensor` id kept with a reading (bytes): an id, not a payload.
pub const MAX_SENSOR_BYTES: usize = 64;

/// Longest dwell accepted: one day. A longer one is a unit error (ms for s) or a corrupt field.
pub const MAX_DWELL_S: f64 = 86_400.0;

/// Highest count rate any detector can register (counts per second). Fast scintillators
/// saturate near 1e6 cps; 1e7 leaves a factor 10 of headroom. More is a corrupt field.
pub const MAX_COUNT_RATE_CPS: f64 = 1e7;

/// Farthest a reading may lie from the local frame's origin (metres): 10,000 km. Beyond it
/// the numbers are not positions in a survey's frame.
pub const MAX_COORDINATE_M: f64 = 1e7;

/// Highest or lowest detector z (metres): 20 km, above any drone or aircraft survey.
pub const MAX_ABS_Z_M: f64 = 2e4;

/// Latest (and earliest) reading time (seconds): 2^32 s, early 2106 as Unix time, where
/// the log's Foxglove times (whole seconds in a `u32`) end. One reading timed past it set
/// the log's clock (which never runs back) to the end of time for every message after it.
pub const MAX_ABS_T_S: f64 = 4_294_967_296.0;

/// A value for a message: as written when it is a reasonable number, in exponent form
/// when it is huge (`1e300` was written out in 301 digits).
pub fn shown(v: f64) -> String {
    if v.abs() < 1e15 {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// A decoded reading is physically plausible: dwell in (0, 1 day], counts a detector can
/// register in that dwell, efficiency in (0, 1], positions in a sane range. Every input
/// format goes through this, so NDJSON, CSV and bGeigie refuse the same values.
pub fn check_plausible(r: &Reading) -> Result<(), String> {
    if !(r.dwell_s > 0.0 && r.dwell_s <= MAX_DWELL_S) {
        return Err(format!(
            "implausible `dwell_s` ({} s: must be in (0, {MAX_DWELL_S}] s)",
            shown(r.dwell_s)
        ));
    }
    let max_counts = (MAX_COUNT_RATE_CPS * r.dwell_s).max(1.0);
    if r.counts as f64 > max_counts {
        return Err(format!(
            "implausible `counts` ({}: more than {MAX_COUNT_RATE_CPS:e} cps over {} s)",
            r.counts, r.dwell_s
        ));
    }
    if let Some(e) = r.efficiency
        && !(e > 0.0 && e <= 1.0)
    {
        return Err(format!("implausible `efficiency` ({e}: must be in (0, 1])"));
    }
    for (name, v) in [("x", r.x), ("y", r.y)] {
        if v.abs() > MAX_COORDINATE_M {
            return Err(format!(
                "implausible `{name}` ({} m: more than {MAX_COORDINATE_M:e} m from the origin)",
                shown(v)
            ));
        }
    }
    if r.z.abs() > MAX_ABS_Z_M {
        return Err(format!(
            "implausible `z` ({} m: beyond +-{MAX_ABS_Z_M} m)",
            shown(r.z)
        ));
    }
    if !r.t.is_finite() {
        return Err("`t` is not a finite number".into());
    }
    if r.t.abs() > MAX_ABS_T_S {
        // A clock in milliseconds is the likely slip: say so, or every line is refused
        // with only the year to go on.
        let in_ms = (1e12..=MAX_ABS_T_S * 1e3).contains(&r.t);
        return Err(format!(
            "implausible `t` ({} s: beyond +-{MAX_ABS_T_S:e} s, past the year 2106 as Unix time){}",
            shown(r.t),
            if in_ms {
                "; it reads as Unix time in milliseconds, and `t` is in seconds: divide by 1000"
            } else {
                ""
            }
        ));
    }
    if let Some(s) = &r.sensor
        && s.len() > MAX_SENSOR_BYTES
    {
        return Err(format!(
            "`sensor` id longer than {MAX_SENSOR_BYTES} bytes ({} bytes)",
            s.len()
        ));
    }
    Ok(())
}

fn finite(name: &str, v: Option<f64>) -> Result<Option<f64>, String> {
    match v {
        Some(v) if !v.is_finite() => Err(format!("`{name}` is not a finite number")),
        other => Ok(other),
    }
}

fn required(name: &str, v: Option<f64>) -> Result<f64, String> {
    finite(name, v)?.ok_or_else(|| format!("missing field `{name}`"))
}

impl RawRecord {
    /// Apply the readings contract. `index` numbers the reading when `t` is absent.
    pub fn validate(self, defaults: ReadingDefaults, index: u64) -> Result<Record, String> {
        if let Some(event) = self.event {
            return match event.as_str() {
                "end_pass" => Ok(Record::EndPass),
                other => Err(format!("unknown event `{other}`")),
            };
        }
        let x = required("x", self.x)?;
        let y = required("y", self.y)?;
        let counts = required("counts", self.counts)?;
        if counts < 0.0 || counts.fract() != 0.0 || counts > u64::MAX as f64 {
            return Err(format!(
                "`counts` must be a non-negative integer (got {counts})"
            ));
        }
        let z = finite("z", self.z)?.unwrap_or(defaults.height_m);
        let dwell_s = finite("dwell_s", self.dwell_s)?.unwrap_or(defaults.dwell_s);
        if dwell_s <= 0.0 {
            return Err(format!("`dwell_s` must be positive (got {dwell_s})"));
        }
        let t = finite("t", self.t)?.unwrap_or(index as f64 * dwell_s);
        let pass = match finite("pass", self.pass)? {
            Some(p) if p < 0.0 || p.fract() != 0.0 || p > f64::from(u32::MAX) => {
                return Err(format!("`pass` must be a non-negative integer (got {p})"));
            }
            Some(p) => Some(p as u32),
            None => None,
        };
        let efficiency = match finite("efficiency", self.efficiency)? {
            Some(e) if e <= 0.0 => return Err(format!("`efficiency` must be positive (got {e})")),
            other => other,
        };
        let reading = Reading {
            t,
            x,
            y,
            z,
            counts: counts as u64,
            dwell_s,
            pass,
            sensor: self.sensor,
            efficiency,
            line: 0,
        };
        check_plausible(&reading)?;
        Ok(Record::Reading(reading))
    }
}

/// Parse one NDJSON line.
pub fn parse_json_line(
    line: &str,
    defaults: ReadingDefaults,
    index: u64,
) -> Result<Record, String> {
    let raw: RawRecord = serde_json::from_str(line).map_err(|e| format!("bad JSON: {e}"))?;
    raw.validate(defaults, index)
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: ReadingDefaults = ReadingDefaults {
        height_m: 1.5,
        dwell_s: 2.0,
    };

    fn reading(line: &str) -> Result<Reading, String> {
        match parse_json_line(line, D, 3)? {
            Record::Reading(r) => Ok(r),
            Record::EndPass => Err("end pass".into()),
        }
    }

    #[test]
    fn the_contract_example_parses() {
        let r = reading(r#"{"t": 12.0, "x": 3.0, "y": 5.0, "z": 1.0, "counts": 187, "dwell_s": 1.0, "pass": 0}"#)
            .unwrap();
        assert_eq!(
            (r.t, r.x, r.y, r.z, r.counts, r.dwell_s, r.pass),
            (12.0, 3.0, 5.0, 1.0, 187, 1.0, Some(0))
        );
    }

    #[test]
    fn omitted_fields_take_the_mission_defaults() {
        let r =
            reading(r#"{"x": 1, "y": 2, "counts": 5, "sensor": "nai", "extra": true}"#).unwrap();
        assert_eq!((r.z, r.dwell_s, r.t, r.pass), (1.5, 2.0, 6.0, None));
        assert_eq!(r.sensor.as_deref(), Some("nai"));
    }

    #[test]
    fn bad_values_are_rejected_with_a_reason() {
        let cases = [
            (r#"{"x": 1, "y": 2, "counts": -3}"#, "non-negative integer"),
            (r#"{"x": 1, "y": 2, "counts": 2.5}"#, "non-negative integer"),
            (r#"{"x": 1, "counts": 2}"#, "missing field `y`"),
            (r#"{"x": 1, "y": 2, "counts": 2, "dwell_s": 0}"#, "dwell_s"),
            (r#"{"x": 1e999, "y": 2, "counts": 2}"#, ""),
            (r#"{"x": NaN, "y": 2, "counts": 2}"#, "bad JSON"),
            (r#"{"x": "a", "y": 2, "counts": 2}"#, "bad JSON"),
            (r#"{"x": 1, "y": 2, "counts": 2, "pass": -1}"#, "pass"),
            (
                r#"{"x": 1, "y": 2, "counts": 2, "dwell_s": 1e-300}"#,
                "implausible `counts`",
            ),
            (
                r#"{"x": 1, "y": 2, "counts": 2, "dwell_s": 1e300}"#,
                "implausible `dwell_s`",
            ),
            (
                r#"{"x": 1, "y": 2, "counts": 1e15}"#,
                "implausible `counts`",
            ),
            (
                r#"{"x": 1, "y": 2, "counts": 2, "efficiency": 1.5}"#,
                "implausible `efficiency`",
            ),
            (r#"{"x": 1e300, "y": 2, "counts": 2}"#, "implausible `x`"),
            (
                r#"{"x": 1, "y": 2, "z": -1e9, "counts": 2}"#,
                "implausible `z`",
            ),
            (
                r#"{"t": 1e308, "x": 1, "y": 2, "counts": 2}"#,
                "implausible `t` (1e308 s",
            ),
            ("not json", "bad JSON"),
        ];
        for (line, why) in cases {
            let err = reading(line).expect_err(line);
            assert!(err.contains(why), "{line}: {err}");
        }
        // A huge value is shown in exponent form, not in its hundreds of digits.
        let err = reading(r#"{"x": 1e300, "y": 2, "counts": 2}"#).expect_err("x");
        assert!(err.starts_with("implausible `x` (1e300 m:"), "{err}");
        // Today's Unix times are times; in milliseconds they are refused, saying so.
        assert!(reading(r#"{"t": 1766000000.5, "x": 1, "y": 2, "counts": 2}"#).is_ok());
        let err = reading(r#"{"t": 1766000000500, "x": 1, "y": 2, "counts": 2}"#).expect_err("ms");
        assert!(err.contains("Unix time in milliseconds"), "{err}");
        assert!(
            !reading(r#"{"t": 1e308, "x": 1, "y": 2, "counts": 2}"#)
                .expect_err("t")
                .contains("milli")
        );
    }

    #[test]
    fn end_pass_events_are_control_records() {
        assert_eq!(
            parse_json_line(r#"{"event": "end_pass"}"#, D, 0),
            Ok(Record::EndPass)
        );
        assert!(parse_json_line(r#"{"event": "reboot"}"#, D, 0).is_err());
    }
}
