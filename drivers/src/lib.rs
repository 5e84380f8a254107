//! drivers crate.

pub mod dashboard;
pub mod io;
pub mod rtde;
pub mod urscript;
