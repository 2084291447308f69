// Profiling aid: 1e6 particles on the Table I square, 200 readings, prints subset sizes.
use radloc::bench::scene::{Protocol, trial_params};
use radloc::engine::{EngineConfig, Localizer};
use radloc::estimate::labeling::Method;
use radloc::model::{Geometry, Source};
use radloc::sim::{Pattern, Survey, simulate};
use rand::SeedableRng;
fn main() {
    let side = 20.0;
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
        dwell_s: 1.0,
        detector: p.detector(),
    };
    let readings = simulate(
        &survey,
        &[Source::ground(10.0, 6.7, 60.0)],
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(9),
    );
    let mut params = trial_params(&p, &readings, 1, Method::Refit);
    params.particles = 1_000_000;
    let config = EngineConfig {
        geometry: Geometry::Ground,
        area_min: vec![0.0, 0.0],
        area_max: vec![side, side],
        detector: p.detector(),
        params,
        seed: 5,
    };
    let mut e = Localizer::new(config);
    let t = std::time::Instant::now();
    let mut total = 0;
    for (i, r) in readings.iter().cycle().take(200).enumerate() {
        let n = e.refilter(r);
        total += n;
        if i % 40 == 0 {
            println!("reading {i}: subset {n}");
        }
    }
    println!(
        "{:.1} ms/reading, mean subset {}",
        t.elapsed().as_secs_f64() * 1e3 / 200.0,
        total / 200
    );
}
