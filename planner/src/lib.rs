//! The packing world of the cell: bin, heightmap, placed-item registry, feasibility rules,
//! datasets, heuristic policies, the pack-and-unpack MDP and PUN.
//!
//! Nothing here knows about robots: everything is in integer grid units.

// Bottom to top: the world; the heuristics (the `Policy` interface and pack-only episodes) and
// the pack-and-unpack MDP on it; PUN (network, learning, the search) on those; the front door.
pub mod world;

pub mod heuristics;
pub mod mdp;

pub mod pun;

pub mod spec;

// The world's modules and the heuristics' interface at the crate root, where every user
// names them (`planner::bin`, `planner::policy`, ...).
pub use heuristics::{episode, policy};
pub use world::{bin, dataset, feasibility, geometry, heightmap, metrics};

pub use bin::{Bin, BinError, PlacedItem};
pub use feasibility::{FeasibilityMask, Rule};
pub use geometry::{BinDims, Item, Orientation, Placement};
pub use heightmap::{CellMask, Heightmap};
pub use policy::{PackContext, Policy};
pub use spec::{ModelBytes, PolicyKind, PolicySpec, SearchSpec, SpecError};
