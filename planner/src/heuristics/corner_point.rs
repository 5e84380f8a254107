//! Corner Point (after Martello, Pisinger and Vigo, 2000), in the heightmap world.
//!
//! For each z level (the floor and every item top) the boxes cutting that level form a 2-D
//! arrangement; its corner points are the free positions (x, y) that touch a wall or a box face
//! on the −x side and on the −y side, with x drawn from {0} ∪ {box x-ends} and y from
//! {0} ∪ {box y-ends}. Every corner point is a candidate corner for the item; the item lands on
//! the heightmap there, and the feasible candidate with the best DBL score wins.

use crate::heuristics::policy::{dbl_score, pick_min, PackContext, Policy};
use crate::world::geometry::{Orientation, Placement};
use crate::world::heightmap::CellMask;

#[derive(Default)]
pub struct CornerPoint {
    levels: Vec<u8>,
}

impl CornerPoint {
    /// Candidate cells (as a mask over x·W + y) of the current bin.
    pub fn candidates(&mut self, ctx: &PackContext) -> CellMask {
        let bin = ctx.bin;
        let d = bin.dims();
        let items = bin.items();
        self.levels.clear();
        self.levels.push(0);
        self.levels.extend(items.iter().map(|i| i.placement.top()));
        self.levels.sort_unstable();
        self.levels.dedup();
        let mut out = CellMask::new();
        for &z in &self.levels {
            if z >= d.h {
                continue;
            }
            let active = || {
                items
                    .iter()
                    .map(|i| i.placement)
                    .filter(move |p| p.z <= z && z < p.top())
            };
            let xs = std::iter::once(0).chain(active().map(|p| p.x + p.size.l));
            for x in xs {
                if x >= d.l {
                    continue;
                }
                let ys = std::iter::once(0).chain(active().map(|p| p.y + p.size.w));
                for y in ys {
                    if y >= d.w {
                        continue;
                    }
                    let free = !active().any(|p| p.covers_cell(x, y));
                    let touch_x = x == 0
                        || active().any(|p| p.x + p.size.l == x && p.y <= y && y < p.y + p.size.w);
                    let touch_y = y == 0
                        || active().any(|p| p.y + p.size.w == y && p.x <= x && x < p.x + p.size.l);
                    if free && touch_x && touch_y {
                        out.set(d.index(x as usize, y as usize));
                    }
                }
            }
        }
        out
    }
}

impl Policy for CornerPoint {
    fn name(&self) -> &str {
        "corner-point"
    }
    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        let cand = self.candidates(ctx);
        let d = ctx.bin.dims();
        let w = d.w as usize;
        let it = cand.iter().flat_map(|c| {
            Orientation::ALL
                .into_iter()
                .filter_map(move |o| ctx.feasible_at(o, (c / w) as u8, (c % w) as u8))
        });
        pick_min(it, dbl_score)
    }
}
