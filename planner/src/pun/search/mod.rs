//! PUN with a lookahead over what can come next (decision-time search), `pun-search`.
//!
//! When PUN packs, its `k` best-rated placements (and optionally some heuristics' choices) are
//! tried on a copy of the bin and the state after each is scored against what the next item can
//! be: the buffer's top if it holds one (first in, last out), else the item prior ([`prior`];
//! [`scoring`]: the room left, a learned value, wasted space). While the buffer holds items or
//! the current item is stuck, the chain planner ([`chain`]) plays every known item out through
//! the MDP's own masks and takes the first action of the best plan; when an item arrives that
//! still fits, proactive swaps ([`swaps`]) try unpacking an uncovered item to put the new one
//! beneath or beside it. [`recording`] writes the value's training data; [`defaults`] holds the
//! per-dataset settings. What each part gains is in models/MODEL_CARD.md.

use std::collections::HashMap;

use crate::mdp::wasted::wasted_ratio;
use crate::mdp::EnvConfig;
use crate::mdp::{
    observe_state, pack_action_of_bit, unpack_action_of_bit, Action, Agent, HeuristicAgent,
    PackUnpackEnv, SeqItem,
};
use crate::world::bin::Bin;
use crate::world::dataset::{generate_many, DatasetKind, Sequence};
use crate::world::feasibility::{action_index, FitCounter};
use crate::world::geometry::{BinDims, Item};

use super::agent::PunAgent;
use super::loss::Branch;
use super::value::{self, ValueModel};

pub mod chain;
mod decide;
pub mod defaults;
pub mod prior;
pub mod recording;
pub mod scoring;
pub mod swaps;

pub use chain::*;
pub use defaults::*;
pub use prior::*;
pub use scoring::*;
pub use swaps::*;

/// PUN plus the lookahead.
pub struct SearchAgent {
    pun: PunAgent,
    scoring: Scoring,
    prior: ItemPrior,
    k: usize,
    helpers: Vec<HeuristicAgent>,
    probe: Option<Bin>,
    /// Feasible-placement counts of the prior's items on the bin probed last.
    fit: FitCounter,
    obs: Vec<f32>,
    cands: Vec<(f32, usize)>,
    /// The chain planner's budget and search ([`SearchAgent::with_chain`]).
    chain: Chain,
    /// The chain planner's nodes expanded in the current decision, by path from the root.
    chain_memo: HashMap<Vec<u8>, chain::Expansion>,
    /// The path of child indices from the root to the node being planned.
    chain_path: Vec<u8>,
    /// Placements scored in the current decision, in work units ([`CHAIN_WORK`]).
    work: usize,
    /// The chain planner stops expanding once the decision has spent this much work.
    work_cap: usize,
    /// A learned value of the state after a placement, and its weight next to the room score.
    value: Option<(ValueModel, f32)>,
    /// Features of the state after each placement the room lookahead chose (training data).
    record: Option<Vec<f32>>,
    vx: Vec<f32>,
    /// The value features of a batch of plan leaves ([`SearchAgent::leaf_scores`]).
    leaf_x: Vec<f32>,
    scores: Vec<f32>,
    /// Places per prior item / cells on the probe, for the value features.
    fits: Vec<f32>,
    /// Recording only: the chance of taking a random candidate instead of the best, and its
    /// random source (seeded per episode by [`SearchAgent::explore`]).
    explore: Option<(f32, rand_chacha::ChaCha8Rng)>,
    /// The candidates of the last decision the room lookahead made, with their scores (empty
    /// when the last decision was not one), for collecting paired rollouts.
    last_room: Vec<(f32, usize)>,
    /// Weight of the wasted space (`r_w`) of the state after a placement, subtracted from its
    /// score.
    waste: f32,
    /// Proactive swaps ([`EnvConfig::swap_unpacks`]): an unpack is taken when the best plan
    /// after it beats the best direct placement by this much (`None`: never).
    swap_margin: Option<f32>,
    /// What one unpack costs a plan ([`SearchAgent::with_unpack_cost`]).
    unpack_cost: f32,
    /// The further unpacks of a swap of two or three, still to take for the current item: (its
    /// sequence number, unpack-mask bits, the next one last).
    pending: Option<(u32, Swap)>,
    /// Keep the scored alternatives of each decision ([`Agent::last_alternatives`]).
    keep_alternatives: bool,
    alternatives: Vec<(f32, Action)>,
    /// The depth the chain planner's current plan started at (its root's children are the
    /// alternatives kept).
    chain_root: usize,
    /// While keeping alternatives: every first unpack of [`Self::best_swap`] with the best
    /// score of the swaps it starts.
    swap_firsts: Vec<(f32, usize)>,
    name: String,
}

impl SearchAgent {
    /// `k` candidate placements from PUN's actor, plus those of `helpers` (heuristic agents
    /// without an unpacking rule).
    pub fn new(
        pun: PunAgent,
        scoring: Scoring,
        prior: ItemPrior,
        k: usize,
        helpers: Vec<HeuristicAgent>,
    ) -> Self {
        let mut name = format!("{}-search", pun.name());
        for h in &helpers {
            name.push('+');
            name.push_str(h.name());
        }
        SearchAgent {
            pun,
            scoring,
            prior,
            k: k.max(1),
            helpers,
            probe: None,
            fit: FitCounter::default(),
            obs: Vec::new(),
            cands: Vec::new(),
            chain: Chain {
                nodes: CHAIN_NODES,
                search: ChainSearch::Dfs,
            },
            chain_memo: HashMap::new(),
            chain_path: Vec::new(),
            work: 0,
            work_cap: CHAIN_WORK,
            value: None,
            record: None,
            vx: Vec::new(),
            leaf_x: Vec::new(),
            scores: Vec::new(),
            fits: Vec::new(),
            explore: None,
            last_room: Vec::new(),
            waste: 0.0,
            swap_margin: None,
            unpack_cost: 0.0,
            pending: None,
            keep_alternatives: false,
            alternatives: Vec::new(),
            chain_root: usize::MAX,
            swap_firsts: Vec::new(),
            name,
        }
    }

    /// Keeps the scored alternatives of every decision for [`Agent::last_alternatives`] (a
    /// teacher's soft targets; the cell's planner does not pay for them).
    pub fn keeping_alternatives(mut self) -> Self {
        self.keep_alternatives = true;
        self
    }

    /// Adds a learned value of the state after a placement to the room score, times `weight`.
    pub fn with_value(mut self, model: ValueModel, weight: f32) -> Self {
        self.value = Some((model, weight));
        self
    }

    /// Takes a proactive unpack where the MDP offers one ([`EnvConfig::swap_unpacks`]) and the
    /// best plan after it (the current item placed, then the unpacked one) scores `margin` more
    /// than the best direct placement.
    pub fn with_swaps(mut self, margin: f32) -> Self {
        self.swap_margin = Some(margin);
        self
    }

    /// Charges every unpack a plan takes `cost` (in the plans' score units: the room for the
    /// next item is about 1): the chain planner's plans (never below 1, so a plan is not made
    /// a dead end by its cost; dead ends are not charged) and the proactive swaps (on top of
    /// the swap margin) lose `cost` per unpack, so of two plans that pack about as well the
    /// one with fewer arm moves wins. (Not the training reward's unpack cost of
    /// `EnvConfig::unpack_cost`.) 0 (the default) leaves the search as it
    /// was; the knob moves the cell along utilization against robot time.
    pub fn with_unpack_cost(mut self, cost: f32) -> Self {
        self.unpack_cost = cost;
        self
    }

    /// Subtracts `weight` times the wasted-space ratio of the state after a placement from its
    /// score.
    pub fn with_waste(mut self, weight: f32) -> Self {
        self.waste = weight;
        self
    }
}

impl Agent for SearchAgent {
    fn name(&self) -> &str {
        &self.name
    }

    fn last_alternatives(&self) -> &[(f32, Action)] {
        &self.alternatives
    }

    fn reset(&mut self, env: &PackUnpackEnv) {
        self.pending = None;
        self.pun.reset(env);
        for h in &mut self.helpers {
            h.reset(env);
        }
    }

    /// One decision, in the order its parts take it: the network's own decision, the
    /// helpers' proposals, a swap already under way, the chain planner, then the lookahead over
    /// placements and the proactive swaps against its best (`decide.rs`).
    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        self.work = 0;
        self.last_room.clear();
        self.alternatives.clear();
        let d = self.network_decision(env)?;
        let proposals = self.helper_proposals(env);
        if let Some(u) = self.pending_unpack(env) {
            return Some(u);
        }
        if let Some(step) = self.chain_step(env) {
            return step;
        }
        let (direct, swaps) = match self.direct_action(env, &d) {
            Ok(v) => v,
            Err(a) => return Some(a),
        };
        let next = match env.buffer().last() {
            Some(top) => Next::BufferTop((top.item, 1.0)),
            None if env.next_index() < env.expected() => Next::Prior,
            // The last item: every placement ends the episode with the same utilization.
            None => return Some(direct),
        };
        let cands = self.placement_candidates(env, &proposals);
        if cands.len() <= 1 && swaps.is_none() {
            self.cands = cands;
            return Some(direct);
        }
        let best = self.score_candidates(env, &cands, next);
        let best = self.explored(best);
        self.keep_scored(env, &cands, best);
        let chosen = best.map(|(_, i)| cands[i].1);
        self.cands = cands;
        if let Some(u) = swaps.and_then(|margin| self.swap_step(env, best, margin)) {
            return Some(u);
        }
        let dims = env.config().dims;
        Some(chosen.map_or(direct, |bit| pack_action_of_bit(dims, bit)))
    }
}

#[cfg(test)]
mod tests;
