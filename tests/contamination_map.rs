//! The contamination map against readings it has not seen: on the Fukushima coast drive,
//! random 60 s blocks are held out, the map is fitted on the rest only, and its predictions
//! at the held-out readings must have a lower Poisson deviance than the nearest training
//! reading's count rate. The split is this test's own (its seeds, its generator), not the one
//! the constants were chosen on (those were tuned on three other logs, `scripts/heldout.py`).
//! Also `radloc predict` end to end.

mod common;

use std::path::Path;

use radloc::estimate::contamination;
use radloc::model::Detector;
use radloc::model::poisson::deviance;
use radloc::model::presets;
use radloc::readings::Reading;
use radloc::readings::decode::LineDecoder;
use radloc::readings::file::parse_lines;
use radloc::readings::record::ReadingDefaults;
use rand::SeedableRng;
use rand::seq::SliceRandom;

use common::{mission, radloc, stderr};

fn fukushima() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/safecast/logs/8_safecast-20120701-094111.log")
}

fn drive() -> Vec<Reading> {
    let bytes = std::fs::read(fukushima()).unwrap();
    let defaults = ReadingDefaults {
        height_m: 1.0,
        dwell_s: 5.0,
    };
    parse_lines(&bytes[..], &mut LineDecoder::new(defaults, None))
        .unwrap()
        .readings
}

/// (map deviance, nearest-reading deviance) on the held-out part of one split.
fn held_out(readings: &[Reading], seed: u64) -> (f64, f64) {
    let mut blocks: Vec<i64> = readings
        .iter()
        .map(|r| (r.t / 60.0).floor() as i64)
        .collect();
    blocks.sort_unstable();
    blocks.dedup();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    blocks.shuffle(&mut rng);
    let held: std::collections::HashSet<i64> =
        blocks.iter().take(blocks.len() * 3 / 10).copied().collect();
    let (test, train): (Vec<&Reading>, Vec<&Reading>) = readings
        .iter()
        .partition(|r| held.contains(&((r.t / 60.0).floor() as i64)));
    let nano = presets::find("bgeigie-nano").unwrap();
    let det = Detector {
        efficiency: nano.efficiency(),
        background_cps: nano.background_cps(),
    };
    let map = contamination::fit(&train, det, 1.0, |_| 0.0).unwrap();
    let (mut model, mut nearest) = (0.0, 0.0);
    for r in &test {
        let mu = r.dwell_s * map.rate_at(det.efficiency, r.position());
        let n = train
            .iter()
            .min_by(|a, b| {
                let d = |q: &Reading| (q.x - r.x).powi(2) + (q.y - r.y).powi(2);
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        model += deviance(r.counts as f64, mu);
        nearest += deviance(r.counts as f64, n.counts as f64 / n.dwell_s * r.dwell_s);
    }
    (model, nearest)
}

#[test]
fn on_held_out_blocks_of_a_real_drive_the_map_predicts_better_than_the_nearest_reading() {
    let readings = drive();
    let (mut model, mut nearest) = (0.0, 0.0);
    for seed in [101, 202, 303] {
        let (m, n) = held_out(&readings, seed);
        eprintln!("split {seed}: map {m:.1}, nearest reading {n:.1}");
        // No split may go worse than the baseline by more than noise.
        assert!(
            m < 1.05 * n,
            "split {seed}: map {m:.1}, nearest reading {n:.1}"
        );
        model += m;
        nearest += n;
    }
    let gain = (nearest - model) / nearest;
    // Issue 13's target: at least 10 % lower, pooled over the splits.
    assert!(
        gain >= 0.10,
        "map {model:.1} against nearest reading {nearest:.1}"
    );
    eprintln!(
        "held-out deviance: map {model:.1}, nearest reading {nearest:.1} ({:.1} % lower)",
        100.0 * gain
    );
}

/// `radloc predict MISSION --at AT --out OUT EXTRA...` for a shipped mission; it must succeed.
fn predict(mission_file: &str, at: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mission_path = mission(mission_file);
    let mut args = vec!["predict", mission_path.to_str().unwrap()];
    args.extend(["--at", at.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    args.extend(extra);
    let run = radloc(&args);
    assert!(run.status.success(), "{}", stderr(&run));
    run
}

#[test]
fn predict_writes_expected_counts_for_every_reading_of_the_other_file() {
    let dir = tempfile::tempdir().unwrap();
    let lines: Vec<String> = std::fs::read_to_string(fukushima())
        .unwrap()
        .lines()
        .filter(|l| l.starts_with('$'))
        .map(String::from)
        .collect();
    type Numbered<'a> = Vec<(usize, &'a String)>;
    let (train, test): (Numbered, Numbered) = lines
        .iter()
        .enumerate()
        .partition(|(i, _)| (i / 12) % 4 != 3);
    let write = |name: &str, part: &[(usize, &String)]| {
        let p = dir.path().join(name);
        let text: Vec<&str> = part.iter().map(|(_, l)| l.as_str()).collect();
        std::fs::write(&p, text.join("\n") + "\n").unwrap();
        p
    };
    let (train, test_file) = (write("train.log", &train), write("test.log", &test));
    let out = dir.path().join("pred.ndjson");
    let run = predict(
        "safecast-fukushima.toml",
        &test_file,
        &out,
        &[
            "--readings",
            train.to_str().unwrap(),
            "--set",
            "estimate.method=\"map\"",
        ],
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let preds: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let valid_test = std::fs::read_to_string(&test_file)
        .unwrap()
        .lines()
        .filter(|l| l.split(',').nth(12) == Some("A"))
        .count();
    assert_eq!(preds.len(), valid_test);
    for p in &preds {
        for key in [
            "t",
            "x",
            "y",
            "z",
            "dwell_s",
            "efficiency",
            "expected_counts",
        ] {
            assert!(p[key].is_number(), "{key} missing in {p}");
        }
        assert!(p["expected_counts"].as_f64().unwrap() > 0.0);
    }
    let summary = String::from_utf8_lossy(&run.stdout);
    assert!(summary.contains("contamination map"), "{summary}");
    assert!(summary.contains("nearest training reading"), "{summary}");
    assert!(!summary.contains("compares nothing"), "{summary}");
}

#[test]
fn predicting_the_readings_the_model_was_fitted_on_is_said_to_compare_nothing() {
    // The baseline is the nearest training reading: at a training reading, itself.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pred.ndjson");
    let survey = mission("recorded-survey.ndjson");
    let run = predict("recorded-survey.toml", &survey, &out, &[]);
    let summary = String::from_utf8_lossy(&run.stdout);
    assert!(
        summary.contains("160 of the 160 positions are readings the model was fitted on"),
        "{summary}"
    );
    assert!(summary.contains("compares nothing"), "{summary}");
}
