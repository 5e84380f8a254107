//! Heuristics that score every feasible placement: Random, First Fit, Floor and Column Building,
//! DBL and heightmap minimisation.

use crate::heuristics::policy::{dbl_score, pick_min, PackContext, Policy};
use crate::world::geometry::Placement;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn feasible<'a>(ctx: &'a PackContext<'a>) -> impl Iterator<Item = Placement> + 'a {
    ctx.feasible.mask.iter().map(|b| ctx.placement_of(b))
}

/// Uniform over the feasible placements, seeded.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> RandomPolicy {
        RandomPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        let n = ctx.feasible.mask.count();
        if n == 0 {
            return None;
        }
        let k = self.rng.random_range(0..n);
        ctx.feasible.mask.iter().nth(k).map(|b| ctx.placement_of(b))
    }
}

/// The first feasible placement in row-major order.
pub struct FirstFit;
impl Policy for FirstFit {
    fn name(&self) -> &str {
        "first-fit"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        pick_min(feasible(ctx), |_| 0)
    }
}

/// The lowest landing height.
pub struct FloorBuilding;
impl Policy for FloorBuilding {
    fn name(&self) -> &str {
        "floor"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        pick_min(feasible(ctx), |p| p.z as i64)
    }
}

/// The highest landing height.
pub struct ColumnBuilding;
impl Policy for ColumnBuilding {
    fn name(&self) -> &str {
        "column"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        pick_min(feasible(ctx), |p| -(p.z as i64))
    }
}

/// Deepest bottom left: min `x + y + 100·z`.
pub struct Dbl;
impl Policy for Dbl {
    fn name(&self) -> &str {
        "dbl"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        pick_min(feasible(ctx), dbl_score)
    }
}

/// Heightmap minimisation: min `x + y + 100·(sum of the heightmap after placing)`.
pub struct HeightmapMin;
impl Policy for HeightmapMin {
    fn name(&self) -> &str {
        "hm"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        let hm = ctx.bin.heightmap();
        let total = hm.sum() as i64;
        pick_min(feasible(ctx), |p| {
            let mut under = 0i64;
            for x in p.x..p.x + p.size.l {
                for y in p.y..p.y + p.size.w {
                    under += hm.get(x as usize, y as usize) as i64;
                }
            }
            let area = p.size.l as i64 * p.size.w as i64;
            let after = total - under + area * p.top() as i64;
            p.x as i64 + p.y as i64 + 100 * after
        })
    }
}
