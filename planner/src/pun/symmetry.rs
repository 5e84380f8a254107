//! The bin's symmetries, for playing the network over several views of one state
//! (`PunAgent::with_symmetries`).
//!
//! Mirroring the bin along its length or its width, and (for a square bin) swapping its two
//! sides, maps a state of the packing MDP onto another state with the same future: the
//! stability rule, the masks and the utilization do not depend on the frame. A network trained
//! without such augmentation does not give the same policy in every frame, so its views are
//! an ensemble of policies at the price of one forward pass each, and still the network alone:
//! no state is simulated ahead. (The feasibility masks are the same in every frame; the
//! paper's heuristic masks are not, as first fit and the others favour one corner, so under
//! them each view is scored over the original state's valid actions.) The agent sums the views'
//! masked log-probabilities (a product of experts), averages their values and maps the chosen
//! action back.

use crate::mdp::{obs_len, EnvConfig};
use crate::world::dataset::DatasetKind;
use crate::world::geometry::{BinDims, Item, MAX_CELLS};

/// How many views the network alone (`pun`) decides over by default, by dataset; chosen on
/// two held-back sets of 1000 generated sequences each (models/MODEL_CARD.md): four views
/// gained DATA-1 0.009 on both, and the cut sets nothing beyond noise (+0.011 / -0.004 on
/// DATA-2, +0.000 / -0.001 on DATA-3), so they keep one. A file of sequences or the cell
/// (no dataset) keeps one.
pub fn default_views(kind: Option<DatasetKind>) -> usize {
    match kind {
        Some(DatasetKind::Data1) => VIEWS_DATA1,
        _ => 1,
    }
}

/// [`default_views`] on DATA-1.
pub const VIEWS_DATA1: usize = 4;

/// One element of the bin's symmetry group: mirror along x, mirror along y, then (square bins
/// only) transpose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame {
    pub flip_x: bool,
    pub flip_y: bool,
    pub transpose: bool,
}

impl Frame {
    pub const IDENTITY: Frame = Frame {
        flip_x: false,
        flip_y: false,
        transpose: false,
    };

    /// The frames of an ensemble of `n` views, identity first: 1, 2 (with the half turn), 4
    /// (every mirror) or 8 (with the transposes; square bins only). `None` for other counts.
    pub fn ensemble(n: usize, dims: BinDims) -> Option<&'static [Frame]> {
        const fn f(flip_x: bool, flip_y: bool, transpose: bool) -> Frame {
            Frame {
                flip_x,
                flip_y,
                transpose,
            }
        }
        const ALL: [Frame; 8] = [
            f(false, false, false),
            f(true, true, false),
            f(true, false, false),
            f(false, true, false),
            f(false, false, true),
            f(true, true, true),
            f(true, false, true),
            f(false, true, true),
        ];
        match n {
            1 | 2 | 4 => Some(&ALL[..n]),
            8 if dims.l == dims.w => Some(&ALL[..]),
            _ => None,
        }
    }

    /// The corner of a footprint of `fl × fw` at `(x, y)` seen in this frame, with the
    /// footprint's sides in the frame.
    pub fn corner(self, dims: BinDims, x: u8, y: u8, fl: u8, fw: u8) -> (u8, u8, u8, u8) {
        // A footprint that sticks out of the bin (never a mask's) is first moved back to end
        // at the wall.
        let (fl, fw) = (fl.min(dims.l), fw.min(dims.w));
        let (x, y) = (x.min(dims.l - fl), y.min(dims.w - fw));
        self.checked_corner(dims, x, y, fl, fw)
            .unwrap_or((x, y, fl, fw))
    }

    /// [`Self::corner`], `None` where a mirrored side of the footprint would leave the bin.
    pub fn checked_corner(
        self,
        dims: BinDims,
        x: u8,
        y: u8,
        fl: u8,
        fw: u8,
    ) -> Option<(u8, u8, u8, u8)> {
        let x1 = if self.flip_x {
            dims.l.checked_sub(fl)?.checked_sub(x)?
        } else {
            x
        };
        let y1 = if self.flip_y {
            dims.w.checked_sub(fw)?.checked_sub(y)?
        } else {
            y
        };
        Some(if self.transpose {
            (y1, x1, fw, fl)
        } else {
            (x1, y1, fl, fw)
        })
    }

    /// The bin's dims in this frame.
    pub fn dims(self, dims: BinDims) -> BinDims {
        if self.transpose {
            BinDims {
                l: dims.w,
                w: dims.l,
                h: dims.h,
            }
        } else {
            dims
        }
    }

    /// An item's sides in this frame (the frame's length is the original width when
    /// transposed).
    pub fn item(self, it: Item) -> Item {
        if self.transpose {
            Item::new(it.w, it.l, it.h)
        } else {
            it
        }
    }

    /// The cell index (`x·W + y`, in the frame's dims) of original cell `(x, y)`.
    pub fn cell(self, dims: BinDims, x: u8, y: u8) -> usize {
        let (fx, fy, _, _) = self.corner(dims, x, y, 1, 1);
        self.dims(dims).index(fx as usize, fy as usize)
    }

    /// The pack-mask bit in this frame of an original placement at `(x, y)` of footprint
    /// `fl × fw` in orientation slot `o` (0 upright, 1 turned; the slot is kept, as the frame
    /// turns the item with the bin).
    pub fn pack_bit(self, dims: BinDims, o: usize, x: u8, y: u8, fl: u8, fw: u8) -> usize {
        let (fx, fy, _, _) = self.corner(dims, x, y, fl, fw);
        o * MAX_CELLS + self.dims(dims).index(fx as usize, fy as usize)
    }

    /// An environment observation (the layout of `PackUnpackEnv::observe`, settings `cfg`) in
    /// this frame: the heightmap's cells moved, the current and buffered items' sides swapped
    /// when transposed; the fill ratio as it is.
    pub fn observation(self, cfg: &EnvConfig, obs: &[f32], out: &mut [f32]) {
        let d = cfg.dims;
        let n = d.cells();
        let len = obs_len(d, cfg.buffer).min(obs.len()).min(out.len());
        out[..len].copy_from_slice(&obs[..len]);
        if len < 4 * n {
            return;
        }
        for x in 0..d.l {
            for y in 0..d.w {
                out[self.cell(d, x, y)] = obs[d.index(x as usize, y as usize)];
            }
        }
        if self.transpose {
            // The item planes hold l / L and w / W: in the frame they are w / W and l / L,
            // the same values as the swapped planes when L = W (transposes need square bins).
            let (a, b) = out[n..3 * n].split_at_mut(n);
            a.copy_from_slice(&obs[2 * n..3 * n]);
            b.copy_from_slice(&obs[n..2 * n]);
            for slot in out[4 * n..len.saturating_sub(1)].chunks_mut(3) {
                if slot.len() == 3 {
                    slot.swap(0, 1);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mdp::{Action, PackUnpackEnv};
    use crate::pun::loss::Branch;
    use crate::pun::PunAgent;
    use crate::world::dataset::{generate, DatasetKind};
    use crate::world::geometry::Orientation;

    /// `a` (an action of `env`) seen in frame `f`.
    fn action_in(f: Frame, env: &PackUnpackEnv, a: Action) -> Action {
        let d = env.config().dims;
        match a {
            Action::Pack { x, y, o } => {
                let it = env.current().map(|c| c.item).unwrap_or(Item::new(1, 1, 1));
                let (fl, fw) = match o {
                    Orientation::Upright => (it.l, it.w),
                    Orientation::Swapped => (it.w, it.l),
                };
                let (x, y, _, _) = f.corner(d, x, y, fl, fw);
                Action::Pack { x, y, o }
            }
            Action::Unpack { x, y } => {
                let b = env.bin();
                let s = b.items()[b.item_at_corner(x, y).expect("an item")]
                    .placement
                    .size;
                let (x, y, _, _) = f.corner(d, x, y, s.l, s.w);
                Action::Unpack { x, y }
            }
        }
    }

    /// Plays one sequence in the original frame and in frame `g` side by side (the second
    /// env's items seen in `g` too), each env by its own agent of `views` views, the frame-`g`
    /// state always following the original's action. Returns the largest difference between
    /// corresponding actions' summed log-probabilities (the pack scores the agents keep, and
    /// the values), and the steps played.
    fn largest_gap(views: usize, g: Frame, kind: DatasetKind, seed: u64) -> (f32, usize, usize) {
        // The heuristic masks (first fit and the others) prefer one corner of the bin: only
        // the feasibility masks are the same in every frame.
        let cfg = EnvConfig {
            unpack_when_stuck: false,
            heuristic_masks: false,
            ..EnvConfig::dataset(kind, 4)
        };
        let d = cfg.dims;
        let mut a = PunAgent::untrained(&cfg, 32, 7)
            .with_symmetries(views)
            .expect("views");
        let mut b = PunAgent::untrained(&cfg, 32, 7)
            .with_symmetries(views)
            .expect("views");
        let seq = generate(kind, cfg.dims, seed);
        let (mut e, mut m) = (PackUnpackEnv::new(cfg), PackUnpackEnv::new(cfg));
        // In a transposed frame the items turn with the bin.
        m.reset(seq.iter().map(|&it| g.item(it)).collect());
        e.reset(seq);
        let (mut gap, mut steps, mut unpacks) = (0.0f32, 0, 0);
        while !e.is_done() && steps < 60 {
            assert_eq!(e.pack_mask().count(), m.pack_mask().count(), "masks mirror");
            assert_eq!(e.unpack_mask().count(), m.unpack_mask().count());
            let Some(da) = a.decide(&e).expect("decides") else {
                break;
            };
            let db = b
                .decide(&m)
                .expect("decides")
                .expect("the frame's state has actions too");
            gap = gap
                .max((da.pack_value - db.pack_value).abs())
                .max((da.unpack_value - db.unpack_value).abs());
            let space = *a.space();
            for bit in e.pack_mask().iter() {
                let want = action_in(g, &e, crate::mdp::pack_action_of_bit(d, bit));
                let Action::Pack { x, y, o } = want else {
                    unreachable!()
                };
                let gb = o.index() * MAX_CELLS + d.index(x as usize, y as usize);
                assert!(
                    m.pack_mask().get(gb),
                    "the frame's mask holds the mapped bit"
                );
                let pa = a.last_pack_logits()[space.logit(Branch::Pack, bit)];
                let pb = b.last_pack_logits()[space.logit(Branch::Pack, gb)];
                gap = gap.max((pa - pb).abs());
            }
            let want = action_in(g, &e, da.action);
            if views > 1 && matches!(da.action, Action::Unpack { .. }) {
                // The unpack branch's mapping: the same item in the frame.
                assert_eq!(
                    db.action, want,
                    "{g:?}: the frame's agent unpacks the same item"
                );
                unpacks += 1;
            }
            m.step(want).expect("the mirrored action is valid");
            e.step(da.action).expect("valid");
            steps += 1;
        }
        (gap, steps, unpacks)
    }

    #[test]
    fn every_frame_maps_the_bin_onto_itself_and_back() {
        let d = BinDims::STANDARD;
        for &f in Frame::ensemble(8, d).into_iter().flatten() {
            let mut seen = vec![false; d.cells()];
            for x in 0..d.l {
                for y in 0..d.w {
                    let c = f.cell(d, x, y);
                    assert!(!seen[c], "{f:?} maps two cells to {c}");
                    seen[c] = true;
                }
            }
            // A footprint stays inside the bin and keeps its area.
            let (x, y, l, w) = f.corner(d, 1, 2, 3, 4);
            assert!(x + l <= d.l && y + w <= d.w);
            assert_eq!(l as u16 * w as u16, 12);
            // Every cell of the footprint lands inside the mapped footprint.
            for cx in 1..4u8 {
                for cy in 2..6u8 {
                    let (px, py, _, _) = f.corner(d, cx, cy, 1, 1);
                    assert!((x..x + l).contains(&px) && (y..y + w).contains(&py));
                }
            }
        }
        assert!(Frame::ensemble(3, d).is_none());
        let oblong = BinDims { l: 10, w: 8, h: 10 };
        assert!(Frame::ensemble(8, oblong).is_none());
        assert_eq!(Frame::ensemble(4, oblong).map(<[Frame]>::len), Some(4));
    }

    #[test]
    fn the_eight_view_ensemble_scores_alike_in_every_frame() {
        let d = BinDims::STANDARD;
        let frames = Frame::ensemble(8, d).expect("square");
        let (mut one_view, mut unpacks) = (0.0f32, 0);
        for (k, &g) in frames.iter().enumerate().skip(1) {
            let kind = [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3][k % 3];
            let (gap, steps, u) = largest_gap(8, g, kind, 40 + k as u64);
            unpacks += u;
            assert!(steps >= 10, "{g:?}: the episode plays ({steps} steps)");
            // The same terms summed in another order.
            assert!(gap < 1e-4, "{g:?}: 8 views differ by {gap} between frames");
            one_view = one_view.max(largest_gap(1, g, kind, 40 + k as u64).0);
        }
        assert!(unpacks > 0, "the episodes unpack");
        // A single view is not equivariant: the test can tell.
        assert!(one_view > 1e-2, "one view differs by only {one_view}");
    }
}
