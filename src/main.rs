//! The `radloc` command line (DESIGN.md, "Command line").

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use radloc::app::replay::{ReplayOptions, replay, simulate_to};
use radloc::error::{bad_input, exit_status};
use radloc::mission::parse_set;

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

#[derive(Subcommand)]
enum Command {
    /// Run the localizer over a mission's readings (recorded or simulated) and report.
    Replay {
        /// Mission file (TOML).
        mission: PathBuf,
        /// Readings file (NDJSON or .csv) instead of the mission's.
        #[arg(long)]
        readings: Option<PathBuf>,
        /// Run headless even on a terminal (it always is when stdout is not a terminal).
        #[arg(long)]
        no_tui: bool,
        /// Console: replay speed factor (0 = as fast as the engine goes).
        #[arg(long, default_value_t = 20.0)]
        speed: f64,
        /// Console: frames per second at most.
        #[arg(long, default_value_t = 25.0)]
        fps: f64,
        /// Console: colour theme.
        #[arg(long, value_enum, default_value_t = radloc::tui::theme::ThemeKind::Default)]
        theme: radloc::tui::theme::ThemeKind,
        /// Console: particle marker, for fonts without braille.
        #[arg(long, value_enum, default_value_t = radloc::tui::theme::MarkerKind::Braille)]
        marker: radloc::tui::theme::MarkerKind,
        /// Write the report JSON here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Seed for the engine and the simulator (default: the mission's).
        #[arg(long)]
        seed: Option<u64>,
        /// Override a mission key, e.g. --set filter.fusion_range_m=4.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// Benchmarks that compare methods (see `cargo bench` for speed).
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Simulate a mission's survey into a readings file (NDJSON).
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
}

fn parse_sets(sets: &[String]) -> anyhow::Result<Vec<(String, String)>> {
    sets.iter()
        .map(|s| parse_set(s).map_err(bad_input))
        .collect()
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay {
            mission,
            readings,
            no_tui,
            speed,
            fps,
            theme,
            marker,
            report,
            seed,
            sets,
        } => {
            let opts = ReplayOptions {
                mission,
                readings,
                report: report.clone(),
                seed,
                sets: parse_sets(&sets)?,
            };
            let result = if no_tui || !radloc::tui::available() {
                replay(&opts)?
            } else {
                let console = radloc::tui::TuiOptions { fps, theme, marker };
                console_replay(&opts, speed, &console)?
            };
            print!("{}", result.summary());
            if let Some(path) = report {
                println!("report: {}", path.display());
            }
        }
        Command::Bench {
            which:
                BenchCommand::Table1 {
                    runs,
                    sources,
                    json,
                    seed,
                },
        } => bench_table1(runs, &sources, json.as_deref(), seed)?,
        Command::Simulate {
            mission,
            out,
            seed,
            sets,
        } => {
            let (n, passes) = simulate_to(&mission, &out, seed, &parse_sets(&sets)?)?;
            println!("wrote {n} readings ({passes} passes) to {}", out.display());
        }
    }
    Ok(())
}

/// `radloc replay` in the console: the engine on its thread, the TUI on this one.
fn console_replay(
    opts: &ReplayOptions,
    speed: f64,
    console: &radloc::tui::TuiOptions,
) -> anyhow::Result<radloc::report::Report> {
    use radloc::app::session::{ReplaySetup, Session};
    use radloc::app::view::Event;
    if !(speed.is_finite() && speed >= 0.0) {
        return Err(bad_input(format!(
            "--speed must be a non-negative number (got {speed})"
        )));
    }
    let prep = radloc::app::replay::prepare(opts)?;
    let mut events = Vec::new();
    if prep.input.rejected > 0 {
        events.push(Event {
            t: 0.0,
            text: format!(
                "input: {} of {} lines rejected",
                prep.input.rejected, prep.input.lines
            ),
        });
        for r in &prep.first_rejections {
            events.push(Event {
                t: 0.0,
                text: format!("input line {}: {}", r.line, r.reason),
            });
        }
    }
    let started = std::time::Instant::now();
    let session = Session::start_replay(ReplaySetup {
        engine: radloc::engine::Localizer::new(prep.config.clone()),
        passes: prep.passes.clone(),
        mission: prep.mission.name.clone(),
        truth: prep.truth.clone(),
        speed: if speed == 0.0 { f64::INFINITY } else { speed },
        rejected: prep.input.rejected,
        events,
        publish_every: std::time::Duration::from_secs_f64(1.0 / console.fps.clamp(1.0, 120.0)),
    });
    let shown = radloc::tui::run(&session, console);
    let engine = session
        .finish()
        .ok_or_else(|| anyhow::anyhow!("the engine thread failed"))?;
    shown?;
    let report = radloc::app::replay::report_for(&prep, &engine, started.elapsed().as_secs_f64());
    if let Some(path) = &opts.report {
        radloc::app::replay::write_json(path, &report)?;
    }
    Ok(report)
}

fn bench_table1(
    runs: usize,
    sources: &[usize],
    json: Option<&std::path::Path>,
    seed: u64,
) -> anyhow::Result<()> {
    if runs == 0 {
        return Err(bad_input("--runs must be at least 1"));
    }
    if let Some(n) = sources.iter().find(|&&n| n == 0 || n > 12) {
        return Err(bad_input(format!("--sources: {n} is outside 1-12")));
    }
    let rows = radloc::bench::table1::rows_for(sources);
    let bar = indicatif::ProgressBar::new((rows.len() * runs) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} table1 [{bar:40}] {pos}/{len} scenes {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let table = radloc::bench::table1::run_table(&rows, runs, seed, &|| bar.inc(1));
    bar.finish_and_clear();
    print!("{}", table.render());
    if let Some(path) = json {
        radloc::app::replay::write_json(path, &table)?;
        println!("json: {}", path.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("radloc: error: {err:#}");
            ExitCode::from(exit_status(&err) as u8)
        }
    }
}
