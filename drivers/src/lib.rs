//! drivers crate.

pub mod io;
pub mod rtde;
pub mod urscript;
