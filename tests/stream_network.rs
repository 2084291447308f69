//! The network listener's bounds end to end: connections beyond the bound are refused and
//! counted, silent ones time out, all of them are served on a few threads, and with
//! `--token-file` only connections that send the token get their readings in.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use common::{mission, read_json, spawn_listening, stderr, warned};

/// Start a headless stream on an ephemeral loopback port under a descriptor limit of
/// `nofile`; returns the child and the `HOST:PORT` it bound.
fn start(report: &Path, nofile: u32, extra: &[&str]) -> (Child, String) {
    let mut command = Command::new("sh");
    command
        .arg("-c")
        .arg(format!("ulimit -n {nofile} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_radloc"))
        .args([
            "stream",
            mission("live-two-sources.toml").to_str().unwrap(),
            "--listen",
            "tcp://127.0.0.1:0",
            "--no-tui",
            "--no-log",
            "--until-idle",
            "3",
            "--report",
            report.to_str().unwrap(),
        ])
        .args(extra);
    let (child, addr) = spawn_listening(command);
    (child, addr.trim_start_matches("tcp://").to_string())
}

fn threads_of(pid: u32) -> usize {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("Threads:"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap()
}

/// Whether the server closed `s` (EOF or reset) within `within`.
fn closed_by_server(s: &mut TcpStream, within: Duration) -> bool {
    s.set_read_timeout(Some(within)).unwrap();
    let mut b = [0u8; 1];
    match s.read(&mut b) {
        Ok(0) => true,
        Ok(_) => false,
        Err(e) => !matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        ),
    }
}

const READING: &str = r#"{"t":1,"x":5,"y":5,"counts":3,"dwell_s":1}"#;

#[test]
#[cfg(target_os = "linux")]
fn connections_beyond_the_bound_are_refused_silent_ones_time_out_and_few_threads_serve_them() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    // 48 descriptors: the bound is 48 - FD_RESERVE = 16 connections.
    let (mut child, addr) = start(&report, 48, &["--connection-timeout", "1"]);
    let mut idle: Vec<TcpStream> = (0..40)
        .map(|_| TcpStream::connect(&addr).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    // One thread per connection would be 40 or more.
    let threads = threads_of(child.id());
    assert!(threads <= 12, "{threads} threads for 40 connections");
    // Those over the bound were closed at once, the rest after the timeout.
    let (mut refused, mut open) = (0, Vec::new());
    for mut s in idle.drain(..) {
        if closed_by_server(&mut s, Duration::from_millis(10)) {
            refused += 1;
        } else {
            open.push(s);
        }
    }
    assert_eq!(refused, 24);
    let started = Instant::now();
    let timed_out = open
        .iter_mut()
        .map(|s| closed_by_server(s, Duration::from_secs(3)))
        .filter(|closed| *closed)
        .count();
    assert_eq!(timed_out, 16, "after {:?}", started.elapsed());
    // The slots are free again: a robot that connects now gets its readings in.
    let mut robot = TcpStream::connect(&addr).unwrap();
    for _ in 0..10 {
        writeln!(robot, "{READING}").unwrap();
    }
    drop(robot);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let r = read_json(&report);
    assert_eq!(r["input"]["readings"], 10, "{}", r["input"]);
    assert_eq!(r["input"]["connections_refused"], 24, "{}", r["input"]);
    assert_eq!(r["input"]["connections_timed_out"], 16, "{}", r["input"]);
    assert_eq!(r["input"]["connections"], 17, "{}", r["input"]);
    assert!(
        warned(&r, "24 TCP connections refused"),
        "{}",
        r["warnings"]
    );
    assert!(
        warned(&r, "16 TCP connections closed after"),
        "{}",
        r["warnings"]
    );
}

#[test]
fn a_stream_no_robot_connected_to_says_so_naming_its_address() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let (mut child, addr) = start(&report, 1024, &[]);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let r = read_json(&report);
    let said = format!(
        "nothing was localized (0 sources says nothing about the site): no robot connected to tcp://{addr}"
    );
    assert!(warned(&r, &said), "{}", r["warnings"]);
}

#[test]
fn feed_to_a_receiver_that_goes_away_says_how_far_it_got() {
    // A receiver that takes one read, then resets the connection: the rehearsal's feed must
    // say where it stopped, so that it can resume there.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let receiver = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut first = [0u8; 4096];
        let _ = s.read(&mut first);
        rustix::net::sockopt::set_socket_linger(&s, Some(Duration::ZERO)).unwrap();
    });
    let dir = tempfile::tempdir().unwrap();
    let lines = dir.path().join("robot.ndjson");
    std::fs::write(&lines, format!("{READING}\n").repeat(200_000)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_radloc"))
        .args(["feed", lines.to_str().unwrap(), "--speed", "0"])
        .args(["--to", &format!("tcp://{addr}")])
        .output()
        .unwrap();
    receiver.join().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let said = stderr(&out);
    let written: u64 = said
        .split(", after ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no line count in: {said}"));
    assert!(written < 200_000, "{said}");
    assert!(said.contains("robot.ndjson were written"), "{said}");
}

fn token_file(dir: &Path, token: &str) -> std::path::PathBuf {
    let path = dir.join("token");
    std::fs::write(&path, format!("{token}\n")).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    path
}

#[test]
fn with_a_token_file_only_connections_sending_the_token_get_readings_in() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let token = token_file(dir.path(), "k3Jq9sLw0pZx7VbN2mRt");
    let (mut child, addr) = start(&report, 1024, &["--token-file", token.to_str().unwrap()]);
    // An intruder sends readings without the token; one sends a wrong token.
    // The server may hang up after the first line, so a later write can fail with a reset:
    // that is the behaviour under test, not an error of the test.
    let mut intruder = TcpStream::connect(&addr).unwrap();
    let _ = intruder.write_all(format!("{READING}\n").repeat(5).as_bytes());
    let mut guesser = TcpStream::connect(&addr).unwrap();
    let _ = guesser.write_all(format!("k3Jq9sLw0pZx7VbN2mRT\n{READING}\n").as_bytes());
    // The robot sends the token first, through `radloc feed --token-file`.
    let lines = dir.path().join("robot.ndjson");
    std::fs::write(&lines, format!("{READING}\n").repeat(7)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_radloc"))
        .args(["feed", lines.to_str().unwrap(), "--speed", "0"])
        .args(["--to", &format!("tcp://{addr}")])
        .args(["--token-file", token.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(closed_by_server(&mut intruder, Duration::from_secs(2)));
    assert!(closed_by_server(&mut guesser, Duration::from_secs(2)));
    drop((intruder, guesser));
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let r = read_json(&report);
    assert_eq!(r["input"]["readings"], 7, "{}", r["input"]);
    assert_eq!(r["input"]["connections_refused"], 2, "{}", r["input"]);
    assert!(warned(&r, "missing or wrong token"), "{}", r["warnings"]);
}

#[test]
fn a_connection_reset_mid_line_is_said_and_keeps_the_readings_before_it() {
    // A robot whose link breaks: five readings, half a sixth, then a reset (RST, as a
    // closed socket with linger 0 sends). Before, the stream ended it without a word.
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let (mut child, addr) = start(&report, 1024, &[]);
    let mut robot = TcpStream::connect(&addr).unwrap();
    let half = &READING[..READING.len() / 2];
    let sent = format!("{READING}\n").repeat(5) + half;
    robot.write_all(sent.as_bytes()).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    rustix::net::sockopt::set_socket_linger(&robot, Some(Duration::ZERO)).unwrap();
    drop(robot);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let r = read_json(&report);
    assert!(!warned(&r, "no reading came in"), "{}", r["warnings"]);
    assert_eq!(r["input"]["readings"], 5, "{}", r["input"]);
    assert_eq!(
        r["input"]["rejected_by_reason"]["read failed"], 1,
        "{}",
        r["input"]
    );
    assert!(warned(&r, "read failed"), "{}", r["warnings"]);
}

#[test]
fn a_short_token_file_or_a_token_on_udp_is_exit_2_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let short = token_file(dir.path(), "tooshort");
    let long = dir.path().join("long");
    std::fs::write(&long, "k3Jq9sLw0pZx7VbN2mRt").unwrap();
    let run = |listen: &str, token: &Path| {
        Command::new(env!("CARGO_BIN_EXE_radloc"))
            .args(["stream", mission("live-two-sources.toml").to_str().unwrap()])
            .args(["--listen", listen, "--no-tui", "--no-log"])
            .args(["--token-file", token.to_str().unwrap()])
            .output()
            .unwrap()
    };
    let out = run("tcp://127.0.0.1:0", &short);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(short.to_str().unwrap()),
        "{}",
        stderr(&out)
    );
    assert!(stderr(&out).contains("at least 16"), "{}", stderr(&out));
    let out = run("udp://127.0.0.1:0", &long);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("--token-file needs --listen tcp"),
        "{}",
        stderr(&out)
    );
    let out = run("tcp://127.0.0.1:0", &dir.path().join("missing"));
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("missing"), "{}", stderr(&out));
}
