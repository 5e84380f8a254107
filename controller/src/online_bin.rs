//! The planner's model of the bin being packed, fed online: items become known one at a time,
//! as the conveyor camera measures them, and the bin camera's heightmap can correct the model.
//!
//! It is `planner::mdp::PackUnpackEnv` in online mode — the same masks, buffer, step limit and
//! rules — played by any MDP agent (a heuristic with an unpacking rule, or PUN), but it never
//! sees the sequence: after the last known item is packed it asks for the next arrival instead
//! of reading it. With no corrections, every decision is the one the env makes with the same
//! agent on the whole sequence (tested), which is what keeps `cell run --sim` equal to
//! `cell eval`.
//!
//! Reconciliation ([`OnlineBin::reconcile`]): when the bin camera disagrees with the model, the
//! observed heightmap is explained by moving the item placed last (it may have slipped), and
//! whatever is still higher than the model (an unknown obstacle, a bulging lid) is entered as
//! obstacle columns, so feasibility is judged on what is seen. A cell lower than every
//! explanation (an item the registry has is not there) is unexplainable, and so is a frame
//! with something above the rim that no relocation explains (no model holds it).

use crate::io::HOLE;
use planner::bin::Bin;
use planner::geometry::{Item, Orientation, Placement, MAX_CELLS};
use planner::mdp::{Action, Agent, EnvConfig, HeuristicAgent, PackUnpackEnv, SeqItem, UnpackRule};
use planner::policy::Policy;

pub use planner::mdp::OBSTACLE_SEQ;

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

/// The online model of one bin: the MDP in online mode ([`PackUnpackEnv::reset_online`]) and
/// the agent that plays it (a heuristic with an unpacking rule, or PUN).
pub struct OnlineBin {
    env: PackUnpackEnv,
    agent: Box<dyn Agent>,
    /// Scratch copies of the bin for reconciliation.
    work: Bin,
    probe: Bin,
    obstacles: u32,
}

impl OnlineBin {
    /// A new empty bin for an order of `order_len` items, played by `agent`.
    pub fn new(cfg: EnvConfig, order_len: usize, mut agent: Box<dyn Agent>) -> OnlineBin {
        let mut env = PackUnpackEnv::new(cfg);
        env.reset_online(order_len);
        agent.reset(&env);
        OnlineBin {
            work: env.bin().clone(),
            probe: env.bin().clone(),
            env,
            agent,
            obstacles: 0,
        }
    }

    /// [`OnlineBin::new`] with a heuristic packing policy and an unpacking rule.
    pub fn heuristic(
        cfg: EnvConfig,
        order_len: usize,
        policy: Box<dyn Policy>,
        rule: UnpackRule,
        seed: u64,
    ) -> OnlineBin {
        OnlineBin::new(
            cfg,
            order_len,
            Box::new(HeuristicAgent::new(policy, rule, seed)),
        )
    }

    pub fn bin(&self) -> &Bin {
        self.env.bin()
    }

    pub fn current(&self) -> Option<SeqItem> {
        self.env.current()
    }

    pub fn buffer(&self) -> &[SeqItem] {
        self.env.buffer()
    }

    /// Conveyor items measured so far.
    pub fn arrived(&self) -> usize {
        self.env.sequence().len()
    }

    /// The agent's name (`first-fit+greedy-unpack`, `pun`, …).
    pub fn agent_name(&self) -> &str {
        self.agent.name()
    }

    /// Whether the current item must come from the conveyor.
    pub fn needs_item(&self) -> bool {
        self.env.needs_item()
    }

    /// The next conveyor item arrived, measured as `item`; it becomes the current item.
    /// Returns its sequence number, or `None` if no item was expected.
    pub fn arrive(&mut self, item: Item) -> Option<u32> {
        self.env.arrive(item)
    }

    /// Item `seq` left the cell (it fell from the gripper and went to the reject lane): the
    /// model drops it and packing goes on. `false` if the model cannot (not an uncovered item
    /// of the bin nor one in the buffer).
    pub fn forget(&mut self, seq: u32) -> bool {
        self.env.forget(seq)
    }

    /// The next action (applied to the model), or what the model is waiting for.
    pub fn next_action(&mut self) -> Next {
        if self.env.needs_item() {
            return Next::Fetch;
        }
        if self.env.is_done() {
            return Next::Done;
        }
        let Some(cur) = self.env.current() else {
            return Next::Done;
        };
        let Some(a) = self.agent.act(&self.env) else {
            return Next::Done;
        };
        // The item an unpack takes, looked up before the step removes it.
        let taken = match a {
            Action::Unpack { x, y } => {
                // Corners of stacked items can coincide: the one taken is the topmost.
                let bin = self.env.bin();
                match bin.item_at_corner(x, y) {
                    Some(i) => Some(bin.items()[i]),
                    None => return Next::Done,
                }
            }
            Action::Pack { .. } => None,
        };
        if let Err(e) = self.env.step(a) {
            log::warn!(
                "planner: {} chose an invalid action: {e}",
                self.agent.name()
            );
            return Next::Done;
        }
        match taken {
            Some(i) => Next::Act(
                a,
                SeqItem {
                    item: i.item,
                    seq: i.seq,
                },
                i.placement,
            ),
            None => {
                let placed = self.env.bin().items().iter().find(|i| i.seq == cur.seq);
                match placed {
                    Some(i) => Next::Act(a, cur, i.placement),
                    None => Next::Done,
                }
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
    /// away. A frame lower than the model somewhere and higher than the rim elsewhere is
    /// [`Reconciled::Unexplained`] unless a relocation explains it.
    pub fn reconcile(&mut self, seen: &[u8], last: Option<u32>, reach: u8) -> Reconciled {
        let d = self.env.config().dims;
        let n = d.cells();
        if seen.len() < n {
            return Reconciled::Unexplained;
        }
        self.work.clone_from(self.env.bin());
        let explains = |b: &Bin| {
            b.heightmap().as_slice()[..n]
                .iter()
                .zip(&seen[..n])
                .all(|(&m, &s)| s == HOLE || s >= m)
        };
        // Obstacles the frame no longer shows were misreadings or have gone: drop them.
        let mut dropped = 0;
        while let Some((x, y)) = self.work.items().iter().enumerate().find_map(|(i, it)| {
            let p = it.placement;
            let s = seen[d.index(p.x as usize, p.y as usize)];
            (it.seq >= OBSTACLE_SEQ && s != HOLE && s < p.top() && self.work.is_uncovered(i))
                .then_some((p.x, p.y))
        }) {
            if self.work.remove_at(x, y).is_err() {
                break;
            }
            dropped += 1;
        }
        let mut moved = None;
        if !explains(&self.work) {
            // The last item moved; else a few misread cells (occlusion edges, sparse depth:
            // every item's top is mostly as expected) and the model stands; else the last item
            // is smaller than measured.
            // Before calling it misreadings: an earlier item that shows low on part of its
            // top may be the one that moved (released a cell off, its top read as expected
            // when it was confirmed and shown up by what came after).
            // Nor are they misreadings (nor a smaller item) when something stands above the
            // rim (the camera reads up to a cell above it) and no relocation explains the
            // frame: an item released a cell off onto a stack rises above the rim, where no
            // placement may go, so its true place is out of reach; its raised top reads high,
            // not low, and the few cells it left bare would pass for misreadings, keeping the
            // model above what the camera sees there.
            let above_rim = seen[..n].iter().any(|&s| s != HOLE && s > d.h);
            let found = match self.relocation(seen, last, reach, false) {
                Some(r) => Some(r),
                None => match self.relocate_another(seen, last, reach) {
                    Some(r) => Some(r),
                    None if above_rim => return Reconciled::Unexplained,
                    None if self.only_misreadings(seen) => None,
                    None => match self.relocation(seen, last, reach, true) {
                        Some(r) => Some(r),
                        None => return Reconciled::Unexplained,
                    },
                },
            };
            if let Some((seq, item, p0, p)) = found {
                if self.work.remove_at(p0.x, p0.y).is_err()
                    || self.work.place(item, seq, p).is_err()
                {
                    return Reconciled::Unexplained;
                }
                moved = Some((seq, p));
            }
        }
        self.enter_obstacles(seen, moved, dropped)
    }

    /// Items other than `last` that could have moved: packed items (not obstacles) with
    /// nothing on them whose visible top the frame shows lower than the model on some cell,
    /// most such cells first (at most [`OTHER_CANDIDATES`] are tried), each at its measured
    /// size within `reach` ([`Self::relocation`]); the first that explains the frame.
    fn relocate_another(
        &mut self,
        seen: &[u8],
        last: Option<u32>,
        reach: u8,
    ) -> Option<(u32, Item, Placement, Placement)> {
        let d = self.env.config().dims;
        let hm = self.work.heightmap();
        let mut candidates: heapless::Vec<(u32, usize, u32), OTHER_CANDIDATES> =
            heapless::Vec::new();
        for (i, it) in self.work.items().iter().enumerate() {
            if it.seq >= OBSTACLE_SEQ || Some(it.seq) == last || !self.work.is_uncovered(i) {
                continue;
            }
            let p = it.placement;
            let mut low = 0u32;
            for x in p.x..p.x + p.size.l {
                for y in p.y..p.y + p.size.w {
                    let s = seen[d.index(x as usize, y as usize)];
                    let exposed = hm.get(x as usize, y as usize) == p.top();
                    low += u32::from(s != HOLE && s < p.top() && exposed);
                }
            }
            if low == 0 {
                continue;
            }
            // Keep the items with the most low cells (the latest placed first among equals).
            let c = (low, i, it.seq);
            if candidates.push(c).is_err() {
                let weakest =
                    (0..candidates.len()).min_by_key(|&k| (candidates[k].0, candidates[k].1));
                if let Some(k) = weakest {
                    if (candidates[k].0, candidates[k].1) < (c.0, c.1) {
                        candidates[k] = c;
                    }
                }
            }
        }
        candidates.sort_unstable_by_key(|c| std::cmp::Reverse((c.0, c.1)));
        candidates
            .iter()
            .find_map(|&(_, _, seq)| self.relocation(seen, Some(seq), reach, false))
    }

    /// Whether no item's visible top is lower than the model says on more than a third of its
    /// cells (an item missing or moved shows on much of its top; a misreading on a cell).
    fn only_misreadings(&self, seen: &[u8]) -> bool {
        let d = self.env.config().dims;
        let hm = self.work.heightmap();
        self.work.items().iter().all(|it| {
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
    /// explains the frame: (its sequence number, the item as it now is, its placement then, its
    /// placement now). With `shrink` false, at its measured size; with `shrink`, one grid unit
    /// smaller in length, width and/or height, least shrunk first (the conveyor camera
    /// overestimates a side by a unit now and then: under heavy depth holes, a unit-wide item
    /// measured two units wide leaves one row of its footprint lower than expected).
    fn relocation(
        &mut self,
        seen: &[u8],
        last: Option<u32>,
        reach: u8,
        shrink: bool,
    ) -> Option<(u32, Item, Placement, Placement)> {
        let n = self.env.config().dims.cells();
        let explains = |b: &Bin| {
            b.heightmap().as_slice()[..n]
                .iter()
                .zip(&seen[..n])
                .all(|(&m, &s)| s == HOLE || s >= m)
        };
        let idx = last.and_then(|s| self.work.items().iter().position(|p| p.seq == s))?;
        let it = self.work.items()[idx];
        let p0 = it.placement;
        if !self.work.is_uncovered(idx) {
            return None;
        }
        // Smaller sizes, least shrunk first: (length, width, height) reductions.
        const SHRINK: [(u8, u8, u8); 8] = [
            (0, 0, 0),
            (1, 0, 0),
            (0, 1, 0),
            (1, 1, 0),
            (0, 0, 1),
            (1, 0, 1),
            (0, 1, 1),
            (1, 1, 1),
        ];
        let sizes = if shrink { &SHRINK[1..] } else { &SHRINK[..1] };
        for &(dl, dw, dh) in sizes {
            let s0 = p0.size;
            if s0.l <= dl || s0.w <= dw || s0.h <= dh {
                continue;
            }
            let size = Item::new(s0.l - dl, s0.w - dw, s0.h - dh);
            // The item in its own axes (the placement's size is oriented).
            let item = match p0.orientation {
                Orientation::Upright => size,
                Orientation::Swapped => Item::new(size.w, size.l, size.h),
            };
            let mut best: Option<(u32, u32, Placement)> = None;
            let r = reach as i16;
            for dx in -r..=r {
                for dy in -r..=r {
                    let (x, y) = (p0.x as i16 + dx, p0.y as i16 + dy);
                    if ((dx, dy) == (0, 0) && size == s0) || x < 0 || y < 0 {
                        continue;
                    }
                    self.probe.clone_from(&self.work);
                    if self.probe.remove_at(p0.x, p0.y).is_err() {
                        continue;
                    }
                    let Some(p) = self
                        .probe
                        .placement_at(size, p0.orientation, x as u8, y as u8)
                    else {
                        continue;
                    };
                    if self.probe.place(item, it.seq, p).is_err() || !explains(&self.probe) {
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
            if let Some((_, _, p)) = best {
                return Some((it.seq, item, p0, p));
            }
        }
        None
    }

    /// Enters what the frame shows higher than the model as obstacle columns and brings the
    /// masks and the policy up to the changed model.
    fn enter_obstacles(
        &mut self,
        seen: &[u8],
        moved: Option<(u32, Placement)>,
        dropped: u32,
    ) -> Reconciled {
        let d = self.env.config().dims;
        // What is still higher than the model is an obstacle column of its own.
        let mut added = 0;
        for x in 0..d.l {
            for y in 0..d.w {
                let s = seen[d.index(x as usize, y as usize)];
                let m = self.work.heightmap().get(x as usize, y as usize);
                if s == HOLE || s <= m {
                    continue;
                }
                let top = s.min(d.h);
                if top <= m {
                    continue;
                }
                let size = Item::new(1, 1, top - m);
                let Some(p) = self.work.placement_at(size, Orientation::Upright, x, y) else {
                    continue;
                };
                let seq = OBSTACLE_SEQ + self.obstacles;
                if self.work.place(size, seq, p).is_ok() {
                    self.obstacles += 1;
                    added += 1;
                }
            }
        }
        if (moved.is_some() || added > 0 || dropped > 0)
            && self.env.replace_bin(&self.work).is_err()
        {
            return Reconciled::Unexplained;
        }
        Reconciled::Explained {
            moved,
            obstacles: added,
        }
    }
}

/// Items besides the last that a reconciliation tries to relocate.
const OTHER_CANDIDATES: usize = 8;

/// The cell heights of a model, for comparisons.
pub fn heights_of(bin: &Bin, out: &mut [u8; MAX_CELLS]) {
    let n = bin.dims().cells();
    out[..n].copy_from_slice(&bin.heightmap().as_slice()[..n]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use planner::geometry::BinDims;
    use planner::Rule;

    /// Bin 139 of `cell soak --seed 5 --fault-rate 2`, cut down: the item placed last was
    /// meant for the top of a low stack beside a full one and was released a cell off, onto
    /// the full stack's edge, where it stands five cells above the rim (the camera reads one
    /// above). No placement within the rim explains that, its raised top does not read low,
    /// and the row it was meant to cover, which the camera sees bare, is a few cells of a
    /// dozen: taken for misreadings, the model kept the item there, above what the camera saw.
    #[test]
    fn an_item_released_a_cell_off_above_the_rim_is_not_kept_where_the_camera_sees_lower() {
        let cfg = EnvConfig {
            dims: BinDims::STANDARD,
            rule: Rule::Code,
            rotation: false,
            buffer: 2,
            heuristic_masks: false,
            ..EnvConfig::default()
        };
        let d = cfg.dims;
        assert_eq!((d.l, d.w, d.h), (10, 10, 10));
        let box_ = Item::new(4, 3, 5);
        let Some(policy) = planner::heuristics::by_name("floor", 0, 1) else {
            panic!("no floor policy");
        };
        let mut m = OnlineBin::heuristic(cfg, 4, policy, UnpackRule::Greedy, 0);
        for k in 0..4 {
            assert_eq!(m.next_action(), Next::Fetch);
            assert_eq!(m.arrive(box_), Some(k));
            assert!(matches!(
                m.next_action(),
                Next::Act(Action::Pack { .. }, ..)
            ));
        }
        // The model as planned: a full stack (items 0, 1) at x 0..4, a low one (item 2) at
        // x 4..8 with item 3 on it, y 0..3.
        let mut bin = Bin::new(d);
        for (seq, x, y) in [(0, 0, 0), (1, 0, 0), (2, 4, 0), (3, 4, 0)] {
            let Some(p) = bin.placement_at(box_, Orientation::Upright, x, y) else {
                panic!("item {seq} does not fit");
            };
            assert!(bin.place(box_, seq, p).is_ok());
        }
        assert!(m.env.replace_bin(&bin).is_ok());
        // The world: item 3 one cell towards x = 0, at x 3..7 on the full stack (top 15,
        // read as 11); x 7 shows item 2's top, partly hidden behind it.
        let mut seen = [0u8; MAX_CELLS];
        for x in 0..10 {
            for y in 0..3 {
                seen[d.index(x, y)] = match x {
                    0..3 => 10,
                    3..7 => d.h + 1,
                    7 if y < 2 => HOLE,
                    7 => 5,
                    _ => 0,
                };
            }
        }
        let n = d.cells();
        let r = m.reconcile(&seen[..n], Some(3), 2);
        if let Reconciled::Explained { .. } = r {
            let mut model = [0u8; MAX_CELLS];
            heights_of(m.bin(), &mut model);
            for i in 0..n {
                assert!(
                    seen[i] == HOLE || model[i] <= seen[i],
                    "{r:?}: cell {i}: model {} above the camera's {}",
                    model[i],
                    seen[i]
                );
            }
        }
        assert_eq!(r, Reconciled::Unexplained);
    }
}
