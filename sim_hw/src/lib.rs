//! sim_hw crate.

pub mod camera;
pub mod cell;
pub mod netfault;
pub mod ur5;
