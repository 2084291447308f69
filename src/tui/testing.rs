//! A fixed-seed engine state for render tests and the frame-time benchmark.

use std::time::Duration;

use crate::app::session::ReplaySetup;
use crate::app::view::{EngineView, Event, Feed, ViewContext};
use crate::engine::{EngineConfig, Localizer, Params, SurveyShape};
use crate::model::{Detector, Geometry, Source};
use crate::readings::{Reading, group_into_passes};
use crate::sim::{Pattern, Survey, simulate};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The Fig. 5 scene: 10 m room, three sources, 1 m lawnmower, 3 passes.
pub fn fig5_truth() -> Vec<Source> {
    vec![
        Source::ground(2.5, 3.0, 50.0),
        Source::ground(7.2, 7.5, 30.0),
        Source::ground(6.8, 2.2, 80.0),
    ]
}

/// The Fig. 5 engine (not run yet) with `particles` particles, and its readings.
pub fn fig5(particles: usize) -> (Localizer, Vec<Reading>) {
    fig5_seeded(particles, 7)
}

/// The same with the engine seeded by `seed` (the readings stay those of seed 7).
pub fn fig5_seeded(particles: usize, seed: u64) -> (Localizer, Vec<Reading>) {
    let detector = Detector {
        efficiency: 1e-3,
        background_cps: 2.0,
    };
    let survey = Survey {
        pattern: Pattern::Lawnmower,
        area_min: [0.0, 0.0],
        area_max: [10.0, 10.0],
        spacing_m: 1.0,
        passes: 3,
        height_m: 1.0,
        heights_m: Vec::new(),
        dwell_s: 1.0,
        detector,
    };
    let readings = simulate(&survey, &fig5_truth(), &mut ChaCha8Rng::seed_from_u64(7));
    let mut params = Params::derive(SurveyShape {
        peak_excess_cps: Some(3000.0),
        passes: 3,
        ..SurveyShape::unit_room()
    });
    params.particles = particles;
    let config = EngineConfig {
        geometry: Geometry::Ground,
        area_min: vec![0.0, 0.0],
        area_max: vec![10.0, 10.0],
        detector,
        params,
        seed,
        prior: None,
    };
    (Localizer::new(config), readings)
}

/// A replay session setup over the Fig. 5 scene.
pub fn replay_setup(speed: f64) -> ReplaySetup {
    let (engine, readings) = fig5(2000);
    ReplaySetup {
        engine,
        passes: group_into_passes(readings),
        mission: "fig5-three-sources".into(),
        truth: Some(fig5_truth()),
        map_plan: crate::app::map_fit::MapPlan::automatic(0.0),
        cps_per_usv_h: None,
        speed,
        rejected: 0,
        events: Vec::new(),
        publish_every: Duration::from_millis(10),
        recorder: None,
        schedule: Default::default(),
        ending: crate::app::session::Ending::Console,
    }
}

/// The view of an engine whose replay of `readings` has finished.
pub fn finished_view(
    engine: &Localizer,
    mission: &str,
    truth: Option<&[Source]>,
    readings: Vec<Reading>,
    events: Vec<Event>,
) -> EngineView {
    let path = readings.into_iter().collect();
    let events = events.into_iter().collect();
    let ctx = ViewContext {
        truth,
        finished: true,
        ..ViewContext::plain(mission, &path, &events, Feed::Replay { speed: 20.0 })
    };
    EngineView::capture(engine, &ctx)
}

/// An engine that ran the Fig. 5 survey to the end (2,000 particles).
pub fn solved_fig5() -> Localizer {
    solved_fig5_with(2000).0
}

/// The same with `particles` particles, and the survey's readings.
pub fn solved_fig5_with(particles: usize) -> (Localizer, Vec<Reading>) {
    let (mut engine, readings) = fig5(particles);
    engine.solve(&group_into_passes(readings.clone()));
    (engine, readings)
}

/// The view after the Fig. 5 survey ran to the end, with `particles` particles.
pub fn view_with(particles: usize) -> EngineView {
    view_with_seed(particles, 7)
}

/// The same with the engine seeded by `seed`.
pub fn view_with_seed(particles: usize, seed: u64) -> EngineView {
    let (mut engine, readings) = fig5_seeded(particles, seed);
    let passes = group_into_passes(readings.clone());
    engine.solve(&passes);
    let events = vec![Event {
        t: 100.0,
        text: "estimate: 5 candidates, 3 resolved".into(),
    }];
    finished_view(
        &engine,
        "fig5-three-sources",
        Some(&fig5_truth()),
        readings,
        events,
    )
}

/// The view before any reading: the particles are the uniform prior.
pub fn initial_view() -> EngineView {
    let (engine, _) = fig5(2000);
    finished_view(&engine, "fig5-three-sources", None, Vec::new(), Vec::new())
}

/// `view_with(2000)`.
pub fn sample_view() -> EngineView {
    view_with(2000)
}
