//! The paper's packing heuristics mask: the union of the positions that Extreme Point, EMS,
//! First Fit and Floor Building choose for the current item.

use super::EnvConfig;
use crate::heuristics::policy::{PackContext, Policy};
use crate::heuristics::{EmptyMaximalSpaces, ExtremePoint, FirstFit, FloorBuilding};
use crate::world::bin::Bin;
use crate::world::feasibility::{action_index, FeasibilityMask};
use crate::world::geometry::{Item, Placement};
use crate::world::heightmap::CellMask;

/// Keeps the incremental state of the heuristics whose choices form the pack mask.
#[derive(Clone)]
pub struct HeuristicMasker {
    ep: ExtremePoint,
    ems: EmptyMaximalSpaces,
}

impl HeuristicMasker {
    pub fn new(min_item_side: u8) -> HeuristicMasker {
        HeuristicMasker {
            ep: ExtremePoint::default(),
            ems: EmptyMaximalSpaces::new(min_item_side),
        }
    }

    pub fn reset(&mut self, bin: &Bin) {
        self.ep.reset(bin);
        self.ems.reset(bin);
    }

    pub fn placed(&mut self, bin: &Bin, p: &Placement) {
        self.ep.placed(bin, p);
        self.ems.placed(bin, p);
    }

    pub fn removed(&mut self, bin: &Bin) {
        self.ep.removed(bin);
        self.ems.removed(bin);
    }

    /// Sets in `out` the bits of the placements the four heuristics choose.
    pub fn pack_mask(
        &mut self,
        bin: &Bin,
        item: Item,
        feasible: &FeasibilityMask,
        cfg: EnvConfig,
        out: &mut CellMask,
    ) {
        out.clear_all();
        let ctx = PackContext {
            bin,
            item,
            rule: cfg.rule,
            rotation: cfg.rotation,
            feasible,
        };
        let d = bin.dims();
        let choices = [
            self.ep.choose(&ctx),
            self.ems.choose(&ctx),
            FirstFit.choose(&ctx),
            FloorBuilding.choose(&ctx),
        ];
        for p in choices.into_iter().flatten() {
            out.set(action_index(
                p.orientation,
                d.index(p.x as usize, p.y as usize),
            ));
        }
    }
}
