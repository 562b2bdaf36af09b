//! # farhand-server
//!
//! The only crate with I/O besides the client: the `farhand` command line ([`cli`]) and
//! its subcommands ([`cmd`]).
//!
//! ```text
//!   farhand <subcommand>
//!      frame inspect   decode frames from hex (stdin or a file), print them or the exact error
//! ```

pub mod cli;
pub mod cmd;
