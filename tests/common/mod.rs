//! Helpers shared by the end-to-end tests (included with `mod common;`).
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

pub fn radloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_radloc"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("radloc runs")
}

pub fn mission(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("missions")
        .join(name)
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report written"))
        .expect("report is JSON")
}

/// Whether a report's `warnings` has one containing `needle`.
pub fn warned(report: &serde_json::Value, needle: &str) -> bool {
    report["warnings"].as_array().is_some_and(|ws| {
        ws.iter()
            .any(|w| w.as_str().is_some_and(|w| w.contains(needle)))
    })
}

/// `radloc replay MISSION --readings READINGS --no-tui --no-log`, its report written to a
/// temporary file; the run must succeed. Returns its output and the report.
pub fn replay_readings(mission: &Path, readings: &Path) -> (Output, serde_json::Value) {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let report = dir.path().join("r.json");
    let out = radloc(&[
        "replay",
        mission.to_str().expect("a UTF-8 path"),
        "--readings",
        readings.to_str().expect("a UTF-8 path"),
        "--no-tui",
        "--no-log",
        "--report",
        report.to_str().expect("a UTF-8 path"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let r = read_json(&report);
    (out, r)
}

/// Spawn a `radloc stream` command; returns the child and the address it says it listens on
/// (its first stderr line, `listening on tcp://...`). The rest of stderr is drained.
pub fn spawn_listening(mut command: Command) -> (Child, String) {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("radloc starts");
    let mut err = BufReader::new(child.stderr.take().expect("stderr piped"));
    let mut first = String::new();
    err.read_line(&mut first).expect("stderr readable");
    let addr = first
        .trim()
        .rsplit(' ')
        .next()
        .unwrap_or_default()
        .to_string();
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
    (child, addr)
}
