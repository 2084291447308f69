//! Readings: the `Reading` type, its validation, and the file formats (NDJSON, CSV).
pub mod bgeigie;
pub mod decode;
pub mod file;
pub mod gaps;
pub mod record;

use serde::{Deserialize, Serialize};

/// One validated detector reading, in the survey's local frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reading {
    /// Seconds.
    pub t: f64,
    pub x: f64,
    pub y: f64,
    /// Detector height (2-D) or z (3-D), metres.
    pub z: f64,
    /// Counts over `dwell_s`.
    pub counts: u64,
    pub dwell_s: f64,
    /// Survey pass (time step); `None` when the source gave none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pass: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor: Option<String>,
    /// Overrides the mission's efficiency for this reading.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub efficiency: Option<f64>,
    /// Line of the input it came from (0: not from a file), for naming it in warnings.
    #[serde(skip)]
    pub line: u64,
}

impl Reading {
    /// A reading with no pass, sensor, efficiency override or input line.
    pub fn new(t: f64, [x, y, z]: [f64; 3], counts: u64, dwell_s: f64) -> Reading {
        Reading {
            t,
            x,
            y,
            z,
            counts,
            dwell_s,
            pass: None,
            sensor: None,
            efficiency: None,
            line: 0,
        }
    }

    pub fn position(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

/// Split readings into time steps: by their `pass` field, in order of first appearance of
/// each pass; readings with no pass belong to the pass of the reading before them (pass 0 at
/// the start). A file without any `pass` is one pass.
pub fn group_into_passes(readings: Vec<Reading>) -> Vec<Vec<Reading>> {
    let mut passes: Vec<(u32, Vec<Reading>)> = Vec::new();
    let mut current = 0u32;
    for r in readings {
        if let Some(p) = r.pass {
            current = p;
        }
        match passes.iter_mut().find(|(id, _)| *id == current) {
            Some((_, list)) => list.push(r),
            None => passes.push((current, vec![r])),
        }
    }
    passes.into_iter().map(|(_, list)| list).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(pass: Option<u32>, x: f64) -> Reading {
        Reading {
            t: 0.0,
            x,
            y: 0.0,
            z: 1.0,
            counts: 1,
            dwell_s: 1.0,
            pass,
            sensor: None,
            efficiency: None,
            line: 0,
        }
    }

    #[test]
    fn a_file_without_passes_is_one_pass() {
        let passes = group_into_passes(vec![reading(None, 0.0), reading(None, 1.0)]);
        assert_eq!(passes.len(), 1);
        assert_eq!(passes[0].len(), 2);
    }

    #[test]
    fn readings_are_grouped_by_pass_in_order_of_appearance() {
        let rs = vec![
            reading(Some(2), 0.0),
            reading(Some(0), 1.0),
            reading(Some(2), 2.0),
        ];
        let passes = group_into_passes(rs);
        assert_eq!(passes.len(), 2);
        assert_eq!(
            passes[0].iter().map(|r| r.x).collect::<Vec<_>>(),
            vec![0.0, 2.0]
        );
        assert_eq!(passes[1][0].x, 1.0);
    }
}
