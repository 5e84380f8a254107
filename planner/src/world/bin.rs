//! A bin being packed: its heightmap and the registry of placed items.

use crate::world::geometry::{BinDims, Item, Placement};
use crate::world::heightmap::Heightmap;

/// An item in the bin: where it is, and which conveyor item it was (`seq`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlacedItem {
    pub placement: Placement,
    /// The item's sides as it arrived (before orientation).
    pub item: Item,
    /// Position in the conveyor sequence.
    pub seq: u32,
}

/// Errors of bin operations.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BinError {
    #[error("placement of item {item} at ({x}, {y}) leaves the bin")]
    OutOfBounds { item: Item, x: u8, y: u8 },
    #[error("no placed item has its front-left-bottom corner at cell ({x}, {y})")]
    NoItemAt { x: u8, y: u8 },
    #[error("item at ({x}, {y}) cannot be removed: something lies on top of it")]
    Covered { x: u8, y: u8 },
}

/// The bin: heightmap plus the items that make it. The heightmap always equals the one
/// recomputed from the items ([`Bin::recomputed_heightmap`]).
///
/// Storage for the items is reserved at construction (a bin holds at most L·W·H unit items), so
/// placing and removing never allocate.
#[derive(Clone, Debug)]
pub struct Bin {
    dims: BinDims,
    heightmap: Heightmap,
    items: Vec<PlacedItem>,
    volume: u32,
}

impl Bin {
    pub fn new(dims: BinDims) -> Bin {
        Bin {
            dims,
            heightmap: Heightmap::new(dims),
            items: Vec::with_capacity(dims.volume() as usize),
            volume: 0,
        }
    }

    pub fn dims(&self) -> BinDims {
        self.dims
    }

    pub fn heightmap(&self) -> &Heightmap {
        &self.heightmap
    }

    pub fn items(&self) -> &[PlacedItem] {
        &self.items
    }

    /// Packed volume in grid units³.
    pub fn volume(&self) -> u32 {
        self.volume
    }

    /// Packed volume over bin volume.
    pub fn utilization(&self) -> f64 {
        self.volume as f64 / self.dims.volume() as f64
    }

    pub fn clear(&mut self) {
        self.heightmap = Heightmap::new(self.dims);
        self.items.clear();
        self.volume = 0;
    }

    /// The placement of `size` (already oriented) with its corner at (x, y), resting on the
    /// heightmap; `None` if it leaves the bin.
    pub fn placement_at(
        &self,
        size: Item,
        orientation: crate::world::geometry::Orientation,
        x: u8,
        y: u8,
    ) -> Option<Placement> {
        if x as usize + size.l as usize > self.dims.l as usize
            || y as usize + size.w as usize > self.dims.w as usize
        {
            return None;
        }
        let z = self
            .heightmap
            .max_under(x as usize, y as usize, size.l as usize, size.w as usize);
        if z as u32 + size.h as u32 > self.dims.h as u32 {
            return None;
        }
        Some(Placement {
            x,
            y,
            z,
            orientation,
            size,
        })
    }

    /// Puts an item at a placement computed by [`Bin::placement_at`]. The placement's z must be
    /// the landing height; feasibility is the caller's rule.
    pub fn place(&mut self, item: Item, seq: u32, p: Placement) -> Result<(), BinError> {
        let fits = p.x as usize + p.size.l as usize <= self.dims.l as usize
            && p.y as usize + p.size.w as usize <= self.dims.w as usize
            && p.top() <= self.dims.h;
        if !fits {
            return Err(BinError::OutOfBounds {
                item,
                x: p.x,
                y: p.y,
            });
        }
        debug_assert_eq!(
            p.z,
            self.heightmap.max_under(
                p.x as usize,
                p.y as usize,
                p.size.l as usize,
                p.size.w as usize
            )
        );
        self.heightmap.fill(
            p.x as usize,
            p.y as usize,
            p.size.l as usize,
            p.size.w as usize,
            p.top(),
        );
        self.items.push(PlacedItem {
            placement: p,
            item,
            seq,
        });
        self.volume += item.volume();
        Ok(())
    }

    /// Index of the item whose front-left-bottom corner is at (x, y) and which is on top of
    /// its stack there. Corners of stacked items can coincide; the topmost one is the one a
    /// top-down gripper can reach.
    pub fn item_at_corner(&self, x: u8, y: u8) -> Option<usize> {
        self.items
            .iter()
            .enumerate()
            .filter(|(_, it)| it.placement.x == x && it.placement.y == y)
            .max_by_key(|(_, it)| it.placement.z)
            .map(|(i, _)| i)
    }

    /// Whether nothing lies above the item anywhere over its footprint: its top is the
    /// heightmap on every footprint cell. This implies nothing rests on it, and it is what a
    /// top-down suction gripper needs to lift it out.
    pub fn is_uncovered(&self, index: usize) -> bool {
        let p = self.items[index].placement;
        let top = p.top();
        let w = self.dims.w as usize;
        let cells = self.heightmap.as_slice();
        (p.x as usize..(p.x + p.size.l) as usize).all(|x| {
            cells[x * w + p.y as usize..][..p.size.w as usize]
                .iter()
                .all(|&v| v == top)
        })
    }

    /// Indices of items resting directly on item `index` (bottom at its top, footprints sharing a
    /// cell).
    pub fn resting_on(&self, index: usize) -> impl Iterator<Item = usize> + '_ {
        let p = self.items[index].placement;
        self.items.iter().enumerate().filter_map(move |(i, o)| {
            (i != index && o.placement.z == p.top() && o.placement.footprint_overlaps(&p))
                .then_some(i)
        })
    }

    /// Indices of the items item `index` rests on.
    pub fn supports_of(&self, index: usize) -> impl Iterator<Item = usize> + '_ {
        let p = self.items[index].placement;
        self.items.iter().enumerate().filter_map(move |(i, o)| {
            (i != index && o.placement.top() == p.z && o.placement.footprint_overlaps(&p))
                .then_some(i)
        })
    }

    /// Removes the uncovered item with its corner at (x, y) and returns it; the heightmap under
    /// its footprint drops to the highest remaining item there.
    pub fn remove_at(&mut self, x: u8, y: u8) -> Result<PlacedItem, BinError> {
        let i = self
            .item_at_corner(x, y)
            .ok_or(BinError::NoItemAt { x, y })?;
        if !self.is_uncovered(i) {
            return Err(BinError::Covered { x, y });
        }
        let removed = self.items.remove(i);
        self.volume -= removed.item.volume();
        let p = removed.placement;
        for cx in p.x..p.x + p.size.l {
            for cy in p.y..p.y + p.size.w {
                let h = self
                    .items
                    .iter()
                    .filter(|o| o.placement.covers_cell(cx, cy))
                    .map(|o| o.placement.top())
                    .max()
                    .unwrap_or(0);
                self.heightmap.set(cx as usize, cy as usize, h);
            }
        }
        Ok(removed)
    }

    /// The heightmap recomputed from the items alone (for checks).
    pub fn recomputed_heightmap(&self) -> Heightmap {
        let mut hm = Heightmap::new(self.dims);
        for it in &self.items {
            let p = it.placement;
            for cx in p.x..p.x + p.size.l {
                for cy in p.y..p.y + p.size.w {
                    let v = hm.get(cx as usize, cy as usize).max(p.top());
                    hm.set(cx as usize, cy as usize, v);
                }
            }
        }
        hm
    }
}
