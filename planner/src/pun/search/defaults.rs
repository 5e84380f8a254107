//! The search's settings per dataset, chosen on held-back generated sequences
//! (models/MODEL_CARD.md).

use super::*;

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
