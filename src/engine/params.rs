//! Every tunable of the engine, with the reason behind each default.

use serde::{Deserialize, Serialize};

use crate::estimate::clustering::Clustering;
use crate::estimate::detectability::minimum_detectable_uci;
use crate::estimate::labeling::Method;
use crate::model::physics::strength_for_rate;

/// Most particles: 1e6 take 171 MB (measured), so 1e7 about 1.7 GB, and a re-filter of them
/// still answers a signal within seconds.
pub const MAX_PARTICLES: usize = 10_000_000;

/// Most time steps before an estimate, and outer-loop iterations: beyond these a replay
/// re-reads its passes for hours.
pub const MAX_STEPS_PER_ESTIMATE: usize = 1000;
pub const MAX_ITERATIONS: usize = 100;

/// Engine parameters. All can change between readings (the console tunes them live).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub method: Method,
    /// How particles are grouped into candidates.
    #[serde(default)]
    pub clustering: Clustering,
    /// Which source shapes may explain the readings (the refit's model selection chooses).
    #[serde(default = "points_only")]
    pub source_models: Vec<SourceModel>,
    pub particles: usize,
    /// Readings reweight particles within this horizontal distance (metres).
    pub fusion_range_m: f64,
    /// Resampling jitter: position (metres, s.d.) and strength (relative, s.d. of its log).
    pub jitter_m: f64,
    pub jitter_strength_rel: f64,
    /// Resample a fusion-range subset when its effective sample size is below this share.
    pub resample_below_ess: f64,
    /// Relative model error that widens the filter's likelihood (see `estimate.model_error`).
    pub filter_model_error: f64,
    /// Share of particles replaced by uniform draws at the start of each time step after the first.
    pub reinject_fraction: f64,
    /// Strength window of the initial particles (uCi).
    pub strength_min_uci: f64,
    pub strength_max_uci: f64,
    /// Mean-shift bandwidth: position (metres) and strength (uCi).
    pub bandwidth_m: f64,
    pub bandwidth_uci: f64,
    /// A cluster needs this share of the particles to become a candidate.
    pub min_support_fraction: f64,
    /// `source_thresh` of Alg. 1 (uCi).
    pub source_thresh_uci: f64,
    /// `confidence_thresh` of Alg. 1.
    pub confidence_thresh: f64,
    /// Order k of `c_k`, and its weights (empty: uniform).
    pub k: usize,
    pub confidence_weights: Vec<f64>,
    /// Relative model error that widens `p*` in `c_k`.
    pub model_error: f64,
    /// `bg_thresh` of Alg. 1 in counts per time step; `None`: 4 standard deviations of the
    /// counting noise of one pass under the current model.
    pub bg_thresh: Option<f64>,
    /// Outer-loop iterations at most.
    pub max_iterations: usize,
    /// Time steps of the inner loop before each estimate (`s` of the paper).
    pub steps_per_estimate: usize,
    /// Log-likelihood gain a source must bring to stay in the refit model.
    pub min_gain: f64,
    /// Fit the background rate with the sources in the refit (and feed the fitted value
    /// back), instead of taking the mission's as known.
    #[serde(default = "yes")]
    pub fit_background: bool,
    /// Screen out readings that no source configuration can explain before estimating.
    #[serde(default = "yes")]
    pub outlier_screen: bool,
    /// In a paper or naive run, set the refit's selection beside the run's sources once the
    /// outer loop stops, and warn where they differ (`engine::second_opinion`). Off only to
    /// time the paper's algorithm alone (`benches/peer`).
    #[serde(default = "yes")]
    pub second_opinion: bool,
    /// Standard deviation per axis (metres) by which the readings' positions are known to be
    /// off (GPS, odometry): the fit weighs each site for it (`estimate::position_error`).
    /// 0: as exact as the readings show (a refit run weighs a larger error they show all the
    /// same; a paper or naive run weighs only this).
    #[serde(default)]
    pub position_error_m: f64,
}

fn yes() -> bool {
    true
}

fn points_only() -> Vec<SourceModel> {
    vec![SourceModel::Point]
}

/// A source shape the model may use (`estimate.source_models`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceModel {
    Point,
    /// A uniform line segment (a wall, a pipe): two ends and a total strength.
    Line,
    /// The paper's multipole form (eq. 13): a monopole and a dipole moment.
    Dipole,
}

/// What the defaults are derived from: the survey, not fixed numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurveyShape {
    /// Area in square metres.
    pub area_m2: f64,
    /// Typical distance between neighbouring reading positions (metres).
    pub spacing_m: f64,
    /// Detector height above the sources' plane (metres).
    pub height_m: f64,
    /// Highest count rate seen, background removed (cps), if readings are known.
    pub peak_excess_cps: Option<f64>,
    pub efficiency: f64,
    /// Background (cps) and the typical dwell of one reading (s): what detectability is
    /// measured against.
    pub background_cps: f64,
    pub dwell_s: f64,
    /// Passes the readings hold (1 for a one-pass file or a live stream).
    pub passes: usize,
}

/// The share of the particles a cluster needs by default: 1 %, or half the share a fusion
/// range holds of a uniform prior over `area_m2` when that is less. Particles gather only
/// within a fusion range of the readings that weigh them, so a cluster holds at most that
/// share; a fixed 1 % could not be reached once the area passes 100 fusion-range discs (a
/// diagonal 3 km road: 0.8 %; the 30 km Fukushima drive: 0.1 %), and a source 6 m off the
/// road with 50x background went unreported.
pub fn default_min_support_fraction(fusion_range_m: f64, area_m2: f64) -> f64 {
    let disc = std::f64::consts::PI * fusion_range_m * fusion_range_m;
    if area_m2.is_finite() && area_m2 > 0.0 && disc.is_finite() {
        (0.5 * disc / area_m2).clamp(1e-6, 0.01)
    } else {
        0.01
    }
}

impl Params {
    /// Defaults for a survey of this shape.
    pub fn derive(shape: SurveyShape) -> Params {
        let spacing = if shape.spacing_m.is_finite() && shape.spacing_m > 0.0 {
            shape.spacing_m
        } else {
            1.0
        };
        let height = shape.height_m.abs().max(0.1);
        // The strongest source the readings can imply: the peak rate seen from half a grid
        // cell's diagonal away, with a factor 3 of headroom for a source between readings.
        let worst_r2 = height * height + 0.5 * spacing * spacing;
        let strength_max = shape
            .peak_excess_cps
            .filter(|c| c.is_finite() && *c > 0.0)
            .map(|c| 3.0 * strength_for_rate(shape.efficiency, c, worst_r2))
            .unwrap_or(1000.0)
            .max(1.0);
        Params {
            method: Method::Refit,
            clustering: Clustering::MeanShift,
            source_models: points_only(),
            // Five particles per square metre (the paper's Table I: 1000 on 400 m^2 = 2.5),
            // within what an interactive console can refilter quickly.
            particles: ((shape.area_m2 * 5.0) as usize).clamp(1000, 200_000),
            // 1.5 grid spacings: every point of the area is within range of ~7 readings.
            fusion_range_m: 1.5 * spacing,
            // Measured on the Table I protocol (20 seeds, 1-4 sources): jitter of 0.05 spacings
            // (0.1 m) left the paper's method at F1 0.43-0.68; 0.15 spacings and 10 % in
            // strength lets particles that collapsed onto a wrong point of the ambiguity ring
            // of a strong reading walk to the source within a pass.
            jitter_m: 0.15 * spacing,
            jitter_strength_rel: 0.1,
            // Resampling after every reading, as the paper does; weights are shared equally.
            // (Letting the likelihood shrink a subset's mass measured worse: the mass flows
            // to background ghosts. Carrying weights until the ESS halves measured worse
            // too, early on; re-measured 2026-12-24, Table I at 100 scenes a row on seeds
            // 7001 and 8001, it leaves the refit's F1 the same (0.995-1.000) and makes paper
            // mode better (matched error 0.08-0.23 m against 0.13-0.27, F1 higher on 12 of 18
            // rows, lower on 3), and 18 % of the survey's readings skip the resampling: kept
            // at 1 so that paper mode is the paper's filter.)
            resample_below_ess: 1.0,
            // The Poisson likelihood at 1,000+ counts is so sharp that one reading collapses
            // its subset onto one or two particles. Widening it as for a 25 % model error
            // keeps diversity until later readings disambiguate (paper method F1 0.90 -> 0.97
            // on 3 sources, measured).
            filter_model_error: 0.25,
            reinject_fraction: 0.05,
            strength_min_uci: strength_max * 1e-3,
            strength_max_uci: strength_max,
            // Half a grid spacing separates sources that the readings can separate.
            bandwidth_m: 0.5 * spacing,
            bandwidth_uci: 0.2 * strength_max,
            min_support_fraction: default_min_support_fraction(1.5 * spacing, shape.area_m2),
            // What one reading detects over background from the worst place between readings
            // (Currie's L_D, see `estimate::detectability`), not a share of the strongest
            // source: a 2 % share dropped a 20 uCi source beside a 500 uCi one, and both
            // sources under a 0.3 m detector (whose peak counts inflate `strength_max`).
            source_thresh_uci: minimum_detectable_uci(
                crate::model::Detector {
                    efficiency: shape.efficiency,
                    background_cps: shape.background_cps.max(0.0),
                },
                height,
                spacing,
                if shape.dwell_s > 0.0 {
                    shape.dwell_s
                } else {
                    1.0
                },
            )
            .min(strength_max),
            confidence_thresh: 0.3,
            k: 3,
            confidence_weights: Vec::new(),
            model_error: 0.05,
            bg_thresh: None,
            max_iterations: 4,
            // The paper breaks every iteration at 3-4 time steps; a multi-pass file sets it.
            steps_per_estimate: if shape.passes > 1 { shape.passes } else { 3 },
            min_gain: 12.0,
            fit_background: true,
            outlier_screen: true,
            second_opinion: true,
            position_error_m: 0.0,
        }
    }

    /// A value is allowed when it keeps the engine well defined. Returns the reason if not.
    /// `validate`, and the scale parameters within sane bounds for an area whose horizontal
    /// diagonal is `span_m`: a fusion range over twice the diagonal fuses every reading with
    /// every particle, a position bandwidth over the diagonal merges the whole area into one
    /// candidate, and strength scales above the prior's top cannot be told apart.
    pub fn validate_for_span(&self, span_m: f64) -> Result<(), String> {
        self.validate()?;
        let span = if span_m.is_finite() && span_m > 0.0 {
            span_m
        } else {
            return Ok(());
        };
        let bounded = [
            (
                "filter.fusion_range_m",
                self.fusion_range_m,
                2.0 * span,
                "twice the area's diagonal",
            ),
            (
                "estimate.bandwidth_m",
                self.bandwidth_m,
                span,
                "the area's diagonal",
            ),
            (
                "estimate.bandwidth_uci",
                self.bandwidth_uci,
                self.strength_max_uci,
                "`filter.strength_max_uci`",
            ),
            (
                "estimate.source_thresh_uci",
                self.source_thresh_uci,
                self.strength_max_uci,
                "`filter.strength_max_uci`",
            ),
        ];
        for (key, v, max, what) in bounded {
            if v > max {
                return Err(format!(
                    "`{key}` = {} is more than {what} ({})",
                    round_for_message(v),
                    round_for_message(max)
                ));
            }
        }
        if let Some(bg) = self.bg_thresh
            && !(bg.is_finite() && bg >= 0.0)
        {
            return Err(format!(
                "`estimate.bg_thresh` must be a non-negative number (got {bg})"
            ));
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.source_models.is_empty() || !self.source_models.contains(&SourceModel::Point) {
            return Err(
                "`estimate.source_models` must include \"point\" (lines are found from rows of points)"
                    .into(),
            );
        }
        if self.source_models.iter().any(|m| *m != SourceModel::Point)
            && self.method != Method::Refit
        {
            return Err(format!(
                "`estimate.source_models` beyond \"point\" needs method \"refit\" (bulk shapes are chosen by its model selection), not \"{}\"",
                self.method.name()
            ));
        }
        let positive = [
            ("filter.fusion_range_m", self.fusion_range_m),
            ("estimate.bandwidth_m", self.bandwidth_m),
            ("estimate.bandwidth_uci", self.bandwidth_uci),
            ("filter.strength_min_uci", self.strength_min_uci),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("`{key}` must be a positive number (got {v})"));
            }
        }
        let non_negative = [
            ("filter.jitter_m", self.jitter_m),
            ("filter.jitter_strength_rel", self.jitter_strength_rel),
            ("estimate.source_thresh_uci", self.source_thresh_uci),
            ("estimate.model_error", self.model_error),
            ("estimate.min_gain", self.min_gain),
            ("estimate.position_error_m", self.position_error_m),
            ("filter.model_error", self.filter_model_error),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("`{key}` must be a non-negative number (got {v})"));
            }
        }
        let fractions = [
            ("filter.reinject_fraction", self.reinject_fraction),
            ("filter.resample_below_ess", self.resample_below_ess),
            ("estimate.min_support_fraction", self.min_support_fraction),
            ("estimate.confidence_thresh", self.confidence_thresh),
        ];
        for (key, v) in fractions {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("`{key}` must be between 0 and 1 (got {v})"));
            }
        }
        if self.particles == 0 {
            return Err("`filter.particles` must be at least 1".into());
        }
        if self.particles > MAX_PARTICLES {
            return Err(format!(
                "`filter.particles` = {} is more than {MAX_PARTICLES} (about 1.7 GB)",
                self.particles
            ));
        }
        if self.steps_per_estimate > MAX_STEPS_PER_ESTIMATE || self.max_iterations > MAX_ITERATIONS
        {
            return Err(format!(
                "`estimate.steps_per_estimate` (at most {MAX_STEPS_PER_ESTIMATE}) or `estimate.max_iterations` (at most {MAX_ITERATIONS}) is out of range"
            ));
        }
        if !(self.strength_max_uci.is_finite() && self.strength_max_uci > self.strength_min_uci) {
            return Err(format!(
                "`filter.strength_max_uci` ({}) must be above `filter.strength_min_uci` ({})",
                self.strength_max_uci, self.strength_min_uci
            ));
        }
        if self.k == 0 {
            return Err("`estimate.k` must be at least 1".into());
        }
        if self
            .confidence_weights
            .iter()
            .any(|w| !w.is_finite() || *w < 0.0)
            || (!self.confidence_weights.is_empty()
                && self.confidence_weights.iter().sum::<f64>() <= 0.0)
        {
            return Err(
                "`estimate.confidence_weights` must be non-negative with a positive sum".into(),
            );
        }
        if self.max_iterations == 0 || self.steps_per_estimate == 0 {
            return Err(
                "`estimate.max_iterations` and `estimate.steps_per_estimate` must be at least 1"
                    .into(),
            );
        }
        if let Some(b) = self.bg_thresh
            && !b.is_finite()
        {
            return Err(format!(
                "`estimate.bg_thresh` must be a finite number (got {b})"
            ));
        }
        Ok(())
    }

    /// Particles a cluster needs to be a candidate (at least 3).
    pub fn min_support(&self) -> usize {
        ((self.min_support_fraction * self.particles as f64).round() as usize).max(3)
    }
}

impl SurveyShape {
    /// An example shape for tests and benchmarks: a 10 m x 10 m room on a 1 m grid, detector at 1 m, E = 1e-3, 2 cps
    /// background, 1 s dwell, one pass, no readings known yet.
    pub fn unit_room() -> SurveyShape {
        SurveyShape {
            area_m2: 100.0,
            spacing_m: 1.0,
            height_m: 1.0,
            peak_excess_cps: None,
            efficiency: 1e-3,
            background_cps: 2.0,
            dwell_s: 1.0,
            passes: 1,
        }
    }
}

/// Radii that follow the position bandwidth, each named for what it decides. They scale
/// with `bandwidth_m` because the kernel cannot place a source closer than about one
/// bandwidth: two estimates nearer than that are taken for one source.
impl Params {
    /// The refit merges two sources nearer than this into one.
    pub fn merge_radius_m(&self) -> f64 {
        self.bandwidth_m
    }

    /// A source within this of the area's edge may lie outside it (a quarter bandwidth: the
    /// refit places interior sources to a few centimetres, and one pinned at or beyond the
    /// edge comes out within this of it).
    pub fn edge_margin_m(&self) -> f64 {
        0.25 * self.bandwidth_m
    }

    /// A candidate keeps an earlier estimate's number if it moved less than this.
    pub fn same_source_radius_m(&self) -> f64 {
        self.bandwidth_m
    }

    /// A resolved source this far from every earlier one is new: the outer loop made
    /// progress, and the event log says "resolved".
    pub fn new_source_radius_m(&self) -> f64 {
        self.bandwidth_m
    }

    /// The size of a candidate's sphere in the log's scene (Foxglove).
    pub fn marker_size_m(&self) -> f64 {
        self.bandwidth_m
    }
}

/// A value as a message shows it: four significant digits, no float noise.
pub fn round_for_message(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-3) {
        format!("{v:.3e}")
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The horizontal diagonal of an area given by its corners.
pub fn span_of(area_min: &[f64], area_max: &[f64]) -> f64 {
    let d = |i: usize| {
        area_max
            .get(i)
            .zip(area_min.get(i))
            .map_or(0.0, |(a, b)| a - b)
    };
    d(0).hypot(d(1))
}

/// The particle filter's parameters. A change to one reaches the readings already taken
/// only through a re-filter; every other parameter is used afresh by the next estimate.
pub const FILTER_KEYS: &[&str] = &[
    "particles",
    "fusion_range_m",
    "jitter_m",
    "jitter_strength_rel",
    "resample_below_ess",
    "filter_model_error",
    "reinject_fraction",
    "strength_min_uci",
    "strength_max_uci",
];

/// The keys (as in the mission's `[filter]`/`[estimate]` tables and the log) whose values
/// differ between `old` and `new`.
pub fn changed_keys(old: &Params, new: &Params) -> Vec<String> {
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) =
        (serde_json::to_value(old), serde_json::to_value(new))
    else {
        return Vec::new();
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, _)| k.clone())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_parameters_beyond_the_area_are_refused_with_their_key() {
        let p = Params::derive(SurveyShape::unit_room());
        assert!(p.validate_for_span(14.1).is_ok());
        let mut wide = p.clone();
        wide.bandwidth_m = 1e9;
        let why = wide.validate_for_span(14.1).unwrap_err();
        assert!(
            why.contains("estimate.bandwidth_m") && why.contains("1.000e9"),
            "{why}"
        );
        let mut far = p.clone();
        far.fusion_range_m = 30.0;
        assert!(
            far.validate_for_span(14.1)
                .unwrap_err()
                .contains("fusion_range_m")
        );
        let mut nan = p;
        nan.bg_thresh = Some(f64::NAN);
        assert!(
            nan.validate_for_span(14.1)
                .unwrap_err()
                .contains("bg_thresh")
        );
    }

    #[test]
    fn messages_show_values_without_float_noise() {
        assert_eq!(round_for_message(1.6500000000000001), "1.65");
        assert_eq!(round_for_message(3.0), "3");
        assert_eq!(round_for_message(1e9), "1.000e9");
    }

    #[test]
    fn changed_keys_names_what_differs_and_filter_keys_are_params() {
        let old = Params::derive(SurveyShape::unit_room());
        let mut new = old.clone();
        new.fusion_range_m *= 2.0;
        new.confidence_thresh = 0.9;
        let mut keys = changed_keys(&old, &new);
        keys.sort();
        assert_eq!(keys, ["confidence_thresh", "fusion_range_m"]);
        let all = serde_json::to_value(&old).unwrap();
        for k in FILTER_KEYS {
            assert!(all.get(k).is_some(), "{k} is a parameter");
        }
    }

    fn table1() -> SurveyShape {
        SurveyShape {
            area_m2: 400.0,
            spacing_m: 2.0,
            height_m: 1.0,
            peak_excess_cps: Some(1800.0),
            efficiency: 1e-3,
            background_cps: 2.0,
            dwell_s: 1.0,
            passes: 1,
        }
    }

    #[test]
    fn defaults_scale_with_the_survey() {
        let p = Params::derive(table1());
        assert_eq!(p.fusion_range_m, 3.0);
        assert_eq!(p.bandwidth_m, 1.0);
        assert_eq!(p.particles, 2000);
        // 3 * 1800 * (1 + 2) / 37 = 437.8 uCi.
        assert!(
            (p.strength_max_uci - 437.8).abs() < 0.1,
            "{}",
            p.strength_max_uci
        );
        assert!(p.validate().is_ok());
        let fine = Params::derive(SurveyShape {
            spacing_m: 0.5,
            ..table1()
        });
        assert_eq!(fine.fusion_range_m, 0.75);
    }

    #[test]
    fn invalid_values_are_named() {
        let mut p = Params::derive(table1());
        p.fusion_range_m = -1.0;
        assert!(p.validate().unwrap_err().contains("fusion_range_m"));
        let mut p = Params::derive(table1());
        p.particles = 0;
        assert!(p.validate().unwrap_err().contains("particles"));
        let mut p = Params::derive(table1());
        p.confidence_thresh = 1.5;
        assert!(p.validate().unwrap_err().contains("confidence_thresh"));
    }
}
