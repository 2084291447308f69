//! One Table I trial: a random scene, a simulated survey, one method, a score.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::engine::{EngineConfig, Localizer, Params, SurveyShape};
use crate::estimate::labeling::Method;
use crate::model::{Detector, Geometry, Source};
use crate::readings::{Reading, group_into_passes};
use crate::score::{Score, score};
use crate::sim::{Pattern, Survey, derive_seed, random_scene, simulate};

/// The scene protocol of Table I, extended to any square size.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Protocol {
    /// Side of the square (metres).
    pub side_m: f64,
    pub spacing_m: f64,
    pub height_m: f64,
    pub efficiency: f64,
    pub background_cps: f64,
    pub particles: usize,
    /// Source strengths are uniform in this window (uCi).
    pub strength_uci: [f64; 2],
    pub min_separation_m: f64,
    /// Sources lie at least this far inside the square.
    pub margin_m: f64,
    pub match_radius_m: f64,
}

impl Protocol {
    /// The paper's setup: 20 m square, 100 readings a pass (2 m lawnmower), 1000 particles.
    /// What the paper leaves open is fixed here: detector at 1 m, E = 1e-3, 2 cps background,
    /// strengths 20-100 uCi, sources at least 3 m apart and 1 m inside the square.
    pub fn table1() -> Protocol {
        Protocol {
            side_m: 20.0,
            spacing_m: 2.0,
            height_m: 1.0,
            efficiency: 1e-3,
            background_cps: 2.0,
            particles: 1000,
            strength_uci: [20.0, 100.0],
            min_separation_m: 3.0,
            margin_m: 1.0,
            match_radius_m: 1.0,
        }
    }

    /// The same reading spacing and particle density on a square sized for `sources`
    /// (beyond the paper: 6 and 8 sources get 20 m x sqrt(n/4)).
    pub fn scaled_for(sources: usize) -> Protocol {
        let base = Protocol::table1();
        if sources <= 4 {
            return base;
        }
        let scale = (sources as f64 / 4.0).sqrt();
        let side = (base.side_m * scale / base.spacing_m).round() * base.spacing_m;
        let particles = (base.particles as f64 * (side / base.side_m).powi(2)).round() as usize;
        Protocol {
            side_m: side,
            particles,
            ..base
        }
    }

    pub fn detector(&self) -> Detector {
        Detector {
            efficiency: self.efficiency,
            background_cps: self.background_cps,
        }
    }
}

/// What one trial produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub score: Score,
    pub iterations: usize,
    pub time_steps: usize,
    pub truth: Vec<Source>,
    pub found: Vec<Source>,
    /// Whether the refit's second opinion differed (paper and naive runs; `None`: refit).
    pub second_opinion_differs: Option<bool>,
}

/// The scene and readings of trial `seed` (the same for every method).
pub fn scene(
    protocol: &Protocol,
    sources: usize,
    steps: usize,
    seed: u64,
) -> Option<(Vec<Source>, Vec<Reading>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 1));
    let side = protocol.side_m;
    let truth = random_scene(
        sources,
        [0.0, 0.0],
        [side, side],
        protocol.margin_m,
        protocol.min_separation_m,
        protocol.strength_uci,
        &mut rng,
    )?;
    let survey = Survey {
        pattern: Pattern::Lawnmower,
        area_min: [0.0, 0.0],
        area_max: [side, side],
        spacing_m: protocol.spacing_m,
        passes: steps,
        height_m: protocol.height_m,
        heights_m: Vec::new(),
        dwell_s: 1.0,
        detector: protocol.detector(),
    };
    let readings = simulate(&survey, &truth, &mut rng);
    Some((truth, readings))
}

/// Engine parameters for a trial: the derived defaults with the protocol's particle count.
pub fn trial_params(
    protocol: &Protocol,
    readings: &[Reading],
    steps: usize,
    method: Method,
) -> Params {
    let peak = readings
        .iter()
        .map(|r| r.counts as f64 / r.dwell_s)
        .fold(0.0, f64::max)
        - protocol.background_cps;
    let shape = SurveyShape {
        area_m2: protocol.side_m * protocol.side_m,
        spacing_m: protocol.spacing_m,
        height_m: protocol.height_m,
        peak_excess_cps: Some(peak),
        efficiency: protocol.efficiency,
        background_cps: protocol.background_cps,
        dwell_s: 1.0,
        passes: steps,
    };
    let mut params = Params::derive(shape);
    params.particles = protocol.particles;
    params.method = method;
    params.steps_per_estimate = steps;
    params
}

/// Run one method on one scene.
pub fn run(
    protocol: &Protocol,
    truth: &[Source],
    readings: &[Reading],
    params: Params,
    seed: u64,
) -> Trial {
    let side = protocol.side_m;
    let config = EngineConfig {
        geometry: Geometry::Ground,
        area_min: vec![0.0, 0.0],
        area_max: vec![side, side],
        detector: protocol.detector(),
        params,
        seed: derive_seed(seed, 2),
        prior: None,
    };
    let mut engine = Localizer::new(config);
    let passes = group_into_passes(readings.to_vec());
    let outcome = engine.solve(&passes);
    let found: Vec<Source> = outcome.resolved.iter().map(|c| c.source.clone()).collect();
    Trial {
        score: score(&found, truth, protocol.match_radius_m),
        iterations: outcome.stats.iteration,
        time_steps: outcome.stats.time_steps,
        truth: truth.to_vec(),
        found,
        second_opinion_differs: engine.second_opinion_differs(),
    }
}
