//! The parts of one [`SearchAgent`] decision, in the order [`Agent::act`] takes them.

use super::*;
use crate::pun::agent::Decision;

impl SearchAgent {
    /// The network's own decision (`None`: no action is valid, or the model failed).
    pub(super) fn network_decision(&mut self, env: &PackUnpackEnv) -> Option<Decision> {
        match self.pun.decide(env) {
            Ok(d) => d,
            Err(e) => {
                log::error!("PUN model failed: {e}");
                None
            }
        }
    }

    /// The helpers' placements (pack-mask bits). Helpers see every state, so their
    /// incremental state follows the bin.
    pub(super) fn helper_proposals(&mut self, env: &PackUnpackEnv) -> heapless::Vec<usize, 8> {
        let mut proposals = heapless::Vec::new();
        let dims = env.config().dims;
        for h in &mut self.helpers {
            if let Some(Action::Pack { x, y, o }) = h.act(env) {
                let _ = proposals.push(action_index(o, dims.index(x as usize, y as usize)));
            }
        }
        proposals
    }

    /// The next unpack of a swap of two or three, if the MDP still offers it for the same item.
    pub(super) fn pending_unpack(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        let ((seq, mut rest), cur) = (self.pending.take()?, env.current()?);
        let u = rest
            .pop()
            .filter(|&u| cur.seq == seq && env.unpack_mask().get(u))?;
        if !rest.is_empty() {
            self.pending = Some((seq, rest));
        }
        Some(unpack_action_of_bit(env.config().dims, u))
    }

    /// The chain planner's step while the buffer holds items or the current item is stuck:
    /// `Some(Some(a))` the first action of the best plan, `Some(None)` close the bin (every plan
    /// ends stuck with less in it than now), `None` no plan (the lookahead decides).
    pub(super) fn chain_step(&mut self, env: &PackUnpackEnv) -> Option<Option<Action>> {
        if self.chain.nodes == 0 || (env.buffer().is_empty() && !env.pack_mask().is_empty()) {
            return None;
        }
        let mut budget = self.chain.nodes;
        let root = env.fork_known();
        match self.chain(&root, &mut budget, CHAIN_DEPTH) {
            (v, _)
                if env.pack_mask().is_empty() && v < 1.0 && v <= env.bin().utilization() as f32 =>
            {
                Some(None)
            }
            (_, Some(a)) => Some(Some(a)),
            _ => {
                self.alternatives.clear();
                None
            }
        }
    }

    /// The placement to fall back on and the swap margin to try, or `Err(a)`: the network's
    /// unpack `a`, taken as it is (no proactive unpack is offered). Where one is offered, the
    /// branch is the planner's and the network's placement is its packing arg-max. Recording
    /// states for a value never swaps (the row recorded is the direct placement's).
    pub(super) fn direct_action(
        &self,
        env: &PackUnpackEnv,
        d: &Decision,
    ) -> Result<(Action, Option<f32>), Action> {
        let mask = env.pack_mask();
        let offered =
            env.config().swap_unpacks > 0 && !mask.is_empty() && !env.unpack_mask().is_empty();
        let swaps = self
            .swap_margin
            .filter(|_| offered && self.record.is_none());
        if d.branch == Branch::Pack {
            return Ok((d.action, swaps));
        }
        if !offered {
            return Err(d.action);
        }
        let space = *self.pun.space();
        let logits = self.pun.last_pack_logits();
        let mut top: Option<(f32, usize)> = None;
        for bit in mask.iter() {
            let l = logits[space.logit(Branch::Pack, bit)];
            if top.is_none_or(|t| l > t.0) {
                top = Some((l, bit));
            }
        }
        match top {
            Some((_, bit)) => Ok((pack_action_of_bit(env.config().dims, bit), swaps)),
            None => Err(d.action),
        }
    }

    /// The network's `k` best-rated placements (highest logit first; its arg-max, the lowest
    /// index among equal logits, leads), then the helpers' others.
    pub(super) fn placement_candidates(
        &mut self,
        env: &PackUnpackEnv,
        proposals: &[usize],
    ) -> Vec<(f32, usize)> {
        let mask = env.pack_mask();
        let space = *self.pun.space();
        let logits = self.pun.last_pack_logits();
        let mut cands = std::mem::take(&mut self.cands);
        cands.clear();
        for bit in mask.iter() {
            cands.push((logits[space.logit(Branch::Pack, bit)], bit));
        }
        cands.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        cands.truncate(self.k);
        for &bit in proposals {
            if mask.get(bit) && cands.iter().all(|c| c.1 != bit) {
                cands.push((f32::NEG_INFINITY, bit));
            }
        }
        cands
    }

    /// Scores every candidate (room, learned value), keeps the value's features of each, and
    /// returns the best (score, candidate index).
    pub(super) fn score_candidates(
        &mut self,
        env: &PackUnpackEnv,
        cands: &[(f32, usize)],
        next: Next,
    ) -> Option<(f32, usize)> {
        let dims = env.config().dims;
        let want_features = self.value.is_some() || self.record.is_some();
        let f = value::feature_len(dims.cells());
        let (seen, buffered) = seen_and_buffered(env);
        self.scores.clear();
        self.vx.clear();
        for &(_, bit) in cands {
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
        best
    }

    /// While recording with exploration: now and then a random scored candidate instead of
    /// the best.
    pub(super) fn explored(&mut self, best: Option<(f32, usize)>) -> Option<(f32, usize)> {
        let (Some((eps, rng)), Some(_)) = (self.explore.as_mut(), best) else {
            return best;
        };
        use rand::Rng;
        if rng.random::<f32>() >= *eps {
            return best;
        }
        let live: usize = self.scores.iter().filter(|s| s.is_finite()).count();
        let pick = rng.random_range(0..live.max(1));
        self.scores
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_finite())
            .nth(pick)
            .map(|(i, &s)| (s, i))
            .or(best)
    }

    /// What the decision's readers keep: the scored candidates for paired rollouts and the
    /// chosen one's value features (recording only), the alternatives (a teacher's).
    pub(super) fn keep_scored(
        &mut self,
        env: &PackUnpackEnv,
        cands: &[(f32, usize)],
        best: Option<(f32, usize)>,
    ) {
        let dims = env.config().dims;
        let f = value::feature_len(dims.cells());
        // Only collection reads the candidates back: the cell's planner does not pay for them.
        if self.record.is_some() {
            for (&s, c) in self.scores.iter().zip(cands) {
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
        if self.keep_alternatives {
            for (&s, c) in self.scores.iter().zip(cands) {
                if s.is_finite() {
                    self.alternatives.push((s, pack_action_of_bit(dims, c.1)));
                }
            }
        }
    }

    /// A proactive swap whose best plan beats the best direct placement (`best`) by `margin`:
    /// its first unpack (the rest kept for the next decisions).
    pub(super) fn swap_step(
        &mut self,
        env: &PackUnpackEnv,
        best: Option<(f32, usize)>,
        margin: f32,
    ) -> Option<Action> {
        let dims = env.config().dims;
        let direct = best.map_or(f32::NEG_INFINITY, |b| b.0);
        let mut path = self.best_swap(env, direct + margin)?;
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
        let u = path.pop()?;
        if let (false, Some(cur)) = (path.is_empty(), env.current()) {
            self.pending = Some((cur.seq, path));
        }
        Some(unpack_action_of_bit(dims, u))
    }
}
