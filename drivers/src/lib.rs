//! drivers crate.

pub mod rtde;
