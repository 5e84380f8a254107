//! One module per `cell` subcommand.
pub mod calibrate;
pub mod eval;
pub mod pun_eval;
pub mod train;
pub mod heightmap;
pub mod sim_ur5;
pub mod bench;
pub mod replay;
pub mod run;
