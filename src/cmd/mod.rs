//! One module per `cell` subcommand.
pub mod eval;
