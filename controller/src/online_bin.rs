//! The planner's model of the bin being packed, fed online: items become known one at a time,
//! as the conveyor camera measures them, and the bin camera's heightmap can correct the model.
//!
//! It plays the pack-and-unpack MDP of `planner::mdp` — the same masks, buffer, step limit and
//! agent (a heuristic [`Policy`] plus an [`UnpackRule`]) — but never sees the sequence: after
//! the last known item is packed it asks for the next arrival instead of reading it. With no
//! corrections, every decision is the one `planner::mdp::PackUnpackEnv` with a
//! `HeuristicAgent` makes on the whole sequence (tested), which is what keeps `cell run --sim`
//! equal to `cell eval`.
//!
//! Reconciliation ([`OnlineBin::reconcile`]): when the bin camera disagrees with the model, the
//! observed heightmap is explained by moving the item placed last (it may have slipped), and
//! whatever is still higher than the model (an unknown obstacle, a bulging lid) is entered as
//! obstacle columns, so feasibility is judged on what is seen. A cell lower than every
//! explanation (an item the registry has is not there) is unexplainable.

use crate::io::HOLE;
use planner::bin::Bin;
use planner::feasibility::{action_index, FeasibilityMask};
use planner::geometry::{Item, Orientation, Placement, MAX_CELLS};
use planner::heightmap::CellMask;
use planner::mdp::{
    pack_action_of_bit, unpack_action_of_bit, Action, EnvConfig, HeuristicMasker, SeqItem,
    UnpackRule, MAX_BUFFER,
};
use planner::policy::{PackContext, Policy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Sequence numbers from here up mark obstacle columns the camera saw, not conveyor items.
pub const OBSTACLE_SEQ: u32 = 0xFFFF_0000;

/// What the model wants next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Next {
    /// Act: the action and the item it concerns.
    Act(Action, SeqItem, Placement),
    /// The current item comes from the conveyor: wait for its measurement.
    Fetch,
    /// Nothing more: the bin is done.
    Done,
}

/// The outcome of a reconciliation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reconciled {
    /// The model now explains the frame; `moved` is the last item's new placement if it moved,
    /// `obstacles` the obstacle columns entered.
    Explained {
        moved: Option<(u32, Placement)>,
        obstacles: u32,
    },
    /// Some cell is lower than any explanation allows.
    Unexplained,
}

/// The online model of one bin.
pub struct OnlineBin {
    cfg: EnvConfig,
    order_len: usize,
    arrived: usize,
    bin: Bin,
    current: Option<SeqItem>,
    buffer: heapless::Vec<SeqItem, MAX_BUFFER>,
    feasible: FeasibilityMask,
    pack_mask: CellMask,
    unpack_mask: CellMask,
    masker: HeuristicMasker,
    last_packed: Option<u32>,
    steps: u32,
    done: bool,
    policy: Box<dyn Policy>,
    rule: UnpackRule,
    rng: ChaCha8Rng,
    probe: Bin,
    probe_mask: FeasibilityMask,
    obstacles: u32,
}

impl OnlineBin {
    /// A new empty bin for an order of `order_len` items.
    pub fn new(
        cfg: EnvConfig,
        order_len: usize,
        mut policy: Box<dyn Policy>,
        rule: UnpackRule,
        seed: u64,
    ) -> OnlineBin {
        let bin = Bin::new(cfg.dims);
        let mut masker = HeuristicMasker::new(cfg.min_item_side);
        masker.reset(&bin);
        policy.reset(&bin);
        OnlineBin {
            cfg,
            order_len,
            arrived: 0,
            probe: bin.clone(),
            bin,
            current: None,
            buffer: heapless::Vec::new(),
            feasible: FeasibilityMask::default(),
            pack_mask: CellMask::new(),
            unpack_mask: CellMask::new(),
            masker,
            last_packed: None,
            steps: 0,
            done: order_len == 0,
            policy,
            rule,
            rng: ChaCha8Rng::seed_from_u64(seed),
            probe_mask: FeasibilityMask::default(),
            obstacles: 0,
        }
    }

    pub fn bin(&self) -> &Bin {
        &self.bin
    }

    pub fn current(&self) -> Option<SeqItem> {
        self.current
    }

    pub fn buffer(&self) -> &[SeqItem] {
        &self.buffer
    }

    /// Conveyor items measured so far.
    pub fn arrived(&self) -> usize {
        self.arrived
    }

    /// Whether the current item must come from the conveyor.
    pub fn needs_item(&self) -> bool {
        !self.done && self.current.is_none() && self.arrived < self.order_len
    }

    /// The next conveyor item arrived, measured as `item`; it becomes the current item.
    /// Returns its sequence number, or `None` if no item was expected.
    pub fn arrive(&mut self, item: Item) -> Option<u32> {
        if !self.needs_item() {
            return None;
        }
        let seq = self.arrived as u32;
        self.arrived += 1;
        self.current = Some(SeqItem { item, seq });
        self.refresh();
        Some(seq)
    }

    /// The next action (applied to the model), or what the model is waiting for.
    pub fn next_action(&mut self) -> Next {
        if self.needs_item() {
            return Next::Fetch;
        }
        if self.done {
            return Next::Done;
        }
        let Some(cur) = self.current else {
            return Next::Done;
        };
        let Some(a) = self.act(cur) else {
            return Next::Done;
        };
        match a {
            Action::Pack { x, y, o } => {
                let Some(p) = self.bin.placement_at(cur.item.oriented(o), o, x, y) else {
                    return Next::Done;
                };
                if self.bin.place(cur.item, cur.seq, p).is_err() {
                    return Next::Done;
                }
                self.masker.placed(&self.bin, &p);
                self.policy.placed(&self.bin, &p);
                self.last_packed = Some(cur.seq);
                self.current = self.buffer.pop();
                self.steps += 1;
                self.refresh();
                Next::Act(a, cur, p)
            }
            Action::Unpack { x, y } => {
                let Ok(removed) = self.bin.remove_at(x, y) else {
                    return Next::Done;
                };
                self.masker.removed(&self.bin);
                self.policy.removed(&self.bin);
                self.last_packed = None;
                let it = SeqItem {
                    item: removed.item,
                    seq: removed.seq,
                };
                if self.buffer.push(it).is_err() {
                    self.done = true;
                }
                self.steps += 1;
                self.refresh();
                Next::Act(a, it, removed.placement)
            }
        }
    }

    /// Recomputes the masks and the done flag (as the MDP does after every step).
    fn refresh(&mut self) {
        self.pack_mask.clear_all();
        self.unpack_mask.clear_all();
        let Some(cur) = self.current else {
            self.feasible.mask.clear_all();
            self.done = self.arrived >= self.order_len;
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
        if self.buffer.len() < self.cfg.buffer {
            let d = self.cfg.dims;
            for (i, it) in self.bin.items().iter().enumerate() {
                let p = it.placement;
                let heuristic_ok =
                    !self.cfg.heuristic_masks || it.item.volume() <= self.cfg.unpack_volume_max;
                if it.seq < OBSTACLE_SEQ
                    && Some(it.seq) != self.last_packed
                    && heuristic_ok
                    && self.bin.is_uncovered(i)
                {
                    self.unpack_mask.set(d.index(p.x as usize, p.y as usize));
                }
            }
        }
        let limit = self.cfg.max_steps_per_item * self.order_len as u32 + 16;
        self.done =
            (self.pack_mask.is_empty() && self.unpack_mask.is_empty()) || self.steps >= limit;
    }

    /// The agent: the policy's placement where one is feasible, else the unpacking rule.
    fn act(&mut self, cur: SeqItem) -> Option<Action> {
        let d = self.cfg.dims;
        if !self.feasible.mask.is_empty() {
            let ctx = PackContext {
                bin: &self.bin,
                item: cur.item,
                rule: self.cfg.rule,
                rotation: self.cfg.rotation,
                feasible: &self.feasible,
            };
            if let Some(p) = self.policy.choose(&ctx) {
                let bit = action_index(p.orientation, d.index(p.x as usize, p.y as usize));
                if self.pack_mask.get(bit) {
                    return Some(pack_action_of_bit(d, bit));
                }
                return self.pack_mask.first().map(|b| pack_action_of_bit(d, b));
            }
        }
        match self.rule {
            UnpackRule::None => None,
            UnpackRule::Random => {
                let n = self.unpack_mask.count();
                (n > 0).then(|| {
                    let k = self.rng.random_range(0..n);
                    let bit = self.unpack_mask.iter().nth(k).unwrap_or(0);
                    unpack_action_of_bit(d, bit)
                })
            }
            UnpackRule::Greedy => {
                let mut best: Option<(u32, usize)> = None;
                for bit in self.unpack_mask.iter() {
                    let (x, y) = ((bit / d.w as usize) as u8, (bit % d.w as usize) as u8);
                    self.probe.clone_from(&self.bin);
                    let Ok(removed) = self.probe.remove_at(x, y) else {
                        continue;
                    };
                    self.probe_mask.compute(
                        self.probe.heightmap(),
                        cur.item,
                        self.cfg.rule,
                        self.cfg.rotation,
                    );
                    if self.probe_mask.mask.is_empty() {
                        continue;
                    }
                    let key = (removed.item.volume(), bit);
                    if best.is_none_or(|b| key < b) {
                        best = Some(key);
                    }
                }
                best.map(|(_, bit)| unpack_action_of_bit(d, bit))
            }
        }
    }

    /// Obstacle columns entered so far.
    pub fn obstacles(&self) -> u32 {
        self.obstacles
    }

    /// Reconciles the model with an observed heightmap (row-major L×W, [`HOLE`] for cells the
    /// camera could not see, which are taken as the model has them). `last` is the item placed
    /// last, the one that may have slipped; it is tried at every position up to `reach` cells
    /// away.
    pub fn reconcile(&mut self, seen: &[u8], last: Option<u32>, reach: u8) -> Reconciled {
        let d = self.cfg.dims;
        let n = d.cells();
        if seen.len() < n {
            return Reconciled::Unexplained;
        }
        let explains = |b: &Bin| {
            b.heightmap().as_slice()[..n]
                .iter()
                .zip(&seen[..n])
                .all(|(&m, &s)| s == HOLE || s >= m)
        };
        // Obstacles the frame no longer shows were misreadings or have gone: drop them.
        let mut dropped = 0;
        while let Some((x, y)) = self.bin.items().iter().enumerate().find_map(|(i, it)| {
            let p = it.placement;
            let s = seen[d.index(p.x as usize, p.y as usize)];
            (it.seq >= OBSTACLE_SEQ && s != HOLE && s < p.top() && self.bin.is_uncovered(i))
                .then_some((p.x, p.y))
        }) {
            if self.bin.remove_at(x, y).is_err() {
                break;
            }
            dropped += 1;
        }
        let mut moved = None;
        if !explains(&self.bin) {
            match self.relocation(seen, last, reach) {
                Some((it, p0, p)) => {
                    if self.bin.remove_at(p0.x, p0.y).is_err()
                        || self.bin.place(it.item, it.seq, p).is_err()
                    {
                        return Reconciled::Unexplained;
                    }
                    moved = Some((it.seq, p));
                }
                // Cells lower than the model that leave every item's top mostly as expected are
                // misreadings (occlusion edges, sparse depth); the model stands.
                None if self.only_misreadings(seen) => {}
                None => return Reconciled::Unexplained,
            }
        }
        self.enter_obstacles(seen, moved, dropped)
    }

    /// Whether no item's visible top is lower than the model says on more than a third of its
    /// cells (an item missing or moved shows on much of its top; a misreading on a cell).
    fn only_misreadings(&self, seen: &[u8]) -> bool {
        let d = self.cfg.dims;
        let hm = self.bin.heightmap();
        self.bin.items().iter().all(|it| {
            let p = it.placement;
            let (mut exposed, mut low) = (0u32, 0u32);
            for x in p.x..p.x + p.size.l {
                for y in p.y..p.y + p.size.w {
                    let s = seen[d.index(x as usize, y as usize)];
                    if hm.get(x as usize, y as usize) == p.top() && s != HOLE {
                        exposed += 1;
                        low += u32::from(s < p.top());
                    }
                }
            }
            low * 3 <= exposed || it.seq >= OBSTACLE_SEQ
        })
    }

    /// The item placed last at the position nearest where it was put (within `reach`) that
    /// explains the frame: (the item, its placement now, its placement then).
    fn relocation(
        &mut self,
        seen: &[u8],
        last: Option<u32>,
        reach: u8,
    ) -> Option<(planner::PlacedItem, Placement, Placement)> {
        let n = self.cfg.dims.cells();
        let explains = |b: &Bin| {
            b.heightmap().as_slice()[..n]
                .iter()
                .zip(&seen[..n])
                .all(|(&m, &s)| s == HOLE || s >= m)
        };
        {
            // Try the last item elsewhere: smallest shift first, then by position.
            let idx = last.and_then(|s| self.bin.items().iter().position(|p| p.seq == s))?;
            let it = self.bin.items()[idx];
            let p0 = it.placement;
            if !self.bin.is_uncovered(idx) {
                return None;
            }
            let mut best: Option<(u32, u32, Placement)> = None;
            let r = reach as i16;
            for dx in -r..=r {
                for dy in -r..=r {
                    let (x, y) = (p0.x as i16 + dx, p0.y as i16 + dy);
                    if (dx, dy) == (0, 0) || x < 0 || y < 0 {
                        continue;
                    }
                    self.probe.clone_from(&self.bin);
                    if self.probe.remove_at(p0.x, p0.y).is_err() {
                        continue;
                    }
                    let Some(p) =
                        self.probe
                            .placement_at(p0.size, p0.orientation, x as u8, y as u8)
                    else {
                        continue;
                    };
                    if self.probe.place(it.item, it.seq, p).is_err() || !explains(&self.probe) {
                        continue;
                    }
                    // Prefer the explanation that leaves the least unexplained height.
                    let excess: u32 = self.probe.heightmap().as_slice()[..n]
                        .iter()
                        .zip(&seen[..n])
                        .filter(|(_, &s)| s != HOLE)
                        .map(|(&m, &s)| (s - m) as u32)
                        .sum();
                    let key = (excess, (dx.abs() + dy.abs()) as u32, p);
                    if best.is_none_or(|b| (key.0, key.1) < (b.0, b.1)) {
                        best = Some(key);
                    }
                }
            }
            best.map(|(_, _, p)| (it, p0, p))
        }
    }

    /// Enters what the frame shows higher than the model as obstacle columns and brings the
    /// masks and the policy up to the changed model.
    fn enter_obstacles(
        &mut self,
        seen: &[u8],
        moved: Option<(u32, Placement)>,
        dropped: u32,
    ) -> Reconciled {
        let d = self.cfg.dims;
        // What is still higher than the model is an obstacle column of its own.
        let mut added = 0;
        for x in 0..d.l {
            for y in 0..d.w {
                let s = seen[d.index(x as usize, y as usize)];
                let m = self.bin.heightmap().get(x as usize, y as usize);
                if s == HOLE || s <= m {
                    continue;
                }
                let top = s.min(d.h);
                if top <= m {
                    continue;
                }
                let size = Item::new(1, 1, top - m);
                let Some(p) = self.bin.placement_at(size, Orientation::Upright, x, y) else {
                    continue;
                };
                let seq = OBSTACLE_SEQ + self.obstacles;
                if self.bin.place(size, seq, p).is_ok() {
                    self.obstacles += 1;
                    added += 1;
                }
            }
        }
        if moved.is_some() || added > 0 || dropped > 0 {
            self.masker.removed(&self.bin);
            self.policy.removed(&self.bin);
            self.refresh();
        }
        Reconciled::Explained {
            moved,
            obstacles: added,
        }
    }
}

/// The cell heights of a model, for comparisons.
pub fn heights_of(bin: &Bin, out: &mut [u8; MAX_CELLS]) {
    let n = bin.dims().cells();
    out[..n].copy_from_slice(&bin.heightmap().as_slice()[..n]);
}
