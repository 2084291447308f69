// Scratch harness while tuning: F1 per method and source count over seeds.
use radloc::bench::scene::{Protocol, run, scene, trial_params};
use radloc::estimate::labeling::Method;
fn tweak(p: &mut radloc::engine::Params) {
    let Ok(spec) = std::env::var("TUNE") else {
        return;
    };
    for kv in spec.split(',').filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').unwrap();
        let f: f64 = v.parse().unwrap_or(f64::NAN);
        match k {
            "preserve_mass" => p.preserve_mass = v == "true",
            "ess" => p.resample_below_ess = f,
            "fme" => p.filter_model_error = f,
            "me" => p.model_error = f,
            "jitter" => p.jitter_m = f,
            "jitter_a" => p.jitter_strength_rel = f,
            "smin" => p.strength_min_uci = f,
            "smax" => p.strength_max_uci = f,
            "bw" => p.bandwidth_m = f,
            "bwa" => p.bandwidth_uci = f,
            "fr" => p.fusion_range_m = f,
            "reinject" => p.reinject_fraction = f,
            "support" => p.min_support_fraction = f,
            "conf" => p.confidence_thresh = f,
            "sthresh" => p.source_thresh_uci = f,
            "particles" => p.particles = f as usize,
            "iters" => p.max_iterations = f as usize,
            _ => panic!("unknown {k}"),
        }
    }
}
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20);
    let verbose = args.get(2).is_some();
    for (n, steps) in [(1usize, 3usize), (2, 4), (3, 5), (4, 4)] {
        let p = Protocol::table1();
        for method in [Method::Naive, Method::Paper, Method::Refit] {
            let (mut f1, mut it, mut rmse, mut nr, mut pr, mut rc) =
                (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
            let t0 = std::time::Instant::now();
            for seed in 0..runs {
                let (truth, readings) = scene(&p, n, steps, seed).unwrap();
                let mut params = trial_params(&p, &readings, steps, method);
                tweak(&mut params);
                let t = run(&p, &truth, &readings, params, seed);
                f1 += t.score.f1;
                pr += t.score.precision;
                rc += t.score.recall;
                it += t.iterations as f64;
                if let Some(r) = t.score.position_rmse_m {
                    rmse += r;
                    nr += 1.0;
                }
                if verbose && t.score.f1 < 1.0 {
                    println!(
                        "  seed {seed} {:?}: f1 {:.2} truth {:?} found {:?}",
                        method, t.score.f1, t.truth, t.found
                    );
                }
            }
            let r = runs as f64;
            println!(
                "{n} src {steps} steps {:>6}: P {:.3} R {:.3} F1 {:.3} iter {:.2} rmse {:.3}  ({:.1} ms/run)",
                method.name(),
                pr / r,
                rc / r,
                f1 / r,
                it / r,
                rmse / nr.max(1.0),
                t0.elapsed().as_secs_f64() * 1e3 / r
            );
        }
    }
}
