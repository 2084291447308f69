//! `radloc stream` end to end: TCP with two connections (one dropped and reopened mid-way)
//! and malformed lines mixed in, stdin with bGeigie sentences, and `radloc feed` over UDP.

mod common;

use std::io::Write;
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::{
    mission, radloc, read_json, replay_readings, spawn_listening, stderr, stdout, warned,
};

/// Start a headless stream; returns the child and the address it bound.
fn start_stream(listen: &str, report: &std::path::Path, extra: &[&str]) -> (Child, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_radloc"));
    command
        .args([
            "stream",
            mission("live-two-sources.toml").to_str().unwrap(),
            "--listen",
            listen,
            "--no-tui",
            "--no-log",
        ])
        .args(["--until-idle", "1.5", "--report", report.to_str().unwrap()])
        .args(extra);
    spawn_listening(command)
}

/// `start_stream` on an ephemeral UDP port, with 500 particles.
fn start_udp_stream(report: &std::path::Path) -> (Child, String) {
    start_stream(
        "udp://127.0.0.1:0",
        report,
        &["--set", "filter.particles=500"],
    )
}

fn simulated_lines() -> Vec<String> {
    simulated_lines_of("live-two-sources.toml")
}

/// The readings `radloc simulate` makes for a shipped mission, one NDJSON line each.
fn simulated_lines_of(mission_name: &str) -> Vec<String> {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("live.ndjson");
    let out = radloc(&[
        "simulate",
        mission(mission_name).to_str().unwrap(),
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    std::fs::read_to_string(&file)
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

#[test]
fn tcp_stream_with_a_dropped_connection_and_bad_lines_counts_exactly() {
    let lines = simulated_lines();
    assert_eq!(lines.len(), 1000);
    let bad = [
        r#"{"x": 1, "y": 2, "counts": -4}"#,
        "garbage",
        r#"{"x": NaN}"#,
        r#"{"x": 1, "counts": 3}"#,
        "$BNRDD,1,2*00",
    ];
    let mut input: Vec<String> = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        input.push(l.clone());
        if i % 20 == 10 {
            input.push(bad[(i / 20) % bad.len()].to_string());
        }
    }
    assert_eq!(input.len(), 1050);
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let (mut child, addr) = start_stream("tcp://127.0.0.1:0", &report, &[]);
    let addr = addr.trim_start_matches("tcp://").to_string();
    let (first, second) = input.split_at(input.len() / 2);
    {
        let mut a = TcpStream::connect(&addr).unwrap();
        for l in first {
            writeln!(a, "{l}").unwrap();
        }
        // Dropped mid-way: the robot's link goes down...
    }
    std::thread::sleep(Duration::from_millis(200));
    {
        // ...and it reconnects.
        let mut b = TcpStream::connect(&addr).unwrap();
        for l in second {
            writeln!(b, "{l}").unwrap();
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success());
    let r = read_json(&report);
    assert_eq!(r["input"]["readings"], 1000, "{}", r["input"]);
    assert_eq!(r["input"]["rejected"], 50, "{}", r["input"]);
    assert_eq!(
        r["input"]["rejected_by_reason"]
            .as_object()
            .map(|o| o.values().filter_map(|v| v.as_u64()).sum::<u64>()),
        Some(50)
    );
    assert_eq!(r["score"]["f1"].as_f64(), Some(1.0), "{}", r["sources"]);
    assert!(r["score"]["position_rmse_m"].as_f64().unwrap() < 0.2);
}

/// `radloc stream MISSION --listen -` headless with `input` on stdin; its report, after
/// checking it succeeded.
fn stream_stdin(mission_file: &std::path::Path, input: &[u8]) -> serde_json::Value {
    stream_stdin_with(mission_file, input, &[], None)
}

/// The same with more arguments, and `pace`: write the input 50 lines at a time with this
/// pause between (a slow robot), or all at once.
fn stream_stdin_with(
    mission_file: &std::path::Path,
    input: &[u8],
    extra: &[&str],
    pace: Option<Duration>,
) -> serde_json::Value {
    stream_stdin_logged(mission_file, input, extra, pace, None)
}

/// `stream_stdin_with`, logging to `log` (no log without one).
fn stream_stdin_logged(
    mission_file: &std::path::Path,
    input: &[u8],
    extra: &[&str],
    pace: Option<Duration>,
    log: Option<&std::path::Path>,
) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let logging = match log {
        Some(path) => vec!["--log", path.to_str().unwrap()],
        None => vec!["--no-log"],
    };
    let mut child = Command::new(env!("CARGO_BIN_EXE_radloc"))
        .args([
            "stream",
            mission_file.to_str().unwrap(),
            "--listen",
            "-",
            "--no-tui",
            "--report",
            report.to_str().unwrap(),
        ])
        .args(logging)
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    match pace {
        None => stdin.write_all(input).unwrap(),
        Some(pause) => {
            let text = String::from_utf8_lossy(input).into_owned();
            let lines: Vec<&str> = text.lines().collect();
            for chunk in lines.chunks(50) {
                stdin
                    .write_all((chunk.join("\n") + "\n").as_bytes())
                    .unwrap();
                stdin.flush().unwrap();
                std::thread::sleep(pause);
            }
        }
    }
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    read_json(&report)
}

#[test]
fn bgeigie_sentences_on_stdin_are_localised_about_the_first_fix() {
    let log = std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/safecast/fixtures/bgeigie_nyc.log"),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mission_file = dir.path().join("nyc.toml");
    std::fs::write(&mission_file, "[area]\nmin = [-500.0, -500.0]\nmax = [500.0, 500.0]\n[detector]\nefficiency = 1e-4\nbackground_cps = 0.3\n[filter]\nparticles = 2000\n").unwrap();
    let r = stream_stdin(&mission_file, &log);
    assert_eq!(r["input"]["readings"], 21);
    assert_eq!(r["input"]["rejected"], 8);
    assert!(
        r["input"]["rejected_by_reason"]
            .as_object()
            .unwrap()
            .keys()
            .any(|k| k.contains("GPS")),
        "{}",
        r["input"]
    );
    assert!(!warned(&r, "no reading came in"), "{}", r["warnings"]);
    // A stream places its result on the Earth and, asked for a map, fits one too.
    assert!(r["geo"]["origin"].is_array(), "{}", r["geo"]);
    std::fs::write(&mission_file, "[area]\nmin = [-500.0, -500.0]\nmax = [500.0, 500.0]\n[detector]\nefficiency = 1e-4\nbackground_cps = 0.3\n[filter]\nparticles = 2000\n[estimate]\nmethod = \"map\"\n").unwrap();
    let r = stream_stdin(&mission_file, &log);
    assert!(
        r["map"]["cells"].as_array().is_some_and(|c| !c.is_empty()),
        "{}",
        r["map"]
    );
    assert!(
        r["map"]["cells"][0]["lat"].is_number(),
        "{}",
        r["map"]["cells"][0]
    );
}

#[test]
fn a_stream_that_gets_no_reading_says_it_localized_nothing_and_why() {
    // "0 sources" from a stream that read nothing is no result: the robot sent to the wrong
    // port, or sent lines radloc cannot read. Before, the report said nothing.
    let junk = b"{\"event\":\"end_pass\"}\nnot a reading\n";
    let r = stream_stdin(&mission("live-two-sources.toml"), junk);
    assert_eq!(r["input"]["readings"], 0, "{}", r["input"]);
    assert!(
        warned(
            &r,
            "nothing was localized (0 sources says nothing about the site): its 2 lines held no reading (1 rejected)"
        ),
        "{}",
        r["warnings"]
    );
    let r = stream_stdin(&mission("live-two-sources.toml"), b"");
    assert!(
        warned(&r, "stdin ended without a line"),
        "{}",
        r["warnings"]
    );
}

#[test]
fn feed_plays_a_file_into_a_udp_stream() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("live.ndjson");
    std::fs::write(&file, simulated_lines()[..300].join("\n")).unwrap();
    let report = dir.path().join("r.json");
    let (mut child, addr) = start_udp_stream(&report);
    let out = radloc(&[
        "feed",
        file.to_str().unwrap(),
        "--to",
        &addr,
        "--speed",
        "1000",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("sent 300 lines"));
    assert!(child.wait().unwrap().success());
    let r = read_json(&report);
    let got = r["input"]["readings"].as_u64().unwrap();
    let dropped = r["input"]["dropped"].as_u64().unwrap_or(0);
    // Loopback UDP at this pace loses nothing, and anything lost would be counted.
    assert_eq!(got + dropped, 300, "{}", r["input"]);
    // UDP's losses are said, and the kernel's are counted where /proc has them.
    assert!(warned(&r, "UDP input"), "{}", r["warnings"]);
}

#[test]
fn a_udp_datagram_of_several_lines_gives_each_its_own_reading() {
    // A robot that batches four readings a datagram; before, each batch was one bad line.
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let (mut child, addr) = start_udp_stream(&report);
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let lines = simulated_lines();
    for batch in lines[..40].chunks(4) {
        let datagram = batch.join("\n") + "\n";
        socket
            .send_to(datagram.as_bytes(), addr.trim_start_matches("udp://"))
            .unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(child.wait().unwrap().success());
    let r = read_json(&report);
    let got = r["input"]["readings"].as_u64().unwrap();
    let dropped = r["input"]["dropped"].as_u64().unwrap_or(0);
    assert_eq!(r["input"]["rejected"], 0, "{}", r["input"]);
    assert_eq!(got + dropped, 40, "{}", r["input"]);
    assert!(got > 0, "{}", r["input"]);
}

#[test]
fn a_udp_flood_accounts_for_every_datagram_taken_or_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let (mut child, addr) = start_udp_stream(&report);
    let target = addr.trim_start_matches("udp://").to_string();
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // Far faster than radloc takes them: the socket buffer and the queue overflow.
    let mut sent = 0u64;
    for k in 0..60_000u64 {
        let line = format!(
            r#"{{"t": {k}, "x": {}, "y": {}, "counts": 3}}"#,
            (k % 20) as f64,
            ((k / 20) % 20) as f64
        );
        if socket.send_to(line.as_bytes(), &target).is_ok() {
            sent += 1;
        }
    }
    assert!(child.wait().unwrap().success());
    let r = read_json(&report);
    let input = &r["input"];
    let taken = input["readings"].as_u64().unwrap();
    let queue = input["dropped"].as_u64().unwrap_or(0);
    let Some(kernel) = input["kernel_dropped"].as_u64() else {
        // No /proc/net/udp here: the report must say the kernel's drops are not counted.
        assert!(warned(&r, "not counted"), "{}", r["warnings"]);
        return;
    };
    assert_eq!(taken + queue + kernel, sent, "{input}");
    assert!(warned(
        &r,
        &format!("{kernel} datagrams dropped by the kernel")
    ));
}

#[test]
fn a_bad_listen_address_is_exit_2() {
    let out = radloc(&[
        "stream",
        mission("live-two-sources.toml").to_str().unwrap(),
        "--listen",
        "http://x",
        "--no-tui",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--listen"));
}

#[test]
fn listening_beyond_loopback_needs_allow_remote() {
    for listen in [
        "tcp://0.0.0.0:7878",
        "udp://0.0.0.0:7878",
        "tcp://[::]:7878",
    ] {
        let out = radloc(&[
            "stream",
            mission("live-two-sources.toml").to_str().unwrap(),
            "--listen",
            listen,
            "--no-tui",
            "--no-log",
        ]);
        assert_eq!(out.status.code(), Some(2), "{listen}: {}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.contains("not a loopback address") && err.contains("--allow-remote"),
            "{err}"
        );
    }
}

#[test]
fn replay_takes_a_bgeigie_log_and_a_mission_without_an_area() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("drive.toml");
    std::fs::write(
        &m,
        "[detector]\nefficiency = 1e-4\nbackground_cps = 0.3\n[filter]\nparticles = 1000\n",
    )
    .unwrap();
    let log = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/safecast/logs/8_safecast-20120701-094111.log");
    let (_, r) = replay_readings(&m, &log);
    assert_eq!(r["input"]["readings"], 1046);
    assert!(r["readings"].as_u64().unwrap() > 0);
}

#[test]
fn an_end_pass_after_every_reading_is_merged_into_longer_time_steps_and_said() {
    let readings = std::fs::read_to_string(mission("recorded-survey.ndjson")).unwrap();
    let mut input = String::new();
    for line in readings.lines() {
        input.push_str(line);
        input.push_str("\n{\"event\": \"end_pass\"}\n");
    }
    let r = stream_stdin(&mission("recorded-survey.toml"), input.as_bytes());
    let n = readings.lines().count() as u64;
    assert_eq!(r["input"]["readings"].as_u64(), Some(n));
    // 160 one-reading passes become time steps of at least 10 readings.
    assert!(
        r["time_steps"].as_u64().unwrap() <= n / 10 + 1,
        "{}",
        r["time_steps"]
    );
    assert!(warned(&r, "were merged"), "{}", r["warnings"]);
}

/// Estimates run beside the ingest and finish at different readings when the robot sends
/// its readings all at once or 50 at a time; what they change takes effect where the input
/// says (the next time-step boundary), so the same recorded input gives the same report.
#[test]
fn a_recorded_stream_gives_the_same_report_however_fast_its_readings_arrive() {
    let input = simulated_lines().join("\n") + "\n";
    let extra = ["--estimate-every", "30", "--set", "filter.particles=20000"];
    let reports: Vec<serde_json::Value> = [None, Some(Duration::from_millis(40))]
        .into_iter()
        .map(|pace| {
            let mission = mission("live-two-sources.toml");
            let mut r = stream_stdin_with(&mission, input.as_bytes(), &extra, pace);
            let obj = r.as_object_mut().unwrap();
            obj.remove("runtime_s");
            let input = obj["input"].as_object_mut().unwrap();
            assert!(input.remove("longest_estimate_pause_ms").is_some());
            input.remove("longest_refilter_pause_ms");
            // How many inputs waited (for an estimate still running when its time step
            // ended), and how long, depends on how fast they came.
            input.remove("most_held");
            input.remove("longest_estimate_overrun_ms");
            r
        })
        .collect();
    assert_eq!(
        reports[0]["sources"].as_array().unwrap().len(),
        2,
        "{}",
        reports[0]
    );
    assert_eq!(reports[0], reports[1]);
}

/// An outer-loop iteration re-filters all history beside the input: the stream says how
/// long the ingest waited to start it and how long it ran (`input.longest_refilter_pause_ms`,
/// `input.longest_refilter_ms`), and what came meanwhile is taken in order afterwards, so the
/// report is the same whether the readings come all at once or 50 every 40 ms. (All at once,
/// the input may end while the time step's end that starts the re-filter is still held for
/// its screen: the re-filter then runs in place, with nothing left to wait for it.)
#[test]
fn an_outer_loop_refilter_runs_beside_a_stream_and_leaves_its_result_to_the_input() {
    let mission_file = mission("table1-4src.toml");
    // The survey twice (passes 0-3, then 4-7), so the paper method's second iteration
    // starts while readings still arrive.
    let survey = simulated_lines_of("table1-4src.toml");
    let mut input = String::new();
    for repeat in 0..2u64 {
        for line in &survey {
            let mut r: serde_json::Value = serde_json::from_str(line).unwrap();
            r["pass"] = (r["pass"].as_u64().unwrap() + 4 * repeat).into();
            input.push_str(&format!("{r}\n"));
        }
    }
    let extra = ["--set", "estimate.method=\"paper\""];
    let reports: Vec<serde_json::Value> = [None, Some(Duration::from_millis(40))]
        .into_iter()
        .map(|pace| {
            let mut r = stream_stdin_with(&mission_file, input.as_bytes(), &extra, pace);
            assert!(
                r["iterations"].as_u64().unwrap() >= 2,
                "{}",
                r["iterations"]
            );
            let obj = r.as_object_mut().unwrap();
            obj.remove("runtime_s");
            let input = obj["input"].as_object_mut().unwrap();
            for timed in ["longest_refilter_pause_ms", "longest_refilter_ms"] {
                let ms = input.remove(timed).and_then(|v| v.as_f64());
                if pace.is_some() {
                    assert!(ms.is_some_and(|ms| ms > 0.0), "{timed}: {ms:?}");
                }
            }
            input.remove("longest_estimate_pause_ms");
            // How many inputs waited, and how long for an estimate, depends on how fast
            // they came.
            input.remove("most_held");
            input.remove("longest_estimate_overrun_ms");
            r
        })
        .collect();
    assert_eq!(reports[0], reports[1]);
}

#[test]
fn a_stream_logs_particles_when_a_snapshot_is_due_not_with_every_estimate_it_shows() {
    // Read at full speed, a stream shows its estimates and adopts one a time step, but a
    // particle snapshot (1-2 ms of the ingest at 1e5) is logged only when one is due, 500 ms
    // of wall clock after the last at the soonest, and with the last estimate
    // (`Recorder::on_shown_estimate`, `on_adopted_estimate`).
    // Bursts of 50 readings 20 ms apart: the estimates started every 10 readings have time
    // to be shown between bursts, and a burst still comes faster than a snapshot is due.
    let input = simulated_lines().join("\n") + "\n";
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("s.mcap");
    let started = std::time::Instant::now();
    stream_stdin_logged(
        &mission("live-two-sources.toml"),
        input.as_bytes(),
        &["--estimate-every", "10"],
        Some(Duration::from_millis(20)),
        Some(&log),
    );
    let elapsed = started.elapsed().as_secs_f64();
    let contents = radloc::log::reader::read_log(&log, &|_| false).unwrap();
    let count = |topic: &str| contents.channels.get(topic).map_or(0, |c| c.count);
    let (estimates, snapshots) = (
        count("/estimator/candidates"),
        count("/estimator/particles"),
    );
    // The first snapshot, one per 500 ms since, and the last estimate's.
    let due_at_most = 2 + (elapsed / 0.5) as u64;
    // More estimates shown than snapshots can be due, so that a snapshot logged with each
    // fails below. (How many are shown depends on the machine's load: a fixed 20 failed on
    // a loaded one, with 13.)
    assert!(
        estimates > due_at_most,
        "{estimates} estimates logged in {elapsed:.2} s"
    );
    assert!(
        (1..=due_at_most).contains(&snapshots),
        "{snapshots} snapshots for {estimates} estimates in {elapsed:.2} s"
    );
}
