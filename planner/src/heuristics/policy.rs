//! The `Policy` trait: what every packing heuristic (and PUN's packing branch) answers.

use crate::world::bin::Bin;
use crate::world::feasibility::{FeasibilityMask, Rule};
use crate::world::geometry::{Item, Orientation, Placement, MAX_CELLS};

/// What a packing policy sees when asked where the current item goes.
pub struct PackContext<'a> {
    pub bin: &'a Bin,
    /// The current item as it arrived.
    pub item: Item,
    pub rule: Rule,
    pub rotation: bool,
    /// Feasible positions of `item` on `bin` under `rule`, already computed.
    pub feasible: &'a FeasibilityMask,
}

impl PackContext<'_> {
    /// Decodes a mask bit into its placement.
    pub fn placement_of(&self, bit: usize) -> Placement {
        decode_bit(self.bin, self.item, self.feasible, bit)
    }

    /// The feasible placement at (x, y) in orientation `o`, if any.
    pub fn feasible_at(&self, o: Orientation, x: u8, y: u8) -> Option<Placement> {
        let d = self.bin.dims();
        if x >= d.l || y >= d.w {
            return None;
        }
        let bit = crate::world::feasibility::action_index(o, d.index(x as usize, y as usize));
        self.feasible.mask.get(bit).then(|| self.placement_of(bit))
    }
}

/// The placement a feasibility-mask bit stands for.
pub fn decode_bit(bin: &Bin, item: Item, feasible: &FeasibilityMask, bit: usize) -> Placement {
    let o = if bit >= MAX_CELLS {
        Orientation::Swapped
    } else {
        Orientation::Upright
    };
    let cell = bit % MAX_CELLS;
    let w = bin.dims().w as usize;
    Placement {
        x: (cell / w) as u8,
        y: (cell % w) as u8,
        z: feasible.z0[bit],
        orientation: o,
        size: item.oriented(o),
    }
}

/// A packing policy: picks a feasible placement for the current item, or `None` when it has no
/// candidate (which ends a pack-only episode).
///
/// Policies with incremental state (EMS, extreme points) are told of every change to the bin.
pub trait Policy: Send {
    fn name(&self) -> &str;

    /// A new, empty bin.
    fn reset(&mut self, _bin: &Bin) {}

    fn choose(&mut self, ctx: &PackContext) -> Option<Placement>;

    /// `p` was just placed; `bin` already holds it.
    fn placed(&mut self, _bin: &Bin, _p: &Placement) {}

    /// An item was removed from the bin (unpacking); `bin` no longer holds it. Incremental
    /// policies rebuild their state from the remaining items.
    fn removed(&mut self, bin: &Bin) {
        self.reset(bin);
        for it in bin.items() {
            self.placed(bin, &it.placement);
        }
    }
}

/// Picks, among the feasible placements `candidates` yields, the one with the smallest
/// `(score, x, y, orientation)`: the tie-break of `BENCHMARKS.md`.
pub fn pick_min<I, F>(candidates: I, mut score: F) -> Option<Placement>
where
    I: IntoIterator<Item = Placement>,
    F: FnMut(&Placement) -> i64,
{
    candidates
        .into_iter()
        .map(|p| ((score(&p), p.x, p.y, p.orientation), p))
        .min_by_key(|(k, _)| *k)
        .map(|(_, p)| p)
}

/// The deepest-bottom-left score `x + y + 100·z`.
pub fn dbl_score(p: &Placement) -> i64 {
    p.x as i64 + p.y as i64 + 100 * p.z as i64
}
