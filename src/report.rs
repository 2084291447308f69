//! The report JSON of DESIGN.md, and the human summary printed after a run.

use std::fmt::Write as _;

use serde::Serialize;

use crate::engine::{Outcome, Params};
use crate::estimate::labeling::Candidate;
use crate::model::Source;
use crate::score::Score;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SourceEntry {
    /// The source's number, the same on the console, in the summary and in the log.
    pub id: usize,
    pub position: Vec<f64>,
    pub strength_uci: f64,
    pub confidence: f64,
    /// "point" or "line"; a line's `position` is its midpoint and `strength_uci` its total.
    pub kind: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ends: Option<[Vec<f64>; 2]>,
    /// A dipole's moment (uCi m), eq. 13.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dipole_moment: Option<Vec<f64>>,
    /// WGS84 degrees of `position`, when the readings were geographic.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lat: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lon: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateEntry {
    /// As `SourceEntry::id`: stable from one estimate to the next.
    pub id: usize,
    pub position: Vec<f64>,
    pub strength_uci: f64,
    pub confidence: f64,
    pub support: usize,
    pub status: String,
    /// At or beyond the area's edge: never reported among `sources`.
    pub at_boundary: bool,
    pub kind: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ends: Option<[Vec<f64>; 2]>,
    /// A dipole's moment (uCi m), eq. 13.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dipole_moment: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lat: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lon: Option<f64>,
}

/// One cell of the contamination map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapCellEntry {
    pub x: f64,
    pub y: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lat: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lon: Option<f64>,
    pub intensity_uci_m2: f64,
    /// One standard deviation, from the cell's own Fisher information (a lower bound).
    pub sd_uci_m2: f64,
    pub hotspot: bool,
}

/// The contamination map (`estimate::contamination`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapEntry {
    /// "method" (asked for with `estimate.method = "map"`) or "unexplained counts".
    pub why: String,
    pub cell_m: f64,
    pub kernel_radius_m: f64,
    /// Background fitted with the map: natural background plus the far field.
    pub background_cps: f64,
    pub peak_uci_m2: f64,
    pub hotspots: usize,
    pub cells: Vec<MapCellEntry>,
}

/// Where the local frame is on the Earth: `{"origin": [lat, lon]}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GeoEntry {
    pub origin: [f64; 2],
}

/// The named detector and the background as a dose rate (`[detector] preset`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectorEntry {
    pub preset: String,
    pub cps_per_usv_h: f64,
    pub background_usv_h: f64,
}

/// `{"lines": n, "readings": n, "rejected": n}`, and for streams the rejections by reason
/// and the datagrams dropped because the engine could not keep up.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct InputCounts {
    pub lines: u64,
    pub readings: u64,
    pub rejected: u64,
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub rejected_by_reason: std::collections::BTreeMap<String, u64>,
    #[serde(skip_serializing_if = "is_zero")]
    pub dropped: u64,
    /// UDP datagrams the kernel dropped before radloc read them (a full socket buffer);
    /// absent where they cannot be counted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kernel_dropped: Option<u64>,
    /// TCP connections served, refused (over the bound or without the token) and closed
    /// for silence (`--connection-timeout`).
    #[serde(skip_serializing_if = "is_zero")]
    pub connections: u64,
    #[serde(skip_serializing_if = "is_zero")]
    pub connections_refused: u64,
    #[serde(skip_serializing_if = "is_zero")]
    pub connections_timed_out: u64,
    /// Readings taken but treated as outliers by the estimate (see `warnings` for lines).
    pub outliers: u64,
    /// Live input: the longest the ingest waited on estimates at once (milliseconds):
    /// estimates run beside it, so this is a provisional estimate's snapshot, or a
    /// time-step boundary's adoption of its estimate and the next snapshot (input that
    /// comes while that estimate still runs is held, not waited for).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub longest_estimate_pause_ms: Option<f64>,
    /// Live input: the longest the ingest waited to start an outer-loop iteration's
    /// re-filter of everything read (the engine's copy, milliseconds); absent when no
    /// iteration re-filtered during the input.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub longest_refilter_pause_ms: Option<f64>,
    /// Live input: the longest such re-filter ran beside the ingest (milliseconds).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub longest_refilter_ms: Option<f64>,
    /// Live input: the longest a time step's end waited for the estimate it adopts, the
    /// input held meanwhile (milliseconds); absent when every estimate was done in time.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub longest_estimate_overrun_ms: Option<f64>,
    /// Live input: the most inputs held at once, for a re-filter or for a time step's
    /// estimate still running; the sources shown lagged the input by them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub most_held: Option<u64>,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub mission: String,
    pub method: String,
    pub seed: u64,
    pub sources: Vec<SourceEntry>,
    pub candidates: Vec<CandidateEntry>,
    pub iterations: usize,
    pub time_steps: usize,
    pub readings: usize,
    pub passes: usize,
    pub runtime_s: f64,
    pub checksum: f64,
    pub bg_thresh: f64,
    /// Background rate the result was made with (cps): fitted by the refit, else the mission's.
    pub background_cps: f64,
    /// Standard error of the fitted background (absent when it was not fitted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub background_sd_cps: Option<f64>,
    /// The position error (standard deviation per axis, metres) the readings' scatter
    /// showed, which the fit weighed for (absent when none stood out).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_error_m: Option<f64>,
    /// Every condition under which the result should not be trusted as it stands, each with
    /// what to do. Empty when there is none.
    pub warnings: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geo: Option<GeoEntry>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map: Option<MapEntry>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detector: Option<DetectorEntry>,
    pub input: InputCounts,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub score: Option<Score>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<Vec<Source>>,
    pub params: Params,
}

fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

fn entry(c: &Candidate) -> CandidateEntry {
    CandidateEntry {
        id: c.id,
        position: c.source.position.iter().map(|&v| round(v, 4)).collect(),
        strength_uci: round(c.source.strength_uci, 4),
        confidence: round(c.confidence, 4),
        support: c.support,
        status: c.status.name().to_string(),
        at_boundary: c.at_boundary,
        kind: c.source.kind().to_string(),
        ends: c.source.ends().map(|(a, b)| {
            [
                a.iter().map(|&v| round(v, 4)).collect(),
                b.iter().map(|&v| round(v, 4)).collect(),
            ]
        }),
        dipole_moment: c
            .source
            .dipole
            .as_ref()
            .map(|m| m.iter().map(|&v| round(v, 4)).collect()),
        lat: None,
        lon: None,
    }
}

/// What a run produced, as written to `--report`.
pub struct RunFacts<'a> {
    pub mission: &'a str,
    pub seed: u64,
    pub params: &'a Params,
    pub outcome: &'a Outcome,
    pub passes: usize,
    pub runtime_s: f64,
    pub input: InputCounts,
    pub score: Option<Score>,
    pub truth: Option<Vec<Source>>,
    /// The engine's warnings (`Localizer::warnings`).
    pub warnings: Vec<String>,
}

/// The input's own warnings: lines rejected.
fn input_warnings(input: &InputCounts) -> Vec<String> {
    let mut out = Vec::new();
    if input.rejected > 0 {
        let reasons: Vec<String> = input
            .rejected_by_reason
            .iter()
            .map(|(why, n)| format!("{n} {why}"))
            .collect();
        out.push(format!(
            "{} input line{} rejected and skipped ({}): the messages on stderr and /rad/rejected name each line",
            input.rejected,
            if input.rejected == 1 { "" } else { "s" },
            reasons.join(", ")
        ));
    }
    if input.dropped > 0 {
        out.push(format!(
            "{} datagrams dropped because the engine could not keep up: slow the feed or use TCP",
            input.dropped
        ));
    }
    out
}

impl Report {
    pub fn new(f: RunFacts<'_>) -> Report {
        let o = f.outcome;
        let mut input = f.input.clone();
        input.outliers = o.stats.outliers as u64;
        let mut warnings = input_warnings(&input);
        warnings.extend(f.warnings);
        Report {
            mission: f.mission.to_string(),
            method: f.params.method.name().to_string(),
            seed: f.seed,
            sources: o
                .resolved
                .iter()
                .map(|c| {
                    let e = entry(c);
                    SourceEntry {
                        id: e.id,
                        position: e.position,
                        strength_uci: e.strength_uci,
                        confidence: e.confidence,
                        kind: e.kind,
                        ends: e.ends,
                        dipole_moment: e.dipole_moment,
                        lat: None,
                        lon: None,
                    }
                })
                .collect(),
            candidates: o.candidates.iter().map(entry).collect(),
            iterations: o.stats.iteration,
            time_steps: o.stats.time_steps,
            readings: o.stats.readings,
            passes: f.passes,
            runtime_s: round(f.runtime_s, 6),
            checksum: round(o.stats.checksum, 3),
            bg_thresh: round(o.stats.bg_thresh, 3),
            background_cps: round(o.stats.background_cps, 4),
            background_sd_cps: o.stats.background_sd_cps.map(|v| round(v, 4)),
            position_error_m: o.stats.position_error_m.map(|v| round(v, 4)),
            warnings,
            geo: None,
            map: None,
            detector: None,
            input,
            score: f.score,
            truth: f.truth,
            params: f.params.clone(),
        }
    }

    /// Add the contamination map, with the warnings it calls for.
    pub fn set_map(&mut self, map: &crate::estimate::contamination::ContaminationMap, asked: bool) {
        let hotspots = map.hotspots().count();
        if !asked {
            self.warnings.push(format!(
                "the point sources leave counts unexplained: a contamination map ({} cells of {:.1} m, peak {:.3e} uCi/m^2) was fitted to the remainder (report `map`); for wide-area deposition read the map, not the sources, or set estimate.method = \"map\"",
                map.cells.len(),
                map.cell_m,
                map.peak()
            ));
        }
        if hotspots > 0 {
            self.warnings.push(format!(
                "{hotspots} map cell{} stand{} out of {} neighbourhood as a point source would (`hotspot` in the map): survey there closely",
                if hotspots == 1 { "" } else { "s" },
                if hotspots == 1 { "s" } else { "" },
                if hotspots == 1 { "its" } else { "their" },
            ));
        }
        self.map = Some(MapEntry {
            why: if asked {
                "method"
            } else {
                "unexplained counts"
            }
            .into(),
            cell_m: round(map.cell_m, 3),
            kernel_radius_m: round(map.kernel_radius_m, 3),
            background_cps: round(map.background_cps, 4),
            peak_uci_m2: map.peak(),
            hotspots,
            cells: map
                .cells
                .iter()
                .map(|c| MapCellEntry {
                    x: round(c.x, 3),
                    y: round(c.y, 3),
                    lat: None,
                    lon: None,
                    intensity_uci_m2: c.intensity,
                    sd_uci_m2: c.sd,
                    hotspot: c.hotspot,
                })
                .collect(),
        });
    }

    /// Place the result on the Earth (`geo`, each entry's `lat` and `lon`) when the readings
    /// were geographic, and give the background as a dose rate when the detector is named.
    pub fn locate(
        &mut self,
        frame: Option<&crate::readings::bgeigie::GeoFrame>,
        preset: Option<&crate::model::presets::Preset>,
    ) {
        if let Some(f) = frame {
            self.geo = Some(GeoEntry { origin: f.origin });
            let at = |p: &[f64]| {
                let [lat, lon] = f.to_geo(p[0], p.get(1).copied().unwrap_or(0.0));
                (Some(round(lat, 7)), Some(round(lon, 7)))
            };
            for s in &mut self.sources {
                (s.lat, s.lon) = at(&s.position);
            }
            for c in &mut self.candidates {
                (c.lat, c.lon) = at(&c.position);
            }
            for c in self.map.iter_mut().flat_map(|m| m.cells.iter_mut()) {
                (c.lat, c.lon) = at(&[c.x, c.y]);
            }
        }
        self.detector = preset.map(|p| DetectorEntry {
            preset: p.name.to_string(),
            cps_per_usv_h: round(p.cps_per_usv_h, 3),
            background_usv_h: round(self.background_cps / p.cps_per_usv_h, 4),
        });
    }

    /// The table printed after a headless run.
    /// Say that the run was stopped before its end (`why`), after how many readings, and
    /// what to do: the result covers only what was read.
    pub fn note_cut_short(&mut self, why: &str) {
        self.warnings.push(format!(
            "run cut short ({why}) after {} readings: the result covers only those; run it \
             again to the end for the whole survey",
            self.readings
        ));
    }

    pub fn summary(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "radloc: {} (method {}, seed {})",
            self.mission, self.method, self.seed
        );
        let _ = writeln!(
            s,
            "input: {} readings from {} lines ({} rejected), {} pass{}",
            self.input.readings,
            self.input.lines,
            self.input.rejected,
            self.passes,
            if self.passes == 1 { "" } else { "es" }
        );
        let dose = self
            .detector
            .as_ref()
            .map(|d| format!(" ({:.3} uSv/h, {})", d.background_usv_h, d.preset))
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "background {:.3} cps{dose}; {} {}",
            self.background_cps,
            self.input.outliers,
            if self.input.outliers == 1 {
                "reading treated as an outlier"
            } else {
                "readings treated as outliers"
            }
        );
        if let Some(m) = &self.map {
            let _ = writeln!(
                s,
                "contamination map: {} cells of {:.1} m, background {:.3} cps, peak {:.3e} uCi/m^2, {} hotspot{}",
                m.cells.len(),
                m.cell_m,
                m.background_cps,
                m.peak_uci_m2,
                m.hotspots,
                if m.hotspots == 1 { "" } else { "s" }
            );
        }
        // 3-D results get a z column; 2-D ones keep the contract's table.
        let volume = self.candidates.iter().any(|c| c.position.len() > 2);
        let z_head = if volume {
            format!(" {:>8}", "z (m)")
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "{:>3} {:>8} {:>8}{z_head} {:>14} {:>6} {:>8}  status",
            "#", "x (m)", "y (m)", "strength (uCi)", "c_k", "support"
        );
        for c in self.candidates.iter().filter(|c| c.status != "rejected") {
            let at = |d: usize| c.position.get(d).copied().unwrap_or(f64::NAN);
            let z = if volume {
                format!(" {:>8.2}", at(2))
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "{:>3} {:>8.2} {:>8.2}{z} {:>14.1} {:>6.2} {:>8}  {}",
                c.id,
                at(0),
                at(1),
                c.strength_uci,
                c.confidence,
                c.support,
                {
                    let mut status = c.status.clone();
                    if let Some([a, b]) = &c.ends {
                        let end = |p: &Vec<f64>| {
                            p.iter()
                                .map(|v| format!("{v:.2}"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        };
                        status.push_str(&format!(" line ({}) to ({})", end(a), end(b)));
                    }
                    if c.at_boundary {
                        status.push_str(" (at the area's edge)");
                    }
                    status
                }
            );
        }
        let rejected = self
            .candidates
            .iter()
            .filter(|c| c.status == "rejected")
            .count();
        let _ = writeln!(
            s,
            "resolved {} source{} ({} candidate{} rejected); iterations {}, time steps {}, checksum {:.1} (bg_thresh {:.1}), runtime {:.3} s",
            self.sources.len(),
            if self.sources.len() == 1 { "" } else { "s" },
            rejected,
            if rejected == 1 { "" } else { "s" },
            self.iterations,
            self.time_steps,
            self.checksum,
            self.bg_thresh,
            self.runtime_s
        );
        for w in &self.warnings {
            let _ = writeln!(s, "warning: {w}");
        }
        if let Some(sc) = &self.score {
            let _ = write!(
                s,
                "score vs truth: precision {:.2}, recall {:.2}, F1 {:.2} ({} of {} matched)",
                sc.precision, sc.recall, sc.f1, sc.matched, sc.truth
            );
            if let (Some(r), Some(e)) = (sc.position_rmse_m, sc.strength_rel_error) {
                let _ = write!(
                    s,
                    ", position RMSE {r:.3} m, strength error {:.1} %",
                    e * 100.0
                );
            }
            s.push('\n');
        }
        s
    }
}
