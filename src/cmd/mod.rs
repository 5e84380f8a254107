//! One module per `cell` subcommand.
pub mod bench;
pub mod calibrate;
pub mod distill;
pub mod episodes;
pub mod eval;
pub mod heightmap;
pub mod plot;
pub mod pun_eval;
pub mod quantize;
pub mod replay;
pub mod run;
pub mod run_real;
pub mod sim_ur5;
pub mod soak;
pub mod train;
pub mod value;
