//! The chain planner: every known item (current, buffer) played out through the MDP's own
//! masks, depth first or by limited discrepancy, within a node budget.

use super::*;

impl SearchAgent {
    /// Sets the chain planner's node budget and how it spends it.
    pub fn with_chain(mut self, chain: Chain) -> Self {
        self.chain = chain;
        self
    }

    /// Sets how much work ([`CHAIN_WORK`]'s units) the chain planner may spend in one
    /// decision; `usize::MAX`: no limit but the node budget.
    pub fn with_chain_work(mut self, cap: usize) -> Self {
        self.work_cap = cap;
        self
    }

    /// The work ([`CHAIN_WORK`]'s units) the last decision spent scoring placements.
    pub fn last_work(&self) -> usize {
        self.work
    }

    /// Sets the node budget of the chain planner (0: off, PUN decides chains).
    pub fn with_chain_nodes(mut self, nodes: usize) -> Self {
        self.chain.nodes = nodes;
        self
    }

    /// Plans an unpacking chain on `env` (a [`PackUnpackEnv::fork_known`] copy): every item
    /// known (the current one and the buffer) is played through the MDP's own masks, depth
    /// first, until all are packed. A plan that packs them all scores [`CHAIN_RESOLVED`] plus
    /// the room it leaves for the next item; one that runs out of budget 1 plus the
    /// utilization; a dead end the utilization. Returns the best score and its first action.
    pub(super) fn chain(
        &mut self,
        env: &PackUnpackEnv,
        budget: &mut usize,
        depth: usize,
    ) -> (f32, Option<Action>) {
        self.chain_root = depth;
        self.work = 0;
        self.chain_memo.clear();
        self.chain_path.clear();
        if self.chain.search == ChainSearch::Dfs {
            return self.chain_from(env, budget, depth, None, &mut false);
        }
        let mut best: (f32, Option<Action>) = (f32::NEG_INFINITY, None);
        for k in 0..=depth {
            let mut limited = false;
            let r = self.chain_from(env, budget, depth, Some(k), &mut limited);
            if r.0 > best.0 {
                best = r;
            }
            if !limited || *budget == 0 || self.work >= self.work_cap {
                break;
            }
        }
        best
    }

    /// One pass of [`Self::chain`]: depth first, children best first; with `disc`, only plans
    /// that leave the best child at most that many times (`limited` set where one was cut).
    pub(super) fn chain_from(
        &mut self,
        env: &PackUnpackEnv,
        budget: &mut usize,
        depth: usize,
        disc: Option<usize>,
        limited: &mut bool,
    ) -> (f32, Option<Action>) {
        let uti = env.bin().utilization() as f32;
        // A plan that packed every known item ends here, whatever the budget.
        if env.current().is_some() {
            if env.is_done() {
                return (uti, None);
            }
            if *budget == 0 || depth == 0 || self.work >= self.work_cap {
                return (1.0 + uti, None);
            }
            *budget -= 1;
        }
        let children = match self.expanded(env) {
            Expansion::Leaf(v, a) => return (v, a),
            Expansion::Children(c) => c,
        };
        let mut best: (f32, Option<Action>) = (f32::NEG_INFINITY, None);
        for (i, &a) in children.iter().enumerate() {
            let d = match disc {
                None => None,
                Some(k) if i == 0 => Some(k),
                Some(0) => {
                    *limited = true;
                    break;
                }
                Some(k) => Some(k - 1),
            };
            let mut child = env.clone();
            if child.step(a).is_err() {
                continue;
            }
            self.chain_path.push(i as u8);
            let (v, _) = self.chain_from(&child, budget, depth - 1, d, limited);
            let v = match a {
                Action::Unpack { .. } => charged(v, self.unpack_cost),
                Action::Pack { .. } => v,
            };
            self.chain_path.pop();
            if self.keep_alternatives && depth == self.chain_root {
                // The root's children, each at the best of the passes that reached it.
                match self.alternatives.iter_mut().find(|(_, b)| *b == a) {
                    Some(e) => e.0 = e.0.max(v),
                    None => self.alternatives.push((v, a)),
                }
            }
            if v > best.0 {
                best = (v, Some(a));
            }
        }
        best
    }

    /// [`Self::expand`] of the node at the current path, from this decision's earlier passes
    /// where they met it (only limited-discrepancy passes meet a node again; one depth-first
    /// pass keeps nothing).
    fn expanded(&mut self, env: &PackUnpackEnv) -> Expansion {
        if let Some(e) = self.chain_memo.get(&self.chain_path) {
            return e.clone();
        }
        let e = self.expand(env);
        if self.chain.search == ChainSearch::Lds {
            self.chain_memo.insert(self.chain_path.clone(), e.clone());
        }
        e
    }

    /// What a node of the chain planner leads to: with every known item packed, the plan's
    /// end (the room it leaves); for the last known item the best placement and its score;
    /// else the children to try, best first (placements by their score against what comes
    /// next, or the unpacks the MDP offers).
    fn expand(&mut self, env: &PackUnpackEnv) -> Expansion {
        if env.current().is_none() {
            let v = CHAIN_RESOLVED + self.room(env) - self.waste_of(env.bin(), env.config());
            return Expansion::Leaf(v, None);
        }
        let uti = env.bin().utilization() as f32;
        let dims = env.config().dims;
        let mut children: heapless::Vec<Action, CHAIN_BRANCH> = heapless::Vec::new();
        if !env.pack_mask().is_empty() {
            let (last, next) = match env.buffer().last() {
                Some(top) => (false, Next::BufferTop((top.item, 1.0))),
                None => (true, Next::Prior),
            };
            let mut scored: Vec<(f32, usize)> = Vec::new();
            if last {
                // The last known item: the plan's leaf is the state after it.
                self.leaf_scores(env, env.pack_mask().iter(), &mut scored);
            } else {
                for bit in env.pack_mask().iter() {
                    if let Some(v) = self.score(env, bit, next) {
                        scored.push((v, bit));
                    }
                }
            }
            scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            if last {
                // Packing the last known item ends the chain: the score is the room left.
                return scored
                    .first()
                    .map_or(Expansion::Leaf(uti, None), |&(v, bit)| {
                        Expansion::Leaf(CHAIN_RESOLVED + v, Some(pack_action_of_bit(dims, bit)))
                    });
            }
            for &(_, bit) in scored.iter().take(CHAIN_BRANCH) {
                let _ = children.push(pack_action_of_bit(dims, bit));
            }
        } else {
            for bit in env.unpack_mask().iter().take(CHAIN_BRANCH) {
                let _ = children.push(unpack_action_of_bit(dims, bit));
            }
        }
        Expansion::Children(children)
    }
}

/// A plan's score `v` after one more unpack at `cost`: a plan that packs every known item or
/// was cut by the budget (scores ≥ 1) loses `cost` but stays ≥ 1, so the cost never makes it
/// read as a dead end (below 1, where [`SearchAgent::chain_step`] may close the bin); a dead
/// end's score is its utilization and is not charged.
fn charged(v: f32, cost: f32) -> f32 {
    if v >= 1.0 {
        (v - cost).max(1.0)
    } else {
        v
    }
}

/// A node of the chain planner once expanded ([`SearchAgent::expand`]); the limited-discrepancy
/// passes of one decision meet the same nodes again and reuse it (keyed by the path of child
/// indices from the root, which fixes the node's state).
#[derive(Clone)]
pub(super) enum Expansion {
    /// The plan ends here: its score and the action that ends it.
    Leaf(f32, Option<Action>),
    /// The children to try, best first.
    Children(heapless::Vec<Action, CHAIN_BRANCH>),
}

/// The chain planner's settings ([`SearchAgent::with_chain`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chain {
    /// Node budget per decision (0: off, PUN decides chains).
    pub nodes: usize,
    pub search: ChainSearch,
}

/// How the chain planner spends its node budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChainSearch {
    /// One depth-first pass, each node's children best first: with a tight budget the first
    /// child's subtree takes it all.
    Dfs,
    /// Limited-discrepancy passes: plans that leave each node's best child at most 0, 1, 2, ...
    /// times, until the budget is spent or a pass cuts nothing.
    Lds,
}

impl std::str::FromStr for ChainSearch {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "dfs" => Ok(ChainSearch::Dfs),
            "lds" => Ok(ChainSearch::Lds),
            _ => Err(format!("unknown chain search {s:?} (dfs | lds)")),
        }
    }
}

/// How much work one decision's chain planner may spend, over its node budget: a placement
/// scored against the item prior counts 2 units (its fit counts over every prior item), one
/// scored against a single known item 1. Where a decision reaches it, the plans still open end
/// as if their budget were spent. On 200 held-back DATA-3 sequences (the cut sets' budget of 400
/// nodes) the slowest decisions were all the chain planner's, their time about 0.007-0.009 ms
/// a unit on one AVX2 core; 12 000 units is about 0.1 s, and 0.14 % of the decisions spent more
/// (models/MODEL_CARD.md).
pub const CHAIN_WORK: usize = 12_000;

/// Depth limit of the chain planner (actions).
pub const CHAIN_DEPTH: usize = 24;
/// Children tried per node of the chain planner.
pub const CHAIN_BRANCH: usize = 8;
/// Score offset of a chain plan that packs every known item.
pub const CHAIN_RESOLVED: f32 = 10.0;
