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
        /// Run headless (the default until the console exists; accepted for scripts).
        #[arg(long)]
        no_tui: bool,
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
            no_tui: _,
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
            let result = replay(&opts)?;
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
