//! PUN improved by its own rollouts, `pun-rollout`: a policy-improvement operator whose
//! choices the network can follow.
//!
//! At each decision the network's own action, its `k` best-rated placements and every item it
//! may unpack are each tried on a copy of the state that knows only the items that have
//! arrived ([`PackUnpackEnv::fork_known`]); from each the network alone plays the bin out on
//! `futures` imagined continuations of the conveyor, and the candidate with the best mean final
//! utilization is taken (the network's own action unless another beats it by a margin). Only
//! decisions where an unpack is allowed are played out. Every candidate sees the same
//! continuations, so their difference is the action's, not the draw's.
//!
//! A continuation is the tail of a generated sequence of the same dataset (a bank drawn once,
//! from seeds apart from every evaluation's), from where its volume so far reaches the volume
//! this bin has seen, cut to the number of items still to come: on the cut datasets the tail of
//! another cut of the bin is what the rest of an order of that volume looks like.
//!
//! Unlike `pun-search`, whose plans (chains of unpacks, swaps planned two deep) the network
//! cannot carry out alone, every choice here is judged by what the network itself does next,
//! so its labels are ones the network can follow ([`super::distill`]).

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mdp::{pack_action_of_bit, unpack_action_of_bit, Action, Agent, PackUnpackEnv};
use crate::world::dataset::Sequence;
use crate::world::geometry::Item;

use super::agent::{PunAgent, UnpackMode};
use super::loss::Branch;

/// The policy name of PUN improved by its rollouts.
pub const ROLLOUT_POLICY: &str = "pun-rollout";

/// Seed of the continuations' bank of generated sequences (apart from the evaluation, held-back
/// and distillation seeds).
pub const BANK_SEED: u64 = 0x0B0A_7E11_0000;

/// Sequences in the continuations' bank.
pub const BANK_SIZE: usize = 2000;

/// The settings of the rollouts.
#[derive(Clone, Debug)]
pub struct RolloutSpec {
    /// Best-rated placements tried beside the network's own action.
    pub pack_k: usize,
    /// Continuations each candidate is played out on.
    pub futures: usize,
    /// How much better (mean final utilization) a candidate must play than the network's own
    /// action to be taken instead.
    pub margin: f32,
    /// Sequences the continuations are cut from.
    pub bank: Arc<[Sequence]>,
}

/// PUN plus its rollouts.
pub struct RolloutAgent {
    pun: PunAgent,
    spec: RolloutSpec,
    seed: u64,
    cands: Vec<Action>,
    scored: Vec<(f32, usize)>,
    futures: Vec<Vec<Item>>,
    alternatives: Vec<(f32, Action)>,
    keep_alternatives: bool,
    name: String,
}

impl RolloutAgent {
    pub fn new(pun: PunAgent, spec: RolloutSpec, seed: u64) -> RolloutAgent {
        let name = format!("{}-rollout", pun.name());
        RolloutAgent {
            pun: pun.with_unpack_mode(UnpackMode::Learned, seed),
            spec,
            seed,
            cands: Vec::new(),
            scored: Vec::new(),
            futures: Vec::new(),
            alternatives: Vec::new(),
            keep_alternatives: false,
            name,
        }
    }

    /// Keeps every candidate with its mean final utilization for [`Agent::last_alternatives`].
    pub fn keeping_alternatives(mut self) -> Self {
        self.keep_alternatives = true;
        self
    }

    /// The candidates of a decision: the network's action first, then its best-rated
    /// placements, then every unpack the masks allow; the network's action, or `None` when it has none.
    fn candidates(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        self.cands.clear();
        let own = match self.pun.decide(env) {
            Ok(Some(d)) => d.action,
            Ok(None) => return None,
            Err(e) => {
                log::error!("PUN model failed: {e}");
                return None;
            }
        };
        self.cands.push(own);
        // The network packs as well as the search does; what it gets wrong is when and which
        // item to unpack (models/MODEL_CARD.md, "Where the network loses to the search"). So
        // only decisions where an unpack is allowed are played out.
        if env.unpack_mask().is_empty() {
            return Some(own);
        }
        let dims = env.config().dims;
        let space = *self.pun.space();
        let logits = self.pun.last_pack_logits();
        self.scored.clear();
        for bit in env.pack_mask().iter() {
            if let Some(&l) = logits.get(space.logit(Branch::Pack, bit)) {
                self.scored.push((l, bit));
            }
        }
        self.scored
            .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(_, bit) in self.scored.iter().take(self.spec.pack_k) {
            let a = pack_action_of_bit(dims, bit);
            if !self.cands.contains(&a) {
                self.cands.push(a);
            }
        }
        for bit in env.unpack_mask().iter() {
            let a = unpack_action_of_bit(dims, bit);
            if !self.cands.contains(&a) {
                self.cands.push(a);
            }
        }
        Some(own)
    }

    /// Draws the decision's continuations from `rng`: the conveyor's items after the current
    /// one.
    fn draw_futures(&mut self, env: &PackUnpackEnv, rng: &mut ChaCha8Rng) {
        let remaining = env.expected().saturating_sub(env.next_index());
        let seen: u64 = env.sequence()[..env.next_index().min(env.sequence().len())]
            .iter()
            .map(|i| i.volume() as u64)
            .sum();
        let n = self.spec.futures.max(1);
        self.futures.resize_with(n, Vec::new);
        let bank = &self.spec.bank;
        for f in self.futures.iter_mut() {
            f.clear();
            if bank.is_empty() {
                continue;
            }
            let mut first = true;
            while f.len() < remaining {
                let s = &bank[rng.random_range(0..bank.len())];
                let mut start = 0;
                if first {
                    let mut v = 0u64;
                    while start < s.len() && v < seen {
                        v += s[start].volume() as u64;
                        start += 1;
                    }
                    first = false;
                }
                let take = (remaining - f.len()).min(s.len() - start);
                f.extend_from_slice(&s[start..start + take]);
                if s.is_empty() {
                    break;
                }
            }
        }
    }

    /// The network alone plays `env` out on `future`; the final utilization.
    fn play_out(pun: &mut PunAgent, env: &mut PackUnpackEnv, future: &[Item]) -> f32 {
        let mut next = 0;
        let mut guard = 0u32;
        while !env.is_done() && guard < 10_000 {
            guard += 1;
            if env.needs_item() {
                let Some(&it) = future.get(next) else { break };
                next += 1;
                env.arrive(it);
                continue;
            }
            let a = match pun.decide(env) {
                Ok(Some(d)) => d.action,
                _ => break,
            };
            if env.step(a).is_err() {
                break;
            }
        }
        env.result().uti as f32
    }
}

impl Agent for RolloutAgent {
    fn name(&self) -> &str {
        &self.name
    }

    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        self.alternatives.clear();
        let own = self.candidates(env)?;
        if self.cands.len() == 1 {
            return Some(own);
        }
        // Each decision's draws follow from the agent's seed, the episode (its first item and
        // length) and the step, so an evaluation is the same whatever order its workers take
        // the sequences in, and a re-planning teacher draws the same as one that did not.
        let first = env.sequence().first().map_or(0, |i| {
            ((i.l as u64) << 16) | ((i.w as u64) << 8) | i.h as u64
        });
        let key = first.rotate_left(20) ^ ((env.expected() as u64) << 48) ^ env.steps() as u64;
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.seed ^ key.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        self.draw_futures(env, &mut rng);
        let mut best = (f32::NEG_INFINITY, own);
        let mut own_score = f32::NEG_INFINITY;
        let cands = std::mem::take(&mut self.cands);
        for &c in &cands {
            let mut total = 0.0;
            let mut ok = true;
            for f in &self.futures {
                let mut e = env.fork_known();
                if e.step(c).is_err() {
                    ok = false;
                    break;
                }
                total += Self::play_out(&mut self.pun, &mut e, f);
            }
            if !ok {
                continue;
            }
            let mean = total / self.futures.len().max(1) as f32;
            if self.keep_alternatives {
                self.alternatives.push((mean, c));
            }
            if c == own {
                own_score = mean;
            }
            if mean > best.0 + 1e-6 {
                best = (mean, c);
            }
        }
        self.cands = cands;
        if best.1 != own && own_score.is_finite() && best.0 < own_score + self.spec.margin {
            best = (own_score, own);
        }
        let branch = |a: &Action| matches!(a, Action::Unpack { .. });
        let chosen = branch(&best.1);
        self.alternatives.retain(|(_, a)| branch(a) == chosen);
        Some(best.1)
    }

    fn last_alternatives(&self) -> &[(f32, Action)] {
        &self.alternatives
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mdp::EnvConfig;
    use crate::world::dataset::{generate_many, DatasetKind};
    use crate::world::geometry::BinDims;

    fn cfg() -> EnvConfig {
        EnvConfig {
            heuristic_masks: false,
            unpack_when_stuck: true,
            swap_unpacks: 2,
            ..EnvConfig::bins(BinDims::STANDARD, 4, 1)
        }
    }

    fn spec(margin: f32) -> RolloutSpec {
        RolloutSpec {
            pack_k: 3,
            futures: 2,
            margin,
            bank: generate_many(DatasetKind::Data2, BinDims::STANDARD, BANK_SEED, 50).into(),
        }
    }

    /// Plays `agent` on `seqs`, every action checked by the env: the mean utilization, the
    /// unpacks, and the actions in order.
    fn play(agent: &mut dyn Agent, seqs: &[Sequence]) -> (f64, u32, Vec<Action>) {
        let mut env = PackUnpackEnv::new(cfg());
        let (mut uti, mut unpacks, mut actions) = (0.0, 0, Vec::new());
        for s in seqs {
            env.reset(s.clone());
            agent.reset(&env);
            while !env.is_done() {
                let Some(a) = agent.act(&env) else { break };
                env.step(a).expect("the agent acts within the masks");
                actions.push(a);
            }
            uti += env.result().uti;
            unpacks += env.result().unpacks;
        }
        (uti / seqs.len() as f64, unpacks, actions)
    }

    fn untrained() -> PunAgent {
        PunAgent::untrained(&cfg(), 32, 5)
    }

    /// The rollouts keep to the masks, unpack where the network alone would not, and pack
    /// more than the network they wrap (an untrained one, whose unpacks are arbitrary). With a
    /// margin no rollout can clear they play exactly as the network alone.
    #[test]
    fn rollouts_improve_on_the_network_and_an_unreachable_margin_changes_nothing() {
        let seqs = generate_many(DatasetKind::Data2, BinDims::STANDARD, 4_400, 3);
        let (plain, plain_unpacks, plain_actions) = play(&mut untrained(), &seqs);
        let (rolled, _, _) = play(&mut RolloutAgent::new(untrained(), spec(0.0), 1), &seqs);
        let (same, same_unpacks, same_actions) =
            play(&mut RolloutAgent::new(untrained(), spec(2.0), 1), &seqs);
        println!("untrained PUN {plain:.3} ({plain_unpacks} unpacks), with rollouts {rolled:.3}");
        assert!(rolled > plain + 0.02, "{rolled} vs {plain}");
        assert_eq!(same_actions, plain_actions);
        assert_eq!((same, same_unpacks), (plain, plain_unpacks));
    }

    /// The same seed plays the same episodes, however many agents were built before; the
    /// alternatives kept are the played-out candidates of the branch taken, the action among
    /// them.
    #[test]
    fn rollouts_are_reproducible_and_keep_their_branch_alternatives() {
        let seqs = generate_many(DatasetKind::Data2, BinDims::STANDARD, 4_500, 2);
        let a = play(&mut RolloutAgent::new(untrained(), spec(0.0), 9), &seqs);
        let b = play(&mut RolloutAgent::new(untrained(), spec(0.0), 9), &seqs);
        assert_eq!(a.2, b.2);
        let mut agent = RolloutAgent::new(untrained(), spec(0.0), 9).keeping_alternatives();
        let mut env = PackUnpackEnv::new(cfg());
        env.reset(seqs[0].clone());
        let mut kept = 0;
        while !env.is_done() {
            let Some(act) = agent.act(&env) else { break };
            let alts = agent.last_alternatives();
            if !alts.is_empty() {
                kept += 1;
                assert!(alts.iter().any(|&(_, x)| x == act), "{act:?} in {alts:?}");
                let unpack = |x: &Action| matches!(x, Action::Unpack { .. });
                assert!(alts.iter().all(|(_, x)| unpack(x) == unpack(&act)));
            }
            env.step(act).expect("within the masks");
        }
        assert!(kept > 0, "no decision was played out");
    }

    /// A continuation has the items still to come and starts, in its bank sequence, where
    /// the volume seen so far is reached.
    #[test]
    fn continuations_hold_the_items_still_to_come() {
        let seq = generate_many(DatasetKind::Data2, BinDims::STANDARD, 4_600, 1).remove(0);
        let mut env = PackUnpackEnv::new(cfg());
        env.reset(seq.clone());
        let mut agent = RolloutAgent::new(untrained(), spec(0.0), 2);
        for _ in 0..6 {
            if env.is_done() {
                break;
            }
            let Some(a) = agent.act(&env) else { break };
            env.step(a).expect("within the masks");
        }
        agent.draw_futures(&env, &mut ChaCha8Rng::seed_from_u64(7));
        let remaining = env.expected() - env.next_index();
        assert!(remaining > 0 && env.next_index() > 0);
        let seen: u64 = seq[..env.next_index()]
            .iter()
            .map(|i| i.volume() as u64)
            .sum();
        for f in &agent.futures {
            assert_eq!(f.len(), remaining);
            let from_bank = agent.spec.bank.iter().any(|s| {
                let mut v = 0u64;
                let mut start = 0;
                while start < s.len() && v < seen {
                    v += s[start].volume() as u64;
                    start += 1;
                }
                let tail = &s[start..];
                tail.len() >= f.len().min(tail.len())
                    && tail[..tail.len().min(f.len())] == f[..tail.len().min(f.len())]
            });
            assert!(
                from_bank,
                "a continuation starts where a bank sequence passes {seen}"
            );
        }
    }
}
