//! sim_hw crate.
