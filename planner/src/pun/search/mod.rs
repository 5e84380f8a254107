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
    /// A learned value of the state after a placement, and its weight next to the room score.
    value: Option<(ValueModel, f32)>,
    /// Features of the state after each placement the room lookahead chose (training data).
    record: Option<Vec<f32>>,
    vx: Vec<f32>,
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
            value: None,
            record: None,
            vx: Vec::new(),
            scores: Vec::new(),
            fits: Vec::new(),
            explore: None,
            last_room: Vec::new(),
            waste: 0.0,
            swap_margin: None,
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

    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        self.last_room.clear();
        self.alternatives.clear();
        let d = match self.pun.decide(env) {
            Ok(Some(d)) => d,
            Ok(None) => return None,
            Err(e) => {
                log::error!("PUN model failed: {e}");
                return None;
            }
        };
        // Helpers see every state, so their incremental state follows the bin.
        let mut proposals: heapless::Vec<usize, 8> = heapless::Vec::new();
        let dims = env.config().dims;
        for h in &mut self.helpers {
            if let Some(Action::Pack { x, y, o }) = h.act(env) {
                let _ = proposals.push(action_index(o, dims.index(x as usize, y as usize)));
            }
        }
        // The next unpack of a swap of two or three, if the MDP still offers it for the same
        // item.
        if let (Some((seq, mut rest)), Some(cur)) = (self.pending.take(), env.current()) {
            if let Some(u) = rest
                .pop()
                .filter(|&u| cur.seq == seq && env.unpack_mask().get(u))
            {
                if !rest.is_empty() {
                    self.pending = Some((seq, rest));
                }
                return Some(unpack_action_of_bit(dims, u));
            }
        }
        if self.chain.nodes > 0 && (!env.buffer().is_empty() || env.pack_mask().is_empty()) {
            let mut budget = self.chain.nodes;
            let root = env.fork_known();
            match self.chain(&root, &mut budget, CHAIN_DEPTH) {
                // Every plan ends with the bin stuck and less in it than now: close it now
                // rather than unpack for nothing.
                (v, _)
                    if env.pack_mask().is_empty()
                        && v < 1.0
                        && v <= env.bin().utilization() as f32 =>
                {
                    return None
                }
                (_, Some(a)) => return Some(a),
                _ => self.alternatives.clear(),
            }
        }
        let mask = env.pack_mask();
        // A proactive unpack is offered (the item fits): the branch is the planner's, and PUN's
        // own choice falls back to its packing arg-max.
        let offered =
            env.config().swap_unpacks > 0 && !mask.is_empty() && !env.unpack_mask().is_empty();
        // Recording states for a value never swaps: the row recorded is the direct placement's.
        let swaps = self
            .swap_margin
            .filter(|_| offered && self.record.is_none());
        let space = *self.pun.space();
        let logits = self.pun.last_pack_logits();
        let d_action = if offered && d.branch != Branch::Pack {
            let mut top: Option<(f32, usize)> = None;
            for bit in mask.iter() {
                let l = logits[space.logit(Branch::Pack, bit)];
                if top.is_none_or(|t| l > t.0) {
                    top = Some((l, bit));
                }
            }
            match top {
                Some((_, bit)) => pack_action_of_bit(dims, bit),
                None => return Some(d.action),
            }
        } else if d.branch != Branch::Pack {
            return Some(d.action);
        } else {
            d.action
        };
        let next = match env.buffer().last() {
            Some(top) => Next::BufferTop((top.item, 1.0)),
            None if env.next_index() < env.expected() => Next::Prior,
            // The last item: every placement ends the episode with the same utilization.
            None => return Some(d_action),
        };
        self.cands.clear();
        for bit in mask.iter() {
            self.cands
                .push((logits[space.logit(Branch::Pack, bit)], bit));
        }
        // Highest logit first; PUN's arg-max (the lowest index among equal logits) leads.
        self.cands
            .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        self.cands.truncate(self.k);
        for &bit in &proposals {
            if mask.get(bit) && self.cands.iter().all(|c| c.1 != bit) {
                self.cands.push((f32::NEG_INFINITY, bit));
            }
        }
        if self.cands.len() <= 1 && swaps.is_none() {
            return Some(d_action);
        }
        let cands = std::mem::take(&mut self.cands);
        let want_features = self.value.is_some() || self.record.is_some();
        let f = value::feature_len(dims.cells());
        let (seen, buffered) = seen_and_buffered(env);
        self.scores.clear();
        self.vx.clear();
        for &(_, bit) in &cands {
            let scored = self.score(env, bit, next);
            self.scores.push(scored.unwrap_or(f32::NEG_INFINITY));
            if want_features {
                let at = self.vx.len();
                self.vx.resize(at + f, 0.0);
                // A scored candidate left the probe in its state after the placement.
                if scored.is_some() || self.probe_after(env, bit).is_some() {
                    if !matches!(next, Next::Prior) {
                        self.prior_fits(env.config());
                    }
                    if let Some(p) = self.probe.as_ref() {
                        let uti = p.utilization() as f32;
                        let out = &mut self.vx[at..];
                        value::features(p.heightmap(), uti, seen, buffered, &self.fits, out);
                    }
                }
            }
        }
        if let Some((model, w)) = self.value.as_mut() {
            let v = model.predict(&self.vx, cands.len());
            for (s, &v) in self.scores.iter_mut().zip(v) {
                *s += *w * v;
            }
        }
        let mut best: Option<(f32, usize)> = None;
        for (i, &s) in self.scores.iter().enumerate() {
            if s > f32::NEG_INFINITY && best.is_none_or(|b| s > b.0) {
                best = Some((s, i));
            }
        }
        if let (Some((eps, rng)), Some(_)) = (self.explore.as_mut(), best) {
            use rand::Rng;
            if rng.random::<f32>() < *eps {
                let live: usize = self.scores.iter().filter(|s| s.is_finite()).count();
                let pick = rng.random_range(0..live.max(1));
                if let Some((i, &s)) = self
                    .scores
                    .iter()
                    .enumerate()
                    .filter(|(_, s)| s.is_finite())
                    .nth(pick)
                {
                    best = Some((s, i));
                }
            }
        }
        // Only collection reads the candidates back: the cell's planner does not pay for them.
        if self.record.is_some() {
            for (&s, c) in self.scores.iter().zip(&cands) {
                if s.is_finite() {
                    self.last_room.push((s, c.1));
                }
            }
            self.last_room
                .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        }
        if let (Some(rec), Some((_, i))) = (self.record.as_mut(), best) {
            rec.extend_from_slice(&self.vx[i * f..(i + 1) * f]);
        }
        let chosen = best.map(|(_, i)| cands[i].1);
        if self.keep_alternatives {
            for (&s, c) in self.scores.iter().zip(&cands) {
                if s.is_finite() {
                    self.alternatives.push((s, pack_action_of_bit(dims, c.1)));
                }
            }
        }
        self.cands = cands;
        if let Some(margin) = swaps {
            let direct = best.map_or(f32::NEG_INFINITY, |b| b.0);
            if let Some(mut path) = self.best_swap(env, direct + margin) {
                path.reverse();
                if self.keep_alternatives {
                    // The unpacks scored: each first unpack at the best plan it starts.
                    self.alternatives.clear();
                    self.alternatives.extend(
                        self.swap_firsts
                            .iter()
                            .filter(|f| f.0.is_finite())
                            .map(|&(v, u)| (v, unpack_action_of_bit(dims, u))),
                    );
                }
                if let Some(u) = path.pop() {
                    if let (false, Some(cur)) = (path.is_empty(), env.current()) {
                        self.pending = Some((cur.seq, path));
                    }
                    return Some(unpack_action_of_bit(dims, u));
                }
            }
        }
        Some(chosen.map_or(d_action, |bit| pack_action_of_bit(dims, bit)))
    }
}

#[cfg(test)]
mod tests;
