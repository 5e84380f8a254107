//! drivers crate.

pub mod cell_link;
pub mod dashboard;
pub mod io;
pub mod panel;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod realtime;
pub mod rtde;
pub mod urscript;
