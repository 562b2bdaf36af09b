//! One module per subcommand.

pub mod frame;
