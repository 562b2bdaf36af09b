//! One module per subcommand.

pub mod bench;
pub mod eval;
pub mod frame;
pub mod intent;
pub mod robot;
pub mod serve;
pub mod train;
