//! Feasibility (stability) rules and feasibility masks over all positions of one item.
//!
//! Every rule first requires the footprint inside the bin and `z0 + h ≤ H`, where `z0` is the
//! landing height (max of the heightmap under the footprint). Then, with `r` the share of
//! footprint cells whose height equals `z0` (the supported area):
//!
//! * [`Rule::Code`] — as in the released code of Zhao et al. (AAAI 2021): of the four footprint
//!   corner cells let `rm` be their max and `sc` how many equal `rm`; infeasible if `sc < 3`;
//!   feasible iff `r > 0.95`, or (`rm = z0`, `sc = 3`, `r > 0.85`), or (`rm = z0`, `sc = 4`,
//!   `r > 0.50`).
//! * [`Rule::Paper`] — as stated in that paper's text: feasible iff `r > 0.95`, or (three
//!   corners at `z0` and `r > 0.80`), or (four corners at `z0` and `r > 0.60`).
//! * [`Rule::Support`] — support area only: feasible iff `r ≥ threshold`.

use crate::world::geometry::{BinDims, Item, Orientation};
use crate::world::heightmap::{CellMask, Heightmap};
use std::str::FromStr;

/// A stability rule, selectable by name: `code`, `paper` or `support:<threshold>`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Rule {
    #[default]
    Code,
    Paper,
    Support(f32),
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RuleParseError {
    #[error("unknown feasibility rule {0:?}: expected code, paper or support:<0..1>")]
    Unknown(String),
    #[error("support threshold {0:?} is not a number in [0, 1]")]
    BadThreshold(String),
}

impl FromStr for Rule {
    type Err = RuleParseError;
    fn from_str(s: &str) -> Result<Rule, RuleParseError> {
        match s {
            "code" => Ok(Rule::Code),
            "paper" => Ok(Rule::Paper),
            _ => match s.strip_prefix("support:") {
                Some(t) => match t.parse::<f32>() {
                    Ok(v) if (0.0..=1.0).contains(&v) => Ok(Rule::Support(v)),
                    _ => Err(RuleParseError::BadThreshold(t.to_string())),
                },
                None => Err(RuleParseError::Unknown(s.to_string())),
            },
        }
    }
}

impl std::fmt::Display for Rule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rule::Code => write!(f, "code"),
            Rule::Paper => write!(f, "paper"),
            Rule::Support(t) => write!(f, "support:{t}"),
        }
    }
}

/// The quantities a rule looks at for one footprint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Support {
    /// Landing height.
    pub z0: u8,
    /// Footprint cells at height `z0`.
    pub at_z0: u16,
    /// Footprint area.
    pub area: u16,
    /// Max of the four corner cells.
    pub corner_max: u8,
    /// Corners equal to `corner_max`.
    pub corners_at_max: u8,
    /// Corners equal to `z0`.
    pub corners_at_z0: u8,
}

impl Support {
    /// Measures the footprint of an `l × w` item with its corner at (x, y); the footprint must
    /// lie inside the heightmap.
    pub fn measure(hm: &Heightmap, x: usize, y: usize, l: usize, w: usize) -> Support {
        let z0 = hm.max_under(x, y, l, w);
        let mut at = 0u16;
        for xi in x..x + l {
            for yi in y..y + w {
                at += (hm.get(xi, yi) == z0) as u16;
            }
        }
        let c = [
            hm.get(x, y),
            hm.get(x + l - 1, y),
            hm.get(x, y + w - 1),
            hm.get(x + l - 1, y + w - 1),
        ];
        let cm = c.iter().copied().max().unwrap_or(0);
        Support {
            z0,
            at_z0: at,
            area: (l * w) as u16,
            corner_max: cm,
            corners_at_max: c.iter().filter(|&&v| v == cm).count() as u8,
            corners_at_z0: c.iter().filter(|&&v| v == z0).count() as u8,
        }
    }
}

impl Rule {
    /// Whether a footprint with these support figures is stable under the rule (height limit
    /// and bounds are checked separately).
    #[inline]
    pub fn stable(&self, s: &Support) -> bool {
        // r compared as integers: at/area > t  ⇔  100·at > t·100·area.
        let r100 = 100 * s.at_z0 as u32;
        let a = s.area as u32;
        match *self {
            Rule::Code => {
                if s.corners_at_max < 3 {
                    return false;
                }
                r100 > 95 * a
                    || (s.corner_max == s.z0 && s.corners_at_max == 3 && r100 > 85 * a)
                    || (s.corner_max == s.z0 && s.corners_at_max == 4 && r100 > 50 * a)
            }
            Rule::Paper => {
                r100 > 95 * a
                    || (s.corners_at_z0 == 3 && r100 > 80 * a)
                    || (s.corners_at_z0 == 4 && r100 > 60 * a)
            }
            Rule::Support(t) => s.at_z0 as f32 >= t * s.area as f32 - 1e-6,
        }
    }

    /// Landing height if the oriented item at (x, y) is feasible, else `None`.
    pub fn check(&self, hm: &Heightmap, size: Item, x: usize, y: usize) -> Option<u8> {
        let d = hm.dims();
        if size.l == 0 || size.w == 0 {
            return None;
        }
        if x + size.l as usize > d.l as usize || y + size.w as usize > d.w as usize {
            return None;
        }
        let s = Support::measure(hm, x, y, size.l as usize, size.w as usize);
        (s.z0 as u32 + size.h as u32 <= d.h as u32 && self.stable(&s)).then_some(s.z0)
    }
}

/// Feasible positions of one item in all allowed orientations, with their landing heights.
///
/// Bit `o·MAX_CELLS + x·W + y` is set when orientation `o` at (x, y) is feasible.
#[derive(Clone)]
pub struct FeasibilityMask {
    pub mask: CellMask,
    /// Landing height per bit (valid where the bit is set).
    pub z0: [u8; CellMask::CAPACITY],
}

impl Default for FeasibilityMask {
    fn default() -> Self {
        FeasibilityMask {
            mask: CellMask::new(),
            z0: [0; CellMask::CAPACITY],
        }
    }
}

/// Offset of orientation `o` in a [`FeasibilityMask`].
#[inline]
pub fn action_index(o: Orientation, cell: usize) -> usize {
    o.index() * crate::world::geometry::MAX_CELLS + cell
}

impl FeasibilityMask {
    /// Fills the mask for `item` on `hm` under `rule`, for the orientations allowed. Allocation
    /// free; this is the hot path of training.
    pub fn compute(&mut self, hm: &Heightmap, item: Item, rule: Rule, rotation: bool) {
        self.mask.clear_all();
        let d = hm.dims();
        for (oi, o) in item.orientations(rotation).iter().enumerate() {
            let Some(size) = *o else { continue };
            self.compute_orientation(hm, d, size, oi, rule);
        }
    }

    fn compute_orientation(
        &mut self,
        hm: &Heightmap,
        d: BinDims,
        size: Item,
        oi: usize,
        rule: Rule,
    ) {
        if size.h > d.h {
            return;
        }
        let base = oi * crate::world::geometry::MAX_CELLS;
        let (mask, z0s) = (&mut self.mask, &mut self.z0);
        scan_stable(hm, size.l, size.w, d.h - size.h, rule, |cell, z0| {
            mask.set(base + cell);
            z0s[base + cell] = z0;
        });
    }

    pub fn is_empty(&self) -> bool {
        self.mask.is_empty()
    }
}

/// The four corner cells of the `l × w` footprint at (x, y) of a row-major heightmap `W` wide,
/// their max and how many equal it; `None` where `rule` rejects on the corners alone (the code
/// rule with fewer than three at the max), so the footprint need not be scanned.
#[inline]
fn corners(
    cells: &[u8],
    bw: usize,
    x: usize,
    y: usize,
    l: usize,
    w: usize,
    rule: Rule,
) -> Option<([u8; 4], u8, u8)> {
    let c = [
        cells[x * bw + y],
        cells[(x + l - 1) * bw + y],
        cells[x * bw + y + w - 1],
        cells[(x + l - 1) * bw + y + w - 1],
    ];
    let cm = c[0].max(c[1]).max(c[2]).max(c[3]);
    let at_max = c.iter().filter(|&&v| v == cm).count() as u8;
    (!(matches!(rule, Rule::Code) && at_max < 3)).then_some((c, cm, at_max))
}

/// Calls `f(x·W + y, z0)` for every corner (x, y) where an `l × w` footprint lies inside the
/// heightmap, lands at `z0 ≤ hmax` and is stable under `rule`, in increasing cell order.
fn scan_stable(hm: &Heightmap, l: u8, w: u8, hmax: u8, rule: Rule, mut f: impl FnMut(usize, u8)) {
    let d = hm.dims();
    let (l, w) = (l as usize, w as usize);
    let (bl, bw) = (d.l as usize, d.w as usize);
    if l == 0 || w == 0 || l > bl || w > bw {
        return;
    }
    let cells = hm.as_slice();
    // Row maxima over windows of width w: rowmax[x][y] = max(h[x][y..y+w]).
    let ny = bw - w + 1;
    let nx = bl - l + 1;
    let mut rowmax = [0u8; crate::world::geometry::MAX_CELLS];
    for x in 0..bl {
        let row = &cells[x * bw..x * bw + bw];
        for y in 0..ny {
            let mut m = 0;
            for &v in &row[y..y + w] {
                m = m.max(v);
            }
            rowmax[x * ny + y] = m;
        }
    }
    let area = (l * w) as u16;
    for x in 0..nx {
        for y in 0..ny {
            let Some((c, cm, corners_at_max)) = corners(cells, bw, x, y, l, w, rule) else {
                continue;
            };
            let mut z0 = 0;
            for xi in x..x + l {
                z0 = z0.max(rowmax[xi * ny + y]);
            }
            if z0 > hmax {
                continue;
            }
            let mut at = 0u16;
            for xi in x..x + l {
                for &v in &cells[xi * bw + y..xi * bw + y + w] {
                    at += (v == z0) as u16;
                }
            }
            let s = Support {
                z0,
                at_z0: at,
                area,
                corner_max: cm,
                corners_at_max,
                corners_at_z0: c.iter().filter(|&&v| v == z0).count() as u8,
            };
            if rule.stable(&s) {
                f(x * bw + y, z0);
            }
        }
    }
}

/// Counts of feasible placements ([`FeasibilityMask::compute`]'s `mask.count()`) for many items
/// on one heightmap, sharing the work between items of the same footprint: the stable corners
/// of a footprint do not depend on the item's height, only the landing-height limit does. The
/// search asks this for every item of its prior on every bin it probes.
///
/// A footprint is measured from prefix sums of "cells at least this high", one table per
/// height present in the bin: the landing height is the largest level with a cell under the
/// footprint, and the supported cells are those at or above it, each a four-read sum.
///
/// The cache holds one heightmap; asking about another one starts it afresh. Its storage is
/// reserved at construction and grows only for a taller or wider bin than any before.
#[derive(Clone)]
pub struct FitCounter {
    /// The held heightmap (`dims` is `None` before the first).
    held: Heightmap,
    dims: Option<BinDims>,
    rule: Rule,
    /// Per footprint counted on the held heightmap, the number of stable corners with landing
    /// height ≤ z, for z = 0..=H.
    below: Vec<[u16; 256]>,
    /// The distinct heights of the held heightmap, ascending; `level_of[v]` is the index of
    /// height `v` among them, `above[v]` that of the lowest height above `v` (or their count).
    levels: Vec<u8>,
    level_of: [u8; 256],
    above: [u8; 256],
    /// Per level, the (L+1)·(W+1) prefix sums of cells at least that high; built on the
    /// second footprint asked about (one footprint is cheaper to scan directly); `levels` is
    /// empty until then.
    sums: Vec<u16>,
    /// `slot[(l−1)·MAX_SIDE + (w−1)]` is (`gen` then, the footprint's index in `below` + 1);
    /// it counts while its `gen` is the current one, the count of heightmaps held so far.
    slot: Vec<(u32, u8)>,
    gen: u32,
}

/// A [`FitCounter`] holding one heightmap ([`FitCounter::on`]).
pub struct HeldFits<'a> {
    counter: &'a mut FitCounter,
}

impl HeldFits<'_> {
    /// [`FitCounter::count`] on the held heightmap and rule.
    pub fn count(&mut self, item: Item, rotation: bool) -> usize {
        let Some(d) = self.counter.dims else { return 0 };
        let mut n = 0;
        for size in item.orientations(rotation).into_iter().flatten() {
            if size.h <= d.h {
                n += self.counter.below_for(size.l, size.w, d.h - size.h);
            }
        }
        n
    }
}

/// Footprints one [`FitCounter`] keeps per heightmap; more are counted without the cache.
pub const FIT_FOOTPRINTS: usize = 32;

impl Default for FitCounter {
    fn default() -> Self {
        let side = BinDims::STANDARD.l as usize + 1;
        FitCounter {
            held: Heightmap::new(BinDims::STANDARD),
            dims: None,
            rule: Rule::Code,
            below: Vec::with_capacity(FIT_FOOTPRINTS),
            levels: Vec::with_capacity(256),
            level_of: [0; 256],
            above: [0; 256],
            sums: Vec::with_capacity((BinDims::STANDARD.h as usize + 1) * side * side),
            slot: vec![(0, 0); crate::world::geometry::MAX_CELLS],
            gen: 0,
        }
    }
}

impl FitCounter {
    /// The number of feasible placements of `item` on `hm` under `rule` over the orientations
    /// allowed: equal to `mask.count()` after [`FeasibilityMask::compute`] with the same
    /// arguments.
    pub fn count(&mut self, hm: &Heightmap, item: Item, rule: Rule, rotation: bool) -> usize {
        self.on(hm, rule).count(item, rotation)
    }

    /// The counter holding `hm` under `rule`, for asking about many items on it without
    /// comparing the heightmap each time.
    pub fn on(&mut self, hm: &Heightmap, rule: Rule) -> HeldFits<'_> {
        if self.dims != Some(hm.dims())
            || self.rule != rule
            || self.held.as_slice() != hm.as_slice()
        {
            self.hold(hm, rule);
        }
        HeldFits { counter: self }
    }

    /// Takes `hm` as the held heightmap: forgets the footprints, builds the level sums.
    fn hold(&mut self, hm: &Heightmap, rule: Rule) {
        self.held.clone_from(hm);
        self.dims = Some(hm.dims());
        self.rule = rule;
        self.below.clear();
        self.levels.clear();
        self.gen = self.gen.wrapping_add(1);
        if self.gen == 0 {
            // Wrapped: no slot may look current.
            self.slot.iter_mut().for_each(|s| *s = (0, 0));
            self.gen = 1;
        }
    }

    /// Builds the level sums of the held heightmap.
    fn sum_levels(&mut self) {
        let Some(d) = self.dims else { return };
        let cells = self.held.as_slice();
        let mut present = [false; 256];
        for &v in cells {
            present[v as usize] = true;
        }
        self.levels.clear();
        for (v, _) in present.iter().enumerate().filter(|(_, &p)| p) {
            self.level_of[v] = self.levels.len() as u8;
            self.levels.push(v as u8);
        }
        let mut next = self.levels.len() as u8;
        for v in (0..256usize).rev() {
            self.above[v] = next;
            if present[v] {
                next = self.level_of[v];
            }
        }
        let (bl, bw) = (d.l as usize, d.w as usize);
        let stride = (bl + 1) * (bw + 1);
        self.sums.clear();
        self.sums.resize(self.levels.len() * stride, 0);
        for (j, &t) in self.levels.iter().enumerate() {
            let s = &mut self.sums[j * stride..(j + 1) * stride];
            for x in 0..bl {
                for y in 0..bw {
                    let inside = (cells[x * bw + y] >= t) as u16;
                    s[(x + 1) * (bw + 1) + y + 1] =
                        s[x * (bw + 1) + y + 1] + s[(x + 1) * (bw + 1) + y] - s[x * (bw + 1) + y]
                            + inside;
                }
            }
        }
    }

    /// Cells of the `l × w` footprint at (x, y) at least as high as level `j`.
    #[inline]
    fn at_least(&self, j: usize, x: usize, y: usize, l: usize, w: usize) -> u16 {
        let Some(d) = self.dims else { return 0 };
        let cw = d.w as usize + 1;
        let s = &self.sums[j * (d.l as usize + 1) * cw..];
        s[(x + l) * cw + y + w] + s[x * cw + y] - s[x * cw + y + w] - s[(x + l) * cw + y]
    }

    /// Stable corners of an `l × w` footprint on the held heightmap landing at ≤ `z`.
    fn below_for(&mut self, l: u8, w: u8, z: u8) -> usize {
        let Some(d) = self.dims else { return 0 };
        if l == 0 || w == 0 || l > d.l || w > d.w {
            return 0;
        }
        let key = (l as usize - 1) * crate::world::geometry::MAX_SIDE + (w as usize - 1);
        let (g, i) = self.slot[key];
        if g == self.gen && i > 0 {
            return self.below[i as usize - 1][z as usize] as usize;
        }
        let hist = if self.below.is_empty() {
            self.scan(l, w)
        } else {
            if self.levels.is_empty() {
                self.sum_levels();
            }
            self.measure(l as usize, w as usize)
        };
        let n = hist[z as usize] as usize;
        if self.below.len() < FIT_FOOTPRINTS {
            self.below.push(hist);
            self.slot[key] = (self.gen, self.below.len() as u8);
        }
        n
    }

    /// As [`Self::measure`], by scanning every footprint cell.
    fn scan(&self, l: u8, w: u8) -> [u16; 256] {
        let mut hist = [0u16; 256];
        let Some(d) = self.dims else { return hist };
        scan_stable(&self.held, l, w, u8::MAX, self.rule, |_, z0| {
            hist[z0 as usize] += 1
        });
        for i in 1..=d.h as usize {
            hist[i] += hist[i - 1];
        }
        hist
    }

    /// Per landing height z, the stable corners of an `l × w` footprint landing at ≤ z.
    fn measure(&self, l: usize, w: usize) -> [u16; 256] {
        let mut hist = [0u16; 256];
        let Some(d) = self.dims else { return hist };
        let (bl, bw) = (d.l as usize, d.w as usize);
        if l == 0 || w == 0 || l > bl || w > bw {
            return hist;
        }
        let cells = self.held.as_slice();
        let area = (l * w) as u16;
        let top = self.levels.len();
        for x in 0..=bl - l {
            for y in 0..=bw - w {
                let Some((c, cm, corners_at_max)) = corners(cells, bw, x, y, l, w, self.rule)
                else {
                    continue;
                };
                // The landing height is the highest level with a cell under the footprint:
                // the corners' max unless some cell stands above it.
                let mut j = self.level_of[cm as usize] as usize;
                let mut up = self.above[cm as usize] as usize;
                while up < top && self.at_least(up, x, y, l, w) > 0 {
                    j = up;
                    up += 1;
                }
                let z0 = self.levels[j];
                let s = Support {
                    z0,
                    at_z0: self.at_least(j, x, y, l, w),
                    area,
                    corner_max: cm,
                    corners_at_max,
                    corners_at_z0: c.iter().filter(|&&v| v == z0).count() as u8,
                };
                if self.rule.stable(&s) {
                    hist[z0 as usize] += 1;
                }
            }
        }
        for i in 1..=d.h as usize {
            hist[i] += hist[i - 1];
        }
        hist
    }
}
