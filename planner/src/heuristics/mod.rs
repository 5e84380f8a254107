//! The heuristic packing baselines of `BENCHMARKS.md`, each behind [`crate::Policy`] (the
//! interface, [`policy`]), and pack-only episodes played by one ([`episode`]).

mod corner_point;
mod ems;
pub mod episode;
mod extreme_point;
pub mod policy;
mod simple;

pub use corner_point::CornerPoint;
pub use ems::{EmptyMaximalSpaces, Space};
pub use extreme_point::ExtremePoint;
pub use simple::{ColumnBuilding, Dbl, FirstFit, FloorBuilding, HeightmapMin, RandomPolicy};

use crate::heuristics::policy::Policy;

/// Names accepted by [`by_name`], in table order.
pub const NAMES: [&str; 9] = [
    "random",
    "first-fit",
    "floor",
    "column",
    "dbl",
    "hm",
    "corner-point",
    "extreme-point",
    "ems",
];

/// A heuristic by its CLI name. `seed` feeds Random; `min_side` is the smallest item side the
/// dataset can hold (EMS drops spaces thinner than it).
pub fn by_name(name: &str, seed: u64, min_side: u8) -> Option<Box<dyn Policy>> {
    Some(match name {
        "random" => Box::new(RandomPolicy::new(seed)),
        "first-fit" => Box::new(FirstFit),
        "floor" => Box::new(FloorBuilding),
        "column" => Box::new(ColumnBuilding),
        "dbl" => Box::new(Dbl),
        "hm" => Box::new(HeightmapMin),
        "corner-point" => Box::new(CornerPoint::default()),
        "extreme-point" => Box::new(ExtremePoint::default()),
        "ems" => Box::new(EmptyMaximalSpaces::new(min_side)),
        _ => return None,
    })
}
