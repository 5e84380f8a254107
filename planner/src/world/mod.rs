//! The packing world, at the bottom of the crate: grid geometry and items, the heightmap, the
//! bin and its placed-item registry, the feasibility rules, the datasets, and the figures of an
//! episode. Nothing here knows of agents or learning.

pub mod bin;
pub mod dataset;
pub mod feasibility;
pub mod geometry;
pub mod heightmap;
pub mod metrics;
