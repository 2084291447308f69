//! Accuracy on the shipped Table I missions over 20 seeds, per method. The default (refit)
//! must reach F1 >= 0.99 for each of 1-4 sources; the paper's method, with no refit behind it,
//! guards the filter, clustering, c_k and the outer loop; the naive baseline, under the same
//! thresholds, guards the filter and the detection limit.

use std::path::Path;

use radloc::app::replay::{ReplayOptions, replay};

/// Mean F1 and matched position RMSE of `method` on `table1-{n}src.toml`, seeds 1-20.
fn accuracy(n: usize, method: &str) -> (f64, f64, f64) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("missions/table1-{n}src.toml"));
    let (mut f1, mut rmse, mut matched, mut iterations) = (0.0, 0.0, 0, 0.0);
    for seed in 1..=20 {
        let opts = ReplayOptions {
            mission: path.clone(),
            seed: Some(seed),
            sets: vec![("estimate.method".into(), format!("\"{method}\""))],
            ..ReplayOptions::default()
        };
        let report = replay(&opts).expect("mission runs");
        let score = report.score.expect("mission knows the truth");
        f1 += score.f1;
        iterations += report.iterations as f64;
        if let Some(r) = score.position_rmse_m {
            rmse += r * r * score.matched as f64;
            matched += score.matched;
        }
    }
    (
        f1 / 20.0,
        (rmse / matched.max(1) as f64).sqrt(),
        iterations / 20.0,
    )
}

#[test]
fn the_default_method_reaches_f1_099_on_1_to_4_sources() {
    for n in 1..=4 {
        let (f1, rmse, _) = accuracy(n, "refit");
        assert!(f1 >= 0.99, "{n} sources: mean F1 {f1:.3}");
        assert!(rmse <= 0.1, "{n} sources: position RMSE {rmse:.3} m");
    }
}

#[test]
fn the_papers_method_without_the_refit_stays_near_the_published_values() {
    // Measured 0.950 / 1.000 / 0.960 / 0.950 (published 0.99-0.995 / 0.975-0.985 /
    // 0.965-0.975 / 0.952), with 1.2-2.2 outer-loop iterations (published 1.0-2.75). One
    // scene in 20 is 0.05 of F1: over 100 scenes (`radloc bench table1`) 1 source is 1.000.
    for (n, floor) in [(1, 0.94), (2, 0.93), (3, 0.92), (4, 0.88)] {
        let (f1, rmse, iterations) = accuracy(n, "paper");
        assert!(f1 >= floor, "{n} sources: paper F1 {f1:.3}");
        assert!(rmse <= 0.5, "{n} sources: paper RMSE {rmse:.3} m");
        assert!(iterations <= 3.0, "{n} sources: {iterations} iterations");
    }
}

#[test]
fn the_naive_baseline_under_the_same_thresholds_is_fair() {
    // Measured 1.000 / 1.000 / 0.961 / 0.876: ring ghosts fail the detection limit.
    for (n, floor) in [(1, 0.95), (2, 0.9), (3, 0.88), (4, 0.82)] {
        let (f1, _, iterations) = accuracy(n, "naive");
        assert!(f1 >= floor, "{n} sources: naive F1 {f1:.3}");
        assert_eq!(iterations, 1.0);
    }
}
