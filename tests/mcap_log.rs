//! MCAP logs end to end: a console session's log holds every channel, replays to the same
//! result with its commands, survives SIGKILL, and is finished properly on SIGTERM.
//! The session log is left in target/test-logs/ for .ci/run's independent Python check.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use common::{mission, radloc, read_json, stderr, stdout};
use radloc::app::replay::{LogTarget, ReplayOptions, open_recorder, prepare, replay_logged};
use radloc::app::session::{Command, ReplaySetup, Session};
use radloc::engine::Localizer;
use radloc::log::reader::read_log;

fn test_logs() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-logs");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The recorded survey with three bad lines in it.
fn dirty_readings(dir: &Path) -> PathBuf {
    let good = std::fs::read_to_string(mission("recorded-survey.ndjson")).unwrap();
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    lines.insert(5, r#"{"x": 1.0, "y": 2.0, "counts": -5}"#.into());
    lines.insert(40, "not json".into());
    lines.insert(90, r#"{"x": 1.0, "counts": 3}"#.into());
    let path = dir.join("dirty.ndjson");
    std::fs::write(&path, lines.join("\n")).unwrap();
    path
}

fn wait_until(session: &Session, what: impl Fn(&radloc::app::view::EngineView) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !what(&session.latest().1) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_session_log_has_every_channel_and_replays_to_the_same_sources_with_its_commands() {
    let dir = tempfile::tempdir().unwrap();
    let log_path = test_logs().join("session.mcap");
    let opts = ReplayOptions {
        mission: mission("recorded-survey.toml"),
        readings: Some(dirty_readings(dir.path())),
        log: LogTarget::File(log_path.clone()),
        log_points: 500,
        ..ReplayOptions::default()
    };
    let prep = prepare(&opts).unwrap();
    let recorder = open_recorder(&prep, &opts).unwrap();
    let session = Session::start_replay(ReplaySetup {
        engine: Localizer::new(prep.config.clone()),
        passes: prep.passes.clone(),
        mission: prep.mission.name.clone(),
        truth: prep.truth.clone(),
        map_plan: radloc::app::map_fit::MapPlan::of(&prep.mission),
        cps_per_usv_h: prep.mission.detector.preset.map(|p| p.cps_per_usv_h),
        speed: 1000.0,
        rejected: prep.input.rejected,
        events: Vec::new(),
        publish_every: Duration::from_millis(5),
        recorder,
        schedule: Default::default(),
        ending: radloc::app::session::Ending::Console,
    });
    // Mid-survey: pause, widen the bandwidth, relabel, resume; after the end: relabel again.
    wait_until(&session, |v| v.stats.readings >= 60);
    session.send(Command::SetPaused(true));
    let mut params = session.latest().1.params.clone();
    params.bandwidth_m *= 1.5;
    params.confidence_thresh = 0.4;
    session.send(Command::SetParams(Box::new(params)));
    session.send(Command::Relabel);
    session.send(Command::SetPaused(false));
    wait_until(&session, |v| v.finished);
    session.send(Command::Relabel);
    wait_until(&session, |v| v.stats.estimates >= 3);
    let live = session.finish().unwrap();
    let live_sources: Vec<_> = live.resolved().to_vec();
    assert!(!live_sources.is_empty());

    let log = read_log(&log_path, &|_| false).unwrap();
    assert!(log.complete, "{:?}", log.stopped);
    // `/robot/fix` is for geographic readings only, `/estimator/contamination` for surveys
    // whose map was fitted (tests/geo_output.rs checks both).
    for (topic, _) in radloc::log::schemas::CHANNELS
        .iter()
        .filter(|(t, _)| !["/robot/fix", "/estimator/contamination"].contains(t))
    {
        assert!(
            log.channels.get(*topic).is_some_and(|c| c.count > 0),
            "no messages on {topic}"
        );
    }
    assert_eq!(log.channels["/rad/reading"].count, 160);
    assert_eq!(log.channels["/rad/rejected"].count, 3);
    assert!(log.attachment("mission.toml").is_some());

    // Replaying the log with its commands reproduces the session; the library and CLI agree.
    let again = replay_logged(&ReplayOptions {
        mission: log_path.clone(),
        with_commands: true,
        log: LogTarget::Off,
        ..ReplayOptions::default()
    })
    .unwrap();
    let replayed: Vec<_> = again
        .report
        .sources
        .iter()
        .map(|s| (s.position.clone(), s.strength_uci))
        .collect();
    let expected: Vec<_> = radloc::report::Report::new(radloc::report::RunFacts {
        mission: "",
        seed: 0,
        params: live.params(),
        outcome: &live.outcome(),
        passes: 0,
        runtime_s: 0.0,
        input: Default::default(),
        score: None,
        truth: None,
        warnings: Vec::new(),
    })
    .sources
    .iter()
    .map(|s| (s.position.clone(), s.strength_uci))
    .collect();
    assert_eq!(replayed, expected);
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        log_path.to_str().unwrap(),
        "--no-tui",
        "--with-commands",
        "--no-log",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        read_json(&report)["params"]["bandwidth_m"],
        serde_json::json!(live.params().bandwidth_m)
    );
}

#[test]
fn inspect_lists_channels_resolved_sources_and_parameter_changes() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("f5.mcap");
    let out = radloc(&[
        "replay",
        mission("fig5-three-sources.toml").to_str().unwrap(),
        "--no-tui",
        "--log",
        log.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains(&format!("log: {}", log.display())));
    let out = radloc(&["inspect", log.to_str().unwrap()]);
    let text = stdout(&out);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(text.contains("complete"), "{text}");
    assert!(
        text.contains("/rad/reading") && text.contains("300"),
        "{text}"
    );
    assert!(text.contains("resolved sources at the end: 3"), "{text}");
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, "hello").unwrap();
    let out = radloc(&["inspect", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("not an MCAP"));
}

/// A headless run long enough to be interrupted: 1e6 particles on the Table I square, 40
/// passes (tens of seconds; 4 passes now end in about a second).
fn long_run(log: &Path) -> std::process::Child {
    Process::new(env!("CARGO_BIN_EXE_radloc"))
        .args([
            "replay",
            mission("table1-4src.toml").to_str().unwrap(),
            "--no-tui",
            "--set",
            "filter.particles=1000000",
            "--set",
            "simulate.passes=40",
            "--log",
            log.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait_for_readings(log: &Path, at_least: u64) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        if let Ok(l) = read_log(log, &|_| false)
            && l.channels
                .get("/rad/reading")
                .is_some_and(|c| c.count >= at_least)
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_log_killed_with_sigkill_still_reads_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("killed.mcap");
    let mut child = long_run(&log);
    wait_for_readings(&log, 20);
    std::thread::sleep(Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();
    let contents = read_log(&log, &|_| false).unwrap();
    assert!(!contents.complete);
    assert!(contents.channels["/rad/reading"].count >= 20);
    // The file ends with the stand-in trailer of its last flush (DataEnd, a footer without
    // a summary, the magic), which is what lets readers that start from the footer read it.
    let bytes = std::fs::read(&log).unwrap();
    assert_eq!(&bytes[bytes.len() - 8..], b"\x89MCAP0\r\n");
    let stopped = contents.stopped.clone().unwrap_or_default();
    assert!(stopped.contains("last flush"), "{stopped}");
    // Left for .ci/run's check with Python mcap's default reader.
    let keep = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-logs");
    std::fs::create_dir_all(&keep).unwrap();
    std::fs::copy(&log, keep.join("killed.mcap")).unwrap();
    let out = radloc(&["inspect", log.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(stdout(&out).contains("INCOMPLETE"), "{}", stdout(&out));
    let out = radloc(&["replay", log.to_str().unwrap(), "--no-tui", "--no-log"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("resolved"), "{}", stdout(&out));
    // Replaying it says it is truncated.
    assert!(stdout(&out).contains("is truncated"), "{}", stdout(&out));
}

#[test]
fn sigterm_stops_a_headless_run_and_finishes_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("term.mcap");
    let mut child = long_run(&log);
    wait_for_readings(&log, 20);
    Process::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let contents = read_log(&log, &|_| false).unwrap();
    assert!(contents.complete, "{:?}", contents.stopped);
}
