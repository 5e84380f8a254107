//! The integer heightmap of a bin: one height per cell, fixed-size storage.

use crate::world::geometry::{BinDims, MAX_CELLS};

/// Heights of the stacks in each cell, row-major (x along L, y along W), in grid units.
#[derive(Clone, PartialEq, Eq)]
pub struct Heightmap {
    dims: BinDims,
    cells: [u8; MAX_CELLS],
}

impl std::fmt::Debug for Heightmap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "Heightmap {}x{}:", self.dims.l, self.dims.w)?;
        for x in 0..self.dims.l as usize {
            let row: Vec<String> = (0..self.dims.w as usize)
                .map(|y| self.get(x, y).to_string())
                .collect();
            writeln!(f, "  {}", row.join(" "))?;
        }
        Ok(())
    }
}

impl Heightmap {
    /// An empty (all-zero) heightmap for a bin.
    pub fn new(dims: BinDims) -> Heightmap {
        Heightmap {
            dims,
            cells: [0; MAX_CELLS],
        }
    }

    /// A heightmap from rows (`rows[x][y]`), for tests and hand-made scenes.
    pub fn from_rows(dims: BinDims, rows: &[&[u8]]) -> Heightmap {
        let mut hm = Heightmap::new(dims);
        for (x, row) in rows.iter().enumerate().take(dims.l as usize) {
            for (y, &v) in row.iter().enumerate().take(dims.w as usize) {
                hm.set(x, y, v);
            }
        }
        hm
    }

    pub fn dims(&self) -> BinDims {
        self.dims
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.cells[x * self.dims.w as usize + y]
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: u8) {
        self.cells[x * self.dims.w as usize + y] = v;
    }

    /// The cells actually used by this bin, row-major.
    pub fn as_slice(&self) -> &[u8] {
        &self.cells[..self.dims.cells()]
    }

    /// Landing height of a footprint: the max height under it.
    pub fn max_under(&self, x: usize, y: usize, l: usize, w: usize) -> u8 {
        let mut m = 0;
        for xi in x..x + l {
            let row = &self.cells[xi * self.dims.w as usize + y..][..w];
            for &v in row {
                m = m.max(v);
            }
        }
        m
    }

    /// Sets the whole footprint to `v`.
    pub fn fill(&mut self, x: usize, y: usize, l: usize, w: usize, v: u8) {
        for xi in x..x + l {
            let start = xi * self.dims.w as usize + y;
            self.cells[start..start + w].fill(v);
        }
    }

    /// Sum of all heights (the volume under the heightmap surface).
    pub fn sum(&self) -> u32 {
        self.as_slice().iter().map(|&v| v as u32).sum()
    }

    pub fn max(&self) -> u8 {
        self.as_slice().iter().copied().max().unwrap_or(0)
    }
}

/// A fixed-size bitset over heightmap cells (and, with an orientation offset, over
/// (orientation, cell) actions). Never allocates.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct CellMask {
    words: [u64; MASK_WORDS],
}

/// Words of a [`CellMask`]: two orientations of up to [`MAX_CELLS`] cells.
pub const MASK_WORDS: usize = 2 * MAX_CELLS / 64;

impl std::fmt::Debug for CellMask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl CellMask {
    pub const CAPACITY: usize = MASK_WORDS * 64;

    pub const fn new() -> CellMask {
        CellMask {
            words: [0; MASK_WORDS],
        }
    }

    #[inline]
    pub fn set(&mut self, i: usize) {
        self.words[i / 64] |= 1 << (i % 64);
    }

    #[inline]
    pub fn clear(&mut self, i: usize) {
        self.words[i / 64] &= !(1 << (i % 64));
    }

    #[inline]
    pub fn get(&self, i: usize) -> bool {
        self.words[i / 64] >> (i % 64) & 1 == 1
    }

    pub fn clear_all(&mut self) {
        self.words = [0; MASK_WORDS];
    }

    pub fn count(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|&w| w == 0)
    }

    pub fn union_with(&mut self, o: &CellMask) {
        for (a, b) in self.words.iter_mut().zip(o.words.iter()) {
            *a |= b;
        }
    }

    pub fn intersect_with(&mut self, o: &CellMask) {
        for (a, b) in self.words.iter_mut().zip(o.words.iter()) {
            *a &= b;
        }
    }

    /// Set indices in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.words.iter().enumerate().flat_map(|(wi, &w)| {
            let mut bits = w;
            std::iter::from_fn(move || {
                if bits == 0 {
                    return None;
                }
                let t = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                Some(wi * 64 + t)
            })
        })
    }

    /// The smallest set index, if any.
    pub fn first(&self) -> Option<usize> {
        self.words
            .iter()
            .enumerate()
            .find(|(_, &w)| w != 0)
            .map(|(i, w)| i * 64 + w.trailing_zeros() as usize)
    }
}
