//! Extreme Point (after Crainic, Perboli and Tadei, 2008), in the heightmap world.
//!
//! When a box is placed, its corners (x+l, y, z), (x, y+w, z) and (x, y, z+h) yield extreme
//! points: each corner itself (its projection along −z is where gravity puts the next item
//! anyway) and its projections along −x and −y onto the nearest box face or wall. The set grows
//! incrementally; candidates are its points, the item lands on the heightmap there, and the
//! feasible candidate with the best DBL score wins.

use crate::heuristics::policy::{dbl_score, pick_min, PackContext, Policy};
use crate::heuristics::Space;
use crate::world::bin::Bin;
use crate::world::geometry::{Orientation, Placement};
use crate::world::heightmap::CellMask;

#[derive(Clone, Default)]
pub struct ExtremePoint {
    points: CellMask,
}

impl ExtremePoint {
    pub fn points(&self) -> &CellMask {
        &self.points
    }

    fn add(&mut self, bin: &Bin, x: u8, y: u8) {
        let d = bin.dims();
        if x < d.l && y < d.w {
            self.points.set(d.index(x as usize, y as usize));
        }
    }
}

/// Projects the point `pt` = (x, y, z) along −`axis` (0 = x, 1 = y): the largest face end on
/// that axis of a box in front of it whose other two extents contain the point, or the wall.
fn project(bin: &Bin, axis: usize, pt: [u8; 3]) -> u8 {
    bin.items()
        .iter()
        .map(|i| Space::of_placement(&i.placement))
        .filter(|b| {
            (0..3).all(|a| a == axis || (b.lo[a] <= pt[a] && pt[a] < b.hi[a]))
                && b.hi[axis] <= pt[axis]
        })
        .map(|b| b.hi[axis])
        .max()
        .unwrap_or(0)
}

fn project_x(bin: &Bin, x: u8, y: u8, z: u8) -> u8 {
    project(bin, 0, [x, y, z])
}

fn project_y(bin: &Bin, x: u8, y: u8, z: u8) -> u8 {
    project(bin, 1, [x, y, z])
}

impl Policy for ExtremePoint {
    fn name(&self) -> &str {
        "extreme-point"
    }

    fn reset(&mut self, _bin: &Bin) {
        self.points.clear_all();
        self.points.set(0);
    }

    fn placed(&mut self, bin: &Bin, p: &Placement) {
        let (x, y, z) = (p.x, p.y, p.z);
        let (xe, ye, top) = (p.x + p.size.l, p.y + p.size.w, p.top());
        self.add(bin, xe, y);
        self.add(bin, xe, project_y(bin, xe, y, z));
        self.add(bin, x, ye);
        self.add(bin, project_x(bin, x, ye, z), ye);
        self.add(bin, x, y);
        self.add(bin, project_x(bin, x, y, top), y);
        self.add(bin, x, project_y(bin, x, y, top));
    }

    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        let w = ctx.bin.dims().w as usize;
        let it = self.points.iter().flat_map(|c| {
            Orientation::ALL
                .into_iter()
                .filter_map(move |o| ctx.feasible_at(o, (c / w) as u8, (c % w) as u8))
        });
        pick_min(it, dbl_score)
    }
}
