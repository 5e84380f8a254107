//! The pack-and-unpack MDP of PUN (paper §3.1): the bin, the current item, a first-in last-out
//! buffer of at most `B` unpacked items, and the position in the conveyor sequence.
//!
//! * `Pack(x, y, o)` places the current item with its front-left-bottom corner at (x, y); the
//!   next current item is the top of the buffer if it is not empty, else the next conveyor item.
//! * `Unpack(x, y)` removes the uncovered packed item whose corner is at (x, y) and pushes it
//!   onto the buffer; the current item stays. The heightmap is recomputed from the remaining
//!   items.
//! * The episode ends when an unpack would push the buffer past `B` (the masks never offer
//!   one), when no pack and no unpack action is valid, when the sequence and the buffer are
//!   exhausted, or after `max_steps` steps (a guard against pack/unpack cycles).
//!
//! `B = 0` is the pack-only problem: no unpack action is ever valid.
//!
//! Why one long file (832 lines): the MDP's state and its step are one invariant (masks follow
//! every change).

mod agents;
mod masks;
pub mod wasted;

pub use agents::{Agent, HeuristicAgent, UnpackRule};
pub use masks::HeuristicMasker;

use crate::world::bin::{Bin, BinError};
use crate::world::dataset::{DatasetKind, Sequence};
use crate::world::feasibility::{action_index, FeasibilityMask, Rule};
use crate::world::geometry::{BinDims, Item, Orientation, MAX_CELLS};
use crate::world::heightmap::CellMask;
use crate::world::metrics::EpisodeResult;

/// Largest buffer capacity supported (the paper sweeps up to 14).
pub const MAX_BUFFER: usize = 16;

/// Sequence numbers from here up mark obstacle columns (something in the bin that is not an
/// item of the order, entered from a camera frame): never unpack candidates.
pub const OBSTACLE_SEQ: u32 = 0xFFFF_0000;

/// The reward of a step (paper Table 2 alternatives).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RewardKind {
    /// `r_v − α·r_w` after the step, `r_v` the utilization and `r_w` the wasted-space ratio
    /// ([`wasted`]).
    #[default]
    WastedSpace,
    /// The change of `r_v − α·r_w` over the step (a shaped variant of the same signal).
    WastedSpaceDelta,
    /// 1 for a pack, 0.5 for an unpack, 0 for an invalid action.
    Constant,
    /// 0 until the end; then the final utilization, assigned to every step by the learner.
    FinalVolume,
    /// The number of items in the bin after the step.
    ItemCount,
    /// The change of utilization over the step: `+v/V` for a pack, `−v/V − unpack_cost` for an
    /// unpack. Undiscounted, the return of an episode is its final utilization minus the unpack
    /// costs, so pack/unpack cycles earn nothing (and cost something if `unpack_cost > 0`).
    Volume,
}

impl std::str::FromStr for RewardKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "wasted" => RewardKind::WastedSpace,
            "wasted-delta" => RewardKind::WastedSpaceDelta,
            "constant" => RewardKind::Constant,
            "final-volume" => RewardKind::FinalVolume,
            "item-count" => RewardKind::ItemCount,
            "volume" => RewardKind::Volume,
            _ => {
                return Err(format!(
                "unknown reward {s:?}: wasted, wasted-delta, constant, final-volume, item-count, volume"
            ))
            }
        })
    }
}

/// Settings of the MDP.
#[derive(Clone, Copy, Debug)]
pub struct EnvConfig {
    pub dims: BinDims,
    pub rule: Rule,
    pub rotation: bool,
    /// Buffer capacity `B` (≤ [`MAX_BUFFER`]).
    pub buffer: usize,
    pub reward: RewardKind,
    /// Weight α of the wasted-space ratio.
    pub alpha: f32,
    /// Unpacking heuristic: only items with volume ≤ this are unpack candidates.
    pub unpack_volume_max: u32,
    /// Restrict actions by the paper's packing and unpacking heuristics (on top of physics).
    pub heuristic_masks: bool,
    /// Smallest item side of the sequences (for the wasted-space measure and EMS).
    pub min_item_side: u8,
    /// Step limit per episode, as a multiple of the sequence length (plus a constant 16).
    pub max_steps_per_item: u32,
    /// Cost of one unpack under [`RewardKind::Volume`], in units of the bin volume.
    pub unpack_cost: f32,
    /// Offer unpack actions only when the current item fits nowhere, and only those whose
    /// removal lets it fit (the paper's "if packing the current item is difficult", taken
    /// literally). The branch is then never a choice, pack/unpack cycles while packing is
    /// possible cannot happen, and the episode ends when no single unpack makes room.
    pub unpack_when_stuck: bool,
    /// How often one item may be unpacked in an episode (0: no limit). Under stuck-only
    /// unpacking, pack/unpack cycles can still happen (unpack B to make room for A, then B fits
    /// nowhere, unpack A, …); a limit ends them before the step limit does.
    pub max_unpacks_per_item: u8,
    /// Under [`EnvConfig::unpack_when_stuck`], how many items may be unpacked in a row to make
    /// room for one stuck item (1: only an unpack that frees it alone; 2: also one that frees it
    /// together with one more, …). An unpack is offered only if the stuck item fits once it and
    /// at most `unpack_depth − 1` further unpacks (counted from the last pack) are done.
    pub unpack_depth: u8,
    /// Under [`EnvConfig::unpack_when_stuck`], also offer every uncovered item for unpacking
    /// while the current item still fits, up to this many in a row per conveyor item (0: never):
    /// while it has just arrived (never unpacked, and every item in the buffer unpacked for it
    /// since the last pack). A planner can then swap the items packed before beneath or beside
    /// the new one (the paper's free unpacking, kept to a few moves per item so it cannot
    /// churn). Only swaps after which the item still fits are offered. Meant for a planner that
    /// judges each swap (`pun-search`); a policy that only picks a branch would take them
    /// unguided.
    pub swap_unpacks: u8,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            dims: BinDims::STANDARD,
            rule: Rule::Code,
            rotation: false,
            buffer: 0,
            reward: RewardKind::WastedSpace,
            alpha: 0.5,
            unpack_volume_max: 64,
            heuristic_masks: true,
            min_item_side: 1,
            max_steps_per_item: 4,
            unpack_cost: 0.0,
            unpack_when_stuck: false,
            max_unpacks_per_item: 0,
            unpack_depth: 1,
            swap_unpacks: 0,
        }
    }
}

impl EnvConfig {
    /// Bins of `dims` under the code rule, without rotation, with a buffer of `buffer` and
    /// items no smaller than `min_item_side`; the rest as [`EnvConfig::default`]. Every
    /// command's MDP starts here.
    pub fn bins(dims: BinDims, buffer: usize, min_item_side: u8) -> EnvConfig {
        EnvConfig {
            dims,
            rule: Rule::Code,
            rotation: false,
            buffer,
            min_item_side,
            ..EnvConfig::default()
        }
    }

    /// The standard bin for a dataset's items ([`EnvConfig::bins`]).
    pub fn dataset(kind: DatasetKind, buffer: usize) -> EnvConfig {
        EnvConfig::bins(BinDims::STANDARD, buffer, kind.min_side())
    }

    /// With at most `per_item` unpacks of one item and `depth` in a row for a stuck one.
    pub fn unpack_limits(self, per_item: u8, depth: u8) -> EnvConfig {
        EnvConfig {
            max_unpacks_per_item: per_item,
            unpack_depth: depth,
            ..self
        }
    }
}

/// An action of the MDP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    Pack { x: u8, y: u8, o: Orientation },
    Unpack { x: u8, y: u8 },
}

/// What a step returned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub reward: f32,
    pub done: bool,
}

/// Why an action was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum EnvError {
    #[error("the episode is over")]
    Done,
    #[error("action {0:?} is not allowed by the masks")]
    Masked(Action),
    #[error(transparent)]
    Bin(#[from] BinError),
    #[error("a bin of {got:?} given to an env of {want:?}")]
    Dims { got: BinDims, want: BinDims },
}

/// Where an item of the sequence is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ItemPlace {
    Bin,
    Buffer,
    Current,
    NotYetSeen,
    /// The episode ended with it still on the conveyor side of the cell: after the current item.
    Left,
}

/// An item with its position in the conveyor sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeqItem {
    pub item: Item,
    pub seq: u32,
}

/// The environment.
#[derive(Clone)]
pub struct PackUnpackEnv {
    cfg: EnvConfig,
    seq: Sequence,
    /// Items of the episode: the sequence's length, or in online mode the order's size while
    /// `seq` holds only the items that have arrived.
    expected: usize,
    next: usize,
    bin: Bin,
    current: Option<SeqItem>,
    buffer: heapless::Vec<SeqItem, MAX_BUFFER>,
    feasible: FeasibilityMask,
    pack_mask: CellMask,
    unpack_mask: CellMask,
    masker: HeuristicMasker,
    /// Scratch for [`EnvConfig::unpack_when_stuck`]: the bin with one item removed.
    probe: Option<Bin>,
    probe_mask: FeasibilityMask,
    /// Sequence number of the item packed by the previous step (not unpackable right away).
    last_packed: Option<u32>,
    /// Unpacks since the last pack (for [`EnvConfig::unpack_depth`]).
    run: u8,
    steps: u32,
    unpacks: u32,
    removals: u32,
    /// Unpacks so far per sequence number (for [`EnvConfig::max_unpacks_per_item`]).
    unpacked: Vec<u8>,
    done: bool,
    potential: f64,
}

impl PackUnpackEnv {
    pub fn new(mut cfg: EnvConfig) -> PackUnpackEnv {
        cfg.buffer = cfg.buffer.min(MAX_BUFFER);
        PackUnpackEnv {
            cfg,
            seq: Vec::new(),
            expected: 0,
            next: 0,
            bin: Bin::new(cfg.dims),
            current: None,
            buffer: heapless::Vec::new(),
            feasible: FeasibilityMask::default(),
            pack_mask: CellMask::new(),
            unpack_mask: CellMask::new(),
            masker: HeuristicMasker::new(cfg.min_item_side),
            probe: None,
            probe_mask: FeasibilityMask::default(),
            last_packed: None,
            run: 0,
            steps: 0,
            unpacks: 0,
            removals: 0,
            unpacked: Vec::new(),
            done: true,
            potential: 0.0,
        }
    }

    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Starts an episode on a sequence.
    pub fn reset(&mut self, seq: Sequence) {
        self.seq = seq;
        self.reset_same();
    }

    /// Starts an episode online, for an order of `order_len` items none of which is known yet:
    /// each becomes known through [`PackUnpackEnv::arrive`] when the env needs it. Every
    /// decision is the one the env makes on the whole sequence, since the MDP never looks past
    /// the current item.
    pub fn reset_online(&mut self, order_len: usize) {
        self.seq.clear();
        self.seq.reserve(order_len);
        self.expected = order_len;
        self.restart();
    }

    /// A copy that knows only the items that have arrived: the current item, the buffer and the
    /// bin, with no conveyor item after them (it waits as in online mode). A planner may play
    /// it forward without seeing the sequence's future.
    pub fn fork_known(&self) -> PackUnpackEnv {
        let mut e = self.clone();
        e.seq.truncate(e.next);
        e.expected = e.expected.max(e.next + 1);
        e
    }

    /// Whether the env waits for the next conveyor item ([`PackUnpackEnv::arrive`]).
    pub fn needs_item(&self) -> bool {
        !self.done && self.current.is_none() && self.next < self.expected
    }

    /// The next conveyor item arrived (online mode): it becomes the current item. Returns its
    /// sequence number, or `None` if the env was not waiting for one.
    pub fn arrive(&mut self, item: Item) -> Option<u32> {
        if !self.needs_item() || self.seq.len() != self.next {
            return None;
        }
        self.seq.push(item);
        self.advance_current();
        self.refresh();
        Some(self.next as u32 - 1)
    }

    /// Item `seq` left the cell (dropped while carried, taken away by hand): it is no longer in
    /// the bin (where it must be uncovered), the buffer, or the current item's place. Counts as
    /// a removal. `false` (and nothing changed) if the env does not have it where it could be
    /// taken from.
    pub fn forget(&mut self, seq: u32) -> bool {
        if let Some(i) = self.buffer.iter().position(|b| b.seq == seq) {
            self.buffer.remove(i);
        } else if let Some(i) = self.bin.items().iter().position(|p| p.seq == seq) {
            let p = self.bin.items()[i].placement;
            if !self.bin.is_uncovered(i) || self.bin.remove_at(p.x, p.y).is_err() {
                return false;
            }
            self.masker.removed(&self.bin);
            self.removals += 1;
        } else if self.current.map(|c| c.seq) == Some(seq) {
            self.current = None;
            self.advance_current();
        } else {
            return false;
        }
        if self.last_packed == Some(seq) {
            self.last_packed = None;
        }
        self.refresh();
        true
    }

    /// Replaces the bin's contents by `bin` (same dimensions): the model corrected from what a
    /// camera saw. Items not in the sequence must carry sequence numbers ≥ [`OBSTACLE_SEQ`].
    /// Counts as a removal, so incremental policies rebuild.
    pub fn replace_bin(&mut self, bin: &Bin) -> Result<(), EnvError> {
        if bin.dims() != self.cfg.dims {
            return Err(EnvError::Dims {
                got: bin.dims(),
                want: self.cfg.dims,
            });
        }
        self.bin.clone_from(bin);
        self.masker.removed(&self.bin);
        self.removals += 1;
        self.refresh();
        Ok(())
    }

    /// Restarts the episode on the sequence already held.
    pub fn reset_same(&mut self) {
        self.expected = self.seq.len();
        self.restart();
    }

    fn restart(&mut self) {
        self.next = 0;
        self.bin.clear();
        self.buffer.clear();
        self.masker.reset(&self.bin);
        self.last_packed = None;
        self.run = 0;
        self.steps = 0;
        self.unpacks = 0;
        self.removals = 0;
        self.unpacked.clear();
        self.unpacked.resize(self.expected, 0);
        self.done = false;
        self.potential = 0.0;
        self.current = None;
        self.advance_current();
        self.refresh();
    }

    fn advance_current(&mut self) {
        self.current = match self.buffer.pop() {
            Some(b) => Some(b),
            None => {
                let c = self.seq.get(self.next).map(|&item| SeqItem {
                    item,
                    seq: self.next as u32,
                });
                if c.is_some() {
                    self.next += 1;
                }
                c
            }
        };
    }

    /// Recomputes the masks and the done flag for the current state.
    fn refresh(&mut self) {
        self.pack_mask.clear_all();
        self.unpack_mask.clear_all();
        let Some(cur) = self.current else {
            self.feasible.mask.clear_all();
            // Online, the env waits for the next item rather than ending.
            self.done = self.next >= self.expected;
            return;
        };
        self.feasible.compute(
            self.bin.heightmap(),
            cur.item,
            self.cfg.rule,
            self.cfg.rotation,
        );
        if self.cfg.heuristic_masks {
            self.masker.pack_mask(
                &self.bin,
                cur.item,
                &self.feasible,
                self.cfg,
                &mut self.pack_mask,
            );
        } else {
            self.pack_mask = self.feasible.mask;
        }
        let stuck = self.pack_mask.is_empty();
        let held = self.slots_held();
        let swap = self.cfg.unpack_when_stuck
            && !stuck
            && self.run < self.cfg.swap_unpacks
            && self.buffer.len() == self.run as usize
            && self.never_unpacked(cur.seq);
        if held < self.cfg.buffer && (stuck || !self.cfg.unpack_when_stuck || swap) {
            // The item packed last may not be unpacked right away (that would undo the step),
            // except to make room for a stuck item that has never been unpacked: then nothing
            // is undone, and the last item is usually the one in its way.
            let protected = self
                .last_packed
                .filter(|_| !(self.cfg.unpack_when_stuck && self.never_unpacked(cur.seq)));
            self.unpack_mask = self.unpackable(&self.bin, protected);
            if swap {
                self.keep_unpacks_that_leave_a_place(cur.item);
            }
            if self.cfg.unpack_when_stuck && stuck {
                let room = (self.cfg.buffer - held).min(u8::MAX as usize) as u8;
                let left = self
                    .cfg
                    .unpack_depth
                    .max(1)
                    .saturating_sub(self.run)
                    .min(room);
                self.keep_unpacks_that_make_room(cur.item, left, protected);
            }
        }
        let limit = self.cfg.max_steps_per_item * self.expected as u32 + 16;
        if (self.pack_mask.is_empty() && self.unpack_mask.is_empty()) || self.steps >= limit {
            self.done = true;
        }
    }

    /// Clears the swap candidates after whose removal `item` no longer fits (its places all
    /// rested on the removed item): such a swap would only make it stuck.
    fn keep_unpacks_that_leave_a_place(&mut self, item: Item) {
        let candidates = self.unpack_mask;
        let mut probe = self.probe.take().unwrap_or_else(|| self.bin.clone());
        for bit in candidates.iter() {
            probe.clone_from(&self.bin);
            if !self.frees_after(&mut probe, bit, item, 1, None) {
                self.unpack_mask.clear(bit);
            }
        }
        self.probe = Some(probe);
    }

    /// Clears the unpack candidates after whose removal `item` still has no feasible
    /// placement, even with up to `depth − 1` further candidates (uncovered then) removed too.
    fn keep_unpacks_that_make_room(&mut self, item: Item, depth: u8, protected: Option<u32>) {
        let candidates = self.unpack_mask;
        let mut probe = self.probe.take().unwrap_or_else(|| self.bin.clone());
        for bit in candidates.iter() {
            probe.clone_from(&self.bin);
            if !self.frees_after(&mut probe, bit, item, depth, protected) {
                self.unpack_mask.clear(bit);
            }
        }
        self.probe = Some(probe);
    }

    /// Whether removing the item at mask bit `bit` from `probe` (a copy of the bin, changed)
    /// and then at most `depth − 1` more (never `protected`) lets `item` fit.
    fn frees_after(
        &mut self,
        probe: &mut Bin,
        bit: usize,
        item: Item,
        depth: u8,
        protected: Option<u32>,
    ) -> bool {
        let d = self.cfg.dims;
        let (x, y) = ((bit / d.w as usize) as u8, (bit % d.w as usize) as u8);
        if depth == 0 || probe.remove_at(x, y).is_err() {
            return false;
        }
        self.probe_mask
            .compute(probe.heightmap(), item, self.cfg.rule, self.cfg.rotation);
        if !self.probe_mask.is_empty() {
            return true;
        }
        if depth == 1 {
            return false;
        }
        let next = self.unpackable(probe, protected);
        let before = probe.clone();
        for b in next.iter() {
            probe.clone_from(&before);
            if self.frees_after(probe, b, item, depth - 1, protected) {
                return true;
            }
        }
        false
    }

    /// Whether item `seq` has never been unpacked. The current item came off the buffer exactly
    /// when it has been (an item reaches the buffer only by an unpack).
    /// How often item `seq` was unpacked in this episode.
    pub fn times_unpacked(&self, seq: u32) -> u8 {
        self.unpacked.get(seq as usize).copied().unwrap_or(0)
    }

    /// Of the items in the bin (in [`Bin::items`] order), which were unpacked and packed again.
    pub fn repacked(&self) -> Vec<bool> {
        self.bin
            .items()
            .iter()
            .map(|it| self.times_unpacked(it.seq) > 0)
            .collect()
    }

    fn never_unpacked(&self, seq: u32) -> bool {
        self.unpacked.get(seq as usize).is_none_or(|&n| n == 0)
    }

    /// Buffer slots in use: the buffer's items, and the current item if it came off the buffer
    /// (it lies in its slot until it is packed).
    fn slots_held(&self) -> usize {
        let off_buffer = self.current.is_some_and(|c| !self.never_unpacked(c.seq));
        self.buffer.len() + off_buffer as usize
    }

    /// The corner cells of the items of `bin` the rules let be unpacked: uncovered, not an
    /// obstacle, not `protected`, within the per-item limit and (with the heuristic masks)
    /// small enough.
    fn unpackable(&self, bin: &Bin, protected: Option<u32>) -> CellMask {
        let d = self.cfg.dims;
        let cap = self.cfg.max_unpacks_per_item;
        let mut mask = CellMask::new();
        for (i, it) in bin.items().iter().enumerate() {
            let heuristic_ok =
                !self.cfg.heuristic_masks || it.item.volume() <= self.cfg.unpack_volume_max;
            let budget_ok = cap == 0 || self.unpacked.get(it.seq as usize).is_none_or(|&n| n < cap);
            if it.seq < OBSTACLE_SEQ
                && Some(it.seq) != protected
                && heuristic_ok
                && budget_ok
                && bin.is_uncovered(i)
            {
                let p = it.placement;
                mask.set(d.index(p.x as usize, p.y as usize));
            }
        }
        mask
    }

    fn value_potential(&self) -> f64 {
        self.bin.utilization()
            - self.cfg.alpha as f64 * wasted::wasted_ratio(&self.bin, self.cfg.min_item_side)
    }

    /// Applies an action allowed by the masks.
    pub fn step(&mut self, a: Action) -> Result<StepOutcome, EnvError> {
        if self.done {
            return Err(EnvError::Done);
        }
        let d = self.cfg.dims;
        let packed = match a {
            Action::Pack { x, y, o } => {
                let ok = x < d.l
                    && y < d.w
                    && self
                        .pack_mask
                        .get(action_index(o, d.index(x as usize, y as usize)));
                let cur = self.current.filter(|_| ok).ok_or(EnvError::Masked(a))?;
                let size = cur.item.oriented(o);
                let p = self
                    .bin
                    .placement_at(size, o, x, y)
                    .ok_or(EnvError::Masked(a))?;
                self.bin.place(cur.item, cur.seq, p)?;
                self.masker.placed(&self.bin, &p);
                self.last_packed = Some(cur.seq);
                self.run = 0;
                self.advance_current();
                true
            }
            Action::Unpack { x, y } => {
                let ok =
                    x < d.l && y < d.w && self.unpack_mask.get(d.index(x as usize, y as usize));
                if !ok {
                    return Err(EnvError::Masked(a));
                }
                let removed = self.bin.remove_at(x, y)?;
                self.masker.removed(&self.bin);
                self.removals += 1;
                self.unpacks += 1;
                self.run = self.run.saturating_add(1);
                if let Some(n) = self.unpacked.get_mut(removed.seq as usize) {
                    *n = n.saturating_add(1);
                }
                self.last_packed = None;
                let pushed = SeqItem {
                    item: removed.item,
                    seq: removed.seq,
                };
                if self.slots_held() >= self.cfg.buffer || self.buffer.push(pushed).is_err() {
                    // Cannot happen through the masks; the item is lost to the episode.
                    self.done = true;
                }
                false
            }
        };
        self.steps += 1;
        self.refresh();
        let reward = match self.cfg.reward {
            RewardKind::WastedSpace => self.value_potential(),
            RewardKind::WastedSpaceDelta => {
                let v = self.value_potential();
                let r = v - self.potential;
                self.potential = v;
                r
            }
            RewardKind::Constant => {
                if packed {
                    1.0
                } else {
                    0.5
                }
            }
            RewardKind::FinalVolume => {
                if self.done {
                    self.bin.utilization()
                } else {
                    0.0
                }
            }
            RewardKind::ItemCount => self.bin.items().len() as f64,
            RewardKind::Volume => {
                let u = self.bin.utilization();
                let r = u - self.potential;
                self.potential = u;
                if packed {
                    r
                } else {
                    r - self.cfg.unpack_cost as f64
                }
            }
        } as f32;
        Ok(StepOutcome {
            reward,
            done: self.done,
        })
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    pub fn bin(&self) -> &Bin {
        &self.bin
    }

    pub fn current(&self) -> Option<SeqItem> {
        self.current
    }

    /// Buffer contents, bottom first (the last element is the next to be repacked).
    pub fn buffer(&self) -> &[SeqItem] {
        &self.buffer
    }

    pub fn sequence(&self) -> &Sequence {
        &self.seq
    }

    /// Items of the episode (the sequence's length; online, the order's size).
    pub fn expected(&self) -> usize {
        self.expected
    }

    /// Index of the next conveyor item not yet seen.
    pub fn next_index(&self) -> usize {
        self.next
    }

    /// Physically feasible placements of the current item (no heuristic restriction).
    pub fn feasible(&self) -> &FeasibilityMask {
        &self.feasible
    }

    /// Valid pack actions: bit `o·MAX_CELLS + x·W + y`.
    pub fn pack_mask(&self) -> &CellMask {
        &self.pack_mask
    }

    /// Valid unpack actions: bit `x·W + y` (corner of an unpackable item).
    pub fn unpack_mask(&self) -> &CellMask {
        &self.unpack_mask
    }

    pub fn unpacks(&self) -> u32 {
        self.unpacks
    }

    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Counts removals from the bin, so incremental policies know to rebuild.
    pub fn removals(&self) -> u32 {
        self.removals
    }

    /// Where item `k` of the sequence is now.
    pub fn place_of(&self, k: usize) -> ItemPlace {
        let k32 = k as u32;
        if self.bin.items().iter().any(|i| i.seq == k32) {
            ItemPlace::Bin
        } else if self.buffer.iter().any(|b| b.seq == k32) {
            ItemPlace::Buffer
        } else if self.current.map(|c| c.seq) == Some(k32) {
            ItemPlace::Current
        } else if k >= self.next {
            ItemPlace::NotYetSeen
        } else {
            ItemPlace::Left
        }
    }

    /// Length of the observation vector.
    pub fn obs_len(&self) -> usize {
        obs_len(self.cfg.dims, self.cfg.buffer)
    }

    /// The observation, channel-major: the heightmap / H (L·W values, x·W + y), then the
    /// current item's l / L, w / W, h / H each broadcast over L·W cells (the paper's
    /// L × W × 3 item map), then the buffer: for each of the B slots bottom first, its item's
    /// (l / L, w / W, h / H) or zeros, and finally the buffer fill B_used / B (0 if B = 0).
    pub fn observe(&self, out: &mut [f32]) {
        observe_state(
            &self.cfg,
            &self.bin,
            self.current.map(|c| c.item),
            &self.buffer,
            out,
        );
    }

    /// The result so far (final once done).
    pub fn result(&self) -> EpisodeResult {
        EpisodeResult {
            uti: self.bin.utilization(),
            num: self.bin.items().len() as u32,
            unpacks: self.unpacks,
        }
    }
}

/// The observation of a state (bin, current item, buffer) of an env with settings `cfg`, in the
/// layout of [`PackUnpackEnv::observe`]; also for states an agent only imagines.
pub fn observe_state(
    cfg: &EnvConfig,
    bin: &Bin,
    current: Option<Item>,
    buffer: &[SeqItem],
    out: &mut [f32],
) {
    let d = cfg.dims;
    let n = d.cells();
    let (lf, wf, hf) = (d.l as f32, d.w as f32, d.h as f32);
    for (o, &v) in out[..n].iter_mut().zip(bin.heightmap().as_slice()) {
        *o = v as f32 / hf;
    }
    let cur = current.unwrap_or(Item::new(0, 0, 0));
    out[n..2 * n].fill(cur.l as f32 / lf);
    out[2 * n..3 * n].fill(cur.w as f32 / wf);
    out[3 * n..4 * n].fill(cur.h as f32 / hf);
    let b = &mut out[4 * n..4 * n + 3 * cfg.buffer];
    b.fill(0.0);
    for (slot, it) in b.chunks_mut(3).zip(buffer.iter()) {
        slot[0] = it.item.l as f32 / lf;
        slot[1] = it.item.w as f32 / wf;
        slot[2] = it.item.h as f32 / hf;
    }
    out[4 * n + 3 * cfg.buffer] = if cfg.buffer == 0 {
        0.0
    } else {
        buffer.len() as f32 / cfg.buffer as f32
    };
}

/// Observation length for a bin and buffer capacity (see [`PackUnpackEnv::observe`]).
pub fn obs_len(dims: BinDims, buffer: usize) -> usize {
    4 * dims.cells() + 3 * buffer + 1
}

/// Decodes a pack-mask bit into an action.
pub fn pack_action_of_bit(dims: BinDims, bit: usize) -> Action {
    let o = if bit >= MAX_CELLS {
        Orientation::Swapped
    } else {
        Orientation::Upright
    };
    let c = bit % MAX_CELLS;
    Action::Pack {
        x: (c / dims.w as usize) as u8,
        y: (c % dims.w as usize) as u8,
        o,
    }
}

/// Decodes an unpack-mask bit into an action.
pub fn unpack_action_of_bit(dims: BinDims, bit: usize) -> Action {
    Action::Unpack {
        x: (bit / dims.w as usize) as u8,
        y: (bit % dims.w as usize) as u8,
    }
}

/// Runs an agent through one episode of `env` (already reset).
pub fn run_episode(env: &mut PackUnpackEnv, agent: &mut dyn Agent) -> EpisodeResult {
    agent.reset(env);
    while !env.is_done() {
        let Some(a) = agent.act(env) else { break };
        if let Err(e) = env.step(a) {
            log::warn!("agent {} chose an invalid action: {e}", agent.name());
            break;
        }
    }
    env.result()
}
