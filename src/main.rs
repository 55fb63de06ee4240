//! The `railquake` command line: parses arguments, sets up logging, calls the library, maps errors to
//! exit codes (0 ok, 2 bad usage or config, 1 runtime failure).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use railquake::config::Config;

#[derive(Debug, Parser)]
#[command(name = "railquake", version, about = "Wayside earthquake alarm daemon for high-speed railways")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Validate a config and print what it resolves to, with the EAT(V) table in use.
    CheckConfig {
        /// Config file (default: the embedded config/railquake.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn load_config(path: Option<&PathBuf>) -> Result<Config, railquake::config::ConfigError> {
    match path {
        Some(p) => Config::from_file(p),
        None => Config::embedded_default(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::CheckConfig { config, json } => match load_config(config.as_ref()) {
            Ok(cfg) => {
                if json {
                    println!("{}", cfg.to_json());
                } else {
                    print!("{cfg}");
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("railquake: {e}");
                ExitCode::from(2)
            }
        },
    }
}
