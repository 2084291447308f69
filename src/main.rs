//! The `radloc` command line (DESIGN.md, "Command line").

/// Print to stdout. A closed stdout (`radloc ... | head -c1`) costs the output, never the
/// run: the result is in the report and the log, and the exit status stays true.
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout().lock(), $($t)*);
    }};
}

macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($t)*);
    }};
}

/// The same for stderr.
macro_rules! errln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($t)*);
    }};
}

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use radloc::app::replay::{LogTarget, ReplayOptions, replay_logged, simulate_to, write_json};
use radloc::error::{bad_input, exit_status};
use radloc::mission::parse_set;
use radloc::tui::theme::{MarkerKind, ThemeKind};

#[derive(Parser)]
#[command(
    name = "radloc",
    version,
    about = "Find radioactive sources in count-rate surveys (multi-layer SMC)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Where the run's MCAP log goes.
#[derive(Args, Clone)]
struct LogArgs {
    /// Write the log here (default: logs/<mission>-<UTC time>.mcap).
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
    /// Write no log.
    #[arg(long, conflicts_with = "log")]
    no_log: bool,
    /// Particles per /estimator/particles message at most (downsampled by weight).
    #[arg(long, default_value_t = 2000)]
    log_points: usize,
}

impl LogArgs {
    fn target(&self) -> LogTarget {
        match (&self.log, self.no_log) {
            (_, true) => LogTarget::Off,
            (Some(p), _) => LogTarget::File(p.clone()),
            (None, false) => LogTarget::Default,
        }
    }
}

/// How the console looks.
#[derive(Args, Clone, Copy)]
struct ConsoleArgs {
    /// Console: frames per second at most (1-120).
    #[arg(long, default_value_t = 25.0, value_parser = frames_per_second)]
    fps: f64,
    /// Console: colour theme.
    #[arg(long, value_enum, default_value_t = ThemeKind::Default)]
    theme: ThemeKind,
    /// Console: particle marker, for fonts without braille.
    #[arg(long, value_enum, default_value_t = MarkerKind::Braille)]
    marker: MarkerKind,
}

/// `--fps`: a positive, finite number (a NaN made the frame time a panic). Over 120 the
/// console draws at 120, under 1 at 1.
fn frames_per_second(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "must be a positive number of frames a second (got {text})"
        )),
    }
}

impl ConsoleArgs {
    fn options(self) -> radloc::tui::TuiOptions {
        radloc::tui::TuiOptions {
            fps: self.fps,
            theme: self.theme,
            marker: self.marker,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run the localizer over a mission's readings (recorded, simulated, or an MCAP log).
    Replay {
        /// Mission file (TOML), or an MCAP log to replay (its attached mission and readings).
        mission: PathBuf,
        /// Readings file (NDJSON, .csv, or an MCAP log's /rad/reading) instead of the mission's.
        #[arg(long)]
        readings: Option<PathBuf>,
        /// Run headless even on a terminal (it always is when stdout is not a terminal).
        #[arg(long)]
        no_tui: bool,
        /// Write the report JSON here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Write the survey and its result as GeoJSON here (WGS84 when the readings were
        /// geographic): the path, the readings, the sources and candidates.
        #[arg(long, value_name = "FILE")]
        geojson: Option<PathBuf>,
        /// Seed for the engine and the simulator (default: the mission's).
        #[arg(long)]
        seed: Option<u64>,
        /// Override a mission key, e.g. --set filter.fusion_range_m=4.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Re-apply the operator's parameter changes and commands recorded in the log.
        #[arg(long)]
        with_commands: bool,
        #[command(flatten)]
        log: LogArgs,
        /// Console: replay speed factor (0 = as fast as the engine goes).
        #[arg(long, default_value_t = 20.0)]
        speed: f64,
        #[command(flatten)]
        console: ConsoleArgs,
    },
    /// Localize from live readings: TCP (robot connections), UDP (one reading per datagram)
    /// or stdin (`-`); NDJSON readings and Safecast bGeigie sentences, detected per line.
    Stream {
        mission: PathBuf,
        /// tcp://HOST:PORT, udp://HOST:PORT, or - for stdin.
        #[arg(long)]
        listen: String,
        /// Run headless even on a terminal (it always is when stdout is not a terminal).
        #[arg(long)]
        no_tui: bool,
        #[command(flatten)]
        console: ConsoleArgs,
        #[arg(long)]
        report: Option<PathBuf>,
        /// Write the survey and its result as GeoJSON here (WGS84 when the readings were
        /// geographic): the path, the readings, the sources and candidates.
        #[arg(long, value_name = "FILE")]
        geojson: Option<PathBuf>,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        #[command(flatten)]
        log: LogArgs,
        /// End after this many seconds without input (TCP and UDP never end by themselves).
        #[arg(long, value_name = "SECONDS")]
        until_idle: Option<f64>,
        /// Also estimate every this many readings, so candidates appear mid-pass; shown only,
        /// they feed nothing back (0: off).
        #[arg(long, default_value_t = 100)]
        estimate_every: usize,
        /// Allow --listen on an address other than loopback (the listener has no access
        /// control: anyone who reaches it can inject readings).
        #[arg(long)]
        allow_remote: bool,
        /// Close a TCP connection after this many seconds without input (a robot that
        /// pauses longer reconnects).
        #[arg(long, value_name = "SECONDS", default_value_t = radloc::app::net::DEFAULT_CONNECTION_TIMEOUT_S)]
        connection_timeout: f64,
        /// Shared-token handshake: each TCP connection must first send the token in FILE
        /// (its first line, 16 characters or more) as a line of its own, or it is closed.
        #[arg(long, value_name = "FILE")]
        token_file: Option<PathBuf>,
    },
    /// Play a readings file (NDJSON or bGeigie) into a stream at its recorded pace.
    Feed {
        file: PathBuf,
        /// tcp://HOST:PORT or udp://HOST:PORT.
        #[arg(long)]
        to: String,
        /// Pace factor: 2 plays twice as fast as recorded, 0 as fast as possible.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Send the token in FILE first (a stream started with --token-file).
        #[arg(long, value_name = "FILE")]
        token_file: Option<PathBuf>,
    },
    /// Summarise an MCAP log: channels, counts, time range, resolved sources, parameter changes.
    Inspect { log: PathBuf },
    /// Benchmarks that compare methods (see `cargo bench` for speed).
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Fit on one readings file, then write the expected counts at the readings of another
    /// (NDJSON lines), with the Poisson deviance against a nearest-reading baseline.
    Predict {
        mission: PathBuf,
        /// Training readings (default: the mission's).
        #[arg(long)]
        readings: Option<PathBuf>,
        /// Readings to predict (their counts, when present, are scored).
        #[arg(long)]
        at: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// Simulate a mission's survey into a readings file (NDJSON), as `replay` would read it.
    Simulate {
        mission: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Re-run the paper's Table I: naive, paper and refit on the same random scenes.
    Table1 {
        /// Scenes per row.
        #[arg(long, default_value_t = 100)]
        runs: usize,
        /// Source counts (rows 6 and 8 go beyond the paper).
        #[arg(long, value_delimiter = ',', default_value = "1,2,3,4,6,8")]
        sources: Vec<usize>,
        /// Write every row's numbers as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// First scene seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// What guided initialization buys: a mission with uniform and point-cloud particles at
    /// growing particle counts (F1, error, run time).
    Init {
        mission: PathBuf,
        #[arg(long, default_value_t = 5)]
        runs: usize,
        #[arg(long, value_delimiter = ',', default_value = "500,2000,20000")]
        particles: Vec<usize>,
        /// naive, paper or refit.
        #[arg(long, default_value = "refit")]
        method: String,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// The three clustering methods side by side (F1, run time) at growing particle counts.
    Clustering {
        /// Scenes per row.
        #[arg(long, default_value_t = 10)]
        runs: usize,
        #[arg(long, value_delimiter = ',', default_value = "3,4,8")]
        sources: Vec<usize>,
        #[arg(long, value_delimiter = ',', default_value = "1000,10000,100000")]
        particles: Vec<usize>,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn parse_sets(sets: &[String]) -> anyhow::Result<Vec<(String, String)>> {
    sets.iter()
        .map(|s| parse_set(s).map_err(bad_input))
        .collect()
}

/// Exit status of a run stopped before its end (128 + SIGINT, as shells report it).
const INTERRUPTED: u8 = radloc::app::signals::CUT_SHORT;

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Replay {
            mission,
            readings,
            no_tui,
            report,
            geojson,
            seed,
            sets,
            with_commands,
            log,
            speed,
            console,
        } => {
            let opts = ReplayOptions {
                mission,
                readings,
                report: report.clone(),
                geojson,
                seed,
                sets: parse_sets(&sets)?,
                log: log.target(),
                log_points: log.log_points,
                with_commands,
            };
            let (result, log_path, interrupted) = if no_tui || !radloc::tui::available() {
                let run = replay_logged(&opts)?;
                (run.report, run.log_path, run.interrupted)
            } else {
                let console = console.options();
                let run = radloc::app::console::replay(&opts, speed, &console)?;
                (run.report, run.log_path, run.cut_short)
            };
            out!("{}", result.summary());
            if let Some(path) = report {
                outln!("report: {}", path.display());
            }
            if let Some(path) = log_path {
                outln!("log: {path}");
            }
            if interrupted {
                errln!("radloc: the run was cut short; the log and report hold what was done");
                return Ok(ExitCode::from(INTERRUPTED));
            }
        }
        Command::Stream {
            mission,
            listen,
            no_tui,
            console,
            report,
            geojson,
            seed,
            sets,
            log,
            until_idle,
            estimate_every,
            allow_remote,
            connection_timeout,
            token_file,
        } => {
            if let Some(s) = until_idle
                && !(s.is_finite() && s > 0.0)
            {
                return Err(bad_input(format!(
                    "--until-idle must be a positive number of seconds (got {s})"
                )));
            }
            let opts = radloc::app::stream::StreamOptions {
                mission,
                listen,
                report: report.clone(),
                geojson,
                seed,
                sets: parse_sets(&sets)?,
                log: log.target(),
                log_points: log.log_points,
                until_idle,
                estimate_every,
                allow_remote,
                connection_timeout_s: connection_timeout,
                token_file,
            };
            // Stdin carries the readings, so the console needs it as a terminal too: a piped
            // stream runs headless.
            if !no_tui && radloc::tui::available() && opts.listen != "-" {
                let run = radloc::app::console::stream(&opts, &console.options())?;
                out!("{}", run.report.summary());
                if let Some(path) = &opts.report {
                    outln!("report: {}", path.display());
                }
                if let Some(path) = run.log_path {
                    outln!("log: {path}");
                }
                if run.cut_short {
                    errln!("radloc: the run was cut short; the log and report hold what was done");
                    return Ok(ExitCode::from(INTERRUPTED));
                }
                return Ok(ExitCode::SUCCESS);
            }
            let run = radloc::app::stream::run_stream(&opts)?;
            out!("{}", run.report.summary());
            outln!("sustained {:.0} readings/s", run.sustained_rate);
            if let Some(path) = report {
                outln!("report: {}", path.display());
            }
            if let Some(path) = run.log_path {
                outln!("log: {path}");
            }
            if run.interrupted {
                errln!("radloc: stopped by a signal; the log and report hold what was done");
                return Ok(ExitCode::from(INTERRUPTED));
            }
        }
        Command::Feed {
            file,
            to,
            speed,
            token_file,
        } => {
            let sent = radloc::app::stream::feed(&file, &to, speed, token_file.as_deref())?;
            outln!("sent {sent} lines to {to}");
        }
        Command::Inspect { log } => out!("{}", radloc::log::inspect::summary(&log)?),
        Command::Bench {
            which:
                BenchCommand::Table1 {
                    runs,
                    sources,
                    json,
                    seed,
                },
        } => bench_table1(runs, &sources, json.as_deref(), seed)?,
        Command::Bench {
            which:
                BenchCommand::Init {
                    mission,
                    runs,
                    particles,
                    method,
                    json,
                    seed,
                },
        } => bench_init(&mission, runs, &particles, &method, json.as_deref(), seed)?,
        Command::Bench {
            which:
                BenchCommand::Clustering {
                    runs,
                    sources,
                    particles,
                    json,
                    seed,
                },
        } => bench_clustering(runs, &sources, &particles, json.as_deref(), seed)?,
        Command::Predict {
            mission,
            readings,
            at,
            out,
            seed,
            sets,
        } => {
            let opts = radloc::app::predict::PredictOptions {
                mission,
                readings,
                at,
                out: out.clone(),
                seed,
                sets: parse_sets(&sets)?,
            };
            let p = radloc::app::predict::predict(&opts)?;
            outln!("{}", radloc::app::predict::summary(&p, &out));
        }
        Command::Simulate {
            mission,
            out,
            seed,
            sets,
        } => {
            let (n, passes) = simulate_to(&mission, &out, seed, &parse_sets(&sets)?)?;
            outln!("wrote {n} readings ({passes} passes) to {}", out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn check_bench_args(runs: usize, sources: &[usize]) -> anyhow::Result<()> {
    if runs == 0 {
        return Err(bad_input("--runs must be at least 1"));
    }
    if let Some(n) = sources.iter().find(|&&n| n == 0 || n > 12) {
        return Err(bad_input(format!("--sources: {n} is outside 1-12")));
    }
    Ok(())
}

/// Print a bench table, and write it as JSON when asked.
fn print_bench<T: serde::Serialize>(
    text: &str,
    table: &T,
    json: Option<&Path>,
) -> anyhow::Result<()> {
    out!("{text}");
    if let Some(path) = json {
        write_json(path, table)?;
        outln!("json: {}", path.display());
    }
    Ok(())
}

/// A progress bar over `len` scenes, labelled `what`.
fn scene_bar(what: &str, len: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:40}}] {{pos}}/{{len}} scenes {{elapsed}} (eta {{eta}})"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

fn bench_init(
    mission: &Path,
    runs: usize,
    particles: &[usize],
    method: &str,
    json: Option<&Path>,
    seed: u64,
) -> anyhow::Result<()> {
    check_bench_args(runs, &[1])?;
    if let Some(n) = particles.iter().find(|&&n| !(100..=2_000_000).contains(&n)) {
        return Err(bad_input(format!(
            "--particles: {n} is outside 100-2000000"
        )));
    }
    let method: radloc::estimate::labeling::Method =
        serde_json::from_value(serde_json::Value::String(method.to_string()))
            .map_err(|_| bad_input(format!("--method {method}: naive, paper or refit")))?;
    let bar = scene_bar("init", 2 * particles.len() * runs);
    let table =
        radloc::bench::init::run_table(mission, particles, method, runs, seed, &|| bar.inc(1))?;
    bar.finish_and_clear();
    print_bench(&table.render(), &table, json)
}

fn bench_clustering(
    runs: usize,
    sources: &[usize],
    particles: &[usize],
    json: Option<&Path>,
    seed: u64,
) -> anyhow::Result<()> {
    check_bench_args(runs, sources)?;
    if let Some(n) = particles.iter().find(|&&n| !(100..=2_000_000).contains(&n)) {
        return Err(bad_input(format!(
            "--particles: {n} is outside 100-2000000"
        )));
    }
    let bar = scene_bar("clustering", sources.len() * particles.len() * runs);
    let table =
        radloc::bench::clustering::run_table(sources, particles, runs, seed, &|| bar.inc(1));
    bar.finish_and_clear();
    print_bench(&table.render(), &table, json)
}

fn bench_table1(
    runs: usize,
    sources: &[usize],
    json: Option<&Path>,
    seed: u64,
) -> anyhow::Result<()> {
    check_bench_args(runs, sources)?;
    let rows = radloc::bench::table1::rows_for(sources);
    let bar = scene_bar("table1", rows.len() * runs);
    let table = radloc::bench::table1::run_table(&rows, runs, seed, &|| bar.inc(1));
    bar.finish_and_clear();
    print_bench(&table.render(), &table, json)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(err) => {
            errln!("radloc: error: {err:#}");
            ExitCode::from(exit_status(&err) as u8)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent_and_every_command_says_what_it_does() {
        let cli = Cli::command();
        cli.clone().debug_assert();
        for command in cli.get_subcommands().filter(|c| c.get_name() != "help") {
            let about = command
                .get_about()
                .map(|a| a.to_string())
                .unwrap_or_default();
            assert!(
                !about.is_empty(),
                "`radloc {}` has no description",
                command.get_name()
            );
            // Each line of `radloc --help` names its own command's job: the simulator's
            // description once headed `predict`'s, and `simulate` had none.
            let says_simulate = about.starts_with("Simulate");
            assert_eq!(says_simulate, command.get_name() == "simulate", "{about}");
        }
    }
}
