//! The wasted-space measure `r_w` of the reward.
//!
//! Wasted space is free space that no item can use in the current state. With `s` the smallest
//! item side the sequence can hold and `H` the bin height, it is the sum of two parts, in grid
//! units³:
//!
//! 1. **Trapped** space: in each cell column, the empty voxels below the heightmap surface
//!    (under an overhanging item). Items are loaded from the top, so nothing reaches them.
//! 2. **Unreachable** space above the surface: for cell `c` let `M(c)` be the smallest, over
//!    all `s × s` windows that contain `c` and lie in the bin, of the window's max height (the
//!    lowest level at which an item of the smallest footprint could cover `c`). The voxels of
//!    `c` from `hm(c)` up to `M(c)` are wasted (a gap narrower than `s` beside taller stacks);
//!    and if `M(c) + s > H`, no item fits above either, so the whole free column `H − hm(c)` is
//!    wasted (including the slab under the lid thinner than `s`).
//!
//! `r_w` is that sum over the bin volume.

use crate::world::bin::Bin;

/// Wasted voxels of the bin's current state for a smallest item side `s`.
///
/// The window maxima and the minima over the windows that hold a cell are both taken over
/// rectangles, so each is two one-dimensional passes (rows, then columns): about 4·s reads a
/// cell instead of s² + s² (the search scores this on every state it probes).
pub fn wasted_voxels(bin: &Bin, s: u8) -> u32 {
    use crate::world::geometry::MAX_CELLS;
    let d = bin.dims();
    let (l, w, h) = (d.l as usize, d.w as usize, d.h as u32);
    let hm = bin.heightmap();
    let cells = hm.as_slice();
    let s = (s.max(1) as usize).min(l).min(w);
    // Trapped: heightmap minus the item volume in each column, summed = Σhm − packed volume.
    let trapped = hm.sum() - bin.volume();
    let (nx, ny) = (l - s + 1, w - s + 1);
    // Maxima of the s × s windows (corner (x, y)): over s cells of each row, then s rows.
    let mut rows = [0u8; MAX_CELLS];
    for x in 0..l {
        let row = &cells[x * w..(x + 1) * w];
        for wy in 0..ny {
            rows[x * ny + wy] = row[wy..wy + s].iter().copied().max().unwrap_or(0);
        }
    }
    let mut winmax = [0u8; MAX_CELLS];
    for wx in 0..nx {
        for wy in 0..ny {
            winmax[wx * ny + wy] = (wx..wx + s).map(|x| rows[x * ny + wy]).max().unwrap_or(0);
        }
    }
    // M(c): the least window maximum over the windows holding c, the corners (wx, wy) with
    // wx in [x − s + 1, x] and wy in [y − s + 1, y] that lie in the bin; along y, then x.
    let mut cols = [0u8; MAX_CELLS];
    for wx in 0..nx {
        for y in 0..w {
            let from = y.saturating_sub(s - 1);
            cols[wx * w + y] = (from..=y.min(ny - 1))
                .map(|wy| winmax[wx * ny + wy])
                .min()
                .unwrap_or(u8::MAX);
        }
    }
    let mut above = 0u32;
    for x in 0..l {
        let from = x.saturating_sub(s - 1);
        for y in 0..w {
            let m = (from..=x.min(nx - 1))
                .map(|wx| cols[wx * w + y])
                .min()
                .unwrap_or(u8::MAX) as u32;
            let here = cells[x * w + y] as u32;
            above += if m + s as u32 > h { h - here } else { m - here };
        }
    }
    trapped + above
}

/// `r_w`: wasted voxels over the bin volume.
pub fn wasted_ratio(bin: &Bin, s: u8) -> f64 {
    wasted_voxels(bin, s) as f64 / bin.dims().volume() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::geometry::{BinDims, Item};
    use rand::{Rng, SeedableRng};

    /// The definition read directly: each window's max, each cell's least window.
    fn direct(bin: &Bin, s: u8) -> u32 {
        let d = bin.dims();
        let (l, w, h) = (d.l as usize, d.w as usize, d.h as u32);
        let hm = bin.heightmap();
        let s = (s.max(1) as usize).min(l).min(w);
        let (nx, ny) = (l - s + 1, w - s + 1);
        let mut above = 0;
        for x in 0..l {
            for y in 0..w {
                let mut m = u8::MAX;
                for wx in x.saturating_sub(s - 1)..=x.min(nx - 1) {
                    for wy in y.saturating_sub(s - 1)..=y.min(ny - 1) {
                        m = m.min(hm.max_under(wx, wy, s, s));
                    }
                }
                let (here, m) = (hm.get(x, y) as u32, m as u32);
                above += if m + s as u32 > h { h - here } else { m - here };
            }
        }
        hm.sum() - bin.volume() + above
    }

    /// The two-pass form counts what the definition counts, on random stacks of random
    /// items in bins of several shapes, for every smallest side.
    #[test]
    fn passes_count_as_the_definition() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for dims in [
            Some(BinDims::STANDARD),
            BinDims::new(7, 12, 9),
            BinDims::new(3, 3, 4),
        ]
        .into_iter()
        .flatten()
        {
            for _ in 0..60 {
                let mut bin = Bin::new(dims);
                for k in 0..rng.random_range(0..25) {
                    let item = Item::new(
                        rng.random_range(1..=dims.l.min(5)),
                        rng.random_range(1..=dims.w.min(5)),
                        rng.random_range(1..=dims.h.min(5)),
                    );
                    let (x, y) = (
                        rng.random_range(0..=dims.l - item.l),
                        rng.random_range(0..=dims.w - item.w),
                    );
                    let o = crate::world::geometry::Orientation::Upright;
                    if let Some(p) = bin.placement_at(item, o, x, y) {
                        let _ = bin.place(item, k, p);
                    }
                }
                for s in 0..=6 {
                    assert_eq!(wasted_voxels(&bin, s), direct(&bin, s), "{dims:?} s={s}");
                }
            }
        }
    }
}
