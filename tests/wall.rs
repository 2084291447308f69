//! Bulk sources (the paper's Fig. 7): `missions/fig7-wall.toml`, a 6 m uniform line source
//! (150 uCi) beside a 60 uCi point. The wall must come out as one line, not a row of points.

mod common;

use radloc::app::replay::{ReplayOptions, replay};

#[test]
fn the_wall_is_one_line_source_with_its_ends_and_strength_beside_the_point() {
    for seed in 1..=5 {
        let r = replay(&ReplayOptions {
            mission: common::mission("fig7-wall.toml"),
            seed: Some(seed),
            ..ReplayOptions::default()
        })
        .expect("the wall mission runs");
        let lines: Vec<_> = r.sources.iter().filter(|s| s.kind == "line").collect();
        assert_eq!(lines.len(), 1, "seed {seed}: {:?}", r.sources);
        let [a, b] = lines[0].ends.clone().expect("a line has ends");
        let (lo, hi) = if a[0] < b[0] { (a, b) } else { (b, a) };
        for (end, want) in [(&lo, [4.0, 12.0]), (&hi, [10.0, 12.0])] {
            let d = (end[0] - want[0]).hypot(end[1] - want[1]);
            assert!(
                d < 1.0,
                "seed {seed}: end {end:?} is {d:.2} m from {want:?}"
            );
        }
        let rel = (lines[0].strength_uci / 150.0 - 1.0).abs();
        assert!(rel < 0.25, "seed {seed}: total {}", lines[0].strength_uci);
        let points: Vec<_> = r.sources.iter().filter(|s| s.kind == "point").collect();
        assert_eq!(
            points.len(),
            1,
            "seed {seed}: a point on the wall? {:?}",
            r.sources
        );
        let p = &points[0].position;
        assert!((p[0] - 15.0).hypot(p[1] - 5.0) < 0.5, "seed {seed}: {p:?}");
        assert!(
            !r.warnings.iter().any(|w| w.contains("in a row")),
            "seed {seed}: {:?}",
            r.warnings
        );
    }
}

#[test]
fn without_line_models_the_wall_is_a_row_of_points_and_unknown_models_are_refused() {
    let r = replay(&ReplayOptions {
        mission: common::mission("fig7-wall.toml"),
        sets: vec![("estimate.source_models".into(), "[\"point\"]".into())],
        ..ReplayOptions::default()
    })
    .expect("runs");
    assert!(r.sources.iter().all(|s| s.kind == "point"));
    assert!(r.sources.len() >= 3, "{:?}", r.sources);
    // The row is said, with how to test for a line; with lines among the models it is not.
    let row = |w: &String| w.contains("lie in a row") && w.contains("source_models");
    assert!(r.warnings.iter().any(row), "{:?}", r.warnings);
    for (value, needle) in [
        ("[\"point\", \"blob\"]", "blob"),
        ("[\"line\"]", "must include"),
    ] {
        let out = common::radloc(&[
            "replay",
            common::mission("fig7-wall.toml").to_str().unwrap(),
            "--no-tui",
            "--no-log",
            "--set",
            &format!("estimate.source_models={value}"),
        ]);
        assert_eq!(out.status.code(), Some(2), "{value}");
        let err = common::stderr(&out);
        assert!(
            err.contains("source_models") && err.contains(needle),
            "{value}: {err}"
        );
    }
}

#[test]
fn point_sources_near_each_other_but_not_in_a_row_are_not_said_to_be_one() {
    // Table I's four sources include pairs within 1.5 fusion ranges: a pair is no row.
    for name in ["table1-4src.toml", "table1-3src.toml"] {
        let r = replay(&ReplayOptions {
            mission: common::mission(name),
            ..ReplayOptions::default()
        })
        .expect("runs");
        assert!(
            !r.warnings.iter().any(|w| w.contains("in a row")),
            "{name}: {:?}",
            r.warnings
        );
    }
}
