//! Speed of the engine's stages and of whole runs (issue: "Benchmarks").
//! `cargo bench` runs them all; `cargo bench -- NAME` one group.

use std::hint::black_box;

use criterion::{BatchSize, BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use radloc::bench::scene::{Protocol, scene, trial_params};
use radloc::engine::{EngineConfig, Localizer};
use radloc::estimate::labeling::Method;
use radloc::estimate::mean_shift::{MeanShiftParams, mean_shift};
use radloc::filter::ParamBounds;
use radloc::filter::awake::with_helpers_awake;
use radloc::filter::init::uniform;
use radloc::filter::update::{Jitter, Observation, ParticleFilter, UpdateSettings};
use radloc::model::{Detector, Geometry, Source};
use radloc::readings::{Reading, group_into_passes};
use radloc::sim::{Pattern, Survey, simulate};

fn settings() -> UpdateSettings {
    UpdateSettings {
        fusion_range_m: 3.0,
        jitter: Jitter {
            position_m: 0.3,
            strength_rel: 0.1,
        },
        model_error: 0.25,
        resample_below_ess: 1.0,
    }
}

fn filter(n: usize, side: f64) -> ParticleFilter {
    filter_over(n, Geometry::Ground, &[side, side])
}

/// `n` uniform particles over the box `0..extent` (2 sides for the ground, 3 for a volume).
fn filter_over(n: usize, geometry: Geometry, extent: &[f64]) -> ParticleFilter {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let bounds = ParamBounds {
        min: vec![0.0; extent.len()],
        max: extent.to_vec(),
        strength_min: 0.3,
        strength_max: 300.0,
    };
    let store = uniform(n, geometry, &bounds, &mut rng);
    ParticleFilter::new(store, geometry, bounds, 3.0)
}

/// 200 readings on a grid over a 40 m square at height `z`, Poisson-like counts drawn from
/// `rng`.
fn survey_40m(z: f64, rng: &mut ChaCha8Rng) -> Vec<Observation> {
    (0..200)
        .map(|k| Observation {
            position: [3.0 + (k % 20) as f64 * 1.7, 3.0 + (k / 20) as f64 * 3.4, z],
            counts: rng.random_range(2.0..60.0f64).round(),
            dwell_s: 1.0,
            efficiency: 1e-3,
            known_rate_cps: 2.0,
        })
        .collect()
}

/// `readings` assimilated into clones of `f`, each batch from the same start: repeated on
/// one filter, the readings would drain their ranges (jitter carries particles out to where
/// nothing reads). With `on_worker`, each batch runs on one of rayon's workers, as a
/// replay's runner does (`app::session`), where subsets of two chunks and more fork.
/// Where a survey bench assimilates: on the bench's thread, on one of rayon's workers (as a
/// replay's runner), or there with the pool's other workers kept awake (as a replay of a
/// filter large enough to split its readings does).
#[derive(Clone, Copy)]
enum Place {
    Here,
    OnAWorker,
    HelpersAwake,
}

fn bench_survey(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    id: BenchmarkId,
    f: &ParticleFilter,
    readings: &[Observation],
    rng: &ChaCha8Rng,
    place: Place,
) {
    let assimilate_all = |mut f: ParticleFilter, mut rng: ChaCha8Rng| {
        for obs in readings {
            f.assimilate(black_box(obs), &settings(), &mut rng);
        }
        f
    };
    g.throughput(Throughput::Elements(readings.len() as u64));
    g.bench_function(id, |b| {
        b.iter_batched(
            || (f.clone(), rng.clone()),
            |(f, rng)| match place {
                Place::Here => assimilate_all(f, rng),
                Place::OnAWorker => rayon::scope(|_| assimilate_all(f, rng)),
                Place::HelpersAwake => {
                    rayon::scope(|_| with_helpers_awake(|| assimilate_all(f, rng)))
                }
            },
            BatchSize::LargeInput,
        )
    });
}

/// Reweight + resample of one reading, as particle updates per second.
fn reweight(c: &mut Criterion) {
    let mut g = c.benchmark_group("reweight");
    for n in [1_000usize, 100_000, 1_000_000] {
        let mut f = filter(n, 20.0);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut subset = Vec::new();
        f.in_range([10.0, 10.0, 1.0], 3.0, &mut subset);
        g.throughput(Throughput::Elements(subset.len() as u64));
        let obs = Observation {
            position: [10.0, 10.0, 1.0],
            counts: 400.0,
            dwell_s: 1.0,
            efficiency: 1e-3,
            known_rate_cps: 2.0,
        };
        g.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter(|| f.assimilate(black_box(&obs), &settings(), &mut rng))
        });
    }
    g.finish();
}

/// The filter update as a survey sees it, resampling every reading: 200 readings on a grid
/// over a 40 m square with Poisson-like counts, at 1e5 and 1e6 particles (1.8 % of them in
/// each 3 m fusion range). Readings per second.
fn filter_update(c: &mut Criterion) {
    let mut g = c.benchmark_group("filter_update_40m");
    g.sample_size(10);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let readings = survey_40m(1.0, &mut rng);
    for n in [100_000usize, 1_000_000] {
        let f = filter(n, 40.0);
        bench_survey(
            &mut g,
            BenchmarkId::from_parameter(n),
            &f,
            &readings,
            &rng,
            Place::Here,
        );
        let on_worker = BenchmarkId::new("on_a_worker", n);
        bench_survey(&mut g, on_worker, &f, &readings, &rng, Place::OnAWorker);
        let awake = BenchmarkId::new("helpers_awake", n);
        bench_survey(&mut g, awake, &f, &readings, &rng, Place::HelpersAwake);
    }
    g.finish();
}

/// The same survey's cost per reading on the ground (x, y, strength) and in a volume (x, y,
/// z, strength: a 6 m tall hall, read at mid height), with the same number of particles
/// inside each reading's 3 m fusion range (a horizontal radius in both: 1,767 of 1e5 on
/// average), so what differs is the work per particle.
fn filter_update_by_dimension(c: &mut Criterion) {
    let mut g = c.benchmark_group("filter_update_by_dimension");
    g.sample_size(10);
    let cases = [
        ("ground_2d", Geometry::Ground, vec![40.0, 40.0], 1.0),
        ("volume_3d", Geometry::Volume, vec![40.0, 40.0, 6.0], 3.0),
    ];
    for (name, geometry, extent, z) in cases {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let readings = survey_40m(z, &mut rng);
        let f = filter_over(100_000, geometry, &extent);
        bench_survey(
            &mut g,
            BenchmarkId::new(name, 100_000),
            &f,
            &readings,
            &rng,
            Place::Here,
        );
    }
    g.finish();
}

/// The clustering stage (`Localizer::clusters`, with the systematic sample each method
/// takes above its size limit) of each method, on the posterior of the Fig. 5 survey (three
/// sources) at 1e3-1e6 particles.
fn clustering_methods(c: &mut Criterion) {
    use radloc::estimate::clustering::Clustering;
    let mut g = c.benchmark_group("clustering_methods");
    g.sample_size(10);
    for n in [1_000usize, 10_000, 100_000, 1_000_000] {
        let (mut engine, _) = radloc::tui::testing::solved_fig5_with(n);
        for method in [
            Clustering::MeanShift,
            Clustering::Hierarchical,
            Clustering::ParticleId,
        ] {
            let mut params = engine.params().clone();
            params.clustering = method;
            engine.set_params(params).unwrap();
            g.bench_function(BenchmarkId::new(method.name(), n), |b| {
                b.iter(|| black_box(engine.clusters()))
            });
        }
    }
    g.finish();
}

/// A converged-looking particle cloud: 70 % in four source clusters, 30 % uniform.
fn cloud(n: usize) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let pos = Normal::new(0.0, 0.3).unwrap();
    let rel = Normal::new(0.0, 0.1).unwrap();
    let sources = [
        (4.0, 5.0, 40.0),
        (15.0, 4.0, 80.0),
        (10.0, 14.0, 25.0),
        (16.0, 17.0, 60.0),
    ];
    let mut cols: Vec<Vec<f64>> = (0..3).map(|_| Vec::with_capacity(n)).collect();
    for i in 0..n {
        let (x, y, a) = if i % 10 < 7 {
            let (sx, sy, sa) = sources[i % 4];
            (
                sx + pos.sample(&mut rng),
                sy + pos.sample(&mut rng),
                sa * (1.0 + rel.sample(&mut rng)),
            )
        } else {
            (
                rng.random_range(0.0..20.0),
                rng.random_range(0.0..20.0),
                rng.random_range(0.3..300.0),
            )
        };
        cols[0].push(x);
        cols[1].push(y);
        cols[2].push(a);
    }
    cols
}

fn weighted_mean_shift(c: &mut Criterion) {
    let mut g = c.benchmark_group("mean_shift");
    g.sample_size(20);
    for n in [1_000usize, 10_000, 100_000] {
        let cols = cloud(n);
        let refs: Vec<&[f64]> = cols.iter().map(|c| c.as_slice()).collect();
        let w = vec![1.0 / n as f64; n];
        let params = MeanShiftParams {
            cluster_all: false,
            ..MeanShiftParams::new(vec![1.0, 1.0, 60.0])
        };
        g.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter(|| mean_shift(black_box(&refs), &w, &params))
        });
    }
    g.finish();
}

fn engine_for(
    protocol: &Protocol,
    readings: &[Reading],
    steps: usize,
    method: Method,
    particles: usize,
    side: f64,
) -> (EngineConfig, Vec<Vec<Reading>>) {
    let mut params = trial_params(protocol, readings, steps, method);
    params.particles = particles;
    let config = EngineConfig {
        geometry: Geometry::Ground,
        area_min: vec![0.0, 0.0],
        area_max: vec![side, side],
        detector: protocol.detector(),
        params,
        seed: 5,
        prior: None,
    };
    (config, group_into_passes(readings.to_vec()))
}

/// Table I size: 100 readings x 4 time steps, 1000 particles, clustering and labeling.
fn table1_run(c: &mut Criterion) {
    let mut g = c.benchmark_group("table1_run");
    let p = Protocol::table1();
    let (_, readings) = scene(&p, 4, 4, 7).unwrap();
    for method in [Method::Naive, Method::Paper, Method::Refit] {
        let (config, passes) = engine_for(&p, &readings, 4, method, 1000, 20.0);
        g.bench_function(method.name(), |b| {
            b.iter(|| Localizer::new(config.clone()).solve(black_box(&passes)))
        });
    }
    g.finish();
}

/// The peer's scene (`benches/peer/run.sh`): `missions/table1-4src.toml` as `radloc replay`
/// prepares it, the engine alone (no session, log, view or contamination map), so it times
/// the same work as the peer's `runtime_s`.
fn peer_scene(c: &mut Criterion) {
    let mut g = c.benchmark_group("peer_scene");
    for method in ["paper", "refit"] {
        let opts = radloc::app::replay::ReplayOptions {
            mission: "missions/table1-4src.toml".into(),
            sets: vec![("estimate.method".into(), format!("\"{method}\""))],
            ..Default::default()
        };
        let prep = radloc::app::replay::prepare(&opts).expect("the shipped mission loads");
        g.bench_function(method, |b| {
            b.iter(|| Localizer::new(prep.config.clone()).solve(black_box(&prep.passes)))
        });
    }
    g.finish();
}

/// A shipped mission's replay set up with 1e5 particles.
fn shipped_at_1e5(mission: &str) -> radloc::app::replay::Prepared {
    let opts = radloc::app::replay::ReplayOptions {
        mission: format!("missions/{mission}.toml").into(),
        sets: vec![("filter.particles".into(), "100000".into())],
        ..Default::default()
    };
    radloc::app::replay::prepare(&opts).expect("the shipped mission loads")
}

/// What a live stream's ingest waits for at a time-step boundary (`app::live`), at 1e5
/// particles: the snapshot an estimate starts from, the outlier screen, and adopting the
/// estimate of the boundary before (its screen and checksum redone over the readings since,
/// here or beside the ingest).
/// On issue 14's survey (`survey40-8src`, 5 passes of 400) after 4 passes, and on the live
/// yard (`live-two-sources`, 10 passes of 100, each spot read every pass) after 8.
fn live_boundary(c: &mut Criterion) {
    let mut g = c.benchmark_group("live_boundary_1e5");
    for (mission, passes) in [("survey40-8src", 4), ("live-two-sources", 8)] {
        let prep = shipped_at_1e5(mission);
        let mut engine = Localizer::new(prep.config.clone());
        let mut done = None;
        for pass in &prep.passes[..passes] {
            for r in pass {
                engine.observe(r);
            }
            engine.end_time_step(true);
            // The estimate of each boundary is adopted at the next, after a pass's readings.
            let mut snapshot = engine.snapshot_for_estimate();
            snapshot.estimate();
            done = Some(snapshot);
        }
        for r in &prep.passes[passes] {
            engine.observe(r);
        }
        engine.end_time_step(true);
        let done = done.expect("passes were read");
        g.bench_function(BenchmarkId::new("snapshot", mission), |b| {
            b.iter(|| black_box(&engine).snapshot_for_estimate())
        });
        let (readings, detector) = (engine.recent_readings(), prep.config.detector);
        let radius = prep.config.params.fusion_range_m;
        g.bench_function(BenchmarkId::new("outlier_screen", mission), |b| {
            b.iter(|| {
                let readings = black_box(readings);
                radloc::estimate::outliers::screen(readings, detector, Geometry::Ground, radius)
            })
        });
        g.bench_function(BenchmarkId::new("adopt", mission), |b| {
            b.iter_batched(
                || (engine.clone(), done.clone()),
                |(mut engine, done)| {
                    engine.adopt_estimate(done);
                    engine
                },
                BatchSize::LargeInput,
            )
        });
        // What a live stream's ingest does of that adoption, its screen and checksum worked
        // out beside it (`adoption_work`), and that work itself.
        let checked = engine.adoption_work(&done).run();
        g.bench_function(BenchmarkId::new("adopt_checked", mission), |b| {
            b.iter_batched(
                || (engine.clone(), done.clone(), checked.clone()),
                |(mut engine, done, checked)| {
                    let copy = engine.adopt_checked_estimate(done, checked);
                    (engine, copy)
                },
                BatchSize::LargeInput,
            )
        });
        g.bench_function(BenchmarkId::new("adoption_work", mission), |b| {
            b.iter(|| black_box(&engine).adoption_work(&done).run())
        });
    }
    g.finish();
}

/// The outlier screen over a survey whose spots are read again every pass: issue 14's
/// survey, its 5 passes cycled to 50 and 125 (20,000 readings, and 50,000, the recent
/// window's most), so that every query goes to the k-d tree of spots
/// (`estimate::neighbours`). A live stream screens at every time-step boundary.
fn outlier_screen_revisited(c: &mut Criterion) {
    let mut g = c.benchmark_group("outlier_screen_revisited");
    g.sample_size(10);
    let prep = shipped_at_1e5("survey40-8src");
    let (detector, radius) = (prep.config.detector, prep.config.params.fusion_range_m);
    for passes in [50, 125] {
        let readings: Vec<_> = prep
            .passes
            .iter()
            .cycle()
            .take(passes)
            .flatten()
            .cloned()
            .collect();
        g.bench_function(BenchmarkId::from_parameter(readings.len()), |b| {
            b.iter(|| {
                let readings = black_box(&readings[..]);
                radloc::estimate::outliers::screen(readings, detector, Geometry::Ground, radius)
            })
        });
    }
    g.finish();
}

/// The estimate a live stream runs beside its ingest, at 1e5 particles on the one thread
/// the ingest leaves it on this project's 2-core machine (`app::engine_job`): on issue 14's
/// survey after 3 passes (the stream's first committed estimate, which must be done within
/// the next pass: 57 ms at 7,000 readings/s), and on the live yard after 8.
fn live_estimate(c: &mut Criterion) {
    let mut g = c.benchmark_group("live_estimate_1e5");
    g.sample_size(10);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    for (mission, passes) in [("survey40-8src", 3), ("live-two-sources", 8)] {
        let prep = shipped_at_1e5(mission);
        let mut engine = Localizer::new(prep.config.clone());
        for pass in &prep.passes[..passes] {
            for r in pass {
                engine.observe(r);
            }
            engine.end_time_step(true);
        }
        g.bench_function(BenchmarkId::new("one_thread", mission), |b| {
            b.iter_batched(
                || engine.snapshot_for_estimate(),
                |mut snapshot| {
                    pool.install(|| snapshot.estimate());
                    snapshot
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

/// A replay's last estimate on issue 14's survey at 1e5 particles (after its 5 passes), as
/// a replay runs it (on the pool, its other workers kept awake) and on one thread: the
/// ratio is what the estimate's forks gain.
fn replay_estimate(c: &mut Criterion) {
    let mut g = c.benchmark_group("replay_estimate_1e5");
    g.sample_size(20);
    let prep = shipped_at_1e5("survey40-8src");
    let mut engine = Localizer::new(prep.config.clone());
    for pass in &prep.passes {
        for r in pass {
            engine.observe(r);
        }
        engine.end_time_step(true);
    }
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    let pools = [("helpers_awake", None), ("one_thread", Some(&one))];
    for (name, pool) in pools {
        g.bench_function(name, |b| {
            b.iter_batched(
                || engine.snapshot_for_estimate(),
                |mut snapshot| {
                    let mut run = || with_helpers_awake(|| snapshot.estimate().len());
                    let found = match pool {
                        Some(pool) => pool.install(run),
                        None => rayon::scope(|_| run()),
                    };
                    black_box(found);
                    snapshot
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

/// The paper's timing setup: 196 readings, 2000 particles, 3 time steps, one clustering.
fn paper_timing(c: &mut Criterion) {
    let mut g = c.benchmark_group("paper_timing_196x2000x3");
    let p = Protocol::table1();
    let truth = vec![
        Source::ground(5.0, 6.0, 50.0),
        Source::ground(14.0, 13.0, 70.0),
        Source::ground(15.0, 4.0, 30.0),
    ];
    let survey = Survey {
        pattern: Pattern::Lawnmower,
        area_min: [0.0, 0.0],
        area_max: [20.0, 20.0],
        spacing_m: 20.0 / 14.0,
        passes: 1,
        height_m: 1.0,
        heights_m: Vec::new(),
        dwell_s: 1.0,
        detector: Detector {
            efficiency: 1e-3,
            background_cps: 2.0,
        },
    };
    let readings = simulate(&survey, &truth, &mut ChaCha8Rng::seed_from_u64(8));
    assert_eq!(readings.len(), 196);
    for method in [Method::Paper, Method::Refit] {
        let (mut config, passes) = engine_for(&p, &readings, 3, method, 2000, 20.0);
        config.params.max_iterations = 1;
        g.bench_function(method.name(), |b| {
            b.iter(|| Localizer::new(config.clone()).solve(black_box(&passes)))
        });
    }
    g.finish();
}

/// Streaming: readings assimilated per second with 1e6 particles, on the Table I square
/// (dense: ~7 % of the particles in each fusion range) and on a 100 m survey (~0.3 %).
fn streaming(c: &mut Criterion) {
    let mut g = c.benchmark_group("stream_1e6_particles");
    g.sample_size(10);
    g.sampling_mode(criterion::SamplingMode::Flat);
    for side in [20.0, 100.0] {
        let p = Protocol {
            side_m: side,
            ..Protocol::table1()
        };
        let survey = Survey {
            pattern: Pattern::Lawnmower,
            area_min: [0.0, 0.0],
            area_max: [side, side],
            spacing_m: 2.0,
            passes: 1,
            height_m: 1.0,
            heights_m: Vec::new(),
            dwell_s: 1.0,
            detector: p.detector(),
        };
        let readings = simulate(
            &survey,
            &[Source::ground(side / 2.0, side / 3.0, 60.0)],
            &mut ChaCha8Rng::seed_from_u64(9),
        );
        let batch: Vec<Reading> = readings.into_iter().take(200).collect();
        let (config, _) = engine_for(&p, &batch, 1, Method::Refit, 1_000_000, side);
        g.throughput(Throughput::Elements(batch.len() as u64));
        // A fresh engine per batch: the same batch again on one engine finds its ranges
        // drained (jitter carries particles out to where nothing reads) and times nothing.
        g.bench_function(BenchmarkId::new("side_m", side as u64), |b| {
            b.iter_batched(
                || Localizer::new(config.clone()),
                |mut engine| {
                    for r in &batch {
                        engine.refilter(black_box(r));
                    }
                    engine
                },
                BatchSize::PerIteration,
            )
        });
    }
    g.finish();
}

/// Console frame time: building the whole screen (120x40) from a view of 1e5 particles.
fn console_frame(c: &mut Criterion) {
    use radloc::tui::app::App;
    use radloc::tui::state::UiState;
    use radloc::tui::theme::{MarkerKind, Theme, ThemeKind};
    use ratatui::buffer::Buffer;
    use ratatui::layout::Rect;
    use ratatui::widgets::Widget;
    let mut g = c.benchmark_group("console_frame");
    g.sample_size(20);
    let ui = UiState::default();
    let theme = Theme::new(ThemeKind::Default, MarkerKind::Braille, false);
    let area = Rect::new(0, 0, 120, 40);
    for n in [100_000, 1_000_000] {
        let view = radloc::tui::testing::view_with(n);
        // What the engine thread does per published frame: snapshot the engine into a view
        // (density grid over every particle, a 4,000-particle sample, candidates, events).
        let (engine, readings) = radloc::tui::testing::solved_fig5_with(n);
        let path: std::collections::VecDeque<_> = readings.into_iter().collect();
        let events = std::collections::VecDeque::new();
        g.bench_function(BenchmarkId::new("capture_view", n), |b| {
            b.iter(|| {
                let ctx = radloc::app::view::ViewContext::plain(
                    "fig5",
                    &path,
                    &events,
                    radloc::app::view::Feed::Replay { speed: 1.0 },
                );
                black_box(radloc::app::view::EngineView::capture(&engine, &ctx))
            })
        });
        g.bench_function(BenchmarkId::new("render_120x40", n), |b| {
            b.iter(|| {
                let mut buf = Buffer::empty(area);
                (&App {
                    view: &view,
                    ui: &ui,
                    theme: &theme,
                    fps: 25.0,
                })
                    .render(area, &mut buf);
                black_box(buf)
            })
        });
    }
    g.finish();
}

criterion_group!(
    benches,
    reweight,
    filter_update,
    filter_update_by_dimension,
    weighted_mean_shift,
    clustering_methods,
    table1_run,
    peer_scene,
    live_boundary,
    outlier_screen_revisited,
    live_estimate,
    replay_estimate,
    paper_timing,
    streaming,
    console_frame
);
criterion_main!(benches);
