//! Pack-only episodes: every item of a sequence goes where the policy says until it has no
//! feasible place.

use crate::heuristics::policy::{PackContext, Policy};
use crate::world::bin::Bin;
use crate::world::dataset::Sequence;
use crate::world::feasibility::{FeasibilityMask, Rule};
use crate::world::geometry::BinDims;
use crate::world::metrics::EpisodeResult;

/// Settings shared by every episode of an evaluation.
#[derive(Clone, Copy, Debug)]
pub struct PackSettings {
    pub dims: BinDims,
    pub rule: Rule,
    pub rotation: bool,
}

impl Default for PackSettings {
    fn default() -> Self {
        PackSettings {
            dims: BinDims::STANDARD,
            rule: Rule::Code,
            rotation: false,
        }
    }
}

/// Runs one pack-only episode; ends when the current item has no feasible placement, the
/// policy declines, or the sequence is exhausted.
pub fn run_pack_only(
    policy: &mut dyn Policy,
    seq: &Sequence,
    s: PackSettings,
) -> (EpisodeResult, Bin) {
    let mut bin = Bin::new(s.dims);
    let mut mask = FeasibilityMask::default();
    policy.reset(&bin);
    for (k, &item) in seq.iter().enumerate() {
        mask.compute(bin.heightmap(), item, s.rule, s.rotation);
        if mask.is_empty() {
            break;
        }
        let ctx = PackContext {
            bin: &bin,
            item,
            rule: s.rule,
            rotation: s.rotation,
            feasible: &mask,
        };
        let Some(p) = policy.choose(&ctx) else { break };
        if bin.place(item, k as u32, p).is_err() {
            log::warn!(
                "policy {} chose an out-of-bin placement {:?}",
                policy.name(),
                p
            );
            break;
        }
        policy.placed(&bin, &p);
    }
    let r = EpisodeResult {
        uti: bin.utilization(),
        num: bin.items().len() as u32,
        unpacks: 0,
    };
    (r, bin)
}
