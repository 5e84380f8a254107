//! planner crate.
