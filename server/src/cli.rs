//! Command-line definition and dispatch.
//!
//! Adding a subcommand: a module in `cmd/` with an `Args`/`Subcommand` type and a
//! `run(args) -> anyhow::Result<ExitCode>`, then one [`Command`] variant and one match arm
//! in [`run`].

use clap::{Parser, Subcommand};
use std::process::ExitCode;

use crate::cmd;

/// Farhand: guide remote robot arms with bare hands and voice over slow, lossy links.
///
/// Without a subcommand, `farhand` serves (as `farhand serve` with its defaults).
#[derive(Debug, Parser)]
#[command(name = "farhand", version)]
pub struct Cli {
    /// What to do (default: serve).
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the client, the dashboard, the API and the built-in simulated robot.
    Serve(Box<cmd::serve::ServeArgs>),
    /// Run the simulated arm as a robot agent connected to a server.
    Robot(cmd::robot::RobotArgs),
    /// Make a self-signed certificate for `serve --tls-cert` (HTTPS for headsets).
    Cert(cmd::cert::CertArgs),
    /// Work with protocol frames.
    #[command(subcommand)]
    Frame(cmd::frame::FrameCommand),
    /// Benchmarks behind the project's figures (link recovery, hand filters).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
    /// Evaluations on data sets (filters, gestures, instructions).
    #[command(subcommand)]
    Eval(cmd::eval::EvalCommand),
    /// Train the committed models (intent classifier, gesture LSTMs).
    #[command(subcommand)]
    Train(cmd::train::TrainCommand),
    /// Turn an utterance (and a pointing gesture) into an instruction.
    Intent(cmd::intent::IntentArgs),
}

/// Runs a parsed command line and returns the process exit code.
pub fn run(cli: Cli) -> ExitCode {
    let result = match cli.command {
        // As `farhand serve` with no flags, so its FARHAND_* environment applies too.
        None => match Cli::parse_from(["farhand", "serve"]).command {
            Some(Command::Serve(a)) => cmd::serve::run(*a),
            _ => cmd::serve::run(cmd::serve::ServeArgs::default()),
        },
        Some(Command::Serve(a)) => cmd::serve::run(*a),
        Some(Command::Robot(a)) => cmd::robot::run(a),
        Some(Command::Cert(a)) => cmd::cert::run(a),
        Some(Command::Frame(c)) => cmd::frame::run(c),
        Some(Command::Bench(c)) => cmd::bench::run(c),
        Some(Command::Eval(c)) => cmd::eval::run(c),
        Some(Command::Train(c)) => cmd::train::run(c),
        Some(Command::Intent(a)) => cmd::intent::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
