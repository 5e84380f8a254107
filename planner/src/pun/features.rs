//! Placement planes: what placing the current item at each cell would do, computed from the
//! heightmap and the item, as extra input planes of the network (`NetConfig::derived`).
//!
//! The paper's observation (§3.1) is the heightmap and the item's size maps; the network has to
//! learn on its own that an item placed at (x, y) lands on the highest cell under its footprint.
//! These planes give it that and four more facts per cell and orientation, the ones classic
//! placement heuristics score (landing height, wasted space under the item, support, contact
//! with walls and neighbours; cf. the DBL / height-map rules the paper compares with):
//!
//! | plane | value at (x, y) |
//! |---|---|
//! | fits | 1 if the footprint lies in the bin and the item's top stays within H, else 0 |
//! | landing | z / H, z the highest cell under the footprint (0 where it does not fit) |
//! | gap | Σ (z − h) over the footprint / (l · w · H): the space left empty under the item |
//! | support | cells under the footprint at height z / (l · w) |
//! | contact | mean over the footprint's 2(l + w) side cells of min(max(h − z, 0), h_item) / h_item, a wall counting 1 |
//!
//! Per orientation (the item as given, then swapped if the network has two), five planes of
//! `L × W` in the cell order `x·W + y`. Every value is a ratio of small integers, so the f32
//! observation rebuilds them exactly, and the work is a fixed `L·W` loop without allocation.

use crate::geometry::{BinDims, MAX_CELLS};

/// Derived planes per orientation.
pub const PER_ORIENT: usize = 5;

/// Writes the placement planes of `item` (l, w, h) over `heights` (`x·W + y`) into `out`
/// (`PER_ORIENT · n_orient · L·W` values). A zero item (no current item) gives zeros.
pub fn placement_planes(
    dims: BinDims,
    heights: &[u8],
    item: [u8; 3],
    n_orient: usize,
    out: &mut [f32],
) {
    let n = dims.cells();
    out.fill(0.0);
    if item.contains(&0) || heights.len() < n {
        return;
    }
    for o in 0..n_orient {
        let (il, iw) = if o == 0 {
            (item[0], item[1])
        } else {
            (item[1], item[0])
        };
        let planes = &mut out[o * PER_ORIENT * n..(o + 1) * PER_ORIENT * n];
        one_orientation(dims, heights, (il, iw, item[2]), planes);
    }
}

fn one_orientation(dims: BinDims, heights: &[u8], (il, iw, ih): (u8, u8, u8), out: &mut [f32]) {
    let (l, w, h) = (dims.l as usize, dims.w as usize, dims.h as u32);
    let n = l * w;
    let (il, iw, ih) = (il as usize, iw as usize, ih as u32);
    if il > l || iw > w {
        return;
    }
    // Row maxima over windows of iw along y, then the footprint maximum over il of those.
    let mut rowmax = [0u8; MAX_CELLS];
    for x in 0..l {
        for y in 0..=w - iw {
            rowmax[x * w + y] = heights[x * w + y..x * w + y + iw]
                .iter()
                .copied()
                .max()
                .unwrap_or(0);
        }
    }
    let area = (il * iw) as f32;
    let hf = h as f32;
    let (fits, rest) = out.split_at_mut(n);
    let (landing, rest) = rest.split_at_mut(n);
    let (gap, rest) = rest.split_at_mut(n);
    let (support, contact) = rest.split_at_mut(n);
    let at = |x: usize, y: usize| heights[x * w + y] as u32;
    for x in 0..=l - il {
        for y in 0..=w - iw {
            let c = x * w + y;
            let z = (0..il)
                .map(|dx| rowmax[(x + dx) * w + y])
                .max()
                .unwrap_or(0) as u32;
            if z + ih > h {
                continue;
            }
            let mut empty = 0u32;
            let mut level = 0u32;
            for dx in 0..il {
                for dy in 0..iw {
                    let v = at(x + dx, y + dy);
                    empty += z - v;
                    level += u32::from(v == z);
                }
            }
            let side = |v: u32| v.saturating_sub(z).min(ih);
            let mut touch = 0u32;
            for dx in 0..il {
                touch += if y == 0 { ih } else { side(at(x + dx, y - 1)) };
                touch += if y + iw == w {
                    ih
                } else {
                    side(at(x + dx, y + iw))
                };
            }
            for dy in 0..iw {
                touch += if x == 0 { ih } else { side(at(x - 1, y + dy)) };
                touch += if x + il == l {
                    ih
                } else {
                    side(at(x + il, y + dy))
                };
            }
            fits[c] = 1.0;
            landing[c] = z as f32 / hf;
            gap[c] = empty as f32 / (area * hf);
            support[c] = level as f32 / area;
            contact[c] = touch as f32 / (2 * (il + iw) as u32 * ih) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: BinDims = BinDims { l: 4, w: 3, h: 5 };

    fn planes(heights: &[u8], item: [u8; 3], n_orient: usize) -> Vec<f32> {
        let mut out = vec![9.0; PER_ORIENT * n_orient * D.cells()];
        placement_planes(D, heights, item, n_orient, &mut out);
        out
    }

    #[test]
    fn an_empty_bin_is_flat_with_walls_at_the_corners() {
        let p = planes(&[0; 12], [2, 2, 1], 1);
        let n = 12;
        // Fits at x ∈ 0..=2, y ∈ 0..=1.
        for x in 0..4 {
            for y in 0..3 {
                let c = x * 3 + y;
                let inside = x <= 2 && y <= 1;
                assert_eq!(p[c], if inside { 1.0 } else { 0.0 }, "fits ({x},{y})");
                if inside {
                    assert_eq!(p[n + c], 0.0, "landing");
                    assert_eq!(p[2 * n + c], 0.0, "gap");
                    assert_eq!(p[3 * n + c], 1.0, "support");
                }
            }
        }
        // Corner (0, 0): two of four sides are walls → 4 of 8 side cells touch.
        assert_eq!(p[4 * n], 0.5);
        // (2, 1): the far corner, x + 2 = 4 = L and y + 2 = 3 = W.
        assert_eq!(p[4 * n + 2 * 3 + 1], 0.5);
        // (1, 0): one wall (y = 0) → 2 of 8.
        assert_eq!(p[4 * n + 3], 0.25);
    }

    #[test]
    fn a_step_sets_landing_gap_support_and_contact() {
        // Column x = 0 is 2 high, the rest 0.
        let mut hm = [0u8; 12];
        hm[..3].fill(2);
        let p = planes(&hm, [2, 1, 1], 1);
        let n = 12;
        // At (0, 0) the 2×1 item spans x = 0, 1: lands at 2, one empty cell of 2 under it.
        assert_eq!(p[n], 2.0 / 5.0);
        assert_eq!(p[2 * n], 2.0 / (2.0 * 5.0));
        assert_eq!(p[3 * n], 0.5);
        // At (1, 0) it lands on the floor beside the step: x − 1 = 0 is 2 above z → the
        // side cell touches fully (capped at the item's height 1).
        let c = 3;
        assert_eq!(p[n + c], 0.0);
        assert_eq!(p[3 * n + c], 1.0);
        // sides: y−1 wall ×2, y+1 floor ×2 (0), x−1 step (1), x+2 floor (0) → 3 of 6.
        assert_eq!(p[4 * n + c], 0.5);
    }

    #[test]
    fn too_tall_and_swapped() {
        let hm = [4u8; 12];
        let p = planes(&hm, [1, 1, 2], 1);
        assert!(
            p.iter().all(|&v| v == 0.0),
            "a 2-high item on 4 of 5 fits nowhere"
        );
        // A 3×1 item: upright spans x (3 of 4 rows), swapped spans y (3 of 3 columns).
        let p = planes(&[0; 12], [3, 1, 1], 2);
        let n = 12;
        let fits_up: usize = p[..n].iter().filter(|&&v| v == 1.0).count();
        let fits_sw: usize = p[5 * n..6 * n].iter().filter(|&&v| v == 1.0).count();
        assert_eq!((fits_up, fits_sw), (2 * 3, 4));
        // No item: zeros.
        assert!(planes(&hm, [0, 0, 0], 2).iter().all(|&v| v == 0.0));
    }
}
