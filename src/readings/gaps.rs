//! Breaks in a survey's track: stretches with no readings (the detector off, the GPS
//! without a fix, a log that was not recording) and positions that jump farther than any
//! survey vehicle moves (a GPS glitch). Nothing is known of sources along either, and a
//! map carries its neighbours' intensity across them: the operator should know where.
//! Also readings whose time runs backwards (logs joined out of order, a clock reset):
//! they are taken in the order they came, which the operator should know is not time order.

use super::Reading;

/// A pause longer than this many dwells, and at least `MIN_GAP_S`, over which the detector
/// moved more than `MIN_JUMP_M`, is a gap (a vehicle parked with the detector off is not).
const GAP_DWELLS: f64 = 10.0;
const MIN_GAP_S: f64 = 60.0;
/// Faster than sound: no car, drone or survey aircraft; a GPS that jumps.
const JUMP_SPEED_M_S: f64 = 340.0;
/// A jump shorter than this is fix noise, whatever the speed it implies; a gap that moved
/// less left nothing unsurveyed.
const MIN_JUMP_M: f64 = 100.0;

/// The gaps and jumps between consecutive readings, in the order they were taken.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackGaps {
    last: Option<(f64, f64, f64)>,
    pub gaps: u64,
    /// The longest gap (seconds) and the input line of the reading after it.
    pub longest_gap: Option<(f64, u64)>,
    pub jumps: u64,
    /// The longest jump (metres) and the input line of the reading after it.
    pub longest_jump: Option<(f64, u64)>,
    /// Readings timed before the reading they follow, and the first: its line, its time
    /// and the time before it.
    pub backwards: u64,
    pub first_backwards: Option<(u64, f64, f64)>,
}

impl TrackGaps {
    pub fn observe(&mut self, r: &Reading) {
        if let Some((t, x, y)) = self.last {
            if r.t < t {
                self.backwards += 1;
                self.first_backwards.get_or_insert((r.line, r.t, t));
            }
            let dt = (r.t - t).abs();
            let d = (r.x - x).hypot(r.y - y);
            if dt > MIN_GAP_S.max(GAP_DWELLS * r.dwell_s) && d > MIN_JUMP_M {
                self.gaps += 1;
                if self.longest_gap.is_none_or(|(s, _)| dt > s) {
                    self.longest_gap = Some((dt, r.line));
                }
            }
            if d > MIN_JUMP_M && d > JUMP_SPEED_M_S * dt.max(r.dwell_s) {
                self.jumps += 1;
                if self.longest_jump.is_none_or(|(m, _)| d > m) {
                    self.longest_jump = Some((d, r.line));
                }
            }
        }
        self.last = Some((r.t, r.x, r.y));
    }

    /// Readings out of time order, said as a warning: the engine takes readings in the order
    /// they came (that is the survey's order), the log records each at the latest time seen
    /// so far, and the track is drawn in that order.
    pub fn order_warning(&self) -> Option<String> {
        let (line, t, before) = self.first_backwards?;
        let n = self.backwards;
        Some(format!(
            "{n} reading{} timed before the reading before {} (first at line {line}: t = {t} after {before}): readings are taken in the order they came, not by time, and the log holds each at the latest time so far; if logs were joined out of order, sort their lines by t",
            if n == 1 { " is" } else { "s are" },
            if n == 1 { "it" } else { "them" },
        ))
    }

    /// What to tell the operator, if there is anything.
    pub fn warning(&self) -> Option<String> {
        let mut said = Vec::new();
        if let Some((s, line)) = self.longest_gap {
            said.push(format!(
                "{} gap{} without readings (longest {s:.0} s, before line {line})",
                self.gaps,
                if self.gaps == 1 { "" } else { "s" }
            ));
        }
        if let Some((m, line)) = self.longest_jump {
            said.push(format!(
                "{} position jump{} faster than {JUMP_SPEED_M_S:.0} m/s (largest {m:.0} m, at line {line})",
                self.jumps,
                if self.jumps == 1 { "" } else { "s" }
            ));
        }
        (!said.is_empty()).then(|| {
            format!(
                "the track has {}: the detector was off or the GPS had no good fix there, so nothing is known of sources along them (a map only interpolates across): resurvey those stretches",
                said.join(" and ")
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64, x: f64, line: u64) -> Reading {
        Reading {
            line,
            ..Reading::new(t, [x, 0.0, 1.0], 10, 5.0)
        }
    }

    #[test]
    fn a_steady_drive_has_no_gaps_and_a_pause_and_a_glitch_are_named_by_line() {
        let mut track = TrackGaps::default();
        // 5 s readings 60 m apart (43 km/h).
        for i in 0..20 {
            track.observe(&at(5.0 * i as f64, 60.0 * i as f64, i + 1));
        }
        assert_eq!(track.warning(), None);
        // Ten minutes without a reading, then one 5 km off five seconds later.
        track.observe(&at(95.0 + 600.0, 1400.0, 21));
        track.observe(&at(700.0 + 5.0, 6200.0, 22));
        assert_eq!((track.gaps, track.jumps), (1, 1));
        let w = track.warning().unwrap();
        assert!(
            w.contains("1 gap without readings (longest 600 s, before line 21)"),
            "{w}"
        );
        assert!(
            w.contains("1 position jump faster than 340 m/s (largest 4800 m, at line 22)"),
            "{w}"
        );
        assert!(w.contains("resurvey"), "{w}");
    }

    #[test]
    fn readings_out_of_time_order_are_counted_and_the_first_is_named_by_line() {
        let mut track = TrackGaps::default();
        for (i, t) in [0.0, 5.0, 5.0, 10.0].into_iter().enumerate() {
            track.observe(&at(t, 0.0, i as u64 + 1));
        }
        // Equal times are not out of order.
        assert_eq!(track.order_warning(), None);
        // A second log joined after the first, which starts earlier.
        track.observe(&at(2.0, 0.0, 5));
        track.observe(&at(7.0, 0.0, 6));
        track.observe(&at(1.0, 0.0, 7));
        assert_eq!(track.backwards, 2);
        let w = track.order_warning().unwrap();
        assert!(
            w.starts_with("2 readings are timed before the reading before them (first at line 5: t = 2 after 10)"),
            "{w}"
        );
        assert!(w.contains("sort their lines by t"), "{w}");
        // Going back in time is not a gap: the gaps' warning says nothing of it.
        assert_eq!(track.warning(), None);
    }

    #[test]
    fn a_pause_under_a_minute_or_a_stop_in_place_is_not_a_gap() {
        let mut track = TrackGaps::default();
        track.observe(&at(0.0, 0.0, 1));
        track.observe(&at(55.0, 150.0, 2));
        // Parked overnight with the detector off: it starts again where it stopped.
        track.observe(&at(55.0 + 80_000.0, 160.0, 3));
        assert_eq!(track.warning(), None);
    }
}
