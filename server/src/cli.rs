//! Command-line definition and dispatch.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

use crate::cmd;

/// Farhand: guide remote robot arms with bare hands and voice over slow, lossy links.
#[derive(Debug, Parser)]
#[command(name = "farhand", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Work with protocol frames.
    #[command(subcommand)]
    Frame(cmd::frame::FrameCommand),
}

/// Runs a parsed command line and returns the process exit code.
pub fn run(cli: Cli) -> ExitCode {
    let result = match cli.command {
        Command::Frame(c) => cmd::frame::run(c),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
