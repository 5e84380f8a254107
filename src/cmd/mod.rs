//! One module per `cell` subcommand.
pub mod eval;
pub mod sim_ur5;
