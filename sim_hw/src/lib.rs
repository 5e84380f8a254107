//! sim_hw crate.

pub mod camera;
pub mod cell;
pub mod ur5;
