//! sim_hw crate.

pub mod camera;
pub mod ur5;
