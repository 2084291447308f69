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
