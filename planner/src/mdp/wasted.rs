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
pub fn wasted_voxels(bin: &Bin, s: u8) -> u32 {
    let d = bin.dims();
    let (l, w, h) = (d.l as usize, d.w as usize, d.h as u32);
    let hm = bin.heightmap();
    let s = (s.max(1) as usize).min(l).min(w);
    // Trapped: heightmap minus the item volume in each column, summed = Σhm − packed volume.
    let trapped = hm.sum() - bin.volume();
    // Window maxima over s × s windows (corner (x, y)).
    let (nx, ny) = (l - s + 1, w - s + 1);
    let mut winmax = [0u8; crate::world::geometry::MAX_CELLS];
    for x in 0..nx {
        for y in 0..ny {
            winmax[x * ny + y] = hm.max_under(x, y, s, s);
        }
    }
    let mut above = 0u32;
    for x in 0..l {
        for y in 0..w {
            let mut m = u8::MAX;
            for wx in x.saturating_sub(s - 1)..=x.min(nx - 1) {
                for wy in y.saturating_sub(s - 1)..=y.min(ny - 1) {
                    m = m.min(winmax[wx * ny + wy]);
                }
            }
            let here = hm.get(x, y) as u32;
            let m = m as u32;
            above += if m + s as u32 > h { h - here } else { m - here };
        }
    }
    trapped + above
}

/// `r_w`: wasted voxels over the bin volume.
pub fn wasted_ratio(bin: &Bin, s: u8) -> f64 {
    wasted_voxels(bin, s) as f64 / bin.dims().volume() as f64
}
