//! drivers crate.

pub mod cell_link;
pub mod dashboard;
pub mod io;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod realtime;
pub mod rtde;
pub mod urscript;
