//! Grid geometry: bin dimensions, items, orientations and placements, all in integer grid units.

use serde::{Deserialize, Serialize};

/// Largest supported bin side along L or W, in grid units. Fixed so that heightmaps and masks are
/// fixed-size values that never allocate.
pub const MAX_SIDE: usize = 32;
/// Largest number of heightmap cells (`MAX_SIDE²`).
pub const MAX_CELLS: usize = MAX_SIDE * MAX_SIDE;

/// Bin size in grid units: length `l` along x, width `w` along y, height `h` along z.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct BinDims {
    pub l: u8,
    pub w: u8,
    pub h: u8,
}

impl BinDims {
    /// The benchmark bin, 10 × 10 × 10.
    pub const STANDARD: BinDims = BinDims {
        l: 10,
        w: 10,
        h: 10,
    };

    /// A bin of the given size; `None` if a side is zero or L/W exceed [`MAX_SIDE`].
    pub fn new(l: u8, w: u8, h: u8) -> Option<BinDims> {
        let ok = l > 0 && w > 0 && h > 0 && (l as usize) <= MAX_SIDE && (w as usize) <= MAX_SIDE;
        ok.then_some(BinDims { l, w, h })
    }

    pub fn cells(&self) -> usize {
        self.l as usize * self.w as usize
    }

    pub fn volume(&self) -> u32 {
        self.l as u32 * self.w as u32 * self.h as u32
    }

    /// Row-major index of cell (x, y): x along L, y along W.
    #[inline]
    pub fn index(&self, x: usize, y: usize) -> usize {
        x * self.w as usize + y
    }

    /// Whether an item of these sides fits into an empty bin in some allowed orientation.
    pub fn fits(&self, item: Item, rotation: bool) -> bool {
        item.orientations(rotation).iter().flatten().any(|o| {
            o.l <= self.l && o.w <= self.w && o.h <= self.h && o.l > 0 && o.w > 0 && o.h > 0
        })
    }
}

impl Default for BinDims {
    fn default() -> Self {
        BinDims::STANDARD
    }
}

/// A box with integer sides (l along x, w along y, h along z) as it lies in the bin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Item {
    pub l: u8,
    pub w: u8,
    pub h: u8,
}

impl Item {
    pub const fn new(l: u8, w: u8, h: u8) -> Item {
        Item { l, w, h }
    }

    pub fn volume(&self) -> u32 {
        self.l as u32 * self.w as u32 * self.h as u32
    }

    pub fn min_side(&self) -> u8 {
        self.l.min(self.w).min(self.h)
    }

    /// The item as placed in orientation `o`.
    pub fn oriented(&self, o: Orientation) -> Item {
        match o {
            Orientation::Upright => *self,
            Orientation::Swapped => Item::new(self.w, self.l, self.h),
        }
    }

    /// Distinct allowed orientations: only `Upright` unless rotation is on and l ≠ w.
    pub fn orientations(&self, rotation: bool) -> [Option<Item>; 2] {
        let swapped = (rotation && self.l != self.w).then(|| self.oriented(Orientation::Swapped));
        [Some(*self), swapped]
    }
}

impl std::fmt::Display for Item {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{},{}", self.l, self.w, self.h)
    }
}

/// How an item is turned before placing: the paper's setting allows at most the horizontal swap
/// (x, y, z) → (y, x, z).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Orientation {
    Upright = 0,
    Swapped = 1,
}

impl Orientation {
    pub const ALL: [Orientation; 2] = [Orientation::Upright, Orientation::Swapped];

    pub fn index(self) -> usize {
        self as usize
    }
}

/// Where an item goes: the front-left-bottom corner at cell (x, y), resting at height z, with the
/// oriented sides in `size`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Placement {
    pub x: u8,
    pub y: u8,
    pub z: u8,
    pub orientation: Orientation,
    /// Sides after orientation.
    pub size: Item,
}

impl Placement {
    pub fn top(&self) -> u8 {
        self.z + self.size.h
    }

    /// Whether the footprints of two placements share at least one cell.
    pub fn footprint_overlaps(&self, o: &Placement) -> bool {
        self.x < o.x + o.size.l
            && o.x < self.x + self.size.l
            && self.y < o.y + o.size.w
            && o.y < self.y + self.size.w
    }

    /// Whether two placed boxes share volume.
    pub fn overlaps(&self, o: &Placement) -> bool {
        self.footprint_overlaps(o) && self.z < o.top() && o.z < self.top()
    }

    pub fn covers_cell(&self, x: u8, y: u8) -> bool {
        x >= self.x && x < self.x + self.size.l && y >= self.y && y < self.y + self.size.w
    }
}
