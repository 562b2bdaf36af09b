//! One module per subcommand.

pub mod frame;
pub mod robot;
pub mod serve;
