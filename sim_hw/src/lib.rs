//! sim_hw crate.

pub mod ur5;
