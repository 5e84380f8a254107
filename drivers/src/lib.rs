//! drivers crate.
