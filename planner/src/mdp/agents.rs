//! Agents of the pack-and-unpack MDP that need no network: a heuristic packer combined with an
//! unpacking rule. They are the baselines PUN has to beat.

use super::{pack_action_of_bit, unpack_action_of_bit, Action, PackUnpackEnv};
use crate::heuristics::policy::{PackContext, Policy};
use crate::world::feasibility::{action_index, FeasibilityMask};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Anything that acts in the MDP.
pub trait Agent: Send {
    fn name(&self) -> &str;
    /// A new episode starts on `env`.
    fn reset(&mut self, _env: &PackUnpackEnv) {}
    /// The next action, or `None` to stop.
    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action>;
    /// The alternatives the last [`Agent::act`] scored, in the branch of the action it took,
    /// with their scores (higher better; the action taken among them), where the agent scores
    /// several and was asked to keep them; empty otherwise. Distillation makes soft targets of
    /// them.
    fn last_alternatives(&self) -> &[(f32, Action)] {
        &[]
    }
}

/// When and what a heuristic agent unpacks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnpackRule {
    /// Never unpack (pack-only).
    None,
    /// When the current item fits nowhere, unpack a uniformly random masked candidate.
    Random,
    /// When the current item fits nowhere, unpack the smallest masked candidate whose removal
    /// makes a feasible placement of the current item appear (ties: lowest corner cell);
    /// if none does, stop.
    Greedy,
}

impl std::str::FromStr for UnpackRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(UnpackRule::None),
            "random" => Ok(UnpackRule::Random),
            "greedy" => Ok(UnpackRule::Greedy),
            _ => Err(format!("unknown unpack rule {s:?}: none, random or greedy")),
        }
    }
}

/// A heuristic [`Policy`] for packing plus an [`UnpackRule`].
pub struct HeuristicAgent {
    policy: Box<dyn Policy>,
    rule: UnpackRule,
    rng: ChaCha8Rng,
    synced_items: usize,
    synced_removals: u32,
    probe: Option<crate::world::bin::Bin>,
    probe_mask: FeasibilityMask,
    name: String,
}

impl HeuristicAgent {
    pub fn new(policy: Box<dyn Policy>, rule: UnpackRule, seed: u64) -> HeuristicAgent {
        let name = match rule {
            UnpackRule::None => policy.name().to_string(),
            UnpackRule::Random => format!("{}+random-unpack", policy.name()),
            UnpackRule::Greedy => format!("{}+greedy-unpack", policy.name()),
        };
        HeuristicAgent {
            policy,
            rule,
            rng: ChaCha8Rng::seed_from_u64(seed),
            synced_items: 0,
            synced_removals: 0,
            probe: None,
            probe_mask: FeasibilityMask::default(),
            name,
        }
    }

    /// Brings the policy's incremental state up to the env's bin.
    fn sync(&mut self, env: &PackUnpackEnv) {
        let bin = env.bin();
        if env.removals() != self.synced_removals {
            self.policy.removed(bin);
            self.synced_removals = env.removals();
        } else {
            for it in &bin.items()[self.synced_items.min(bin.items().len())..] {
                self.policy.placed(bin, &it.placement);
            }
        }
        self.synced_items = bin.items().len();
    }

    fn greedy_unpack(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        let cur = env.current()?.item;
        let cfg = env.config();
        let d = cfg.dims;
        let mut best: Option<(u32, usize)> = None;
        // Under a deeper unpacking rule (`unpack_depth` > 1) the env offers only unpacks that
        // lead to room; when none frees the item alone, the smallest of those is taken.
        let mut smallest: Option<(u32, usize)> = None;
        for bit in env.unpack_mask().iter() {
            let (x, y) = ((bit / d.w as usize) as u8, (bit % d.w as usize) as u8);
            let probe = self.probe.get_or_insert_with(|| env.bin().clone());
            probe.clone_from(env.bin());
            let Ok(removed) = probe.remove_at(x, y) else {
                continue;
            };
            let key = (removed.item.volume(), bit);
            if smallest.is_none_or(|b| key < b) {
                smallest = Some(key);
            }
            self.probe_mask
                .compute(probe.heightmap(), cur, cfg.rule, cfg.rotation);
            if self.probe_mask.is_empty() {
                continue;
            }
            if best.is_none_or(|b| key < b) {
                best = Some(key);
            }
        }
        let deeper = cfg.unpack_when_stuck && cfg.unpack_depth > 1;
        best.or(smallest.filter(|_| deeper))
            .map(|(_, bit)| unpack_action_of_bit(d, bit))
    }
}

impl Agent for HeuristicAgent {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, env: &PackUnpackEnv) {
        self.policy.reset(env.bin());
        self.synced_items = 0;
        self.synced_removals = env.removals();
        self.sync(env);
    }

    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        self.sync(env);
        let cur = env.current()?;
        let cfg = env.config();
        if !env.feasible().is_empty() {
            let ctx = PackContext {
                bin: env.bin(),
                item: cur.item,
                rule: cfg.rule,
                rotation: cfg.rotation,
                feasible: env.feasible(),
            };
            let chosen = self.policy.choose(&ctx);
            if let Some(p) = chosen {
                let bit = action_index(p.orientation, cfg.dims.index(p.x as usize, p.y as usize));
                if env.pack_mask().get(bit) {
                    return Some(pack_action_of_bit(cfg.dims, bit));
                }
            }
            // The first masked action instead: where the env's pack mask is heuristic-restricted
            // (a heuristic agent packs wherever physics allows), and under stuck-only unpacking,
            // where nothing may be unpacked while the item fits, when the heuristic finds no
            // place of its own (EMS without a space for it) rather than closing the bin.
            if chosen.is_some() || (cfg.unpack_when_stuck && self.rule != UnpackRule::None) {
                return env
                    .pack_mask()
                    .first()
                    .map(|b| pack_action_of_bit(cfg.dims, b));
            }
        }
        match self.rule {
            UnpackRule::None => None,
            UnpackRule::Random => {
                let n = env.unpack_mask().count();
                (n > 0).then(|| {
                    let k = self.rng.random_range(0..n);
                    let bit = env.unpack_mask().iter().nth(k).unwrap_or(0);
                    unpack_action_of_bit(cfg.dims, bit)
                })
            }
            UnpackRule::Greedy => self.greedy_unpack(env),
        }
    }
}
