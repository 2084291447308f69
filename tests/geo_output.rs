//! Results on a map: a real bGeigie drive replayed with a detector preset gives the report's
//! `geo.origin` and `detector`, and `--geojson` writes the path and readings in WGS84 at the
//! log's own coordinates; a simulated bGeigie survey puts its sources' `lat`/`lon` where
//! they are; geographic readings outside a metric `[area]` are exit 2 naming `area`.

mod common;

use std::path::Path;

use common::{mission, radloc, read_json, replay_readings, stderr, warned};

fn fukushima_log() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/safecast/logs/8_safecast-20120701-094111.log")
}

/// Degrees of a bGeigie `DDMM.MMMM` field, parsed here independently of radloc.
fn degrees(field: &str, hemisphere: &str) -> f64 {
    let v: f64 = field.parse().unwrap();
    let d = (v.abs() / 100.0).trunc();
    let x = d + (v.abs() - 100.0 * d) / 60.0;
    if hemisphere == "S" || hemisphere == "W" || v < 0.0 {
        -x
    } else {
        x
    }
}

#[test]
fn a_real_drive_is_reported_and_drawn_at_its_own_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let (report, geojson) = (dir.path().join("r.json"), dir.path().join("d.geojson"));
    let log = dir.path().join("drive.mcap");
    let out = radloc(&[
        "replay",
        mission("safecast-fukushima.toml").to_str().unwrap(),
        "--no-tui",
        "--log",
        log.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--geojson",
        geojson.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let first = std::fs::read_to_string(fukushima_log())
        .unwrap()
        .lines()
        .find(|l| l.starts_with("$B") && l.split(',').nth(12) == Some("A"))
        .unwrap()
        .to_string();
    let f: Vec<&str> = first.split(',').collect();
    let (lat, lon) = (degrees(f[7], f[8]), degrees(f[9], f[10]));
    let r = read_json(&report);
    let origin = &r["geo"]["origin"];
    assert!((origin[0].as_f64().unwrap() - lat).abs() < 1e-9, "{origin}");
    assert!((origin[1].as_f64().unwrap() - lon).abs() < 1e-9, "{origin}");
    assert_eq!(r["detector"]["preset"], "bgeigie-nano");
    assert!(r["detector"]["background_usv_h"].as_f64().unwrap() > 0.0);
    let g = read_json(&geojson);
    assert_eq!(g["type"], "FeatureCollection");
    let features = g["features"].as_array().unwrap();
    let points: Vec<&serde_json::Value> = features
        .iter()
        .filter(|f| f["properties"]["kind"] == "reading")
        .collect();
    assert_eq!(
        points.len() as u64,
        r["input"]["readings"].as_u64().unwrap()
    );
    // The first reading is drawn where the log says it was, to 1 cm.
    let c = &points[0]["geometry"]["coordinates"];
    assert!((c[0].as_f64().unwrap() - lon).abs() < 1e-7, "{c}");
    assert!((c[1].as_f64().unwrap() - lat).abs() < 1e-7, "{c}");
    let counts: u64 = f[4].parse().unwrap();
    assert_eq!(points[0]["properties"]["counts"], counts);
    assert_eq!(points[0]["properties"]["cpm"], counts as f64 * 12.0);
    assert!(points[0]["properties"]["usv_h"].as_f64().is_some());
    let path = features
        .iter()
        .find(|f| f["properties"]["kind"] == "path")
        .unwrap();
    assert_eq!(path["geometry"]["type"], "LineString");
    // The drive leaves counts the point model cannot explain: the map is drawn too.
    let cells: Vec<&serde_json::Value> = features
        .iter()
        .filter(|f| f["properties"]["kind"] == "map_cell")
        .collect();
    assert!(!cells.is_empty());
    assert_eq!(cells[0]["geometry"]["type"], "Polygon");
    assert!(cells[0]["properties"]["intensity_uci_m2"].as_f64().unwrap() > 0.0);
    assert!(r["map"]["cells"].as_array().is_some_and(|c| !c.is_empty()));
    assert!(warned(&r, "contamination map"), "{}", r["warnings"]);
    // The log carries the origin and one fix per reading for Foxglove's Map panel.
    let inspect = radloc(&["inspect", log.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&inspect.stdout);
    assert!(
        text.contains(&format!("metadata geo: origin_lat {lat}")),
        "{text}"
    );
    let fixes = text
        .lines()
        .find(|l| l.starts_with("/robot/fix"))
        .and_then(|l| l.split_whitespace().nth(2))
        .and_then(|n| n.parse::<u64>().ok());
    assert_eq!(fixes, r["input"]["readings"].as_u64(), "{text}");
    // And the map as a foxglove.Grid of intensity and sd: every reported cell's intensity
    // is in it, the strongest one at the peak.
    let log = radloc::log::reader::read_log(&log, &|t| t == "/estimator/contamination").unwrap();
    assert_eq!(log.channels["/estimator/contamination"].count, 1);
    let grid: serde_json::Value = serde_json::from_slice(&log.messages[0].data).unwrap();
    use base64::Engine as _;
    let data = base64::engine::general_purpose::STANDARD
        .decode(grid["data"].as_str().unwrap())
        .unwrap();
    let columns = grid["column_count"].as_u64().unwrap() as usize;
    assert_eq!(grid["cell_stride"], 8);
    assert_eq!(data.len() % (columns * 8), 0);
    let intensities: Vec<f32> = data
        .chunks_exact(8)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let peak = intensities
        .iter()
        .copied()
        .filter(|q| !q.is_nan())
        .fold(0f32, f32::max);
    assert_eq!(peak, r["map"]["peak_uci_m2"].as_f64().unwrap() as f32);
    let cell = grid["cell_size"]["x"].as_f64().unwrap();
    let (x0, y0) = (
        grid["pose"]["position"]["x"].as_f64().unwrap(),
        grid["pose"]["position"]["y"].as_f64().unwrap(),
    );
    for c in r["map"]["cells"].as_array().unwrap().iter().step_by(501) {
        let (x, y) = (c["x"].as_f64().unwrap(), c["y"].as_f64().unwrap());
        let at = ((y - y0) / cell) as usize * columns + ((x - x0) / cell) as usize;
        assert_eq!(
            intensities[at],
            c["intensity_uci_m2"].as_f64().unwrap() as f32,
            "{c}"
        );
    }
}

#[test]
fn a_real_drive_that_resolves_nothing_says_below_what_strength_a_source_would_go_unreported() {
    // Pasadena, 1,700 bGeigie readings at background, about 32 m apart: no source, and no
    // weak one could have been found; the summary must not let "0 sources" read as clean.
    let drive =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/safecast/logs/2_028-0523.LOG");
    let (out, r) = replay_readings(&mission("safecast-fukushima.toml"), &drive);
    assert_eq!(r["sources"].as_array().map(Vec::len), Some(0));
    let thresh = format!(
        "estimate.source_thresh_uci {:.1} uCi",
        r["params"]["source_thresh_uci"].as_f64().unwrap()
    );
    assert!(warned(&r, &thresh), "{}", r["warnings"]);
    let summary = common::stdout(&out);
    assert!(
        summary
            .lines()
            .any(|l| l.starts_with("warning: no source resolved") && l.contains(&thresh)),
        "{summary}"
    );
}

/// A bGeigie sentence (NMEA checksum) at `lat`, `lon` with `cpb` counts, `i` seconds in.
#[test]
fn a_flight_whose_background_changes_with_altitude_is_not_taken_for_a_channel_dropping_out() {
    // The flight's one background (6.5 cps, fitted over mostly airborne readings) expects no
    // zeros; on the ground, at 25 CPM, 90 readings read 0. Their neighbours' rate expects
    // them: no dropout is said.
    let log =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/safecast/logs/204-0920.LOG");
    let (_, r) = common::replay_readings(&mission("safecast-fukushima.toml"), &log);
    assert!(
        r["background_cps"].as_f64().is_some_and(|b| b > 3.0),
        "{}",
        r["background_cps"]
    );
    assert!(!warned(&r, "read 0 counts"), "{}", r["warnings"]);
}

fn sentence(i: u32, lat: f64, lon: f64, cpb: u64) -> String {
    let dm = |v: f64| {
        let d = v.abs().trunc();
        format!("{:.4}", d * 100.0 + (v.abs() - d) * 60.0)
    };
    let (h, m, s) = (i / 3600, (i / 60) % 60, i % 60);
    let body = format!(
        "BNRDD,300,2012-07-01T{:02}:{:02}:{:02}Z,{},{cpb},100,A,{},N,{},E,10.0,A,9,100",
        10 + h,
        m,
        s,
        cpb * 12,
        dm(lat),
        dm(lon)
    );
    let sum = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{sum:02X}")
}

#[test]
fn a_source_found_in_geographic_readings_is_reported_at_its_latitude_and_longitude() {
    // A 40 m square walked on a 2 m grid four times about 37.40 N 140.90 E; a source at
    // 20 m east and 10 m north of the south-west corner (the first fix).
    let (lat0, lon0) = (37.40, 140.90);
    let m_per_deg_lat = 110_989.0;
    let m_per_deg_lon = 88_527.0;
    let (sx, sy, strength) = (20.0, 10.0, 200.0);
    let efficiency = 5.16e-7;
    let mut lines = Vec::new();
    let mut i = 0;
    for _pass in 0..4 {
        for gy in 0..=20 {
            for gx in 0..=20 {
                let (x, y) = (2.0 * gx as f64, 2.0 * gy as f64);
                let r2 = (x - sx).powi(2) + (y - sy).powi(2) + 1.0;
                let mean = 5.0 * (0.557 + 3.7e4 * efficiency * strength / r2);
                // Deterministic counts at the expected value keep the test exact.
                let cpb = mean.round() as u64;
                lines.push(sentence(
                    i,
                    lat0 + y / m_per_deg_lat,
                    lon0 + x / m_per_deg_lon,
                    cpb,
                ));
                i += 5;
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    let log = dir.join("walk.log");
    std::fs::write(&log, lines.join("\n") + "\n").unwrap();
    let mission_file = dir.join("walk.toml");
    std::fs::write(
        &mission_file,
        "name = \"walk\"\n[detector]\npreset = \"bgeigie-nano\"\n[readings]\nfile = \"walk.log\"\n",
    )
    .unwrap();
    let report = dir.join("r.json");
    let run = || {
        radloc(&[
            "replay",
            mission_file.to_str().unwrap(),
            "--no-tui",
            "--no-log",
            "--report",
            report.to_str().unwrap(),
        ])
    };
    // One reading's detection limit (the default source_thresh) is over this source: the
    // report says so instead of leaving it silently a candidate.
    let out = run();
    assert!(out.status.success(), "{}", stderr(&out));
    let r = read_json(&report);
    assert_eq!(r["sources"].as_array().map(Vec::len), Some(0));
    assert!(
        warned(&r, "lower estimate.source_thresh_uci"),
        "{}",
        r["warnings"]
    );
    std::fs::write(
        &mission_file,
        "name = \"walk\"\n[detector]\npreset = \"bgeigie-nano\"\n[estimate]\nsource_thresh_uci = 50.0\n[readings]\nfile = \"walk.log\"\n",
    )
    .unwrap();
    let out = run();
    assert!(out.status.success(), "{}", stderr(&out));
    let r = read_json(&report);
    let sources = r["sources"].as_array().unwrap();
    assert_eq!(sources.len(), 1, "{}", r["sources"]);
    let (lat, lon) = (
        sources[0]["lat"].as_f64().unwrap(),
        sources[0]["lon"].as_f64().unwrap(),
    );
    let north_m = (lat - (lat0 + sy / m_per_deg_lat)) * m_per_deg_lat;
    let east_m = (lon - (lon0 + sx / m_per_deg_lon)) * m_per_deg_lon;
    assert!(
        north_m.hypot(east_m) < 0.5,
        "{east_m} m east, {north_m} m north"
    );
}

#[test]
fn geographic_readings_outside_a_metric_area_are_exit_2_naming_area() {
    let dir = tempfile::tempdir().unwrap();
    let mission_file = dir.path().join("m.toml");
    std::fs::write(
        &mission_file,
        format!(
            "[area]\nmin = [37.0, 140.0]\nmax = [38.0, 141.0]\n[detector]\npreset = \"bgeigie-nano\"\n[readings]\nfile = \"{}\"\n",
            fukushima_log().display()
        ),
    )
    .unwrap();
    let out = radloc(&[
        "replay",
        mission_file.to_str().unwrap(),
        "--no-tui",
        "--no-log",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("`area` does not contain"),
        "{}",
        stderr(&out)
    );
    assert!(stderr(&out).contains("not degrees"), "{}", stderr(&out));
}
