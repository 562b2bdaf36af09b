//! The `farhand` binary: the server, the robot agent, and the debugging, benchmark,
//! evaluation and training commands. See `farhand --help`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = farhand_server::cli::Cli::parse();
    farhand_server::cli::run(cli)
}
