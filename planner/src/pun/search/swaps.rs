//! Proactive swaps: an uncovered item unpacked so that the current item goes beneath or beside
//! it, then put back; pairs and triples of them where the MDP allows.

use super::*;

impl SearchAgent {
    /// The best score of a swap on `root` (a [`PackUnpackEnv::fork_known`] copy): unpack the
    /// item at unpack-mask bit `u`, then play out the
    /// plan of [`Self::plan_score`] with `widths` placements of the current item and of every
    /// unpacked item but the last, and `leaves` of the last. `-inf` if no plan packs them all.
    /// The state after the unpack is returned too, for a second unpack.
    pub(super) fn swap_score(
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
    pub(super) fn best_swap(&mut self, env: &PackUnpackEnv, bar: f32) -> Option<Swap> {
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
            let net = v - self.unpacks_cost(1);
            if net > bar && best.as_ref().is_none_or(|b| net > b.0) {
                best = Some((net, path.clone()));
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
                    let net = v - self.unpacks_cost(level);
                    if net > bar && best.as_ref().is_none_or(|b| net > b.0) {
                        best = Some((net, longer.clone()));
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

    /// The unpack cost of a swap of `n` unpacks (on top of the swap margin).
    fn unpacks_cost(&self, n: usize) -> f32 {
        self.unpack_cost * n as f32
    }

    /// The best plan that packs every known item of `env` (a [`PackUnpackEnv::fork_known`]
    /// copy): while the buffer holds items, the current item goes to one of its `widths[0]`
    /// best placements (scored against the buffer's top, which comes next) and the rest is
    /// planned on with `widths[1..]`; the last item goes to one of the `leaves` placements that
    /// waste least, scored as a direct placement is (room, value, waste). `-inf` if none.
    pub(super) fn plan_score(
        &mut self,
        env: &PackUnpackEnv,
        widths: &[usize],
        leaves: usize,
    ) -> f32 {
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
            let mut scored = Vec::new();
            self.leaf_scores(env, last.iter().take(leaves).map(|c| c.1), &mut scored);
            for (v, _) in scored {
                best = best.max(v);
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
}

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
pub(super) type Swap = heapless::Vec<usize, MAX_SWAP>;
