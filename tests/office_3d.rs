//! 3-D localization with guided initialization from a real point cloud (the paper's Fig. 8):
//! `missions/office-3d.toml`, and the bad point clouds a user can hand it.

mod common;

use common::{mission, radloc, stderr};
use radloc::app::replay::{ReplayOptions, prepare, replay};
use radloc::engine::Localizer;
use radloc::model::Source;

fn run(sets: &[(&str, &str)], seed: u64) -> radloc::report::Report {
    run_mission(mission("office-3d.toml"), sets, seed)
}

fn run_mission(
    mission: std::path::PathBuf,
    sets: &[(&str, &str)],
    seed: u64,
) -> radloc::report::Report {
    replay(&ReplayOptions {
        mission,
        seed: Some(seed),
        sets: sets
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        ..ReplayOptions::default()
    })
    .expect("the office mission runs")
}

#[test]
fn guided_2000_particles_find_both_sources_within_30_cm_in_3d() {
    let r = run(&[], 3);
    let score = r.score.as_ref().expect("truth");
    assert_eq!(score.f1, 1.0, "{}", r.summary());
    for t in r.truth.as_ref().expect("truth") {
        let nearest = r
            .sources
            .iter()
            .map(|s| {
                let p = &s.position;
                assert_eq!(p.len(), 3, "3-D positions in the report");
                ((p[0] - t.x()).powi(2) + (p[1] - t.y()).powi(2) + (p[2] - t.z()).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(nearest < 0.3, "{t:?}: nearest source {nearest:.3} m away");
    }
    assert!(r.summary().contains("z (m)"));
}

#[test]
fn more_particles_never_merge_the_two_office_sources() {
    // #14: 2e5 particles once merged the two into one 207 uCi source between them, where
    // 2e4 separated them. Past the clustering's sampling thresholds (a 20k sample, binned
    // mean shift above 4k points) accuracy must hold, from the cloud and uniformly.
    for particles in ["20000", "200000"] {
        for uniform in [false, true] {
            let (r, init) = (
                run_maybe_uniform(&[("filter.particles", particles)], 3, uniform),
                if uniform { "uniform" } else { "cloud" },
            );
            let score = r.score.as_ref().expect("truth");
            assert_eq!(score.f1, 1.0, "{particles} {init}: {}", r.summary());
            let rmse = score.position_rmse_m.expect("matched");
            assert!(rmse < 0.05, "{particles} {init}: {}", r.summary());
        }
    }
}

#[test]
fn a_paper_run_that_resolves_nothing_in_the_room_says_to_use_the_refit() {
    // The paper's labelling at 20,000 particles: both sources are candidates, each biased by
    // the other's counts, neither reaches c_k 0.3, so nothing is resolved. "More
    // particles" was the advice, and more particles make it worse: the report must name
    // the candidates and the method that finds them.
    let paper = run(
        &[
            ("filter.particles", "20000"),
            ("estimate.method", "\"paper\""),
        ],
        3,
    );
    // The scene this test needs: a paper run left with candidates and nothing resolved.
    // (Should the paper's labelling resolve them one day, pick another scene for this test.)
    assert!(
        paper.sources.is_empty() && !paper.candidates.is_empty(),
        "the paper run no longer gets stuck here: {}",
        paper.summary()
    );
    let advice = paper
        .warnings
        .iter()
        .find(|w| w.starts_with("counts left unexplained"))
        .unwrap_or_else(|| panic!("no warning of counts left: {}", paper.summary()));
    assert!(advice.contains("estimate.method = \"refit\""), "{advice}");
    assert!(advice.contains("c_k"), "{advice}");
    assert!(!advice.contains("more particles"), "{advice}");
    let summary = paper.summary();
    assert!(summary.contains("estimate.method = \"refit\""), "{summary}");
    // The advice holds: the refit at the same count finds both.
    let refit = run(&[("filter.particles", "20000")], 3);
    assert_eq!(
        refit.score.as_ref().expect("truth").f1,
        1.0,
        "{}",
        refit.summary()
    );
}

#[test]
fn the_cloud_prior_helps_the_filter_where_no_refit_covers_for_it() {
    // The filter alone, 1,000 particles: the posterior weight within 0.3 m of a true
    // source after the first time step, mean over 32 seeds, from the cloud's surfaces
    // against uniform. Measured 0.143 against 0.118 (at 2,000 particles only 0.164 against
    // 0.154, and after all three steps uniform particles have caught up; paper-mode F1
    // over 128 seeds is 0.68 against 0.65).
    let near_mass = |guided: bool, seed: u64| {
        let prep = prepare(&ReplayOptions {
            mission: mission("office-3d.toml"),
            seed: Some(seed),
            ..ReplayOptions::default()
        })
        .expect("the office mission prepares");
        let mut config = prep.config.clone();
        config.params.particles = 1_000;
        if !guided {
            config.prior = None;
        }
        let truth = prep.truth.clone().expect("truth");
        let mut engine = Localizer::new(config);
        for r in &prep.passes[0] {
            engine.observe(r);
        }
        let p = engine.particles();
        let near = (0..p.len())
            .filter(|&i| {
                let here = [p.get(0, i), p.get(1, i), p.get(2, i)];
                truth.iter().any(|t: &Source| {
                    let d2: f64 = t
                        .position
                        .iter()
                        .zip(here)
                        .map(|(a, b)| (a - b).powi(2))
                        .sum();
                    d2 < 0.3 * 0.3
                })
            })
            .map(|i| p.weights()[i])
            .sum::<f64>();
        near / p.total_weight()
    };
    let mean = |guided| (1..=32).map(|s| near_mass(guided, s)).sum::<f64>() / 32.0;
    let (guided, uniform) = (mean(true), mean(false));
    assert!(
        guided > 1.1 * uniform,
        "weight near the sources: guided {guided:.3}, uniform {uniform:.3}"
    );
}

/// The office mission, or a copy of it without the cloud (uniform initialization).
fn run_maybe_uniform(sets: &[(&str, &str)], seed: u64, uniform: bool) -> radloc::report::Report {
    if !uniform {
        return run(sets, seed);
    }
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(mission("office-3d.toml")).unwrap();
    let text: String = text
        .lines()
        .filter(|l| !l.starts_with("init =") && !l.starts_with("point_cloud ="))
        .map(|l| format!("{l}\n"))
        .collect();
    let path = dir.path().join("uniform.toml");
    std::fs::write(&path, text).unwrap();
    run_mission(path, sets, seed)
}

/// The office mission with its `[filter]` cloud lines replaced by `filter`.
fn expect_exit_2(filter: &str, extra: &[(&str, &[u8])], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(mission("office-3d.toml")).unwrap();
    let text: String = text
        .lines()
        .filter(|l| !l.starts_with("init =") && !l.starts_with("point_cloud ="))
        .map(|l| {
            if l == "particles = 2000" {
                format!("{l}\n{filter}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    for (name, bytes) in extra {
        std::fs::write(dir.path().join(name), bytes).unwrap();
    }
    let path = dir.path().join("m.toml");
    std::fs::write(&path, text).unwrap();
    let out = radloc(&["replay", path.to_str().unwrap(), "--no-tui", "--no-log"]);
    assert_eq!(out.status.code(), Some(2), "{filter}: {}", stderr(&out));
    let err = stderr(&out);
    for n in needles {
        assert!(err.contains(n), "{filter}: stderr lacks {n}: {err}");
    }
}

#[test]
fn bad_point_clouds_are_exit_2_naming_the_file_and_what_is_wrong() {
    let header = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    expect_exit_2(
        "init = \"point-cloud\"\npoint_cloud = \"gone.ply\"",
        &[],
        &["filter.point_cloud", "gone.ply", "no such file"],
    );
    expect_exit_2(
        "init = \"point-cloud\"\npoint_cloud = \"room.obj\"",
        &[("room.obj", b"v 1 2 3\n")],
        &["room.obj", "unknown point cloud format"],
    );
    expect_exit_2(
        "init = \"point-cloud\"\npoint_cloud = \"empty.ply\"",
        &[(
            "empty.ply",
            header.replace("vertex 1", "vertex 0").as_bytes(),
        )],
        &["empty.ply", "no points"],
    );
    expect_exit_2(
        "init = \"point-cloud\"\npoint_cloud = \"far.ply\"",
        &[("far.ply", format!("{header}500 500 500\n").as_bytes())],
        &["far.ply", "another frame"],
    );
    let mut nan = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    for v in [f32::NAN, 0.0, 0.0] {
        nan.extend_from_slice(&v.to_le_bytes());
    }
    expect_exit_2(
        "init = \"point-cloud\"\npoint_cloud = \"nan.ply\"",
        &[("nan.ply", &nan)],
        &["nan.ply", "not finite"],
    );
    expect_exit_2("init = \"point-cloud\"", &[], &["filter.point_cloud"]);
}

#[test]
fn a_volume_mission_without_an_area_takes_z_from_its_readings() {
    let dir = tempfile::tempdir().unwrap();
    let readings = dir.path().join("r.ndjson");
    let out = radloc(&[
        "simulate",
        mission("office-3d.toml").to_str().unwrap(),
        "--out",
        readings.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let path = dir.path().join("m.toml");
    std::fs::write(
        &path,
        "geometry = \"volume\"\n[detector]\nefficiency = 1e-3\nbackground_cps = 2.0\n[filter]\nparticles = 4000\n[readings]\nfile = \"r.ndjson\"\n",
    )
    .unwrap();
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        path.to_str().unwrap(),
        "--no-tui",
        "--no-log",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let r = common::read_json(&report);
    let sources = r["sources"].as_array().unwrap();
    assert_eq!(sources.len(), 2, "{r}");
    // z is localized (the readings span depths 2.3-4.3), not collapsed to 0.
    for s in sources {
        let z = s["position"][2].as_f64().unwrap();
        assert!(z > 3.0 && z < 5.0, "{s}");
    }
}
