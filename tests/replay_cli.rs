//! `radloc replay` and `radloc simulate` end to end: the report contract, determinism, and
//! what bad input does.

mod common;

use common::{mission, radloc, read_json, stderr, stdout, warned};

#[test]
fn replay_of_fig5_resolves_its_three_sources_and_writes_the_contract_report() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--no-tui",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("resolved 3 sources"),
        "{}",
        stdout(&out)
    );
    let r = read_json(&report);
    for key in [
        "sources",
        "candidates",
        "iterations",
        "time_steps",
        "readings",
        "runtime_s",
        "score",
        "input",
    ] {
        assert!(r.get(key).is_some(), "report lacks `{key}`: {r}");
    }
    let sources = r["sources"].as_array().unwrap();
    assert_eq!(sources.len(), 3);
    for s in sources {
        assert_eq!(s["position"].as_array().unwrap().len(), 2);
        assert!(s["strength_uci"].as_f64().unwrap() > 0.0);
        assert!(s["confidence"].as_f64().unwrap() >= 0.3);
    }
    let c = &r["candidates"][0];
    assert!(c["support"].as_u64().is_some() && c["status"].as_str().is_some());
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0));
    assert!(r["score"]["position_rmse_m"].as_f64().unwrap() < 0.2);
    assert_eq!(
        r["input"],
        serde_json::json!({"lines": 300, "readings": 300, "rejected": 0, "outliers": 0})
    );
    // A clean simulated survey: nothing to warn about, a background near the truth.
    assert_eq!(r["warnings"], serde_json::json!([]));
    assert!(
        (r["background_cps"].as_f64().unwrap() - 2.0).abs()
            < 3.0 * r["background_sd_cps"].as_f64().unwrap()
    );
    assert_eq!(r["readings"].as_u64(), Some(300));
    assert_eq!(r["time_steps"].as_u64(), Some(3));
}

#[test]
fn the_same_mission_and_seed_give_identical_reports_but_for_the_runtime() {
    let dir = tempfile::tempdir().unwrap();
    let mut reports = Vec::new();
    for i in 0..2 {
        let path = dir.path().join(format!("r{i}.json"));
        let out = radloc(&[
            "replay",
            mission("table1-4src.toml").to_str().unwrap(),
            "--report",
            path.to_str().unwrap(),
            "--seed",
            "5",
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let mut r = read_json(&path);
        r.as_object_mut().unwrap().remove("runtime_s");
        reports.push(serde_json::to_string(&r).unwrap());
    }
    assert_eq!(reports[0], reports[1]);
    let other = dir.path().join("other.json");
    radloc(&[
        "replay",
        mission("table1-4src.toml").to_str().unwrap(),
        "--report",
        other.to_str().unwrap(),
        "--seed",
        "6",
    ]);
    assert_ne!(
        read_json(&other)["truth"],
        serde_json::from_str::<serde_json::Value>(&reports[0]).unwrap()["truth"]
    );
}

#[test]
fn reports_are_identical_for_any_thread_count_but_for_the_runtime() {
    // 1e5 particles: past the clustering's sample and binning thresholds, where the work is
    // split across threads.
    let dir = tempfile::tempdir().unwrap();
    let mut reports = Vec::new();
    for threads in ["1", "2", "4"] {
        let path = dir.path().join(format!("r{threads}.json"));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_radloc"))
            .args([
                "replay",
                mission("table1-4src.toml").to_str().unwrap(),
                "--no-log",
                "--report",
                path.to_str().unwrap(),
                "--set",
                "filter.particles=100000",
            ])
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        let mut r = read_json(&path);
        r.as_object_mut().unwrap().remove("runtime_s");
        reports.push((threads, serde_json::to_string(&r).unwrap()));
    }
    for (threads, r) in &reports[1..] {
        assert_eq!(r, &reports[0].1, "{threads} threads against 1");
    }
}

#[test]
fn simulate_then_replay_from_the_file_matches_the_in_memory_run() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fig5.ndjson");
    let m = mission("fig5-three-sources.toml");
    let out = radloc(&[
        "simulate",
        m.to_str().unwrap(),
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("300 readings (3 passes)"));
    let (a, b) = (dir.path().join("a.json"), dir.path().join("b.json"));
    radloc(&[
        "replay",
        m.to_str().unwrap(),
        "--report",
        a.to_str().unwrap(),
    ]);
    radloc(&[
        "replay",
        m.to_str().unwrap(),
        "--readings",
        file.to_str().unwrap(),
        "--report",
        b.to_str().unwrap(),
    ]);
    assert_eq!(read_json(&a)["sources"], read_json(&b)["sources"]);
}

#[test]
fn csv_readings_with_the_same_column_names_replay() {
    let dir = tempfile::tempdir().unwrap();
    let ndjson = dir.path().join("r.ndjson");
    radloc(&[
        "simulate",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--out",
        ndjson.to_str().unwrap(),
    ]);
    let mut csv = String::from("t,x,y,z,counts,dwell_s,pass\n");
    for line in std::fs::read_to_string(&ndjson).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        csv.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            v["t"], v["x"], v["y"], v["z"], v["counts"], v["dwell_s"], v["pass"]
        ));
    }
    let csv_path = dir.path().join("r.csv");
    std::fs::write(&csv_path, csv).unwrap();
    let report = dir.path().join("c.json");
    let out = radloc(&[
        "replay",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--readings",
        csv_path.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(read_json(&report)["score"]["f1"].as_f64(), Some(1.0));
}

#[test]
fn bad_lines_are_skipped_counted_and_named_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(mission("recorded-survey.ndjson")).unwrap();
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    lines.insert(3, r#"{"x": 1.0, "y": 2.0, "counts": -5}"#.into());
    lines.insert(10, "garbage".into());
    lines.insert(20, r#"{"x": 1.0, "y": 2.0, "counts": 2.5}"#.into());
    let file = dir.path().join("dirty.ndjson");
    std::fs::write(&file, lines.join("\n")).unwrap();
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        mission("recorded-survey.toml").to_str().unwrap(),
        "--readings",
        file.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    for n in ["line 4", "line 11", "line 21"] {
        assert!(err.contains(n), "stderr does not name {n}: {err}");
    }
    let r = read_json(&report);
    let input = &r["input"];
    assert_eq!(
        (
            input["lines"].as_u64(),
            input["readings"].as_u64(),
            input["rejected"].as_u64()
        ),
        (Some(163), Some(160), Some(3))
    );
    // Extension of the contract: the same rejections counted by reason.
    assert_eq!(
        input["rejected_by_reason"],
        serde_json::json!({"`counts` must be a non-negative integer": 2, "unknown format": 1})
    );
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0));
}

#[test]
fn a_bad_line_of_the_missions_own_readings_file_is_named_in_that_file_not_the_mission() {
    // The mission's `[readings] file`, not `--readings`: its line 4 is the readings file's.
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(mission("recorded-survey.ndjson")).unwrap();
    let mut lines: Vec<&str> = good.lines().collect();
    lines.insert(3, "garbage");
    std::fs::write(dir.path().join("dirty.ndjson"), lines.join("\n")).unwrap();
    let text = std::fs::read_to_string(mission("recorded-survey.toml")).unwrap();
    let text = text.replace("recorded-survey.ndjson", "dirty.ndjson");
    let toml = dir.path().join("yard.toml");
    std::fs::write(&toml, text).unwrap();
    let log = dir.path().join("yard.mcap");
    let out = radloc(&[
        "replay",
        toml.to_str().unwrap(),
        "--log",
        log.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("dirty.ndjson line 4: unknown format"), "{err}");
    assert!(!err.contains("yard.toml line"), "{err}");
    // The log's /rad/rejected says the same file.
    let contents = radloc::log::reader::read_log(&log, &|t| t == "/rad/rejected").unwrap();
    let rejected: Vec<serde_json::Value> = contents
        .messages
        .iter()
        .filter(|m| m.topic == "/rad/rejected")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    assert_eq!(rejected.len(), 1);
    assert!(
        rejected[0]["source"]
            .as_str()
            .is_some_and(|s| s.ends_with("dirty.ndjson")),
        "{rejected:?}"
    );
    assert_eq!(rejected[0]["line"], 4);
}

#[test]
fn readings_joined_out_of_time_order_are_said_by_line_and_still_localize() {
    // The survey's second half logged first, as two logs joined in the wrong order: the
    // readings are taken as they come, and the report and the summary say that is not
    // time order, naming the first reading out of it.
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(mission("recorded-survey.ndjson")).unwrap();
    let lines: Vec<&str> = good.lines().collect();
    let (first, second) = lines.split_at(lines.len() / 2);
    let file = dir.path().join("joined.ndjson");
    std::fs::write(&file, [second, first].concat().join("\n")).unwrap();
    let (out, r) = common::replay_readings(&mission("recorded-survey.toml"), &file);
    let said =
        "1 reading is timed before the reading before it (first at line 81: t = 0 after 318)";
    assert!(warned(&r, said), "{}", r["warnings"]);
    assert!(warned(&r, "sort their lines by t"), "{}", r["warnings"]);
    assert!(stderr(&out).contains(said), "{}", stderr(&out));
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0));
    // In time order, nothing is said.
    let (_, r) = common::replay_readings(
        &mission("recorded-survey.toml"),
        &mission("recorded-survey.ndjson"),
    );
    assert!(!warned(&r, "timed before"), "{}", r["warnings"]);
}

/// Run with a mission text and readings text; expect exit status 2 and a one-line message.
#[test]
fn implausible_readings_before_the_fig5_survey_are_rejected_by_line_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let survey = dir.path().join("fig5.ndjson");
    let out = radloc(&[
        "simulate",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--out",
        survey.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let bad = [
        r#"{"x": 5.0, "y": 5.0, "counts": 3, "dwell_s": 1e-300, "pass": 0}"#,
        r#"{"x": 5.0, "y": 5.0, "counts": 3, "dwell_s": 1e300, "pass": 0}"#,
        r#"{"x": 5.0, "y": 5.0, "counts": 1e15, "pass": 0}"#,
    ];
    let text = format!(
        "{}\n{}",
        bad.join("\n"),
        std::fs::read_to_string(&survey).unwrap()
    );
    let dirty = dir.path().join("dirty.ndjson");
    std::fs::write(&dirty, text).unwrap();
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--readings",
        dirty.to_str().unwrap(),
        "--no-log",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    for (line, why) in [
        ("line 1", "implausible `counts`"),
        ("line 2", "implausible `dwell_s`"),
        ("line 3", "implausible `counts`"),
    ] {
        assert!(
            err.lines()
                .any(|l| l.contains(&format!("{line}:")) && l.contains(why)),
            "stderr does not name {line} with {why}: {err}"
        );
    }
    let r = read_json(&report);
    assert_eq!(r["input"]["rejected"].as_u64(), Some(3));
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0));
    assert!(warned(&r, "3 input lines rejected"), "{}", r["warnings"]);
    assert!(stdout(&out).contains("warning: 3 input lines rejected"));
}

fn expect_bad(mission_text: &str, readings_text: Option<&str>, extra: &[&str], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("bad.toml");
    std::fs::write(&m, mission_text).unwrap();
    if let Some(r) = readings_text {
        std::fs::write(dir.path().join("r.ndjson"), r).unwrap();
    }
    let mut args = vec!["replay", m.to_str().unwrap(), "--no-tui"];
    args.extend_from_slice(extra);
    let out = radloc(&args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "stderr lacks `{n}`: {err}");
    }
}

const GOOD: &str = "[area]\nmin = [0.0, 0.0]\nmax = [10.0, 10.0]\n[detector]\nefficiency = 1e-3\nbackground_cps = 2.0\n[readings]\nfile = \"r.ndjson\"\n";
const READINGS: &str =
    "{\"x\": 1.0, \"y\": 1.0, \"counts\": 5}\n{\"x\": 2.0, \"y\": 1.0, \"counts\": 7}\n";

#[test]
fn a_missing_mission_file_is_exit_2_naming_it() {
    let out = radloc(&["replay", "missions/no-such-mission.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("no-such-mission.toml"));
}

#[test]
fn a_frame_rate_that_is_not_a_positive_number_is_exit_2_naming_fps() {
    // `--fps nan` panicked in the console: a NaN frame time.
    let fig5 = mission("fig5-three-sources.toml");
    for fps in ["nan", "0", "-3", "inf"] {
        let fps_arg = format!("--fps={fps}");
        let out = radloc(&["replay", fig5.to_str().unwrap(), "--no-log", &fps_arg]);
        assert_eq!(out.status.code(), Some(2), "{fps}: {}", stderr(&out));
        assert!(stderr(&out).contains("--fps"), "{fps}: {}", stderr(&out));
    }
}

#[test]
fn malformed_toml_unknown_keys_and_wrong_types_are_exit_2_naming_the_key() {
    expect_bad(
        "[area\nmin = [0.0]",
        Some(READINGS),
        &[],
        &["bad.toml", "line"],
    );
    expect_bad(
        &GOOD.replace("[detector]", "[detector]\nefficency = 1.0"),
        Some(READINGS),
        &[],
        &["bad.toml", "efficency"],
    );
    expect_bad(
        &format!("{GOOD}[filter]\nparticles = \"lots\"\n"),
        Some(READINGS),
        &[],
        &["bad.toml", "particles"],
    );
    expect_bad(
        GOOD,
        Some(READINGS),
        &["--set", "filter.fusion_rnge_m=3"],
        &["fusion_rnge_m"],
    );
    // A wrong method is told the right ones.
    expect_bad(
        &format!("{GOOD}[estimate]\nmethod = \"mean-shift\"\n"),
        Some(READINGS),
        &[],
        &[
            "bad.toml",
            "line 10",
            "unknown variant `mean-shift`, expected one of `refit`, `paper`, `naive`, `map`",
        ],
    );
    expect_bad(
        GOOD,
        Some(READINGS),
        &["--set", "estimate.method=ml"],
        &["estimate.method", "unknown variant `ml`"],
    );
}

#[test]
fn empty_or_inverted_areas_and_zero_particles_are_exit_2() {
    expect_bad(
        &GOOD.replace("max = [10.0, 10.0]", "max = [0.0, 10.0]"),
        Some(READINGS),
        &[],
        &["bad.toml", "area"],
    );
    expect_bad(
        &GOOD.replace("max = [10.0, 10.0]", "max = [-5.0, 10.0]"),
        Some(READINGS),
        &[],
        &["area", "inverted"],
    );
    expect_bad(
        GOOD,
        Some(READINGS),
        &["--set", "filter.particles=0"],
        &["bad.toml", "filter.particles"],
    );
}

#[test]
fn a_readings_file_without_a_valid_line_is_exit_2_naming_the_file_and_line() {
    let bad = "{\"x\": 1.0, \"y\": 1.0, \"counts\": -1}\n{\"x\": NaN, \"y\": 1.0, \"counts\": 3}\n{\"x\": 1e999, \"y\": 1.0, \"counts\": 3}\n";
    expect_bad(
        GOOD,
        Some(bad),
        &[],
        &[
            "r.ndjson",
            "no valid reading",
            "line 1",
            "non-negative integer",
        ],
    );
    expect_bad(GOOD, Some(""), &[], &["r.ndjson", "no valid reading"]);
    expect_bad(GOOD, None, &[], &["r.ndjson", "cannot open"]);
}

#[test]
fn a_closed_stdout_costs_the_output_not_the_run() {
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_radloc"))
        .args([
            "replay",
            mission("fig5-three-sources.toml").to_str().unwrap(),
            "--no-tui",
            "--no-log",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("radloc starts");
    // Close the read end before radloc writes its summary: every write gets EPIPE.
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("radloc ends");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
}

#[test]
fn endless_inputs_and_absurd_sizes_are_exit_2_naming_what() {
    let fig5 = mission("fig5-three-sources.toml");
    let fig5 = fig5.to_str().unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["replay", "/dev/zero"], "not a mission file"),
        (&["replay", fig5, "--readings", "/dev/zero"], "no line end"),
        (
            &["replay", fig5, "--set", "simulate.spacing_m=1e-4"],
            "simulate.spacing_m",
        ),
        (
            &["replay", fig5, "--set", "simulate.passes=100000000"],
            "readings",
        ),
        (
            &["replay", fig5, "--set", "filter.particles=50000000"],
            "filter.particles",
        ),
        (
            &[
                "replay",
                fig5,
                "--set",
                "estimate.steps_per_estimate=1000000000",
            ],
            "steps_per_estimate",
        ),
    ];
    for (args, needle) in cases {
        let mut all = args.to_vec();
        all.extend(["--no-tui", "--no-log"]);
        let out = radloc(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(needle), "{args:?}: {}", stderr(&out));
    }
    let t1 = mission("table1-2src.toml");
    for (set, needle) in [
        (
            "simulate.random.count=1000000000000",
            "simulate.random.count",
        ),
        (
            "simulate.random.strength_uci=[1.0, inf]",
            "simulate.random.strength_uci",
        ),
    ] {
        let out = radloc(&[
            "replay",
            t1.to_str().unwrap(),
            "--no-tui",
            "--no-log",
            "--set",
            set,
        ]);
        assert_eq!(out.status.code(), Some(2), "{set}: {}", stderr(&out));
        assert!(stderr(&out).contains(needle), "{set}: {}", stderr(&out));
    }
}

#[test]
fn a_report_through_a_symlink_or_into_a_fifo_leaves_the_node_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("real.json");
    std::fs::write(&real, "old").unwrap();
    let link = dir.path().join("link.json");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let fig5 = mission("fig5-three-sources.toml");
    let out = radloc(&[
        "replay",
        fig5.to_str().unwrap(),
        "--no-tui",
        "--no-log",
        "--report",
        link.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(read_json(&real)["sources"].is_array());
    // A FIFO is written into, not replaced by a file.
    let fifo = dir.path().join("report.fifo");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.map(|s| s.success()).unwrap_or(false) {
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
        };
        let out = radloc(&[
            "replay",
            fig5.to_str().unwrap(),
            "--no-tui",
            "--no-log",
            "--report",
            fifo.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let text = reader.join().unwrap();
        assert!(text.contains("\"sources\""), "{text}");
        use std::os::unix::fs::FileTypeExt as _;
        assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
    }
}

#[test]
fn a_log_that_cannot_be_written_costs_the_log_not_the_result() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--no-tui",
        "--log",
        "/dev/full",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("the log could not be written"),
        "{}",
        stderr(&out)
    );
    let r = read_json(&report);
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0));
    assert!(warned(&r, "log could not be written"), "{r}");
}

#[test]
fn a_log_that_fills_up_during_the_run_is_said_at_once_and_in_the_report() {
    // A 50 KB file-size limit (SIGXFSZ ignored, so writes fail with EFBIG) stands in for a
    // disk that fills up after the log was opened.
    let dir = tempfile::tempdir().unwrap();
    let (log, report) = (dir.path().join("run.mcap"), dir.path().join("r.json"));
    let script = format!(
        "trap '' XFSZ; ulimit -f 100; exec {} replay {} --no-tui --log {} --report {}",
        env!("CARGO_BIN_EXE_radloc"),
        mission("fig5-three-sources.toml").display(),
        log.display(),
        report.display()
    );
    let out = std::process::Command::new("sh")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("stopped being written"), "{err}");
    assert_eq!(
        err.matches("stopped being written").count(),
        1,
        "said once: {err}"
    );
    let r = read_json(&report);
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0));
    assert!(warned(&r, "stopped being written"), "{r}");
}
