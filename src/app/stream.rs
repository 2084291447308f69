//! `radloc stream` (live input into the engine, headless) and `radloc feed` (a readings file
//! played into a stream at its recorded pace: the robot simulator for rehearsals and tests).

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::inputs::{Listen, parse_listen, start};
use super::live::Live;
use super::net::{NetOptions, Token};
use super::replay::LogTarget;
use crate::engine::{EngineConfig, Localizer};
use crate::error::bad_input;
use crate::log::recorder::Recorder;
use crate::log::writer::LogMeta;
use crate::mission::Mission;
use crate::readings::decode::LineDecoder;
use crate::report::{InputCounts, Report, RunFacts};
use crate::score::score;

#[derive(Debug, Clone)]
pub struct StreamOptions {
    pub mission: PathBuf,
    pub listen: String,
    pub report: Option<PathBuf>,
    /// `--geojson`: the survey and result as GeoJSON.
    pub geojson: Option<PathBuf>,
    pub seed: Option<u64>,
    pub sets: Vec<(String, String)>,
    pub log: LogTarget,
    pub log_points: usize,
    /// End after this long without input (TCP/UDP); stdin ends at end of input.
    pub until_idle: Option<f64>,
    pub estimate_every: usize,
    /// Listen on a non-loopback address (`--allow-remote`).
    pub allow_remote: bool,
    /// Close a TCP connection silent this long (`--connection-timeout`).
    pub connection_timeout_s: f64,
    /// Each TCP connection must first send this file's token (`--token-file`).
    pub token_file: Option<PathBuf>,
}

/// How the listener treats connections, from the options: the timeout checked, the token
/// read, and a token refused where there is no handshake to carry it.
pub fn net_options(opts: &StreamOptions, listen: &Listen) -> anyhow::Result<NetOptions> {
    let s = opts.connection_timeout_s;
    if !(s.is_finite() && s > 0.0 && s <= 1e6) {
        return Err(bad_input(format!(
            "--connection-timeout must be a number of seconds in (0, 1e6] (got {})",
            crate::readings::record::shown(s)
        )));
    }
    let token = match (&opts.token_file, listen) {
        (None, _) => None,
        (Some(path), Listen::Tcp(_)) => Some(Token::load(path)?),
        (Some(_), _) => {
            return Err(bad_input(
                "--token-file needs --listen tcp://...: UDP datagrams and stdin have no handshake to carry a token (keep UDP on loopback, or stream over TCP)",
            ));
        }
    };
    Ok(NetOptions {
        connection_timeout: Duration::from_secs_f64(s),
        token,
    })
}

/// UDP loss radloc cannot see: `input.dropped` counts the datagrams radloc received but could
/// not keep up with; those the kernel dropped before radloc read them are counted nowhere.
pub fn udp_note(kernel_dropped: Option<u64>) -> String {
    match kernel_dropped {
        Some(n) => format!(
            "UDP input: {n} datagrams dropped by the kernel before radloc read them (a full socket buffer, input.kernel_dropped) and input.dropped by radloc's queue; UDP loses datagrams under load, for a lossless stream use TCP"
        ),
        None => "UDP input: datagrams the kernel dropped before radloc read them (a full socket buffer) are not counted here (no /proc/net/udp); for a lossless count use TCP".into(),
    }
}

/// A stream that ended without a reading localized nothing: say so, and where the fault
/// likely is, rather than report "0 sources" as if the site were clean.
pub fn no_readings_note(bound: &str, input: &crate::report::InputCounts) -> Option<String> {
    if input.readings > 0 {
        return None;
    }
    let (lines, were) = match input.lines {
        1 => ("its one line".to_string(), "was"),
        n => (format!("its {n} lines"), "were"),
    };
    let why = if input.lines > 0 && input.rejected == input.lines {
        format!(
            "{lines} {were} rejected (the reasons: stderr, /rad/rejected and the report's input.rejected_by_reason)"
        )
    } else if input.lines > 0 {
        format!("{lines} held no reading ({} rejected)", input.rejected)
    } else if bound == "-" {
        "stdin ended without a line".to_string()
    } else if bound.starts_with("tcp://") && input.connections == 0 {
        format!(
            "no robot connected to {bound}: check the address and port the robot sends to (an SSH forward, a firewall)"
        )
    } else {
        format!("no line came in on {bound}: check that the robot sends NDJSON or bGeigie lines")
    };
    Some(format!(
        "no reading came in, so nothing was localized (0 sources says nothing about the site): {why}"
    ))
}

/// Refuse to listen beyond this machine unless asked: the listener has no access control,
/// so anyone who can reach the address can inject readings and end time steps.
pub fn check_listen_scope(
    listen: &super::inputs::Listen,
    allow_remote: bool,
) -> anyhow::Result<()> {
    use std::net::ToSocketAddrs as _;
    let addr = match listen {
        super::inputs::Listen::Tcp(a) | super::inputs::Listen::Udp(a) => a,
        super::inputs::Listen::Stdin => return Ok(()),
    };
    if allow_remote {
        return Ok(());
    }
    let resolved: Vec<std::net::SocketAddr> = addr
        .to_socket_addrs()
        .map_err(|e| bad_input(format!("--listen {addr}: cannot resolve: {e}")))?
        .collect();
    if resolved.is_empty() || resolved.iter().any(|a| !a.ip().is_loopback()) {
        return Err(bad_input(format!(
            "--listen {addr} is not a loopback address: anyone who can reach it could inject readings and end time steps. Listen on 127.0.0.1 and forward a port over SSH, or add --allow-remote on a network you trust"
        )));
    }
    Ok(())
}

pub struct StreamRun {
    pub report: Report,
    pub log_path: Option<String>,
    pub interrupted: bool,
    /// Readings per second of wall time from the first to the last reading.
    pub sustained_rate: f64,
}

/// The engine for a live survey: the mission's area (required: a stream's extent is not
/// known in advance) and parameters derived from its `[simulate]` spacing if it has one.
pub(crate) fn live_engine(mission: &Mission, seed: u64) -> anyhow::Result<Localizer> {
    let (area_min, area_max) = mission.area.clone().ok_or_else(|| {
        bad_input(format!(
            "{}: a live stream needs an [area] (its extent is not known in advance)",
            mission.path.display()
        ))
    })?;
    let shape = mission.survey_shape(&[], 1, None);
    let params = mission
        .params(shape)
        .map_err(|e| bad_input(format!("{}: {e}", mission.path.display())))?;
    Ok(Localizer::new(EngineConfig {
        geometry: mission.geometry,
        area_min,
        area_max,
        detector: mission.detector(),
        params,
        seed,
        prior: mission.prior(),
    }))
}

/// A live stream ready to run: the mission, the engine inside its live driver (with its
/// log), and the listening inputs.
pub struct StreamSetup {
    pub mission: Mission,
    pub seed: u64,
    pub live: Live,
    pub log_path: Option<String>,
    pub inputs: super::inputs::Inputs,
    /// Why there is no log, when it could not be opened.
    pub log_warning: Option<String>,
}

/// Load the mission, build the engine and the log, and start listening.
pub fn prepare_stream(opts: &StreamOptions) -> anyhow::Result<StreamSetup> {
    let listen = parse_listen(&opts.listen)?;
    check_listen_scope(&listen, opts.allow_remote)?;
    let net = net_options(opts, &listen)?;
    let text = crate::mission::read_mission_text(&opts.mission)?;
    let mission = Mission::from_text(&opts.mission, &text, &opts.sets)?;
    let seed = opts.seed.unwrap_or(mission.seed);
    let engine = live_engine(&mission, seed)?;
    let meta = LogMeta {
        mission_name: &mission.name,
        seed,
        params: engine.params(),
        mission_text: Some(&text),
    };
    let (recorder, log_warning) = super::replay::without_log_on_error(super::replay::open_log(
        &opts.log,
        &meta,
        opts.log_points,
    ));
    let log_path = recorder.as_ref().map(Recorder::path_display);
    let decoder = LineDecoder::new(mission.reading_defaults(), mission.geo_origin);
    let live = Live::new(engine, decoder, recorder, opts.estimate_every);
    let inputs = start(&listen, net)?;
    Ok(StreamSetup {
        mission,
        seed,
        live,
        log_path,
        inputs,
        log_warning,
    })
}

/// The report of a stream from the engine's final state and the input tally.
pub fn stream_report(
    mission: &Mission,
    seed: u64,
    engine: &Localizer,
    input: InputCounts,
    runtime_s: f64,
    geo: Option<&crate::readings::bgeigie::GeoFrame>,
    map: Option<&crate::estimate::contamination::ContaminationMap>,
) -> Report {
    let outcome = engine.outcome();
    let truth = mission.truth(seed);
    let found: Vec<_> = outcome.resolved.iter().map(|c| c.source.clone()).collect();
    let mut report = Report::new(RunFacts {
        mission: &mission.name,
        seed,
        params: engine.params(),
        outcome: &outcome,
        passes: outcome.stats.time_steps,
        runtime_s,
        input,
        score: truth
            .as_ref()
            .map(|t| score(&found, t, mission.match_radius_m)),
        truth,
        warnings: engine.warnings(),
    });
    if let Some(map) = map {
        report.set_map(map, mission.map == crate::mission::MapMode::Always);
    }
    report.locate(geo, mission.detector.preset);
    report
}

/// Run a live stream headless until its input ends, it idles, or a signal arrives: the
/// console's session runner on this thread (`Session`, `Ending::Headless`), nobody drawing.
pub fn run_stream(opts: &StreamOptions) -> anyhow::Result<StreamRun> {
    use crate::app::session::{Ending, HEADLESS_PUBLISH, LiveSetup, Session};
    let StreamSetup {
        mission,
        seed,
        live,
        log_path,
        inputs,
        log_warning,
    } = prepare_stream(opts)?;
    let stop = super::signals::stop_flag()?;
    crate::error::warn(&format!("listening on {}", inputs.bound));
    let started = Instant::now();
    let session = Session::start_live(LiveSetup {
        live,
        inputs,
        until_idle: opts.until_idle,
        mission: mission.name.clone(),
        truth: mission.truth(seed),
        map_plan: crate::app::map_fit::MapPlan::of(&mission),
        cps_per_usv_h: mission.detector.preset.map(|p| p.cps_per_usv_h),
        events: Vec::new(),
        publish_every: HEADLESS_PUBLISH,
        ending: Ending::Headless,
    });
    let (finished, interrupted) = session.wait_headless(&stop);
    let finished = finished.ok_or_else(|| anyhow::anyhow!("the engine thread failed"))?;
    let input = finished.input.clone().unwrap_or_default();
    if let Some(tally) = &finished.tally {
        crate::app::replay::warn_rejections(tally, &opts.listen);
    }
    let mut report = stream_report(
        &mission,
        seed,
        &finished.engine,
        input,
        started.elapsed().as_secs_f64(),
        finished.geo(),
        finished.map.as_ref(),
    );
    report.warnings.extend(log_warning);
    report.warnings.extend(finished.notes.iter().cloned());
    if interrupted {
        report.note_cut_short("stopped by a signal");
    }
    if let Some(path) = &opts.report {
        crate::app::replay::write_json(path, &report)?;
    }
    let geojson = opts.geojson.as_deref();
    crate::app::geojson::write(geojson, &report, &finished.engine, finished.geo())?;
    Ok(StreamRun {
        report,
        log_path,
        interrupted,
        sustained_rate: finished.sustained_rate,
    })
}

/// The time a line carries (NDJSON `t`, bGeigie timestamp), for pacing.
fn line_time(line: &str) -> Option<f64> {
    let line = line.trim();
    if line.starts_with('{') {
        serde_json::from_str::<serde_json::Value>(line)
            .ok()?
            .get("t")?
            .as_f64()
    } else if line.starts_with('$') {
        crate::readings::bgeigie::parse_time(line.split(',').nth(2)?)
    } else {
        None
    }
}

/// `radloc feed FILE --to ...`: send every line, paced by the recorded times divided by
/// `speed` (0: as fast as the receiver takes them), after the token line when one is
/// given. Returns the lines sent.
pub fn feed(file: &Path, to: &str, speed: f64, token_file: Option<&Path>) -> anyhow::Result<u64> {
    let token = token_file.map(Token::load).transpose()?;
    if !(speed.is_finite() && speed >= 0.0) {
        return Err(bad_input(format!(
            "--speed must be a non-negative number (got {speed})"
        )));
    }
    let reader = BufReader::new(
        std::fs::File::open(file)
            .map_err(|e| bad_input(format!("{}: cannot open: {e}", file.display())))?,
    );
    enum Sink {
        Tcp(std::io::BufWriter<TcpStream>),
        Udp(UdpSocket, String),
    }
    let mut sink = match parse_listen(to)? {
        Listen::Tcp(addr) => {
            let deadline = Instant::now() + Duration::from_secs(10);
            let stream = loop {
                match TcpStream::connect(&addr) {
                    Ok(s) => break s,
                    Err(e) if Instant::now() > deadline => {
                        return Err(bad_input(format!("--to tcp://{addr}: {e}")));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(100)),
                }
            };
            let mut w = std::io::BufWriter::new(stream);
            if let Some(t) = &token {
                w.write_all(&t.line())
                    .map_err(|e| bad_input(format!("--to {to}: {e}")))?;
            }
            Sink::Tcp(w)
        }
        Listen::Udp(_) if token.is_some() => {
            return Err(bad_input(
                "--token-file needs --to tcp://...: a UDP datagram has no handshake",
            ));
        }
        Listen::Udp(addr) => Sink::Udp(
            UdpSocket::bind("0.0.0.0:0").map_err(|e| bad_input(format!("udp socket: {e}")))?,
            addr,
        ),
        Listen::Stdin => return Err(bad_input("--to takes tcp://HOST:PORT or udp://HOST:PORT")),
    };
    let (mut sent, mut previous) = (0u64, None::<f64>);
    // A send that fails names the last line written, so that a rehearsal can resume there.
    let lost = |e: std::io::Error, sent: u64| {
        bad_input(format!(
            "--to {to}: {e}, after {sent} lines of {} were written (the last few may not have arrived)",
            file.display()
        ))
    };
    let started = Instant::now();
    let mut schedule = 0.0f64;
    for line in reader.split(b'\n') {
        let line = line.map_err(|e| bad_input(format!("{}: cannot read: {e}", file.display())))?;
        if speed > 0.0
            && let Some(t) = std::str::from_utf8(&line).ok().and_then(line_time)
        {
            if let Some(p) = previous {
                schedule += ((t - p) / speed).clamp(0.0, 10.0);
                let due = Duration::from_secs_f64(schedule);
                if let Some(wait) = due.checked_sub(started.elapsed()) {
                    if let Sink::Tcp(w) = &mut sink {
                        w.flush().map_err(|e| lost(e, sent))?;
                    }
                    std::thread::sleep(wait);
                }
            }
            previous = Some(t);
        }
        match &mut sink {
            Sink::Tcp(w) => w
                .write_all(&line)
                .and_then(|_| w.write_all(b"\n"))
                .map_err(|e| lost(e, sent))?,
            Sink::Udp(s, addr) => {
                s.send_to(&line, addr.as_str()).map_err(|e| lost(e, sent))?;
            }
        }
        sent += 1;
    }
    if let Sink::Tcp(w) = &mut sink {
        w.flush().map_err(|e| lost(e, sent))?;
    }
    Ok(sent)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::InputCounts;

    fn counts(lines: u64, readings: u64, rejected: u64, connections: u64) -> InputCounts {
        InputCounts {
            lines,
            readings,
            rejected,
            connections,
            ..Default::default()
        }
    }

    #[test]
    fn a_stream_without_a_reading_is_said_with_the_likely_fault() {
        let note = |bound: &str, c: InputCounts| no_readings_note(bound, &c).unwrap_or_default();
        assert_eq!(note("tcp://127.0.0.1:9", counts(40, 39, 1, 1)), "");
        assert!(note("-", counts(3, 0, 3, 0)).ends_with(
            "its 3 lines were rejected (the reasons: stderr, /rad/rejected and the report's input.rejected_by_reason)"
        ));
        assert!(note("-", counts(1, 0, 1, 0)).contains("its one line was rejected"));
        assert!(
            note("-", counts(2, 0, 0, 0)).ends_with("its 2 lines held no reading (0 rejected)")
        );
        assert!(note("-", counts(0, 0, 0, 0)).ends_with("stdin ended without a line"));
        assert!(
            note("tcp://127.0.0.1:9", counts(0, 0, 0, 0))
                .contains("no robot connected to tcp://127.0.0.1:9")
        );
        assert!(
            note("tcp://127.0.0.1:9", counts(0, 0, 0, 2))
                .contains("no line came in on tcp://127.0.0.1:9")
        );
        assert!(
            note("udp://127.0.0.1:9", counts(0, 0, 0, 0))
                .contains("no line came in on udp://127.0.0.1:9")
        );
    }
}
