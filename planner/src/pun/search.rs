//! PUN with a one-step lookahead over what can come next (decision-time search).
//!
//! When PUN packs, the `k` placements its pack actor rates highest (and, optionally, the
//! placements some heuristics would choose) are each tried on a copy of the bin, and the state
//! after each is scored against what the next item can be: the top of the buffer if the buffer
//! holds an item (it comes next, first in last out), otherwise the item sizes of a prior (the
//! item distribution of generated sequences), each weighted by its frequency.
//!
//! * [`Scoring::Room`] (the default): the probability that the next item still fits somewhere
//!   plus a weight times the expected number of places it fits. On the test sets this adds
//!   0.04–0.06 utilization to PUN (models/MODEL_CARD.md); most of the gain is the lookahead's
//!   own: with every feasible placement a candidate and PUN's ranking ignored it scores within
//!   0.005 of the full agent.
//! * [`Scoring::Critic`]: the network's pack critic on the state with the next item (0 where it
//!   fits nowhere). The immediate reward of a pack is the same for every placement of the item,
//!   so this is the one-step lookahead return; it is worse than PUN alone here (the critic ranks
//!   states off its own policy's path poorly).
//!
//! The placement with the best score is taken, PUN's own choice on ties.
//!
//! Chains are planned, not left to PUN: while the buffer holds an item or the current item is
//! stuck, every item known (current, buffer, bin) is played out depth-first through the MDP's
//! own masks on [`PackUnpackEnv::fork_known`] (which holds no conveyor item after them), and the
//! first action of the best plan is taken: one that packs them all, leaving the most room, else
//! the dead end with the most in the bin. When every plan ends stuck with less in the bin than
//! now, the agent closes the bin (`None`) instead. Otherwise the branch is PUN's. The planner
//! has a node budget per decision ([`Chain`]); on the cut sets it is spent by limited
//! discrepancy ([`ChainSearch::Lds`]: the plan that follows every node's best-ranked child,
//! then those that leave it once, twice, ...) rather than in one depth-first pass, which spends
//! a budget smaller than the tree below the first child.
//!
//! Swaps ([`SearchAgent::with_swaps`], under [`EnvConfig::swap_unpacks`]): when an item arrives
//! and still fits, each uncovered item of the bin is tried as a swap: unpack it, place the new
//! item at one of its best places, then the unpacked one at one of the places that waste least,
//! the end state scored as a direct placement is. The best swap is taken (its unpack first; the
//! chain planner then places both) when it beats the best direct placement by the margin. This
//! is the paper's unpacking used to put a later item beneath or beside an earlier one, kept to
//! one move per item. Where the MDP allows two ([`EnvConfig::swap_unpacks`] = 2), the
//! [`PAIR_FIRSTS`] best single swaps are each extended by a second unpack: the new item, then
//! the second unpacked, then the first, each at one of a few best places; the agent then takes
//! the second unpack on the next step, and the chain planner places all three. With three
//! allowed, the [`TRIPLE_FIRSTS`] best pairs are extended once more in the same way.

use std::collections::HashMap;

use crate::bin::Bin;
use crate::dataset::{generate_many, DatasetKind, Sequence};
use crate::feasibility::{action_index, FitCounter};
use crate::geometry::{BinDims, Item};
use crate::mdp::wasted::wasted_ratio;
use crate::mdp::EnvConfig;
use crate::mdp::{
    observe_state, pack_action_of_bit, unpack_action_of_bit, Action, Agent, HeuristicAgent,
    PackUnpackEnv, SeqItem,
};

use super::agent::PunAgent;
use super::loss::Branch;
use super::value::{self, ValueModel};

/// Seed of the generated sequences an item prior is counted from (not a training seed).
pub const PRIOR_SEED: u64 = 0x005E_A2C4_0000;

/// A distribution over item sizes: (item, probability), most frequent first; optionally also
/// conditioned on how far the sequence has come ([`ItemPrior::conditioned`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ItemPrior {
    items: Vec<(Item, f32)>,
    cond: Option<CondTable>,
}

/// The next item's distribution given the volume seen so far and how many items are still to
/// come: one row of probabilities per (seen bucket, remaining count) cell, aligned with
/// [`ItemPrior::items`].
#[derive(Clone, Debug, PartialEq)]
struct CondTable {
    buckets: usize,
    max_remaining: usize,
    rows: Vec<f32>,
}

impl CondTable {
    fn cell(&self, seen: f32, remaining: usize) -> usize {
        let b = ((seen.max(0.0) * self.buckets as f32) as usize).min(self.buckets - 1);
        let r = remaining.clamp(1, self.max_remaining) - 1;
        b * self.max_remaining + r
    }
}

impl ItemPrior {
    /// The `max` most frequent item sizes of `seqs`, their frequencies renormalized.
    pub fn from_sequences<'a>(seqs: impl IntoIterator<Item = &'a Sequence>, max: usize) -> Self {
        let mut counts: HashMap<Item, u32> = HashMap::new();
        for s in seqs {
            for &it in s {
                *counts.entry(it).or_default() += 1;
            }
        }
        let mut v: Vec<(Item, u32)> = counts.into_iter().collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v.truncate(max.max(1));
        let total: u32 = v.iter().map(|x| x.1).sum();
        ItemPrior {
            items: v
                .into_iter()
                .map(|(it, c)| (it, c as f32 / total.max(1) as f32))
                .collect(),
            cond: None,
        }
    }

    /// Adds the next item's distribution given the progress of the sequence, counted from
    /// `seqs` (whose bin volume is `volume`): the volume seen before an item, as a fraction of
    /// the bin in `buckets` equal buckets, and the number of items from it to the end of the
    /// sequence, capped at `max_remaining`. Each cell's counts are smoothed towards the
    /// unconditional prior with the weight of `alpha` items. Items outside the prior are not
    /// counted.
    pub fn conditioned<'a>(
        mut self,
        seqs: impl IntoIterator<Item = &'a Sequence>,
        volume: u32,
        buckets: usize,
        max_remaining: usize,
        alpha: f32,
    ) -> Self {
        let mut t = CondTable {
            buckets: buckets.max(1),
            max_remaining: max_remaining.max(1),
            rows: Vec::new(),
        };
        let n = self.items.len();
        let cells = t.buckets * t.max_remaining;
        let mut counts = vec![0.0f32; cells * n];
        let index: HashMap<Item, usize> = self
            .items
            .iter()
            .enumerate()
            .map(|(i, &(it, _))| (it, i))
            .collect();
        let volume = volume.max(1) as f32;
        for s in seqs {
            let mut seen = 0u32;
            for (i, it) in s.iter().enumerate() {
                if let Some(&k) = index.get(it) {
                    let c = t.cell(seen as f32 / volume, s.len() - i);
                    counts[c * n + k] += 1.0;
                }
                seen += it.volume();
            }
        }
        for row in counts.chunks_mut(n.max(1)) {
            let total: f32 = row.iter().sum::<f32>() + alpha;
            for (c, &(_, p)) in row.iter_mut().zip(&self.items) {
                *c = (*c + alpha * p) / total.max(f32::MIN_POSITIVE);
            }
        }
        t.rows = counts;
        self.cond = Some(t);
        self
    }

    /// [`ItemPrior::generated`] conditioned on the progress of the sequence
    /// ([`ItemPrior::conditioned`]), counted from `n_cond` generated sequences.
    pub fn generated_conditioned(
        kind: DatasetKind,
        dims: BinDims,
        n: usize,
        max: usize,
        n_cond: usize,
    ) -> Self {
        let seqs = generate_many(kind, dims, PRIOR_SEED, n.max(n_cond));
        ItemPrior::from_sequences(&seqs[..n.min(seqs.len())], max).conditioned(
            &seqs,
            dims.volume(),
            COND_BUCKETS,
            COND_REMAINING,
            COND_ALPHA,
        )
    }

    /// The probabilities of [`ItemPrior::items`] for the next conveyor item, when `seen` of the
    /// bin's volume has come so far (the current item included) and `remaining` items are still
    /// to come; the unconditional ones without a conditional table.
    pub fn weights(&self, seen: f32, remaining: usize) -> Weights<'_> {
        match &self.cond {
            Some(t) => {
                let n = self.items.len();
                let c = t.cell(seen, remaining);
                Weights::Cond(&t.rows[c * n..(c + 1) * n])
            }
            None => Weights::Plain(&self.items),
        }
    }

    /// [`ItemPrior::weights`] for the next conveyor item of `env`; the progress of its sequence
    /// is only read when the prior is conditioned on it.
    fn weights_for(&self, env: &PackUnpackEnv) -> Weights<'_> {
        match self.cond {
            Some(_) => {
                let (seen, remaining) = progress(env);
                self.weights(seen, remaining)
            }
            None => Weights::Plain(&self.items),
        }
    }

    /// Whether the prior is conditioned on the progress of the sequence.
    pub fn is_conditioned(&self) -> bool {
        self.cond.is_some()
    }

    /// The prior of a dataset's generator: `n` generated sequences counted.
    pub fn generated(kind: DatasetKind, dims: BinDims, n: usize, max: usize) -> Self {
        ItemPrior::from_sequences(&generate_many(kind, dims, PRIOR_SEED, n), max)
    }

    pub fn items(&self) -> &[(Item, f32)] {
        &self.items
    }
}

/// Buckets of the seen volume of [`ItemPrior::generated_conditioned`].
pub const COND_BUCKETS: usize = 20;
/// Cap on the remaining item count of [`ItemPrior::generated_conditioned`].
pub const COND_REMAINING: usize = 4;
/// Smoothing weight (items) of [`ItemPrior::generated_conditioned`].
pub const COND_ALPHA: f32 = 8.0;

/// The next item's probabilities, aligned with [`ItemPrior::items`].
#[derive(Clone, Copy, Debug)]
pub enum Weights<'a> {
    Plain(&'a [(Item, f32)]),
    Cond(&'a [f32]),
}

impl Weights<'_> {
    /// The probability of the prior's `i`-th item.
    pub fn get(&self, i: usize) -> f32 {
        match self {
            Weights::Plain(v) => v.get(i).map_or(0.0, |x| x.1),
            Weights::Cond(v) => v.get(i).copied().unwrap_or(0.0),
        }
    }
}

/// Weight of the number of places the next item fits in [`Scoring::Room`]. Chosen on held-back
/// generated sequences (models/MODEL_CARD.md): 0 (the fit probability alone) is 0.03–0.04 worse;
/// from 0.003 up to 1 (the count dominating) the results are within 0.005 of each other.
pub const ROOM_PLACES: f32 = 0.03;

/// [`Scoring::Room`]'s share of a next item of probability `w` that fits at `places` places.
fn room_term(w: f32, places: usize) -> f32 {
    w * (1.0 + ROOM_PLACES * places as f32)
}

/// How a state after a candidate placement is scored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scoring {
    /// The probability that the next item still fits somewhere plus [`ROOM_PLACES`] times the
    /// expected number of places it fits: keep room for what is likely to come.
    Room,
    /// The expected volume of the next item if it fits (then the number of places): keep room
    /// above all for the large items.
    RoomVolume,
    /// The network's pack critic on the state with the next item, 0 where it fits nowhere.
    Critic,
}

impl std::str::FromStr for Scoring {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "room" => Ok(Scoring::Room),
            "room-volume" => Ok(Scoring::RoomVolume),
            "critic" => Ok(Scoring::Critic),
            _ => Err(format!(
                "unknown search scoring {s:?}: room, room-volume or critic"
            )),
        }
    }
}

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

    /// Records the value features of the state after every placement the lookahead chooses.
    pub fn recording(mut self) -> Self {
        self.record = Some(Vec::new());
        self
    }

    /// While recording: take a uniformly random candidate instead of the best with chance
    /// `eps`, from a random source seeded with `seed` (so the value also sees states off the
    /// agent's own path).
    pub fn explore(&mut self, eps: f32, seed: u64) {
        use rand::SeedableRng;
        self.explore = Some((eps, rand_chacha::ChaCha8Rng::seed_from_u64(seed)));
    }

    /// How many feature rows are recorded and not yet taken.
    pub fn recorded_rows(&self) -> usize {
        let f = value::feature_len(self.pun.space().cells);
        self.record.as_ref().map_or(0, |r| r.len() / f.max(1))
    }

    /// The features recorded since the last call (rows of [`value::feature_len`]).
    pub fn take_recorded(&mut self) -> Vec<f32> {
        self.record.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// While recording: the candidate placements (score, pack-mask bit) of the last decision,
    /// if the one-step lookahead made it and had more than one; best score first.
    pub fn last_candidates(&self) -> &[(f32, usize)] {
        &self.last_room
    }

    /// The value features of the state after packing the current item of `env` by pack-mask
    /// bit `bit` (as the lookahead sees it), into `out`; `false` if that placement is invalid.
    pub fn features_after(&mut self, env: &PackUnpackEnv, bit: usize, out: &mut Vec<f32>) -> bool {
        if self.probe_after(env, bit).is_none() {
            return false;
        }
        self.prior_fits(env.config());
        let (seen, buffered) = seen_and_buffered(env);
        let Some(p) = self.probe.as_ref() else {
            return false;
        };
        out.clear();
        out.resize(value::feature_len(p.dims().cells()), 0.0);
        let uti = p.utilization() as f32;
        value::features(p.heightmap(), uti, seen, buffered, &self.fits, out);
        true
    }

    /// Sets the chain planner's node budget and how it spends it.
    pub fn with_chain(mut self, chain: Chain) -> Self {
        self.chain = chain;
        self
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
    fn chain(
        &mut self,
        env: &PackUnpackEnv,
        budget: &mut usize,
        depth: usize,
    ) -> (f32, Option<Action>) {
        self.chain_root = depth;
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
            if !limited || *budget == 0 {
                break;
            }
        }
        best
    }

    /// One pass of [`Self::chain`]: depth first, children best first; with `disc`, only plans
    /// that leave the best child at most that many times (`limited` set where one was cut).
    fn chain_from(
        &mut self,
        env: &PackUnpackEnv,
        budget: &mut usize,
        depth: usize,
        disc: Option<usize>,
        limited: &mut bool,
    ) -> (f32, Option<Action>) {
        let uti = env.bin().utilization() as f32;
        if env.current().is_none() {
            return (
                CHAIN_RESOLVED + self.room(env) - self.waste_of(env.bin(), env.config()),
                None,
            );
        }
        if env.is_done() {
            return (uti, None);
        }
        if *budget == 0 || depth == 0 {
            return (1.0 + uti, None);
        }
        *budget -= 1;
        let dims = env.config().dims;
        let mut children: heapless::Vec<Action, CHAIN_BRANCH> = heapless::Vec::new();
        if !env.pack_mask().is_empty() {
            let (last, next) = match env.buffer().last() {
                Some(top) => (false, Next::BufferTop((top.item, 1.0))),
                None => (true, Next::Prior),
            };
            let mut scored: Vec<(f32, usize)> = Vec::new();
            for bit in env.pack_mask().iter() {
                if let Some(v) = self.score(env, bit, next) {
                    // The last known item: the plan's leaf is the state after it.
                    let v = if last { v + self.probe_value(env) } else { v };
                    scored.push((v, bit));
                }
            }
            scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            if last {
                // Packing the last known item ends the chain: the score is the room left.
                return scored.first().map_or((uti, None), |&(v, bit)| {
                    (CHAIN_RESOLVED + v, Some(pack_action_of_bit(dims, bit)))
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
            let (v, _) = self.chain_from(&child, budget, depth - 1, d, limited);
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

    /// [`Scoring::Room`] of the bin of `env` for the next item drawn from the prior.
    fn room(&mut self, env: &PackUnpackEnv) -> f32 {
        let (hm, cfg) = (env.bin().heightmap(), env.config());
        let mut total = 0.0;
        let weights = self.prior.weights_for(env);
        let mut fits = self.fit.on(hm, cfg.rule);
        for (i, &(item, _)) in self.prior.items().iter().enumerate() {
            let places = fits.count(item, cfg.rotation);
            if places > 0 {
                total += room_term(weights.get(i), places);
            }
        }
        total
    }

    /// The weighted learned value of the probe bin after a placement of the current item (0
    /// without a value), with [`Self::fits`] as [`Self::score`] left them for the prior.
    fn probe_value(&mut self, env: &PackUnpackEnv) -> f32 {
        let (Some((model, w)), Some(p)) = (self.value.as_mut(), self.probe.as_ref()) else {
            return 0.0;
        };
        let (seen, buffered) = seen_and_buffered(env);
        self.vx.clear();
        self.vx.resize(value::feature_len(p.dims().cells()), 0.0);
        let uti = p.utilization() as f32;
        value::features(p.heightmap(), uti, seen, buffered, &self.fits, &mut self.vx);
        *w * model.predict(&self.vx, 1).first().copied().unwrap_or(0.0)
    }

    /// [`Self::fits`] on the probe bin: places per prior item over the cells.
    fn prior_fits(&mut self, cfg: &EnvConfig) {
        self.fits.clear();
        self.fits.resize(value::PRIOR_SLOTS, 0.0);
        let Some(probe) = self.probe.as_ref() else {
            return;
        };
        let cells = cfg.dims.cells() as f32;
        let mut fits = self.fit.on(probe.heightmap(), cfg.rule);
        for (i, &(item, _)) in self
            .prior
            .items()
            .iter()
            .take(value::PRIOR_SLOTS)
            .enumerate()
        {
            let places = fits.count(item, cfg.rotation);
            self.fits[i] = places as f32 / cells;
        }
    }

    /// Places the current item by pack-mask bit `bit` on the probe bin.
    fn probe_after(&mut self, env: &PackUnpackEnv, bit: usize) -> Option<&Bin> {
        let cur = env.current()?;
        let Action::Pack { x, y, o } = pack_action_of_bit(env.config().dims, bit) else {
            return None;
        };
        let probe = self.probe.get_or_insert_with(|| env.bin().clone());
        probe.clone_from(env.bin());
        let p = probe.placement_at(cur.item.oriented(o), o, x, y)?;
        probe.place(cur.item, cur.seq, p).ok()?;
        Some(probe)
    }

    /// Expected critic value after packing the current item by pack-mask bit `bit`.
    fn score(&mut self, env: &PackUnpackEnv, bit: usize, next: Next) -> Option<f32> {
        let cfg = *env.config();
        self.probe_after(env, bit)?;
        let probe = self.probe.as_ref()?;
        self.obs.resize(env.obs_len(), 0.0);
        let buffer = env.buffer();
        let (items, rest): (&[(Item, f32)], &[SeqItem]) = match next {
            Next::BufferTop(ref one) => (std::slice::from_ref(one), &buffer[..buffer.len() - 1]),
            Next::Prior => (self.prior.items(), buffer),
        };
        let mut total = 0.0f32;
        let prior = matches!(next, Next::Prior);
        let weights = self.prior.weights_for(env);
        if prior {
            self.fits.clear();
            self.fits.resize(value::PRIOR_SLOTS, 0.0);
        }
        let cells = cfg.dims.cells() as f32;
        let mut fits = self.fit.on(probe.heightmap(), cfg.rule);
        for (i, &(item, w)) in items.iter().enumerate() {
            let w = if prior { weights.get(i) } else { w };
            let places = fits.count(item, cfg.rotation);
            if places == 0 {
                continue;
            }
            if prior && i < value::PRIOR_SLOTS {
                self.fits[i] = places as f32 / cells;
            }
            match self.scoring {
                Scoring::Room => {
                    total += room_term(w, places);
                    continue;
                }
                Scoring::RoomVolume => {
                    total += w * (item.volume() as f32 + ROOM_PLACES * places as f32);
                    continue;
                }
                Scoring::Critic => {}
            }
            observe_state(&cfg, probe, Some(item), rest, &mut self.obs);
            match self.pun.values(&self.obs, cfg.buffer) {
                Ok((vp, _)) => total += w * vp,
                Err(e) => {
                    log::error!("PUN model failed: {e}");
                    return None;
                }
            }
        }
        Some(total - self.waste_of(probe, &cfg))
    }

    /// The best score of a swap on `root` (a [`PackUnpackEnv::fork_known`] copy): unpack the
    /// item at unpack-mask bit `u`, then play out the
    /// plan of [`Self::plan_score`] with `widths` placements of the current item and of every
    /// unpacked item but the last, and `leaves` of the last. `-inf` if no plan packs them all.
    /// The state after the unpack is returned too, for a second unpack.
    fn swap_score(
        &mut self,
        root: &PackUnpackEnv,
        u: usize,
        widths: &[usize],
        leaves: usize,
    ) -> (f32, Option<PackUnpackEnv>) {
        let mut child = root.clone();
        if child
            .step(unpack_action_of_bit(root.config().dims, u))
            .is_err()
        {
            return (f32::NEG_INFINITY, None);
        }
        let v = self.plan_score(&child, widths, leaves);
        (v, Some(child))
    }

    /// The best swap of `env` that scores above `bar`: its unpack-mask bits in the order they
    /// are taken (each on the state after the ones before). Every single swap is scored; where
    /// the MDP allows more ([`EnvConfig::swap_unpacks`] ≥ 2), the [`PAIR_FIRSTS`] best of them
    /// are each extended by every second unpack the MDP then offers, and (≥ 3) the
    /// [`TRIPLE_FIRSTS`] best of those by every third.
    fn best_swap(&mut self, env: &PackUnpackEnv, bar: f32) -> Option<Swap> {
        let root = env.fork_known();
        let dims = env.config().dims;
        let depth = (env.config().swap_unpacks as usize).min(MAX_SWAP);
        let mut best: Option<(f32, Swap)> = None;
        let mut frontier: Vec<(f32, Swap, PackUnpackEnv)> = Vec::new();
        self.swap_firsts.clear();
        for u in root.unpack_mask().iter() {
            let (v, child) = self.swap_score(&root, u, &[SWAP_BRANCH], SWAP_LEAVES);
            if self.keep_alternatives {
                self.swap_firsts.push((v, u));
            }
            let mut path = Swap::new();
            let _ = path.push(u);
            if v > bar && best.as_ref().is_none_or(|b| v > b.0) {
                best = Some((v, path.clone()));
            }
            if let Some(c) = child.filter(|c| depth >= 2 && !c.unpack_mask().is_empty()) {
                frontier.push((v, path, c));
            }
        }
        for level in 2..=depth {
            frontier.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            frontier.truncate(if level == 2 {
                PAIR_FIRSTS
            } else {
                TRIPLE_FIRSTS
            });
            let mut next: Vec<(f32, Swap, PackUnpackEnv)> = Vec::new();
            for (_, path, child) in &frontier {
                for u in child.unpack_mask().iter() {
                    let mut g = child.clone();
                    if g.step(unpack_action_of_bit(dims, u)).is_err() {
                        continue;
                    }
                    let widths = [PAIR_BRANCH; MAX_SWAP];
                    let v = self.plan_score(&g, &widths[..level], PAIR_LEAVES);
                    let mut longer = path.clone();
                    if longer.push(u).is_err() {
                        continue;
                    }
                    if self.keep_alternatives {
                        if let Some(f) = self.swap_firsts.iter_mut().find(|f| f.1 == longer[0]) {
                            f.0 = f.0.max(v);
                        }
                    }
                    if v > bar && best.as_ref().is_none_or(|b| v > b.0) {
                        best = Some((v, longer.clone()));
                    }
                    if level < depth && !g.unpack_mask().is_empty() {
                        next.push((v, longer, g));
                    }
                }
            }
            frontier = next;
        }
        best.map(|(_, path)| path)
    }

    /// The best plan that packs every known item of `env` (a [`PackUnpackEnv::fork_known`]
    /// copy): while the buffer holds items, the current item goes to one of its `widths[0]`
    /// best placements (scored against the buffer's top, which comes next) and the rest is
    /// planned on with `widths[1..]`; the last item goes to one of the `leaves` placements that
    /// waste least, scored as a direct placement is (room, value, waste). `-inf` if none.
    fn plan_score(&mut self, env: &PackUnpackEnv, widths: &[usize], leaves: usize) -> f32 {
        let dims = env.config().dims;
        if env.current().is_none() {
            return f32::NEG_INFINITY;
        }
        let mut best = f32::NEG_INFINITY;
        let Some(top) = env.buffer().last().map(|t| t.item) else {
            let s = env.config().min_item_side;
            let mut last: Vec<(f32, usize)> = Vec::new();
            for b in env.pack_mask().iter() {
                if let Some(p) = self.probe_after(env, b) {
                    last.push((-(wasted_ratio(p, s) as f32), b));
                }
            }
            last.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            for &(_, b) in last.iter().take(leaves) {
                if let Some(v) = self.score(env, b, Next::Prior) {
                    best = best.max(v + self.probe_value(env));
                }
            }
            return best;
        };
        let Some((&width, rest)) = widths.split_first() else {
            return f32::NEG_INFINITY;
        };
        let mut firsts: Vec<(f32, usize)> = Vec::new();
        for bit in env.pack_mask().iter() {
            if let Some(v) = self.score(env, bit, Next::BufferTop((top, 1.0))) {
                firsts.push((v, bit));
            }
        }
        firsts.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(_, bit) in firsts.iter().take(width) {
            let mut g = env.clone();
            if g.step(pack_action_of_bit(dims, bit)).is_err() {
                continue;
            }
            best = best.max(self.plan_score(&g, rest, leaves));
        }
        best
    }

    /// The weighted wasted space of `bin` (0 without the term, and then not computed).
    fn waste_of(&self, bin: &Bin, cfg: &EnvConfig) -> f32 {
        if self.waste > 0.0 {
            self.waste * wasted_ratio(bin, cfg.min_item_side) as f32
        } else {
            0.0
        }
    }
}

/// What the next conveyor item's distribution is conditioned on: the volume seen so far (as
/// [`seen_and_buffered`]) and how many conveyor items are still to come.
fn progress(env: &PackUnpackEnv) -> (f32, usize) {
    let remaining = env.expected().saturating_sub(env.next_index());
    (seen_and_buffered(env).0, remaining)
}

/// The volume of the items seen so far (from the conveyor) and of those in the buffer, as
/// fractions of the bin volume.
fn seen_and_buffered(env: &PackUnpackEnv) -> (f32, f32) {
    let total = env.config().dims.volume() as f32;
    let seq = env.sequence();
    let seen: u32 = seq[..env.next_index().min(seq.len())]
        .iter()
        .map(|i| i.volume())
        .sum();
    let buffered: u32 = env.buffer().iter().map(|s| s.item.volume()).sum();
    (seen as f32 / total, buffered as f32 / total)
}

/// Weight of the wasted space (`r_w`, [`crate::mdp::wasted`]) of the state after a placement,
/// subtracted from its score, by dataset; chosen on held-back generated sequences
/// (models/MODEL_CARD.md). On the cut sets it dominates the room score (a placement that wastes
/// no space wins, the room score breaks ties; weights 20 to 200 play alike). On DATA-1, whose
/// smallest side is 1, only space trapped under overhangs counts: weight 5 gained 0.003 on 500
/// held-back bins (noise), so it stays off there.
pub fn default_waste(kind: DatasetKind) -> f32 {
    match kind {
        DatasetKind::Data1 => WASTE_WEIGHT_DATA1,
        DatasetKind::Data2 | DatasetKind::Data3 | DatasetKind::Rs => WASTE_WEIGHT,
    }
}

/// [`default_waste`] on the cut sets (2 ≤ sides ≤ 5) and RS.
pub const WASTE_WEIGHT: f32 = 20.0;
/// [`default_waste`] on DATA-1.
pub const WASTE_WEIGHT_DATA1: f32 = 0.0;

/// Weight of the learned value ([`super::value`]) next to the room score, chosen on held-back
/// generated sequences (models/MODEL_CARD.md).
pub const VALUE_WEIGHT: f32 = 3.0;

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

/// The chain planner's budget and search by dataset, chosen on held-back generated sequences
/// (models/MODEL_CARD.md): on the cut sets a larger budget spent by limited discrepancy
/// resolves more of the plans after a swap and of the stuck items near the end of a bin. DATA-1
/// (and the cell) keep the depth-first 100 nodes they were measured with.
pub fn default_chain(kind: DatasetKind) -> Chain {
    match kind {
        DatasetKind::Data1 => Chain {
            nodes: CHAIN_NODES,
            search: ChainSearch::Dfs,
        },
        DatasetKind::Data2 | DatasetKind::Data3 | DatasetKind::Rs => Chain {
            nodes: CHAIN_NODES_CUT,
            search: ChainSearch::Lds,
        },
    }
}

/// Node budget of the chain planner per decision on DATA-1 ([`default_chain`]).
pub const CHAIN_NODES: usize = 100;
/// Node budget of the chain planner per decision on the cut sets and RS ([`default_chain`]).
pub const CHAIN_NODES_CUT: usize = 400;
/// Depth limit of the chain planner (actions).
pub const CHAIN_DEPTH: usize = 24;
/// Children tried per node of the chain planner.
pub const CHAIN_BRANCH: usize = 8;
/// Margin of a proactive swap over the best direct placement ([`SearchAgent::with_swaps`]),
/// in score units (one voxel of wasted space is 0.02 at [`WASTE_WEIGHT`]), by dataset; chosen
/// on held-back generated sequences (models/MODEL_CARD.md). With swaps of two the cut sets
/// gain from a higher bar (fewer, surer swaps); DATA-1 loses from it.
pub fn default_swap_margin(kind: DatasetKind) -> f32 {
    match kind {
        DatasetKind::Data1 => SWAP_MARGIN,
        DatasetKind::Data2 | DatasetKind::Data3 | DatasetKind::Rs => SWAP_MARGIN_CUT,
    }
}

/// [`default_swap_margin`] on DATA-1 (and the cell, which packs DATA-1-like items).
pub const SWAP_MARGIN: f32 = 0.1;
/// [`default_swap_margin`] on the cut sets (2 ≤ sides ≤ 5) and RS.
pub const SWAP_MARGIN_CUT: f32 = 0.3;
/// How many items a swap may set aside ([`EnvConfig::swap_unpacks`] as `cell eval` plays it):
/// two, chosen on held-back generated sequences (models/MODEL_CARD.md).
pub const SWAP_DEPTH: u8 = 2;
/// Placements of the current item a swap tries ([`SearchAgent::swap_score`]).
pub const SWAP_BRANCH: usize = 3;
/// Placements of the unpacked item a swap scores in full, after each of those.
pub const SWAP_LEAVES: usize = 4;
/// Single swaps extended to swaps of two items ([`SearchAgent::best_swap`]).
pub const PAIR_FIRSTS: usize = 3;
/// Placements of the current item and of the second unpacked item a swap of two tries.
pub const PAIR_BRANCH: usize = 2;
/// Placements of the first unpacked item a swap of two scores in full, after each of those.
pub const PAIR_LEAVES: usize = 3;
/// Swaps of two extended to swaps of three ([`SearchAgent::best_swap`]).
pub const TRIPLE_FIRSTS: usize = 3;
/// The most items one swap sets aside.
pub const MAX_SWAP: usize = 3;
/// The unpack-mask bits of one swap, in the order they are taken.
type Swap = heapless::Vec<usize, MAX_SWAP>;
/// Score offset of a chain plan that packs every known item.
pub const CHAIN_RESOLVED: f32 = 10.0;

/// What comes after the current item.
#[derive(Clone, Copy)]
enum Next {
    BufferTop((Item, f32)),
    Prior,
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
mod tests {
    use super::*;
    use crate::feasibility::Rule;
    use crate::mdp::run_episode;

    #[test]
    fn the_prior_is_the_item_frequencies() {
        let a = Item::new(1, 1, 1);
        let b = Item::new(2, 1, 1);
        let c = Item::new(3, 1, 1);
        let seqs = vec![vec![a, b, b, c, b], vec![a, b]];
        let p = ItemPrior::from_sequences(&seqs, 2);
        assert_eq!(p.items(), &[(b, 4.0 / 6.0), (a, 2.0 / 6.0)]);
        let g = ItemPrior::generated(DatasetKind::Data2, BinDims::STANDARD, 50, 64);
        let total: f32 = g.items().iter().map(|x| x.1).sum();
        assert!((total - 1.0).abs() < 1e-5);
        assert!(g.items().windows(2).all(|w| w[0].1 >= w[1].1));
    }

    /// The conditional prior is a distribution in every cell, and it knows that on a cut the
    /// last item fills what volume is left: with 5 % of the bin to come in one item, items
    /// larger than that are rare, though common overall.
    #[test]
    fn the_conditional_prior_follows_the_sequence() {
        let dims = BinDims::STANDARD;
        let p = ItemPrior::generated_conditioned(DatasetKind::Data2, dims, 300, 64, 3000);
        assert!(p.is_conditioned());
        let n = p.items().len();
        for b in 0..COND_BUCKETS {
            for r in 1..=COND_REMAINING + 1 {
                let w = p.weights((b as f32 + 0.5) / COND_BUCKETS as f32, r);
                let total: f32 = (0..n).map(|i| w.get(i)).sum();
                assert!(
                    (total - 1.0).abs() < 1e-4,
                    "bucket {b} remaining {r}: {total}"
                );
            }
        }
        let big = |w: Weights| -> f32 {
            (0..n)
                .filter(|&i| p.items()[i].0.volume() > 50)
                .map(|i| w.get(i))
                .sum()
        };
        let plain = ItemPrior::generated(DatasetKind::Data2, dims, 300, 64);
        let overall = big(plain.weights(0.97, 1));
        let last = big(p.weights(0.97, 1));
        assert!(overall > 0.2, "{overall}");
        assert!(last < overall / 3.0, "last {last} vs overall {overall}");
        // Early in the sequence the conditional prior is close to the plain one.
        let early = big(p.weights(0.1, 20));
        assert!(
            (early - overall).abs() < 0.15,
            "early {early} vs overall {overall}"
        );
    }

    fn untrained(cfg: &EnvConfig) -> PunAgent {
        PunAgent::untrained(cfg, 32, 3)
    }

    /// The room lookahead over an untrained network, 32 candidates, no helpers.
    fn room_search(cfg: &EnvConfig, prior: &ItemPrior) -> SearchAgent {
        SearchAgent::new(untrained(cfg), Scoring::Room, prior.clone(), 32, Vec::new())
    }

    /// Plays `agent` on `seqs`, every action checked by the env; the mean utilization.
    fn mean_uti(cfg: EnvConfig, agent: &mut dyn Agent, seqs: &[Sequence]) -> f64 {
        let mut env = PackUnpackEnv::new(cfg);
        let mut total = 0.0;
        for s in seqs {
            env.reset(s.clone());
            agent.reset(&env);
            while !env.is_done() {
                let Some(a) = agent.act(&env) else { break };
                env.step(a).expect("the agent acts within the masks");
            }
            total += env.result().uti;
        }
        total / seqs.len() as f64
    }

    /// The wasted-space term does what it says: over the same bins the lookahead with it leaves
    /// less space that no item can use, and packs more.
    #[test]
    fn the_waste_term_leaves_less_wasted_space() {
        let cfg = stuck_only(2);
        let seqs = generate_many(DatasetKind::Data3, cfg.dims, 900, 24);
        let prior = ItemPrior::generated(DatasetKind::Data3, cfg.dims, 100, 64);
        let play = |waste: f32| {
            let mut agent = room_search(&cfg, &prior).with_waste(waste);
            let mut env = PackUnpackEnv::new(cfg);
            let (mut uti, mut wasted) = (0.0, 0.0);
            for s in &seqs {
                env.reset(s.clone());
                let r = run_episode(&mut env, &mut agent);
                uti += r.uti;
                wasted += wasted_ratio(env.bin(), cfg.min_item_side);
            }
            let n = seqs.len() as f64;
            (uti / n, wasted / n)
        };
        let (uti0, wasted0) = play(0.0);
        let (uti1, wasted1) = play(20.0);
        println!("without: Uti {uti0:.3}, wasted {wasted0:.3}; with: {uti1:.3}, {wasted1:.3}");
        assert!(wasted1 < 0.7 * wasted0, "{wasted1} vs {wasted0}");
        assert!(uti1 > uti0, "{uti1} vs {uti0}");
    }

    /// The lookahead keeps to the masks and packs better than the network it wraps (here an
    /// untrained one, whose own ranking is arbitrary).
    #[test]
    fn the_room_lookahead_improves_on_the_network() {
        let cfg = EnvConfig {
            dims: BinDims::STANDARD,
            rule: Rule::Code,
            buffer: 2,
            heuristic_masks: false,
            unpack_when_stuck: true,
            ..EnvConfig::default()
        };
        let seqs = generate_many(DatasetKind::Data1, cfg.dims, 900, 30);
        let plain = mean_uti(cfg, &mut untrained(&cfg), &seqs);
        let prior = ItemPrior::generated(DatasetKind::Data1, cfg.dims, 100, 64);
        let mut search = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new());
        let searched = mean_uti(cfg, &mut search, &seqs);
        println!("untrained PUN {plain:.3}, with the lookahead {searched:.3}");
        assert!(searched > plain + 0.05, "{searched} vs {plain}");
    }

    /// Swaps pay: over the same bins the lookahead with them (each taken only where its plan
    /// beats the best direct placement) packs more than with stuck-only unpacking, and takes
    /// some; without [`EnvConfig::swap_unpacks`] the agent's setting changes nothing. With
    /// swaps of two allowed it takes some of those too (a second unpack for the same arrival,
    /// the first still in the buffer) and still packs more than stuck-only; with three, some
    /// third unpacks too.
    #[test]
    fn swaps_pack_more_than_stuck_only_unpacking() {
        let plain = stuck_only(2);
        let swaps = |n| EnvConfig {
            swap_unpacks: n,
            ..plain
        };
        let seqs = generate_many(DatasetKind::Data2, plain.dims, 900, 16);
        let prior = ItemPrior::generated(DatasetKind::Data2, plain.dims, 100, 64);
        // (Uti, unpacks, swaps taken, second unpacks of swaps of two, third ones)
        let play = |cfg: EnvConfig, margin: Option<f32>| {
            let mut agent = room_search(&cfg, &prior).with_waste(WASTE_WEIGHT);
            if let Some(m) = margin {
                agent = agent.with_swaps(m);
            }
            let mut env = PackUnpackEnv::new(cfg);
            let (mut uti, mut unpacks, mut taken, mut seconds, mut thirds) = (0.0, 0, 0, 0, 0);
            for s in &seqs {
                env.reset(s.clone());
                agent.reset(&env);
                while !env.is_done() {
                    let Some(a) = agent.act(&env) else { break };
                    if matches!(a, Action::Unpack { .. }) && !env.pack_mask().is_empty() {
                        taken += 1;
                        seconds += !env.buffer().is_empty() as usize;
                        thirds += (env.buffer().len() >= 2) as usize;
                    }
                    env.step(a).expect("the agent acts within the masks");
                }
                uti += env.result().uti;
                unpacks += env.unpacks();
            }
            (uti / seqs.len() as f64, unpacks, taken, seconds, thirds)
        };
        let (uti0, unpacks0, taken0, _, _) = play(plain, None);
        assert_eq!(taken0, 0);
        assert_eq!(play(plain, Some(SWAP_MARGIN)), (uti0, unpacks0, 0, 0, 0));
        let (uti1, unpacks1, taken1, seconds1, _) = play(swaps(1), Some(SWAP_MARGIN));
        let (uti2, unpacks2, taken2, seconds2, thirds2) = play(swaps(2), Some(SWAP_MARGIN));
        let (uti3, _, taken3, seconds3, thirds3) = play(swaps(3), Some(SWAP_MARGIN));
        println!(
            "stuck-only: Uti {uti0:.3}, {unpacks0} unpacks; swaps: {uti1:.3}, {unpacks1} \
             ({taken1} swaps); swaps of two: {uti2:.3}, {unpacks2} ({taken2} unpacks for an item \
             that fits, {seconds2} of them second ones); swaps of three: {uti3:.3} ({taken3}, \
             {seconds3} second, {thirds3} third)"
        );
        assert!(uti1 > uti0 + 0.005, "{uti1} vs {uti0}");
        assert!(taken1 > 0);
        assert_eq!(seconds1, 0, "one item per swap");
        assert!(uti2 > uti0 + 0.005, "{uti2} vs {uti0}");
        assert!(seconds2 > 0 && seconds2 < taken2);
        assert_eq!(thirds2, 0, "never a third of two");
        assert!(uti3 > uti0 + 0.005, "{uti3} vs {uti0}");
        assert!(thirds3 > 0 && thirds3 < seconds3, "{thirds3} of {seconds3}");
    }

    fn stuck_only(depth: u8) -> EnvConfig {
        EnvConfig {
            dims: BinDims::STANDARD,
            rule: Rule::Code,
            buffer: 4,
            heuristic_masks: false,
            unpack_when_stuck: true,
            unpack_depth: depth,
            max_unpacks_per_item: 2,
            min_item_side: 2,
            ..EnvConfig::default()
        }
    }

    /// States where the chain planner decides (an item in the buffer, or one stuck), met by
    /// the lookahead with swaps of two on generated DATA-3 bins, as the planner sees them.
    fn chain_states(cfg: EnvConfig, prior: &ItemPrior, bins: usize) -> Vec<PackUnpackEnv> {
        let seqs = generate_many(DatasetKind::Data3, cfg.dims, 950, bins);
        let mut agent = room_search(&cfg, prior)
            .with_waste(WASTE_WEIGHT)
            .with_swaps(SWAP_MARGIN_CUT);
        let mut env = PackUnpackEnv::new(cfg);
        let mut out = Vec::new();
        for s in &seqs {
            env.reset(s.clone());
            agent.reset(&env);
            while !env.is_done() {
                if !env.buffer().is_empty() || env.pack_mask().is_empty() {
                    out.push(env.fork_known());
                }
                let Some(a) = agent.act(&env) else { break };
                env.step(a).expect("the agent acts within the masks");
            }
        }
        out
    }

    /// The limited-discrepancy chain planner searches the same plans as the depth-first one:
    /// where the whole tree fits the budget both find the same best score. Where it does not,
    /// on the same budget it resolves (packs every known item) more of the states and finds
    /// the better plan more often than the worse: the depth-first pass spends the budget below
    /// the first child.
    #[test]
    fn the_discrepancy_search_resolves_more_where_the_tree_is_larger_than_the_budget() {
        let cfg = EnvConfig {
            swap_unpacks: 2,
            ..stuck_only(2)
        };
        let prior = ItemPrior::generated(DatasetKind::Data3, cfg.dims, 100, 64);
        let states = chain_states(cfg, &prior, 8);
        let agent = |search| {
            room_search(&cfg, &prior)
                .with_waste(WASTE_WEIGHT)
                .with_chain(Chain { nodes: 0, search })
        };
        let (mut dfs, mut lds) = (agent(ChainSearch::Dfs), agent(ChainSearch::Lds));
        const BUDGET: usize = 400;
        let (mut complete, mut large) = (0, 0);
        let (mut resolved_dfs, mut resolved_lds) = (0, 0);
        let (mut better, mut worse) = (0, 0);
        for root in &states {
            let mut b = BUDGET;
            let (v_dfs, _) = dfs.chain(root, &mut b, CHAIN_DEPTH);
            let mut b2 = if b > 0 {
                BUDGET * (CHAIN_DEPTH + 1)
            } else {
                BUDGET
            };
            let (v_lds, _) = lds.chain(root, &mut b2, CHAIN_DEPTH);
            if b > 0 {
                complete += 1;
                assert_eq!(v_lds, v_dfs, "the same best plan on a complete search");
            } else {
                large += 1;
                resolved_dfs += (v_dfs >= CHAIN_RESOLVED) as usize;
                resolved_lds += (v_lds >= CHAIN_RESOLVED) as usize;
                better += (v_lds > v_dfs) as usize;
                worse += (v_lds < v_dfs) as usize;
            }
        }
        println!(
            "{} chain states, {complete} searched whole in {BUDGET} nodes; of the {large} \
             others, resolved depth first {resolved_dfs}, by discrepancy {resolved_lds}; a \
             better plan by discrepancy in {better}, worse in {worse}",
            states.len()
        );
        assert!(complete >= 20, "{complete}");
        assert!(large >= 10, "{large}");
        assert!(
            resolved_lds > resolved_dfs,
            "{resolved_lds} vs {resolved_dfs}"
        );
        assert!(better > worse, "{better} vs {worse}");
    }

    fn pack00() -> Action {
        Action::Pack {
            x: 0,
            y: 0,
            o: crate::geometry::Orientation::Upright,
        }
    }

    /// A full-floor slab is in a larger stuck item's way: the planner sees that the swap ends
    /// with more in the bin than now (the slab is then stuck for good) and makes it; with the
    /// sizes the other way round the swap would lose volume, and it closes the bin instead.
    #[test]
    fn the_chain_planner_unpacks_only_where_the_bin_gains() {
        let cfg = stuck_only(1);
        let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 20, 64);
        let mut agent = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new());
        let mut env = PackUnpackEnv::new(cfg);
        env.reset(vec![Item::new(10, 10, 5), Item::new(10, 10, 6)]);
        agent.reset(&env);
        env.step(pack00()).unwrap();
        assert!(env.pack_mask().is_empty() && env.unpack_mask().get(0));
        assert_eq!(agent.act(&env), Some(Action::Unpack { x: 0, y: 0 }));
        env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
        assert_eq!(agent.act(&env), Some(pack00()));
        env.step(pack00()).unwrap();
        assert!(env.is_done());
        assert!((env.result().uti - 0.6).abs() < 1e-9);

        env.reset(vec![Item::new(10, 10, 6), Item::new(10, 10, 5)]);
        agent.reset(&env);
        env.step(pack00()).unwrap();
        assert!(env.unpack_mask().get(0), "the env offers the swap");
        assert_eq!(agent.act(&env), None, "the planner declines it");
    }

    /// With two unpacks in a row allowed, planning the chains packs more than leaving them to
    /// the network (here an untrained one) on generated DATA-2 sequences.
    #[test]
    fn planned_chains_pack_more_than_unplanned_ones() {
        let cfg = EnvConfig {
            buffer: 12,
            ..stuck_only(2)
        };
        let seqs = generate_many(DatasetKind::Data2, cfg.dims, 4400, 16);
        let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 100, 64);
        let mut unplanned = SearchAgent::new(
            untrained(&cfg),
            Scoring::Room,
            prior.clone(),
            32,
            Vec::new(),
        )
        .with_chain_nodes(0);
        let mut planned = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new())
            .with_chain_nodes(40);
        let a = mean_uti(cfg, &mut unplanned, &seqs);
        let b = mean_uti(cfg, &mut planned, &seqs);
        println!("chains left to the network {a:.3}, planned {b:.3}");
        assert!(b > a + 0.02, "{b} vs {a}");
    }

    /// A value network that predicts minus the heightmap's sum (over the bin height): one
    /// hidden unit carries the sum through the ReLU trunk.
    fn minus_height_sum(cells: usize) -> ValueModel {
        let cfg = value::net_config(cells);
        let mut net = super::super::net::Net::new(cfg.clone(), 0);
        net.params.fill(0.0);
        let layers = cfg.layers();
        for i in 0..cells {
            net.params[layers[0].w + i * layers[0].outputs] = 1.0;
        }
        for d in &layers[1..super::super::net::N_TRUNK] {
            net.params[d.w] = 1.0;
        }
        let head = layers[super::super::net::N_TRUNK];
        net.params[head.w + cfg.head().pack_value] = -1.0;
        ValueModel::new(net)
    }

    /// With a value that dominates the room score, the lookahead takes the candidate whose
    /// state the value rates best: here the placement that leaves the lowest heightmap.
    #[test]
    fn a_dominant_value_picks_the_state_it_rates_best() {
        let cfg = EnvConfig {
            buffer: 4,
            ..stuck_only(2)
        };
        let cells = cfg.dims.cells();
        let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 20, 64);
        let mut agent = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 400, Vec::new())
            .with_value(minus_height_sum(cells), 1000.0)
            .with_chain_nodes(0);
        let mut env = PackUnpackEnv::new(cfg);
        let seq = generate_many(DatasetKind::Data2, cfg.dims, 4700, 1).remove(0);
        env.reset(seq);
        agent.reset(&env);
        let mut checked = 0;
        while !env.is_done() && env.next_index() + 1 < env.expected() {
            let Some(a) = agent.act(&env) else { break };
            let cur = env.current().expect("an item to pack").item;
            let sum_after = |x: u8, y: u8, o| {
                let mut b = env.bin().clone();
                let p = b.placement_at(cur.oriented(o), o, x, y)?;
                b.place(cur, 0, p).ok()?;
                Some(b.heightmap().sum())
            };
            if env.buffer().is_empty() && env.pack_mask().count() > 1 {
                let best = env
                    .pack_mask()
                    .iter()
                    .filter_map(|bit| match pack_action_of_bit(cfg.dims, bit) {
                        Action::Pack { x, y, o } => sum_after(x, y, o),
                        _ => None,
                    })
                    .min()
                    .expect("feasible placements");
                let Action::Pack { x, y, o } = a else {
                    panic!("a pack was expected, got {a:?}")
                };
                assert_eq!(sum_after(x, y, o), Some(best), "at step {}", env.steps());
                checked += 1;
            }
            env.step(a).unwrap();
        }
        assert!(checked >= 5, "only {checked} decisions checked");
    }

    /// A value that rates every state the same changes no decision, and recording writes one
    /// row of features per placement the lookahead chose: heights within the bin, the
    /// utilization after the placement.
    #[test]
    fn a_constant_value_changes_nothing_and_recording_writes_the_chosen_states() {
        let cfg = EnvConfig {
            buffer: 4,
            ..stuck_only(2)
        };
        let cells = cfg.dims.cells();
        let f = value::feature_len(cells);
        let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 20, 64);
        let mut plain = SearchAgent::new(
            untrained(&cfg),
            Scoring::Room,
            prior.clone(),
            32,
            Vec::new(),
        )
        .recording();
        let mut net = super::super::net::Net::new(value::net_config(cells), 1);
        net.params.fill(0.0);
        let head = value::net_config(cells).layers()[super::super::net::N_TRUNK];
        net.params[head.b] = 0.5;
        let mut constant = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new())
            .with_value(ValueModel::new(net), 3.0);
        let mut rows = 0;
        for seq in generate_many(DatasetKind::Data2, cfg.dims, 4600, 4) {
            let mut a = PackUnpackEnv::new(cfg);
            let mut b = PackUnpackEnv::new(cfg);
            a.reset(seq.clone());
            b.reset(seq);
            plain.reset(&a);
            constant.reset(&b);
            while !a.is_done() {
                let x = plain.act(&a);
                assert_eq!(x, constant.act(&b));
                let Some(x) = x else { break };
                a.step(x).unwrap();
                b.step(x).unwrap();
                let rec = plain.take_recorded();
                assert_eq!(rec.len() % f, 0);
                if let Some(row) = rec.chunks_exact(f).last() {
                    rows += 1;
                    assert!(row[..cells].iter().all(|&h| (0.0..=1.0).contains(&h)));
                    assert!((row[cells] - a.bin().utilization() as f32).abs() < 1e-6);
                }
            }
        }
        assert!(rows > 10, "{rows} rows");
    }
}
