//! The packing world of the cell: bin, heightmap, placed-item registry, feasibility rules,
//! datasets, heuristic policies, the pack-and-unpack MDP and PUN.
//!
//! Nothing here knows about robots: everything is in integer grid units.

pub mod bin;
pub mod dataset;
pub mod episode;
pub mod feasibility;
pub mod geometry;
pub mod heightmap;
pub mod heuristics;
pub mod mdp;
pub mod metrics;
pub mod policy;
pub mod pun;
pub mod spec;

pub use bin::{Bin, BinError, PlacedItem};
pub use feasibility::{FeasibilityMask, Rule};
pub use geometry::{BinDims, Item, Orientation, Placement};
pub use heightmap::{CellMask, Heightmap};
pub use policy::{PackContext, Policy};
pub use spec::{ModelBytes, PolicyKind, PolicySpec, SearchSpec, SpecError};
