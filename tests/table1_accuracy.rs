//! The engine issue's accuracy target on the shipped Table I missions: mean F1 >= 0.95 for
//! each of 1-4 sources over 20 seeds, and matched position RMSE <= 0.5 m.

use std::path::Path;

use radloc::app::replay::{ReplayOptions, replay};

#[test]
fn shipped_table1_missions_reach_f1_095_and_rmse_05_m_over_20_seeds() {
    for n in 1..=4 {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("missions/table1-{n}src.toml"));
        let (mut f1, mut rmse, mut matched) = (0.0, 0.0, 0);
        for seed in 1..=20 {
            let opts = ReplayOptions {
                mission: path.clone(),
                seed: Some(seed),
                ..ReplayOptions::default()
            };
            let report = replay(&opts).expect("mission runs");
            let score = report.score.expect("mission knows the truth");
            f1 += score.f1;
            if let Some(r) = score.position_rmse_m {
                rmse += r * r * score.matched as f64;
                matched += score.matched;
            }
        }
        let f1 = f1 / 20.0;
        let rmse = (rmse / matched.max(1) as f64).sqrt();
        assert!(f1 >= 0.95, "{n} sources: mean F1 {f1:.3}");
        assert!(rmse <= 0.5, "{n} sources: position RMSE {rmse:.3} m");
    }
}
