//! Field-like scenes under `tests/scenes/` (written by `scripts/make_scenes.py --seed 1`, an
//! independent simulator): a weak source beside a strong one, a 50:1 dynamic range, a low
//! detector, a glitch, a stuck channel, a wrong background, a source outside the area; and
//! positions off by 0.2 m (`scripts/position_error_scene.py --seed 2108 --sd 0.2`). The
//! default method must find every source, and say what was odd about the data.

use std::path::{Path, PathBuf};

use radloc::app::replay::{ReplayOptions, replay};
use radloc::report::Report;

fn scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/scenes")
        .join(name)
        .join("mission.toml")
}

fn run(name: &str) -> Report {
    replay(&ReplayOptions {
        mission: scene(name),
        ..ReplayOptions::default()
    })
    .unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn f1(r: &Report) -> f64 {
    r.score.as_ref().expect("scenes know their truth").f1
}

fn warned(r: &Report, what: &str) -> bool {
    r.warnings.iter().any(|w| w.contains(what))
}

/// Every scene under `tests/scenes/`, by name, sorted.
fn scene_names() -> Vec<String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/scenes");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("tests/scenes exists")
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("mission.toml").exists())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert!(names.len() >= 7, "{names:?}");
    names
}

#[test]
fn every_scene_is_solved_by_the_default_method() {
    for name in scene_names() {
        let r = run(&name);
        assert_eq!(f1(&r), 1.0, "{name}: {:?}\n{}", r.sources, r.summary());
    }
}

/// Whether a report carries the refit's second opinion (`engine::second_opinion`).
fn second_opinion(r: &Report) -> bool {
    warned(r, "the refit, fitting the candidates together")
        || warned(r, "the refit explains the readings without")
}

#[test]
fn a_paper_or_naive_run_that_misses_a_source_or_resolves_a_ghost_says_so_and_a_right_one_does_not()
{
    // On the suite's scenes the paper's labelling loses the weak source at 25:1 and 50:1
    // and resolves ghosts for the source outside the area (naive too); on the others it is
    // right. Fresh seeds 97-99 split the same way: a warning on each of the 17 runs under
    // F1 1, none on the 25 at F1 1.
    let mut wrong = 0;
    for name in scene_names() {
        for method in ["paper", "naive"] {
            let r = replay(&ReplayOptions {
                mission: scene(&name),
                sets: vec![("estimate.method".into(), format!("\"{method}\""))],
                ..ReplayOptions::default()
            })
            .expect("runs");
            let right = f1(&r) == 1.0;
            wrong += usize::from(!right);
            assert_eq!(
                second_opinion(&r),
                !right,
                "{name}, {method}: F1 {}, warnings {:?}",
                f1(&r),
                r.warnings
            );
        }
    }
    assert!(
        wrong >= 4,
        "the scenes no longer test the warning: {wrong} wrong runs"
    );
    // Switched off, the miss is silent again: the warning is the second opinion's.
    let off = replay(&ReplayOptions {
        mission: scene("weak-beside-strong"),
        sets: vec![
            ("estimate.method".into(), "\"paper\"".into()),
            ("estimate.second_opinion".into(), "false".into()),
        ],
        ..ReplayOptions::default()
    })
    .expect("runs");
    assert!(
        f1(&off) < 1.0 && !second_opinion(&off),
        "{:?}",
        off.warnings
    );
}

#[test]
fn positions_off_by_0_2_m_are_read_from_the_scatter_and_weighed_for() {
    // Unweighed, this scene resolved five sources for three (F1 0.25): two split in pieces,
    // and the third rejected at c_k 0.15 for its scatter.
    let r = run("position-error");
    assert_eq!(f1(&r), 1.0, "{}", r.summary());
    let sd = r.position_error_m.expect("the error is read");
    assert!((0.08..0.3).contains(&sd), "{sd}");
    let said = format!("off by about {sd:.2} m");
    assert!(warned(&r, &said), "{:?}", r.warnings);
    assert!(
        warned(&r, "set estimate.position_error_m"),
        "{:?}",
        r.warnings
    );
    // The scatter weighed for is not counted as counts left unexplained.
    assert!(r.checksum <= r.bg_thresh, "{}", r.summary());
    assert!(!warned(&r, "counts left unexplained"), "{:?}", r.warnings);
    // A naive run reads no error of its own (its model misfits); the refit's second
    // opinion reads it, and says how to weigh for it.
    let naive = replay(&ReplayOptions {
        mission: scene("position-error"),
        sets: vec![("estimate.method".into(), "\"naive\"".into())],
        ..ReplayOptions::default()
    })
    .expect("runs");
    assert_eq!(naive.position_error_m, None);
    assert!(
        warned(&naive, "second opinion read it")
            && warned(&naive, "off by about")
            && warned(&naive, "estimate.position_error_m"),
        "{:?}",
        naive.warnings
    );
}

#[test]
fn a_weak_source_beside_a_strong_one_is_kept_at_25_and_50_to_1() {
    for name in ["weak-beside-strong", "dynamic-range-50"] {
        let r = run(name);
        let truth = r.truth.clone().expect("truth");
        let weak = truth
            .iter()
            .min_by(|a, b| a.strength_uci.total_cmp(&b.strength_uci))
            .expect("two sources");
        let found = r
            .sources
            .iter()
            .find(|s| (s.position[0] - weak.x()).hypot(s.position[1] - weak.y()) < 1.0)
            .unwrap_or_else(|| panic!("{name}: weak source missing from {:?}", r.sources));
        let error = (found.strength_uci / weak.strength_uci - 1.0).abs();
        assert!(
            error < 0.25,
            "{name}: weak source strength {}",
            found.strength_uci
        );
    }
}

#[test]
fn a_weak_source_that_leaves_no_mode_of_its_own_is_found_at_every_particle_count() {
    // Issue 14's survey, seed 5: 30 uCi 3.2 m from 87 uCi. From 1e4 particles up, the
    // particles gave one candidate for the pair, and 6 of 8 sources were found.
    let mission = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/survey40-8src.toml");
    for particles in [1_000, 10_000, 30_000] {
        let r = replay(&ReplayOptions {
            mission: mission.clone(),
            seed: Some(5),
            sets: vec![("filter.particles".into(), particles.to_string())],
            ..ReplayOptions::default()
        })
        .expect("the survey runs");
        assert_eq!(f1(&r), 1.0, "{particles} particles: {:?}", r.sources);
        assert!(
            !warned(&r, "unexplained"),
            "{particles} particles: {:?}",
            r.warnings
        );
    }
}

#[test]
fn a_glitch_is_one_outlier_named_by_its_line_and_does_not_move_the_result() {
    let r = run("glitch");
    assert_eq!(r.input.outliers, 1, "{:?}", r.warnings);
    // Nor do the derived defaults: the strength prior follows the real peak (436 uCi here;
    // taken from the glitch it was 4,864).
    assert!(
        r.params.strength_max_uci < 1000.0,
        "{}",
        r.params.strength_max_uci
    );
    assert!(warned(&r, "line 100"), "{:?}", r.warnings);
    assert!(
        warned(&r, "1 reading treated as an outlier"),
        "{:?}",
        r.warnings
    );
    // The result is the same as without the glitch: both sources within 5 % in strength.
    for t in r.truth.as_ref().expect("truth") {
        let s = r
            .sources
            .iter()
            .find(|s| (s.position[0] - t.x()).hypot(s.position[1] - t.y()) < 0.3)
            .expect("source found");
        assert!(
            (s.strength_uci / t.strength_uci - 1.0).abs() < 0.05,
            "{s:?} vs {t:?}"
        );
    }
    // Without the screen, the glitch costs the result.
    let unscreened = replay(&ReplayOptions {
        mission: scene("glitch"),
        sets: vec![("estimate.outlier_screen".into(), "false".into())],
        ..ReplayOptions::default()
    })
    .expect("runs");
    assert_eq!(unscreened.input.outliers, 0);
    assert!(
        f1(&unscreened) < 1.0 || unscreened.checksum > unscreened.bg_thresh,
        "the glitch should show without the screen: {}",
        unscreened.summary()
    );
}

#[test]
fn a_stuck_channel_is_screened_out_and_counted() {
    let r = run("stuck-channel");
    assert!(r.input.outliers >= 10, "{}", r.input.outliers);
    assert!(warned(&r, "treated as outliers"));
    // The screen takes the zeros beside the sources out, and says they read 0.
    assert!(
        warned(
            &r,
            "of them read 0 counts where their neighbours read a source"
        ),
        "{:?}",
        r.warnings
    );
    assert!(warned(&r, "a detector channel that drops out"));
    // No other scene has a zero the model does not expect.
    for other in ["glitch", "low-detector", "wrong-background"] {
        let r = run(other);
        assert!(!warned(&r, "read 0 counts"), "{other}: {:?}", r.warnings);
    }
}

/// `stuck-channel-6151` is `make_scenes.py --seed 6151`'s stuck channel, held out: before
/// the screen judged a 0 by Poisson's odds, the zeros it left beside the source at (17, 6)
/// read that source 27 % weak and made a 6.6 uCi ghost 2 m from it (F1 0.80).
#[test]
fn a_stuck_channel_beside_a_source_leaves_its_strength_and_no_ghost() {
    let r = run("stuck-channel-6151");
    let score = r.score.as_ref().expect("scenes know their truth");
    assert_eq!((score.f1, r.sources.len()), (1.0, 2), "{}", r.summary());
    let strength_error = score.strength_rel_error.expect("two matched sources");
    assert!(strength_error < 0.05, "{}", r.summary());
    assert!(warned(&r, "treated as outliers"), "{:?}", r.warnings);
}

/// The zeros a stuck channel leaves between sources, where Poisson allows a 0, read the
/// site's 2 cps background low: before they were weighed as dropouts (`engine::dropouts`),
/// 1.34 cps on the suite's scene and 0.00 on seed 6151's, with a warning to set the
/// mission's background to 0.
#[test]
fn a_stuck_channels_zeros_leave_the_background_where_it_is() {
    for name in ["stuck-channel", "stuck-channel-6151"] {
        let r = run(name);
        assert!(
            (r.background_cps - 2.0).abs() < 0.5,
            "{name}: {}",
            r.summary()
        );
        assert!(!warned(&r, "fitted background"), "{name}: {:?}", r.warnings);
    }
}

#[test]
fn a_wrong_background_is_fitted_and_reported() {
    let r = run("wrong-background");
    assert!((r.background_cps - 6.0).abs() < 1.0, "{}", r.background_cps);
    assert!(warned(&r, "fitted background"), "{:?}", r.warnings);
    // Held at the mission's 2 cps, the fit is not told: no background warning, wrong value.
    let fixed = replay(&ReplayOptions {
        mission: scene("wrong-background"),
        sets: vec![("estimate.fit_background".into(), "false".into())],
        ..ReplayOptions::default()
    })
    .expect("runs");
    assert_eq!(fixed.background_cps, 2.0);
}

#[test]
fn a_source_outside_the_area_is_flagged_at_the_boundary_and_not_reported() {
    let r = run("source-outside");
    let edge: Vec<_> = r.candidates.iter().filter(|c| c.at_boundary).collect();
    assert!(!edge.is_empty(), "{:?}", r.candidates);
    assert!(edge.iter().all(|c| c.status != "resolved"));
    assert!(warned(&r, "edge of the area"), "{:?}", r.warnings);
    assert_eq!(r.sources.len(), 1);
}

/// A 10 km diagonal road, a reading every 10 m (5 s), driven twice; one 100 uCi source 6 m
/// off it. No `[area]`: the readings' box is 7 x 7 km, of which the road's reach is under 1 %.
fn diagonal_road(dir: &Path) -> (PathBuf, [f64; 2]) {
    use rand::SeedableRng;
    let (e, bg, strength) = (1e-3, 2.0, 100.0);
    let along = 5000.0 / 2f64.sqrt();
    let off = 6.0 / 2f64.sqrt();
    let truth = [along + off, along - off];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
    let mut text = String::new();
    for pass in 0..2 {
        for i in 0..=1000 {
            let d = 10.0 * i as f64 / 2f64.sqrt();
            let r2 = (d - truth[0]).powi(2) + (d - truth[1]).powi(2) + 1.0;
            let mean = 5.0 * (bg + e * 3.7e4 * strength / r2);
            let counts = radloc::sim::poisson_count(mean, &mut rng);
            let t = pass as f64 * 6000.0 + 5.0 * i as f64;
            text.push_str(&format!(
                "{{\"t\":{t},\"x\":{d},\"y\":{d},\"z\":1.0,\"counts\":{counts},\"dwell_s\":5.0,\"pass\":{pass}}}\n"
            ));
        }
    }
    std::fs::write(dir.join("road.ndjson"), text).unwrap();
    let mission = dir.join("road.toml");
    std::fs::write(
        &mission,
        "name = \"diagonal-road\"\nseed = 1\n[detector]\nefficiency = 1e-3\nbackground_cps = 2.0\nheight_m = 1.0\n[readings]\nfile = \"road.ndjson\"\n",
    )
    .unwrap();
    (mission, truth)
}

#[test]
fn a_source_beside_a_long_road_without_an_area_is_found_by_particles_kept_to_the_road() {
    let dir = tempfile::tempdir().unwrap();
    let (mission, truth) = diagonal_road(dir.path());
    let r = replay(&ReplayOptions {
        mission,
        ..ReplayOptions::default()
    })
    .unwrap();
    assert_eq!(r.sources.len(), 1, "{}", r.summary());
    let s = &r.sources[0];
    // Readings on a straight line cannot tell the source from its mirror across the road.
    let mirror = [truth[1], truth[0]];
    let off = |t: [f64; 2]| (s.position[0] - t[0]).hypot(s.position[1] - t[1]);
    assert!(off(truth).min(off(mirror)) < 1.0, "{:?}", s.position);
    assert!(
        (s.strength_uci / 100.0 - 1.0).abs() < 0.15,
        "{}",
        s.strength_uci
    );
    // Spread over the whole box, 200,000 particles are 2 per fusion range and the noise
    // between them makes dozens of candidates; along the road there are none or one
    // (measured: one at seed 1 since the update draws its jitter per chunk).
    assert!(
        !warned(&r, "particles per fusion range"),
        "{:?}",
        r.warnings
    );
    let rejected = r
        .candidates
        .iter()
        .filter(|c| c.status == "rejected")
        .count();
    assert!(rejected <= 2, "{rejected} rejected: {}", r.summary());
}
