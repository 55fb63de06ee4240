//! The `railquake` command line.
//!
//! A minimal dispatcher for the `simulate` subcommands; the lead engineer replaces it with the full
//! command line.

use clap::Parser;

/// railquake command line.
#[derive(Debug, Parser)]
#[command(
    name = "railquake",
    version,
    about = "Wayside earthquake alarm daemon for high-speed railways"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Simulate the train–track–bridge system (bridge modes, one run, track irregularity).
    Simulate(railquake::sim::cli::SimulateArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let mut stdout = std::io::stdout().lock();
    let result = match &cli.command {
        Command::Simulate(args) => railquake::sim::cli::run(args, &mut stdout),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(e.exit_code() as u8)
        }
    }
}
