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
//!
//! Why one long file (679 lines): the placement, unpack and swap planes share their scratch; 230
//! lines are tests.

use crate::world::bin::Bin;
use crate::world::geometry::{BinDims, MAX_CELLS};
use crate::world::heightmap::CellMask;

/// Derived planes per orientation.
pub const PER_ORIENT: usize = 5;

/// Unpack planes that do not depend on the current item's orientation (see [`unpack_planes`]).
pub const UNPACK_FIXED: usize = 6;
/// Unpack planes per orientation of the current item.
pub const UNPACK_PER_ORIENT: usize = 2;

/// Swap planes per orientation of the current item (unpack level 2, see [`unpack_planes_at`]).
pub const SWAP_PER_ORIENT: usize = 3;

/// Unpack planes of a network whose current item has `n_orient` orientations, at unpack level
/// `level` (0: none, 1: the item and the spot it frees, 2: and where it could go back).
pub const fn unpack_len_at(n_orient: usize, level: u8) -> usize {
    match level {
        0 => 0,
        1 => UNPACK_FIXED + UNPACK_PER_ORIENT * n_orient,
        _ => UNPACK_FIXED + (UNPACK_PER_ORIENT + SWAP_PER_ORIENT) * n_orient,
    }
}

/// [`unpack_len_at`] level 1.
pub const fn unpack_len(n_orient: usize) -> usize {
    unpack_len_at(n_orient, 1)
}

/// Which derived planes a network's `derived` count stands for: placement planes for
/// `orientations` (1 or 2), then the unpack planes of level `unpack` (0: none). The counts
/// are 0 (none), 5 / 10 (placement planes), 13 / 20 (and unpack planes) and 16 / 26 (and swap
/// planes); any other is not a valid network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DerivedSets {
    pub orientations: usize,
    pub unpack: u8,
}

impl DerivedSets {
    pub const NONE: DerivedSets = DerivedSets {
        orientations: 0,
        unpack: 0,
    };

    /// The sets of a `derived` count, `None` where no combination gives it.
    pub fn of(derived: usize) -> Option<DerivedSets> {
        (0..=2usize)
            .flat_map(|o| [(o, 0u8), (o, 1), (o, 2)])
            .filter(|&(o, u)| u == 0 || o > 0)
            .map(|(orientations, unpack)| DerivedSets {
                orientations,
                unpack,
            })
            .find(|s| s.len() == derived)
    }

    /// The derived count of these sets.
    pub const fn len(&self) -> usize {
        PER_ORIENT * self.orientations + unpack_len_at(self.orientations, self.unpack)
    }

    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Placement planes only.
    pub const fn placement(&self) -> usize {
        PER_ORIENT * self.orientations
    }
}

/// What the unpack planes are computed from, beside the heightmap: for every cell the height it
/// would have if the unpackable item covering it were taken out (`floor`; the height itself
/// where no unpackable item covers it), and at the corner of every unpackable item its
/// footprint (l, w; zeros elsewhere). The heightmap alone does not say where one box ends and
/// the next begins; this is what the cell's item ledger knows. Fixed-size, no allocation.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnpackView {
    pub floor: [u8; MAX_CELLS],
    pub corner: [[u8; 2]; MAX_CELLS],
}

impl Default for UnpackView {
    fn default() -> Self {
        UnpackView {
            floor: [0; MAX_CELLS],
            corner: [[0; 2]; MAX_CELLS],
        }
    }
}

impl UnpackView {
    /// Fills the view of `bin` for the items whose corners `mask` (the MDP's unpack mask) holds.
    pub fn fill(&mut self, bin: &Bin, mask: &CellMask) {
        let d = bin.dims();
        let n = d.cells();
        let w = d.w as usize;
        self.floor[..n].copy_from_slice(bin.heightmap().as_slice());
        self.corner[..n].fill([0; 2]);
        for bit in mask.iter().filter(|&b| b < n) {
            let (x, y) = ((bit / w) as u8, (bit % w) as u8);
            let Some(i) = bin.item_at_corner(x, y) else {
                continue;
            };
            let p = bin.items()[i].placement;
            self.corner[bit] = [p.size.l, p.size.w];
            for cx in p.x..p.x + p.size.l {
                for cy in p.y..p.y + p.size.w {
                    let below = bin
                        .items()
                        .iter()
                        .enumerate()
                        .filter(|&(j, o)| j != i && o.placement.covers_cell(cx, cy))
                        .map(|(_, o)| o.placement.top())
                        .max()
                        .unwrap_or(0);
                    self.floor[cx as usize * w + cy as usize] = below;
                }
            }
        }
    }
}

/// Writes the unpack planes (`unpack_len(n_orient) · L·W` values into `out`): at the corner
/// cell of every unpackable item of `view` (zero elsewhere),
///
/// | plane | value at the item's corner |
/// |---|---|
/// | 0 | 1 (an item that can be unpacked) |
/// | 1, 2, 3 | its l / L, w / W, h / H |
/// | 4 | z / H, the height it rests at (the highest floor under it) |
/// | 5 | the space left empty under it, Σ (z − floor) / (l · w · H) |
/// | 6 + 2o | 1 if the current item (orientation o) fits with its corner there once the item is out |
/// | 7 + 2o | where it would land then, z′ / H (0 where it does not fit) |
///
/// The heights of the other unpackable items' footprints are their tops (only one item is
/// taken out at a time).
pub fn unpack_planes(
    dims: BinDims,
    heights: &[u8],
    view: &UnpackView,
    item: [u8; 3],
    n_orient: usize,
    out: &mut [f32],
) {
    unpack_planes_at(dims, heights, view, item, n_orient, 1, out);
}

/// [`unpack_planes`] at unpack level `level` (1 or 2). Level 2 (a swap: the item out, the
/// current item into its corner, the item back on the bin) adds, after those, per orientation
/// o of the current item where it fits there:
///
/// | plane | value at the item's corner |
/// |---|---|
/// | 6 + 2·n_orient + 3o | 1 if the item taken out fits back anywhere (upright, or either way with two orientations) |
/// | 7 + 2·n_orient + 3o | the lowest it could rest then, z″ / H |
/// | 8 + 2·n_orient + 3o | the least space it would leave empty under itself, as the gap plane |
pub fn unpack_planes_at(
    dims: BinDims,
    heights: &[u8],
    view: &UnpackView,
    item: [u8; 3],
    n_orient: usize,
    level: u8,
    out: &mut [f32],
) {
    let n = dims.cells();
    out.fill(0.0);
    if heights.len() < n {
        return;
    }
    let (l, w) = (dims.l as usize, dims.w as usize);
    let (lf, wf, hf) = (dims.l as f32, dims.w as f32, dims.h as f32);
    for c in 0..n {
        let [il, iw] = view.corner[c];
        if il == 0 || iw == 0 {
            continue;
        }
        let (x0, y0) = (c / w, c % w);
        let (il, iw) = (il as usize, iw as usize);
        if x0 + il > l || y0 + iw > w {
            continue;
        }
        let mut z = 0u32;
        let mut floor_sum = 0u32;
        for x in x0..x0 + il {
            for y in y0..y0 + iw {
                let f = view.floor[x * w + y] as u32;
                z = z.max(f);
                floor_sum += f;
            }
        }
        let top = heights[c] as u32;
        let top_of_item = top.max(z);
        let area = (il * iw) as u32;
        out[c] = 1.0;
        out[n + c] = il as f32 / lf;
        out[2 * n + c] = iw as f32 / wf;
        out[3 * n + c] = top.saturating_sub(z) as f32 / hf;
        out[4 * n + c] = z as f32 / hf;
        out[5 * n + c] = (z * area - floor_sum) as f32 / (area as f32 * hf);
        if item.contains(&0) {
            continue;
        }
        let inside = |x: usize, y: usize| (x0..x0 + il).contains(&x) && (y0..y0 + iw).contains(&y);
        for o in 0..n_orient {
            let (cl, cw) = if o == 0 {
                (item[0] as usize, item[1] as usize)
            } else {
                (item[1] as usize, item[0] as usize)
            };
            if x0 + cl > l || y0 + cw > w {
                continue;
            }
            let mut land = 0u32;
            for x in x0..x0 + cl {
                for y in y0..y0 + cw {
                    let v = if inside(x, y) {
                        view.floor[x * w + y]
                    } else {
                        heights[x * w + y]
                    };
                    land = land.max(v as u32);
                }
            }
            if land + item[2] as u32 <= dims.h as u32 {
                out[(6 + 2 * o) * n + c] = 1.0;
                out[(7 + 2 * o) * n + c] = land as f32 / hf;
                if level >= 2 {
                    // The bin after the swap's first two moves: the item out, the current
                    // item in its corner.
                    let mut after = [0u8; MAX_CELLS];
                    after[..n].copy_from_slice(&heights[..n]);
                    for x in x0..x0 + il {
                        for y in y0..y0 + iw {
                            after[x * w + y] = view.floor[x * w + y];
                        }
                    }
                    let top = (land + item[2] as u32) as u8;
                    for x in x0..x0 + cl {
                        for y in y0..y0 + cw {
                            after[x * w + y] = top;
                        }
                    }
                    let uh = (top_of_item - z) as u8;
                    let sizes = [(il, iw), (iw, il)];
                    let mut best: Option<(u32, f32)> = None;
                    for &(ul, uw) in &sizes[..n_orient.clamp(1, 2)] {
                        if let Some(b) = lowest_fit(dims, &after[..n], (ul, uw, uh)) {
                            best = Some(best.map_or(b, |a| (a.0.min(b.0), a.1.min(b.1))));
                        }
                    }
                    if let Some((z2, gap)) = best {
                        let base =
                            UNPACK_FIXED + UNPACK_PER_ORIENT * n_orient + SWAP_PER_ORIENT * o;
                        out[base * n + c] = 1.0;
                        out[(base + 1) * n + c] = z2 as f32 / hf;
                        out[(base + 2) * n + c] = gap;
                    }
                }
            }
        }
    }
}

/// Over every spot where an item of (l, w, h) fits on `heights` (inside the bin, its top within
/// H): the lowest it rests, and the least empty space it leaves under itself (the gap plane's
/// ratio); `None` where it fits nowhere.
fn lowest_fit(
    dims: BinDims,
    heights: &[u8],
    (il, iw, ih): (usize, usize, u8),
) -> Option<(u32, f32)> {
    let (l, w, h) = (dims.l as usize, dims.w as usize, dims.h as u32);
    if il == 0 || iw == 0 || il > l || iw > w {
        return None;
    }
    let area = (il * iw) as f32;
    let mut best: Option<(u32, f32)> = None;
    for x in 0..=l - il {
        for y in 0..=w - iw {
            let mut z = 0u32;
            let mut sum = 0u32;
            for dx in 0..il {
                for &v in &heights[(x + dx) * w + y..(x + dx) * w + y + iw] {
                    z = z.max(v as u32);
                    sum += v as u32;
                }
            }
            if z + ih as u32 > h {
                continue;
            }
            let gap = (z * (il * iw) as u32 - sum) as f32 / (area * h as f32);
            best = Some(best.map_or((z, gap), |(bz, bg)| (bz.min(z), bg.min(gap))));
        }
    }
    best
}

/// All derived planes of `sets` into `out` (`sets.len() · L·W` values): the placement planes,
/// then the unpack planes of `view` (zeros where the state has no view).
pub fn derived_planes(
    dims: BinDims,
    heights: &[u8],
    item: [u8; 3],
    sets: DerivedSets,
    view: Option<&UnpackView>,
    out: &mut [f32],
) {
    let n = dims.cells();
    let (placement, unpack) = out.split_at_mut(sets.placement() * n);
    placement_planes(dims, heights, item, sets.orientations, placement);
    if sets.unpack > 0 {
        match view {
            Some(v) => unpack_planes_at(
                dims,
                heights,
                v,
                item,
                sets.orientations,
                sets.unpack,
                unpack,
            ),
            None => unpack.fill(0.0),
        }
    }
}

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

    fn put(bin: &mut Bin, seq: u32, size: [u8; 3], x: u8, y: u8) {
        let item = crate::world::geometry::Item::new(size[0], size[1], size[2]);
        let p = bin
            .placement_at(item, crate::world::geometry::Orientation::Upright, x, y)
            .expect("inside");
        bin.place(item, seq, p).expect("placed");
    }

    #[test]
    fn unpack_planes_describe_each_uncovered_item_and_the_spot_it_frees() {
        // A (2×1×2) at the corner with B (1×1×1) on it: A is covered. C (1×2×3) at (2, 1).
        let mut bin = Bin::new(D);
        put(&mut bin, 0, [2, 1, 2], 0, 0);
        put(&mut bin, 1, [1, 1, 1], 0, 0);
        put(&mut bin, 2, [1, 2, 3], 2, 1);
        let mut mask = CellMask::new();
        mask.set(0); // B's corner
        mask.set(2 * 3 + 1); // C's corner
        let mut view = UnpackView::default();
        view.fill(&bin, &mask);
        // Only B's and C's footprints drop: to A's top under B, to the floor under C.
        assert_eq!(&view.floor[..12], &[2, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(view.corner[0], [1, 1]);
        assert_eq!(view.corner[7], [1, 2]);
        assert_eq!(view.corner.iter().filter(|c| c[0] > 0).count(), 2);
        let hm = bin.heightmap().as_slice().to_vec();
        let n = 12;
        let planes = |item: [u8; 3]| {
            let mut out = vec![9.0; unpack_len(1) * n];
            unpack_planes(D, &hm, &view, item, 1, &mut out);
            out
        };
        let at = |p: &[f32], plane: usize, c: usize| p[plane * n + c];
        let small = planes([1, 1, 1]);
        // B: l 1/4, w 1/3, h 1/5, resting at 2/5 on a full floor; the small item lands at 2/5.
        let b: Vec<f32> = (0..8).map(|k| at(&small, k, 0)).collect();
        assert_eq!(b, vec![1.0, 0.25, 1.0 / 3.0, 0.2, 0.4, 0.0, 1.0, 0.4]);
        // C: l 1/4, w 2/3, h 3/5, on the floor; the small item lands on the floor.
        let cc: Vec<f32> = (0..8).map(|k| at(&small, k, 7)).collect();
        assert_eq!(cc, vec![1.0, 0.25, 2.0 / 3.0, 0.6, 0.0, 0.0, 1.0, 0.0]);
        // Nothing anywhere else.
        let lit = (0..8 * n).filter(|&i| small[i] != 0.0 && i % n != 0 && i % n != 7);
        assert_eq!(lit.count(), 0);
        // A 2×2×3 item at B's corner spans A's top (2, outside B) and lands at 2: it fits
        // (2 + 3 = 5); one 1 taller would not.
        let big = planes([2, 2, 3]);
        assert_eq!((at(&big, 6, 0), at(&big, 7, 0)), (1.0, 0.4));
        let tall = planes([2, 2, 4]);
        assert_eq!((at(&tall, 6, 0), at(&tall, 7, 0)), (0.0, 0.0));
        // At C's corner (2, 1) the 2×2 footprint reaches x = 3: inside the bin, on the floor.
        assert_eq!((at(&tall, 6, 7), at(&tall, 7, 7)), (1.0, 0.0));
        // No current item: the item's own planes stay, the fit planes are zero.
        let none = planes([0, 0, 0]);
        assert_eq!(at(&none, 3, 7), 0.6);
        assert_eq!(at(&none, 6, 7), 0.0);
    }

    #[test]
    fn derived_counts_name_their_sets() {
        for (d, o, u) in [
            (0, 0, 0),
            (5, 1, 0),
            (10, 2, 0),
            (13, 1, 1),
            (20, 2, 1),
            (16, 1, 2),
            (26, 2, 2),
        ] {
            let s = DerivedSets::of(d).expect("valid");
            assert_eq!((s.orientations, s.unpack, s.len()), (o, u, d));
        }
        for d in [1, 6, 8, 12, 15, 18, 25] {
            assert_eq!(DerivedSets::of(d), None, "{d}");
        }
    }

    /// The swap planes against the bin's own moves: take the item out (`Bin::remove_at`), put
    /// the current item in its corner (`Bin::placement_at`), and try the item back at every
    /// cell, over the states of a few heuristic episodes.
    #[test]
    fn swap_planes_agree_with_the_bins_own_moves() {
        use crate::mdp::{Agent, EnvConfig, HeuristicAgent, PackUnpackEnv, UnpackRule};
        use crate::world::dataset::{self, DatasetKind};
        use crate::world::geometry::Orientation;
        let cfg = EnvConfig {
            buffer: 4,
            unpack_when_stuck: true,
            swap_unpacks: 2,
            ..EnvConfig::default()
        };
        let d = cfg.dims;
        let n = d.cells();
        let w = d.w as usize;
        let hf = d.h as f32;
        let mut checked = 0;
        let mut refits = 0;
        for (k, seq) in dataset::generate_many(DatasetKind::Data1, d, 90, 4)
            .into_iter()
            .enumerate()
        {
            let mut env = PackUnpackEnv::new(cfg);
            env.reset(seq);
            let mut agent = HeuristicAgent::new(
                crate::heuristics::by_name("floor", 0, 1).expect("floor"),
                UnpackRule::Greedy,
                k as u64,
            );
            let mut view = UnpackView::default();
            let mut out = vec![0.0; unpack_len_at(1, 2) * n];
            while let Some(a) = agent.act(&env) {
                let bin = env.bin();
                // Every uncovered item, not only the ones the MDP offers now.
                let mut mask = CellMask::new();
                for (i, it) in bin.items().iter().enumerate() {
                    if bin.is_uncovered(i) {
                        mask.set(it.placement.x as usize * w + it.placement.y as usize);
                    }
                }
                let cur = env.current().map(|c| c.item);
                let item = cur.map_or([0; 3], |i| [i.l, i.w, i.h]);
                view.fill(bin, &mask);
                unpack_planes_at(d, bin.heightmap().as_slice(), &view, item, 1, 2, &mut out);
                for c in mask.iter() {
                    let (x, y) = ((c / w) as u8, (c % w) as u8);
                    let mut b = bin.clone();
                    let taken = b.remove_at(x, y).expect("uncovered");
                    assert_eq!(out[c], 1.0);
                    assert_eq!(out[4 * n + c], taken.placement.z as f32 / hf, "rests at z");
                    let Some(cur) = cur else { continue };
                    let fits = b.placement_at(cur, Orientation::Upright, x, y);
                    assert_eq!(out[6 * n + c] == 1.0, fits.is_some(), "current fits");
                    let Some(p) = fits else { continue };
                    assert_eq!(out[7 * n + c], p.z as f32 / hf);
                    b.place(cur, 999, p).expect("placed");
                    let size = taken.placement.size;
                    let back: Vec<_> = (0..d.l)
                        .flat_map(|bx| (0..d.w).map(move |by| (bx, by)))
                        .filter_map(|(bx, by)| b.placement_at(size, Orientation::Upright, bx, by))
                        .collect();
                    assert_eq!(out[8 * n + c] == 1.0, !back.is_empty(), "goes back");
                    checked += 1;
                    if let Some(z) = back.iter().map(|p| p.z).min() {
                        assert_eq!(out[9 * n + c], z as f32 / hf, "lowest back");
                        refits += 1;
                    }
                }
                if env.step(a).is_err() || env.is_done() {
                    break;
                }
            }
        }
        assert!(
            checked > 50 && refits > 20,
            "{checked} swaps checked, {refits} go back"
        );
    }
}
