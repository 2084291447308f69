//! `radloc predict MISSION --readings TRAIN --at POSITIONS --out PRED.ndjson`: fit on one
//! readings file, then write the expected counts at every reading of another, from the
//! model the fit chose (resolved sources, the contamination map when there is one, and the
//! background). This is how a result is checked against readings it has not seen.
//!
//! When POSITIONS carry counts, the summary also gives the Poisson deviance of the
//! prediction and of the simplest baseline, the nearest training reading's count rate: a
//! model worth its name beats it.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use crate::engine::Localizer;
use crate::error::bad_input;
use crate::model::physics::sources_rate;
use crate::model::poisson::deviance as poisson_deviance;
use crate::readings::Reading;
use crate::readings::file::load;

use super::replay::{LogTarget, ReplayOptions, prepare};

#[derive(Debug, Clone)]
pub struct PredictOptions {
    pub mission: PathBuf,
    pub readings: Option<PathBuf>,
    pub at: PathBuf,
    pub out: PathBuf,
    pub seed: Option<u64>,
    pub sets: Vec<(String, String)>,
}

/// What `predict` did, for the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    pub positions: usize,
    /// Poisson deviance of the model and of the nearest-training-reading baseline, when
    /// POSITIONS had counts.
    pub deviance: f64,
    pub baseline_deviance: f64,
    pub model: String,
    /// Positions that are readings of the training set itself (the same time, place and
    /// counts): the baseline predicts those from themselves.
    pub in_training: usize,
}

/// The fitted model's expected counts for a reading.
pub struct Model<'a> {
    engine: &'a Localizer,
    map: Option<&'a crate::estimate::contamination::ContaminationMap>,
}

impl Model<'_> {
    pub fn expected_counts(&self, r: &Reading) -> f64 {
        let det = self.engine.detector();
        let e = r.efficiency.unwrap_or(det.efficiency);
        let p = r.position();
        let from_map = self.map.map_or(0.0, |m| m.rate_at(e, p) - m.background_cps);
        let background = self.map.map_or(det.background_cps, |m| m.background_cps);
        r.dwell_s * (background + from_map + sources_rate(e, self.engine.resolved(), p))
    }

    fn name(&self) -> String {
        let sources = self.engine.resolved().len();
        match self.map {
            Some(m) => format!(
                "{sources} point sources + contamination map ({} cells) + background",
                m.cells.len()
            ),
            None => format!("{sources} point sources + background"),
        }
    }
}

/// Fit, then predict.
pub fn predict(opts: &PredictOptions) -> anyhow::Result<Prediction> {
    let replay = ReplayOptions {
        mission: opts.mission.clone(),
        readings: opts.readings.clone(),
        report: None,
        geojson: None,
        seed: opts.seed,
        sets: opts.sets.clone(),
        log: LogTarget::Off,
        log_points: 0,
        with_commands: false,
    };
    let prep = prepare(&replay)?;
    let mut engine = Localizer::new(prep.config.clone());
    engine.solve(&prep.passes);
    let train: Vec<&Reading> = prep.passes.iter().flatten().collect();
    let map = super::map_fit::MapPlan::of(&prep.mission).fit_if_due(&engine);
    let model = Model {
        engine: &engine,
        map: map.as_ref(),
    };
    // The positions in the training frame: the same origin, so metres mean the same place.
    let origin = prep
        .geo
        .as_ref()
        .map(|g| g.origin)
        .or(prep.mission.geo_origin);
    let at = load(&opts.at, prep.mission.reading_defaults(), origin)?;
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&opts.out)
            .map_err(|e| bad_input(format!("{}: cannot write: {e}", opts.out.display())))?,
    );
    let (mut deviance, mut baseline, mut in_training) = (0.0, 0.0, 0);
    let nearest = NearestReading::new(&train);
    for r in &at.readings {
        let expected = model.expected_counts(r);
        let line = serde_json::json!({
            "t": r.t, "x": r.x, "y": r.y, "z": r.z, "dwell_s": r.dwell_s,
            "efficiency": r.efficiency.unwrap_or(prep.mission.detector.efficiency),
            "expected_counts": (expected * 1e4).round() / 1e4,
            "counts": r.counts,
        });
        writeln!(out, "{line}")
            .map_err(|e| bad_input(format!("{}: cannot write: {e}", opts.out.display())))?;
        deviance += poisson_deviance(r.counts as f64, expected);
        let near = nearest.nearest(r);
        baseline += poisson_deviance(r.counts as f64, NearestReading::rate_of(near, r));
        in_training += usize::from(near.is_some_and(|n| same_reading(n, r)));
    }
    out.flush()
        .map_err(|e| bad_input(format!("{}: cannot write: {e}", opts.out.display())))?;
    Ok(Prediction {
        positions: at.readings.len(),
        deviance,
        baseline_deviance: baseline,
        model: model.name(),
        in_training,
    })
}

/// Whether two readings are one: the same time, place and counts.
fn same_reading(a: &Reading, b: &Reading) -> bool {
    (a.t, a.position(), a.counts) == (b.t, b.position(), b.counts)
}

/// The baseline predictor: the count rate of the nearest training reading.
pub struct NearestReading<'a> {
    train: &'a [&'a Reading],
}

impl<'a> NearestReading<'a> {
    pub fn new(train: &'a [&'a Reading]) -> Self {
        NearestReading { train }
    }

    /// The training reading nearest to `r`'s position.
    pub fn nearest(&self, r: &Reading) -> Option<&'a Reading> {
        let p = r.position();
        let d = |q: &Reading| {
            let s = q.position();
            (s[0] - p[0]).powi(2) + (s[1] - p[1]).powi(2) + (s[2] - p[2]).powi(2)
        };
        self.train
            .iter()
            .copied()
            .min_by(|a, b| d(a).total_cmp(&d(b)))
    }

    /// `nearest`'s count rate over `r`'s dwell.
    fn rate_of(nearest: Option<&Reading>, r: &Reading) -> f64 {
        nearest.map_or(0.0, |n| n.counts as f64 / n.dwell_s * r.dwell_s)
    }
}

/// The summary line.
pub fn summary(p: &Prediction, out: &Path) -> String {
    let gain = if p.baseline_deviance > 0.0 {
        format!(
            " ({:+.1} % against the baseline)",
            100.0 * (p.baseline_deviance - p.deviance) / p.baseline_deviance
        )
    } else {
        String::new()
    };
    let trained_on = if 2 * p.in_training >= p.positions && p.in_training > 0 {
        format!(
            "\nwarning: {} of the {} positions are readings the model was fitted on, which the baseline predicts from themselves: this compares nothing; predict readings held out of the fit (--readings TRAIN without them, or scripts/heldout.py)",
            p.in_training, p.positions
        )
    } else {
        String::new()
    };
    format!(
        "predicted {} readings to {} from {}\nPoisson deviance {:.1}; nearest training reading {:.1}{gain}{trained_on}",
        p.positions,
        out.display(),
        p.model,
        p.deviance,
        p.baseline_deviance
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_deviance_is_zero_for_a_perfect_prediction_and_grows_with_the_miss() {
        assert!(poisson_deviance(10.0, 10.0).abs() < 1e-12);
        assert!(poisson_deviance(0.0, 0.0) < 1e-6);
        assert!(poisson_deviance(10.0, 5.0) > poisson_deviance(10.0, 8.0));
        assert!(poisson_deviance(0.0, 3.0) - 6.0 < 1e-12);
    }
}
