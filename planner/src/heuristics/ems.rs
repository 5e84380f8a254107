//! Empty Maximal Spaces (after Ha et al., 2017), kept incrementally.
//!
//! Starts with the whole bin as one space. After a box is placed, every space it overlaps is
//! replaced by the up to five pieces left, right, front, back and above it (none below: items
//! are loaded from the top); pieces with a side below the smallest item side are dropped, and so
//! is every space contained in another. Candidates for an item are the four bottom corners of
//! each space it fits in; the item lands on the heightmap there, and the feasible candidate with
//! the best DBL score wins.

use crate::heuristics::policy::{dbl_score, pick_min, PackContext, Policy};
use crate::world::bin::Bin;
use crate::world::geometry::{Orientation, Placement};

/// An axis-aligned empty box `[lo, hi)` in grid units.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Space {
    pub lo: [u8; 3],
    pub hi: [u8; 3],
}

impl Space {
    pub fn contains(&self, o: &Space) -> bool {
        (0..3).all(|a| self.lo[a] <= o.lo[a] && o.hi[a] <= self.hi[a])
    }

    pub fn intersects(&self, o: &Space) -> bool {
        (0..3).all(|a| self.lo[a] < o.hi[a] && o.lo[a] < self.hi[a])
    }

    pub fn side(&self, a: usize) -> u8 {
        self.hi[a] - self.lo[a]
    }

    pub fn of_placement(p: &Placement) -> Space {
        Space {
            lo: [p.x, p.y, p.z],
            hi: [p.x + p.size.l, p.y + p.size.w, p.top()],
        }
    }
}

#[derive(Clone)]
pub struct EmptyMaximalSpaces {
    min_side: u8,
    spaces: Vec<Space>,
    scratch: Vec<Space>,
}

impl EmptyMaximalSpaces {
    pub fn new(min_side: u8) -> EmptyMaximalSpaces {
        EmptyMaximalSpaces {
            min_side: min_side.max(1),
            spaces: Vec::with_capacity(256),
            scratch: Vec::with_capacity(256),
        }
    }

    pub fn spaces(&self) -> &[Space] {
        &self.spaces
    }

    fn keep(&self, s: &Space) -> bool {
        (0..3).all(|a| s.side(a) >= self.min_side)
    }
}

impl Policy for EmptyMaximalSpaces {
    fn name(&self) -> &str {
        "ems"
    }

    fn reset(&mut self, bin: &Bin) {
        let d = bin.dims();
        self.spaces.clear();
        self.spaces.push(Space {
            lo: [0, 0, 0],
            hi: [d.l, d.w, d.h],
        });
    }

    fn placed(&mut self, _bin: &Bin, p: &Placement) {
        let b = Space::of_placement(p);
        self.scratch.clear();
        let mut i = 0;
        while i < self.spaces.len() {
            let s = self.spaces[i];
            if !s.intersects(&b) {
                i += 1;
                continue;
            }
            self.spaces.swap_remove(i);
            // Left/right along x, front/back along y, above along z.
            for a in 0..3 {
                if a < 2 && b.lo[a] > s.lo[a] {
                    let mut piece = s;
                    piece.hi[a] = b.lo[a];
                    self.scratch.push(piece);
                }
                if b.hi[a] < s.hi[a] {
                    let mut piece = s;
                    piece.lo[a] = b.hi[a];
                    self.scratch.push(piece);
                }
            }
        }
        let pieces = std::mem::take(&mut self.scratch);
        for piece in &pieces {
            if !self.keep(piece) {
                continue;
            }
            if self.spaces.iter().any(|s| s.contains(piece)) {
                continue;
            }
            self.spaces.retain(|s| !piece.contains(s));
            self.spaces.push(*piece);
        }
        self.scratch = pieces;
    }

    fn choose(&mut self, ctx: &PackContext) -> Option<Placement> {
        let spaces = &self.spaces;
        let it = spaces.iter().flat_map(|s| {
            Orientation::ALL.into_iter().flat_map(move |o| {
                let size = ctx.item.oriented(o);
                let fits = s.side(0) >= size.l && s.side(1) >= size.w && s.side(2) >= size.h;
                let corners = [
                    (s.lo[0], s.lo[1]),
                    (s.hi[0].wrapping_sub(size.l), s.lo[1]),
                    (s.lo[0], s.hi[1].wrapping_sub(size.w)),
                    (s.hi[0].wrapping_sub(size.l), s.hi[1].wrapping_sub(size.w)),
                ];
                corners
                    .into_iter()
                    .filter(move |_| fits)
                    .filter_map(move |(x, y)| ctx.feasible_at(o, x, y))
            })
        });
        pick_min(it, dbl_score)
    }
}
