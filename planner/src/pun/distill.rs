//! Expert iteration: PUN learns from a teacher that searches (`pun-search`).
//!
//! A round plays episodes in which the student network and the teacher share the steps
//! (DAgger: each step is the teacher's with chance `teacher_share`, the student's otherwise, so
//! the labelled states are the ones the student reaches), labels every state with the teacher's
//! action, and, once the episode ends, with its final utilization as the critics' target. The
//! student is then trained on every label gathered so far (actor cross-entropy on the teacher's
//! action, critic regression; where the teacher packed although unpacking was offered, or
//! unpacked although packing was, the other branch's critic is pulled [`BRANCH_MARGIN`] below
//! the target, so that PUN's arg-max branch rule follows the teacher).
//!
//! Labels are kept in a compact binary file ([`LabelFile`]): a 32-byte header with a version,
//! then fixed-size records of the raw state (heights, item and buffer sizes as bytes, the two
//! masks as bits), the teacher's branch and action, and the target. The observation is
//! rebuilt from the record exactly as [`PackUnpackEnv::observe`] makes it.
//!
//! Why one long file (1708 lines): the label format, the episodes and the fit share the label
//! layout; 500 lines are tests.

use std::io::{Read, Write};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mdp::{Action, Agent, EnvConfig, PackUnpackEnv};
use crate::world::geometry::BinDims;
use crate::world::heightmap::CellMask;

use super::agent::PunAgent;
use super::features::{DerivedSets, UnpackView};
use super::loss::{a2c_loss, masked_argmax, ActionSpace, Branch, LossCoefs, LossStats, Sample};
use super::net::{backward, forward, Net, Workspace};
use super::optim::Adam;

/// How far below the target the critic of the branch the teacher did not take is pulled.
pub const BRANCH_MARGIN: f32 = 0.05;

/// First bytes of a label file.
pub const MAGIC: &[u8; 8] = b"PUNLABEL";
/// Version of the record layout written (2: the state's [`LabelView`] after the version-1
/// fields; 3: the teacher's scored alternatives after that, [`SoftTarget`]; files of
/// versions 1 and 2 are still read, their labels without a view or without alternatives).
pub const VERSION: u16 = 3;
/// Default temperature of the soft targets ([`FitConfig::soft_temperature`]): a third of
/// DATA-1's swap margin, so an alternative a margin below the best keeps e^−3 of its weight.
pub const SOFT_TEMPERATURE: f32 = 0.033;
/// Most alternatives a label keeps ([`Label::soft`]).
pub const SOFT_MAX: usize = 8;
/// Units of [`SoftTarget::gap`]: a gap of `g` is `g / SOFT_GAP_SCALE` below the best score.
pub const SOFT_GAP_SCALE: f32 = 256.0;

/// One alternative the teacher scored for a labelled state, in the label's branch: its mask
/// bit and how far its score fell below the best one's, in `1 / SOFT_GAP_SCALE` (255: that
/// far or more).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SoftTarget {
    pub bit: u16,
    pub gap: u8,
}
/// Bytes of the header.
pub const HEADER_LEN: usize = 32;

/// One labelled state.
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    /// Heights, `x·W + y`.
    pub heights: Vec<u8>,
    /// The current item (l, w, h).
    pub item: [u8; 3],
    /// The buffer, bottom first.
    pub buffer: Vec<[u8; 3]>,
    pub pack_mask: CellMask,
    pub unpack_mask: CellMask,
    /// The teacher's branch and its mask bit.
    pub branch: Branch,
    pub bit: u16,
    /// The episode's final utilization.
    pub target: f32,
    /// Which episode (of the whole run) the state is from.
    pub episode: u32,
    /// The items the unpack planes are made from (`None` in a version-1 file).
    pub view: Option<LabelView>,
    /// The alternatives the teacher scored, best first (at most [`SOFT_MAX`]; empty where it
    /// scored one or none, and in files before version 3).
    pub soft: Vec<SoftTarget>,
}

impl Label {
    /// The mask of the teacher's branch.
    pub fn branch_mask(&self) -> &CellMask {
        match self.branch {
            Branch::Pack => &self.pack_mask,
            Branch::Unpack => &self.unpack_mask,
        }
    }
}

/// `l` mirrored along x (`fx`) and / or y (`fy`): the same state seen from the bin's other
/// side, with its masks, the teacher's action and its alternatives moved to where the mirrored
/// items' corners are. The feasibility rules and the MDP's unpack masks are symmetric under
/// these mirrors (footprint areas and the four corners), so without heuristic masks (which
/// favour the origin; the distilled networks are trained without them) the mirrored label is a
/// true label of the mirrored state: a free three more labels per label. `None` where a bit cannot be moved (an unpack label without its
/// footprints, a version-1 file) or the state has rotation (an orientation's bits mirror
/// differently).
pub fn mirrored(l: &Label, layout: &LabelLayout, fx: bool, fy: bool) -> Option<Label> {
    if layout.orientations != 1 {
        return None;
    }
    let d = layout.dims;
    let (bl, bw) = (d.l as usize, d.w as usize);
    let cells = d.cells();
    if l.heights.len() != cells {
        return None;
    }
    let cell = |x: usize, y: usize| x * bw + y;
    let frame = super::symmetry::Frame {
        flip_x: fx,
        flip_y: fy,
        transpose: false,
    };
    // The mirrored cell of a footprint's corner, given the footprint.
    let corner = |bit: usize, fl: usize, fw: usize| -> Option<usize> {
        if bit >= cells || fl == 0 || fw == 0 {
            return None;
        }
        let small = |v: usize| u8::try_from(v).ok();
        let (x, y) = (small(bit / bw)?, small(bit % bw)?);
        let (x2, y2, _, _) = frame.checked_corner(d, x, y, small(fl)?, small(fw)?)?;
        Some(cell(x2 as usize, y2 as usize))
    };
    let item = (l.item[0] as usize, l.item[1] as usize);
    let pack = |bit: usize| corner(bit, item.0, item.1);
    let footprint = |bit: usize| -> Option<(usize, usize)> {
        let v = l.view.as_ref()?;
        let f = v.corner.get(bit)?;
        Some((f[0] as usize, f[1] as usize))
    };
    let unpack = |bit: usize| footprint(bit).and_then(|(fl, fw)| corner(bit, fl, fw));
    let mut out = l.clone();
    for x in 0..bl {
        for y in 0..bw {
            let (sx, sy) = (
                if fx { bl - 1 - x } else { x },
                if fy { bw - 1 - y } else { y },
            );
            out.heights[cell(x, y)] = l.heights[cell(sx, sy)];
        }
    }
    out.pack_mask = CellMask::new();
    for b in l.pack_mask.iter() {
        out.pack_mask.set(pack(b)?);
    }
    out.unpack_mask = CellMask::new();
    for b in l.unpack_mask.iter() {
        out.unpack_mask.set(unpack(b)?);
    }
    let moved = |branch: Branch, bit: usize| match branch {
        Branch::Pack => pack(bit),
        Branch::Unpack => unpack(bit),
    };
    out.bit = u16::try_from(moved(l.branch, l.bit as usize)?).ok()?;
    for (t, s) in out.soft.iter_mut().zip(&l.soft) {
        t.bit = u16::try_from(moved(l.branch, s.bit as usize)?).ok()?;
    }
    if let (Some(v), Some(src)) = (out.view.as_mut(), l.view.as_ref()) {
        if src.floor.len() < cells || src.corner.len() < cells {
            return None;
        }
        // The floors are a map over the cells, the footprints sit at the items' corners.
        for x in 0..bl {
            for y in 0..bw {
                let (sx, sy) = (
                    if fx { bl - 1 - x } else { x },
                    if fy { bw - 1 - y } else { y },
                );
                v.floor[cell(x, y)] = src.floor[cell(sx, sy)];
            }
        }
        v.corner.iter_mut().for_each(|c| *c = [0, 0]);
        for b in 0..cells {
            let [fl, fw] = src.corner[b];
            if let Some(c) = corner(b, fl as usize, fw as usize) {
                v.corner[c] = src.corner[b];
            }
        }
    }
    Some(out)
}

/// The per-cell part of an [`UnpackView`] a label keeps: `L·W` floors and corner footprints.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelView {
    pub floor: Vec<u8>,
    pub corner: Vec<[u8; 2]>,
}

impl LabelView {
    pub fn of(v: &UnpackView, cells: usize) -> LabelView {
        LabelView {
            floor: v.floor[..cells].to_vec(),
            corner: v.corner[..cells].to_vec(),
        }
    }

    /// The view for [`super::features::unpack_planes`].
    pub fn to_view(&self, out: &mut UnpackView) {
        let n = self.floor.len().min(self.corner.len()).min(out.floor.len());
        out.floor[..n].copy_from_slice(&self.floor[..n]);
        out.corner[..n].copy_from_slice(&self.corner[..n]);
    }
}

/// The layout of a label file's records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LabelLayout {
    pub dims: BinDims,
    pub buffer: usize,
    pub orientations: usize,
}

impl LabelLayout {
    pub fn of(cfg: &EnvConfig) -> LabelLayout {
        LabelLayout {
            dims: cfg.dims,
            buffer: cfg.buffer,
            orientations: if cfg.rotation { 2 } else { 1 },
        }
    }

    /// The action space of the labels' network.
    pub fn space(&self) -> ActionSpace {
        ActionSpace {
            cells: self.dims.cells(),
            orientations: self.orientations,
        }
    }

    fn pack_bits(&self) -> usize {
        self.orientations * self.dims.cells()
    }

    fn mask_bytes(bits: usize) -> usize {
        bits.div_ceil(8)
    }

    /// Bytes of one record of the version written.
    pub fn record_len(&self) -> usize {
        self.record_len_of(VERSION)
    }

    /// Bytes of one record of file version `version`: version 2 adds a flag byte (a view or
    /// not), the floors (`L·W`) and the corner footprints (`2·L·W`); version 3 a count and
    /// [`SOFT_MAX`] alternatives of three bytes.
    pub fn record_len_of(&self, version: u16) -> usize {
        let n = self.dims.cells();
        let view = if version >= 2 { 1 + 3 * n } else { 0 };
        let soft = if version >= 3 { 1 + 3 * SOFT_MAX } else { 0 };
        soft + view
            + n
            + 3
            + 1
            + 3 * self.buffer
            + Self::mask_bytes(self.pack_bits())
            + Self::mask_bytes(n)
            + 1
            + 2
            + 4
            + 4
    }

    /// The observation of a label, as [`PackUnpackEnv::observe`] makes it.
    pub fn observe(&self, l: &Label, out: &mut [f32]) {
        self.observe_with(l, 0, out);
    }

    /// The observation of a label for a network with `derived` placement planes
    /// ([`super::features`]; 0: [`LabelLayout::observe`]), as the agent builds it
    /// ([`super::agent::adapt_observation`]).
    pub fn observe_with(&self, l: &Label, derived: usize, out: &mut [f32]) {
        let mut view = None;
        self.observe_into(l, derived, &mut view, out);
    }

    /// [`Self::observe_with`] with a reusable view buffer for the unpack planes.
    pub fn observe_into(
        &self,
        l: &Label,
        derived: usize,
        view: &mut Option<Box<UnpackView>>,
        out: &mut [f32],
    ) {
        let d = self.dims;
        let n = d.cells();
        let (lf, wf, hf) = (d.l as f32, d.w as f32, d.h as f32);
        for (o, &v) in out[..n].iter_mut().zip(&l.heights) {
            *o = v as f32 / hf;
        }
        out[n..2 * n].fill(l.item[0] as f32 / lf);
        out[2 * n..3 * n].fill(l.item[1] as f32 / wf);
        out[3 * n..4 * n].fill(l.item[2] as f32 / hf);
        let start = (4 + derived) * n;
        if derived > 0 {
            let sets = DerivedSets::of(derived).unwrap_or(DerivedSets::NONE);
            let v = match (&l.view, sets.unpack > 0) {
                (Some(lv), true) => {
                    let v = view.get_or_insert_with(Box::default);
                    lv.to_view(v);
                    Some(&**v)
                }
                _ => None,
            };
            if sets.len() == derived {
                super::features::derived_planes(
                    d,
                    &l.heights,
                    l.item,
                    sets,
                    v,
                    &mut out[4 * n..start],
                );
            } else {
                out[4 * n..start].fill(0.0);
            }
        }
        let b = &mut out[start..start + 3 * self.buffer];
        b.fill(0.0);
        for (slot, it) in b.chunks_mut(3).zip(&l.buffer) {
            slot[0] = it[0] as f32 / lf;
            slot[1] = it[1] as f32 / wf;
            slot[2] = it[2] as f32 / hf;
        }
        out[start + 3 * self.buffer] = if self.buffer == 0 {
            0.0
        } else {
            l.buffer.len() as f32 / self.buffer as f32
        };
    }

    pub fn obs_len(&self) -> usize {
        crate::mdp::obs_len(self.dims, self.buffer)
    }

    /// Observation length for a network with `derived` placement planes.
    pub fn obs_len_with(&self, derived: usize) -> usize {
        self.obs_len() + derived * self.dims.cells()
    }

    fn write_mask(m: &CellMask, bits: usize, out: &mut Vec<u8>) {
        let start = out.len();
        out.resize(start + Self::mask_bytes(bits), 0);
        for i in m.iter().filter(|&i| i < bits) {
            out[start + i / 8] |= 1 << (i % 8);
        }
    }

    fn read_mask(bytes: &[u8], bits: usize) -> CellMask {
        let mut m = CellMask::new();
        for i in 0..bits {
            if bytes[i / 8] & (1 << (i % 8)) != 0 {
                m.set(i);
            }
        }
        m
    }

    /// Appends one record.
    pub fn encode(&self, l: &Label, out: &mut Vec<u8>) {
        let n = self.dims.cells();
        let start = out.len();
        out.extend(
            l.heights
                .iter()
                .copied()
                .chain(std::iter::repeat(0))
                .take(n),
        );
        out.extend_from_slice(&l.item);
        out.push(l.buffer.len().min(self.buffer) as u8);
        for k in 0..self.buffer {
            out.extend_from_slice(&l.buffer.get(k).copied().unwrap_or([0; 3]));
        }
        Self::write_mask(&l.pack_mask, self.pack_bits(), out);
        Self::write_mask(&l.unpack_mask, n, out);
        out.push(match l.branch {
            Branch::Pack => 0,
            Branch::Unpack => 1,
        });
        out.extend_from_slice(&l.bit.to_le_bytes());
        out.extend_from_slice(&l.target.to_le_bytes());
        out.extend_from_slice(&l.episode.to_le_bytes());
        match &l.view {
            Some(v) => {
                out.push(1);
                out.extend(v.floor.iter().copied().chain(std::iter::repeat(0)).take(n));
                for k in 0..n {
                    out.extend_from_slice(&v.corner.get(k).copied().unwrap_or([0; 2]));
                }
            }
            None => out.resize(out.len() + 1 + 3 * n, 0),
        }
        let k = l.soft.len().min(SOFT_MAX);
        out.push(k as u8);
        for t in l.soft.iter().take(k) {
            out.extend_from_slice(&t.bit.to_le_bytes());
            out.push(t.gap);
        }
        out.resize(out.len() + 3 * (SOFT_MAX - k), 0);
        debug_assert_eq!(out.len() - start, self.record_len());
    }

    /// Reads one record; `None` where it is not a valid one.
    pub fn decode(&self, r: &[u8]) -> Option<Label> {
        self.decode_of(r, VERSION)
    }

    /// Reads one record of file version `version`.
    pub fn decode_of(&self, r: &[u8], version: u16) -> Option<Label> {
        if r.len() != self.record_len_of(version) {
            return None;
        }
        let n = self.dims.cells();
        let mut at = 0usize;
        let mut take = |k: usize| {
            let s = &r[at..at + k];
            at += k;
            s
        };
        let heights = take(n).to_vec();
        if heights.iter().any(|&h| h > self.dims.h) {
            return None;
        }
        let it = take(3);
        let item = [it[0], it[1], it[2]];
        let used = take(1)[0] as usize;
        if used > self.buffer {
            return None;
        }
        let mut buffer = Vec::with_capacity(used);
        for k in 0..self.buffer {
            let s = take(3);
            if k < used {
                buffer.push([s[0], s[1], s[2]]);
            }
        }
        let pack_mask = Self::read_mask(take(Self::mask_bytes(self.pack_bits())), self.pack_bits());
        let unpack_mask = Self::read_mask(take(Self::mask_bytes(n)), n);
        let branch = match take(1)[0] {
            0 => Branch::Pack,
            1 => Branch::Unpack,
            _ => return None,
        };
        let b = take(2);
        let bit = u16::from_le_bytes([b[0], b[1]]);
        let t = take(4);
        let target = f32::from_le_bytes([t[0], t[1], t[2], t[3]]);
        let e = take(4);
        let episode = u32::from_le_bytes([e[0], e[1], e[2], e[3]]);
        let (mask, bits) = match branch {
            Branch::Pack => (&pack_mask, self.pack_bits()),
            Branch::Unpack => (&unpack_mask, n),
        };
        // A bit from the file indexes the mask only once it is known to lie within it.
        let in_mask = |b: u16| (b as usize) < bits && mask.get(b as usize);
        if !target.is_finite() || !in_mask(bit) {
            return None;
        }
        let view = if version >= 2 {
            match take(1)[0] {
                0 => {
                    take(3 * n);
                    None
                }
                1 => {
                    let floor = take(n).to_vec();
                    let corner: Vec<[u8; 2]> =
                        take(2 * n).chunks(2).map(|c| [c[0], c[1]]).collect();
                    let fits = corner
                        .iter()
                        .all(|&[cl, cw]| cl <= self.dims.l && cw <= self.dims.w);
                    if !fits || floor.iter().zip(&heights).any(|(&f, &h)| f > h) {
                        return None;
                    }
                    Some(LabelView { floor, corner })
                }
                _ => return None,
            }
        } else {
            None
        };
        let mut soft = Vec::new();
        if version >= 3 {
            let k = take(1)[0] as usize;
            if k > SOFT_MAX {
                return None;
            }
            for j in 0..SOFT_MAX {
                let t = take(3);
                if j < k {
                    let bit = u16::from_le_bytes([t[0], t[1]]);
                    if !in_mask(bit) {
                        return None;
                    }
                    soft.push(SoftTarget { bit, gap: t[2] });
                }
            }
        }
        Some(Label {
            heights,
            item,
            buffer,
            pack_mask,
            unpack_mask,
            branch,
            bit,
            target,
            episode,
            view,
            soft,
        })
    }
}

/// Errors of reading or writing a label file.
#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error("label file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{0} is not a PUN label file")]
    Magic(String),
    #[error("label file {path} has version {got}, this build reads 1 to {VERSION}")]
    Version { path: String, got: u16 },
    #[error("label file {path} is for a {got:?} layout, the run uses {want:?}")]
    Layout {
        path: String,
        got: LabelLayout,
        want: LabelLayout,
    },
    #[error("label file {path}: record {index} is invalid or truncated")]
    Record { path: String, index: usize },
}

/// A label file: header then records.
pub struct LabelFile;

impl LabelFile {
    fn header(layout: &LabelLayout) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        h[..8].copy_from_slice(MAGIC);
        h[8..10].copy_from_slice(&VERSION.to_le_bytes());
        h[10] = layout.dims.l;
        h[11] = layout.dims.w;
        h[12] = layout.dims.h;
        h[13] = layout.buffer as u8;
        h[14] = layout.orientations as u8;
        h[16..20].copy_from_slice(&(layout.record_len() as u32).to_le_bytes());
        h
    }

    /// Writes a new file of `labels`.
    pub fn write(
        path: &std::path::Path,
        layout: &LabelLayout,
        labels: &[Label],
    ) -> Result<(), LabelError> {
        let io = |source| LabelError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut buf = Vec::with_capacity(HEADER_LEN + labels.len() * layout.record_len());
        buf.extend_from_slice(&Self::header(layout));
        for l in labels {
            layout.encode(l, &mut buf);
        }
        let tmp = path.with_extension("tmp");
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&buf).map_err(io)?;
        f.sync_all().map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a file written for `layout`.
    pub fn read(path: &std::path::Path, layout: &LabelLayout) -> Result<Vec<Label>, LabelError> {
        let p = path.display().to_string();
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| LabelError::Io {
                path: p.clone(),
                source,
            })?;
        Self::parse(&bytes, layout, &p)
    }

    /// Parses the bytes of a label file.
    pub fn parse(bytes: &[u8], layout: &LabelLayout, name: &str) -> Result<Vec<Label>, LabelError> {
        if bytes.len() < HEADER_LEN || &bytes[..8] != MAGIC {
            return Err(LabelError::Magic(name.into()));
        }
        let version = u16::from_le_bytes([bytes[8], bytes[9]]);
        if !(1..=VERSION).contains(&version) {
            return Err(LabelError::Version {
                path: name.into(),
                got: version,
            });
        }
        let got = LabelLayout {
            dims: BinDims {
                l: bytes[10],
                w: bytes[11],
                h: bytes[12],
            },
            buffer: bytes[13] as usize,
            orientations: bytes[14] as usize,
        };
        let rec = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]) as usize;
        if got != *layout || rec != layout.record_len_of(version) {
            return Err(LabelError::Layout {
                path: name.into(),
                got,
                want: *layout,
            });
        }
        let body = &bytes[HEADER_LEN..];
        if !body.len().is_multiple_of(rec) {
            return Err(LabelError::Record {
                path: name.into(),
                index: body.len() / rec,
            });
        }
        body.chunks(rec)
            .enumerate()
            .map(|(index, r)| {
                layout.decode_of(r, version).ok_or(LabelError::Record {
                    path: name.into(),
                    index,
                })
            })
            .collect()
    }
}

/// The label of a state of `env` with the teacher's action `a` (the target is filled in when
/// the episode ends).
pub fn label_of(env: &PackUnpackEnv, a: Action, episode: u32) -> Label {
    let d = env.config().dims;
    let (branch, bit) = branch_bit(d, a);
    let item = env.current().map(|c| c.item);
    Label {
        heights: env.bin().heightmap().as_slice().to_vec(),
        item: item.map_or([0; 3], |i| [i.l, i.w, i.h]),
        buffer: env
            .buffer()
            .iter()
            .map(|s| [s.item.l, s.item.w, s.item.h])
            .collect(),
        pack_mask: *env.pack_mask(),
        unpack_mask: *env.unpack_mask(),
        branch,
        bit: bit as u16,
        target: 0.0,
        episode,
        view: Some({
            let mut v = UnpackView::default();
            v.fill(env.bin(), env.unpack_mask());
            LabelView::of(&v, d.cells())
        }),
        soft: Vec::new(),
    }
}

/// The mask bit of action `a` on bins of `d` and its branch.
fn branch_bit(d: BinDims, a: Action) -> (Branch, usize) {
    match a {
        Action::Pack { x, y, o } => (
            Branch::Pack,
            crate::world::feasibility::action_index(o, d.index(x as usize, y as usize)),
        ),
        Action::Unpack { x, y } => (Branch::Unpack, d.index(x as usize, y as usize)),
    }
}

/// The soft targets of a label from the teacher's scored alternatives
/// ([`Agent::last_alternatives`]): those in the label's branch and mask, the teacher's action
/// first and then the best, [`SOFT_MAX`] in all, with their gaps below the action's score.
/// Empty where fewer than two remain or the action is not among them.
pub fn soft_of(l: &Label, dims: BinDims, alternatives: &[(f32, Action)]) -> Vec<SoftTarget> {
    let mask = l.branch_mask();
    let mut alts: Vec<(f32, usize)> = alternatives
        .iter()
        .filter(|(v, _)| v.is_finite())
        .map(|&(v, a)| (v, branch_bit(dims, a)))
        .filter(|(_, (b, bit))| *b == l.branch && mask.get(*bit))
        .map(|(v, (_, bit))| (v, bit))
        .collect();
    // The teacher's own action first (it wins ties), then the others best first.
    let own = l.bit as usize;
    alts.sort_by(|a, b| {
        (b.1 == own)
            .cmp(&(a.1 == own))
            .then(b.0.total_cmp(&a.0))
            .then(a.1.cmp(&b.1))
    });
    alts.dedup_by_key(|a| a.1);
    alts.truncate(SOFT_MAX);
    // Alternatives of another decision (the action taken was not among those scored).
    if alts.len() < 2 || alts[0].1 != own {
        return Vec::new();
    }
    // Gaps below the action taken (an alternative scored above it counts as level).
    let best = alts[0].0;
    alts.iter()
        .map(|&(v, bit)| SoftTarget {
            bit: bit as u16,
            gap: ((best - v) * SOFT_GAP_SCALE).round().clamp(0.0, 255.0) as u8,
        })
        .collect()
}

/// What one DAgger episode produced.
#[derive(Clone, Debug, Default)]
pub struct EpisodeLabels {
    pub labels: Vec<Label>,
    pub uti: f64,
    pub steps: usize,
    /// Steps the teacher took.
    pub teacher_steps: usize,
}

/// Plays one episode on `env` (already reset): at each step the teacher labels the state; the
/// step taken is the teacher's with chance `teacher_share`, else the student's. The teacher is
/// told of a step that was not its own (`reset`, so no plan of its stays stale). The episode
/// ends when the acting side stops, or the MDP does.
pub fn dagger_episode(
    env: &mut PackUnpackEnv,
    teacher: &mut dyn Agent,
    student: &mut PunAgent,
    teacher_share: f32,
    seed: u64,
    episode: u32,
) -> EpisodeLabels {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = EpisodeLabels::default();
    teacher.reset(env);
    student.reset(env);
    let limit = 4096;
    while !env.is_done() && out.steps < limit {
        let t = teacher.act(env);
        if let Some(a) = t {
            let mut l = label_of(env, a, episode);
            l.soft = soft_of(&l, env.config().dims, teacher.last_alternatives());
            out.labels.push(l);
        }
        let by_teacher = rng.random::<f32>() < teacher_share;
        let a = if by_teacher {
            t
        } else {
            match student.decide(env) {
                Ok(d) => d.map(|d| d.action),
                Err(e) => {
                    log::error!("student failed: {e}");
                    None
                }
            }
        };
        let Some(a) = a else { break };
        if Some(a) != t {
            teacher.reset(env);
        } else {
            out.teacher_steps += 1;
        }
        if env.step(a).is_err() {
            break;
        }
        out.steps += 1;
    }
    out.uti = env.bin().utilization();
    for l in &mut out.labels {
        l.target = out.uti as f32;
    }
    out
}

/// Who acts in a [`mixed_episode`]: a diagnosis of where the student loses to the teacher.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mix {
    /// The teacher alone.
    Teacher,
    /// The student alone.
    Student,
    /// The teacher chooses the branch (pack or unpack), the student the cell within it.
    TeacherBranch,
    /// Every unpack is the teacher's (when and which); the student places every item.
    TeacherUnpacks,
    /// The student chooses when to unpack and which item; the teacher places every item
    /// where it packs (the student where the teacher would rather unpack).
    TeacherPacks,
}

impl Mix {
    pub const ALL: [Mix; 5] = [
        Mix::Teacher,
        Mix::Student,
        Mix::TeacherBranch,
        Mix::TeacherUnpacks,
        Mix::TeacherPacks,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Mix::Teacher => "teacher alone",
            Mix::Student => "student alone",
            Mix::TeacherBranch => "teacher's branch, student's cell",
            Mix::TeacherUnpacks => "teacher's unpacks, student's packs",
            Mix::TeacherPacks => "student's unpacks, teacher's packs",
        }
    }
}

/// Plays one episode on `env` (already reset) with the steps shared between teacher and
/// student as `mix` says; the teacher is asked at every step and told (`reset`) of a step that
/// was not its own. Returns the result and the share of steps that were the teacher's.
pub fn mixed_episode(
    env: &mut PackUnpackEnv,
    teacher: &mut dyn Agent,
    student: &mut PunAgent,
    mix: Mix,
) -> (crate::world::metrics::EpisodeResult, f32) {
    teacher.reset(env);
    student.reset(env);
    let (mut steps, mut own) = (0usize, 0usize);
    while !env.is_done() && steps < 4096 {
        let t = if mix == Mix::Student {
            None
        } else {
            teacher.act(env)
        };
        let t_branch = t.map(|a| match a {
            Action::Pack { .. } => Branch::Pack,
            Action::Unpack { .. } => Branch::Unpack,
        });
        let student_in = |student: &mut PunAgent, b: Option<Branch>| match student.decide_in(env, b)
        {
            Ok(d) => d.map(|d| d.action),
            Err(e) => {
                log::error!("student failed: {e}");
                None
            }
        };
        let a = match mix {
            Mix::Teacher => t,
            Mix::Student => student_in(student, None),
            Mix::TeacherBranch => student_in(student, t_branch),
            Mix::TeacherUnpacks => match t_branch {
                Some(Branch::Unpack) => t,
                _ => student_in(student, Some(Branch::Pack)).or(t),
            },
            Mix::TeacherPacks => match student.decide(env).ok().flatten() {
                Some(d) if d.branch == Branch::Unpack => Some(d.action),
                Some(d) => match t_branch {
                    Some(Branch::Pack) => t,
                    _ => Some(d.action),
                },
                None => t,
            },
        };
        let Some(a) = a else { break };
        if mix != Mix::Student {
            if Some(a) == t {
                own += 1;
            } else {
                teacher.reset(env);
            }
        }
        if env.step(a).is_err() {
            break;
        }
        steps += 1;
    }
    (env.result(), own as f32 / steps.max(1) as f32)
}

/// Settings of the student's training on a label set.
#[derive(Clone, Copy, Debug)]
pub struct FitConfig {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f32,
    pub value_coef: f32,
    pub max_grad_norm: f32,
    pub seed: u64,
    /// Share of the actor's target spread over the teacher's scored alternatives
    /// ([`Label::soft`]; 0: the teacher's action alone).
    pub soft_weight: f32,
    /// Temperature of that spread, in the teacher's score units.
    pub soft_temperature: f32,
    /// Each pass shows each label mirrored at random (one of the four views of [`mirrored`]).
    pub mirrors: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            epochs: 4,
            batch: 256,
            lr: 5e-4,
            value_coef: 0.5,
            max_grad_norm: 1.0,
            seed: 0,
            soft_weight: 0.0,
            soft_temperature: SOFT_TEMPERATURE,
            mirrors: false,
        }
    }
}

/// Figures of a label set under a network.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FitStats {
    /// Mean cross-entropy of the teacher's action.
    pub imitation: f32,
    /// Mean squared error of the taken branch's critic.
    pub value: f32,
    /// Share of labels where the student's arg-max (branch by critics, then action) is the
    /// teacher's.
    pub agreement: f32,
    /// Of the labels where both branches were valid, the share where the student's branch is
    /// the teacher's.
    pub branch_agreement: f32,
    /// Share of labels where the student's arg-max within the teacher's branch is the
    /// teacher's action.
    pub action_agreement: f32,
    /// [`Self::action_agreement`] over the labels where the teacher packed, and where it
    /// unpacked.
    pub pack_action_agreement: f32,
    pub unpack_action_agreement: f32,
    /// Share of the labels where the teacher unpacked.
    pub unpack_share: f32,
    /// Of the labels where the teacher unpacked and scored alternatives, the share where the
    /// student's arg-max is one it scored within [`NEAR_GAP`] of its own choice (a near tie
    /// taken the other way counts as agreeing).
    pub unpack_near_agreement: f32,
}

/// A gap ([`SoftTarget::gap`] units) within which two of the teacher's alternatives count as
/// equally good for [`FitStats::unpack_near_agreement`]: 0.02 of its score.
pub const NEAR_GAP: u8 = 5;

/// The sample of a label: the teacher's action (actor) and the episode's result (the critic of
/// the teacher's branch).
fn sample_of(l: &Label, space: &ActionSpace) -> Sample {
    let mask = *l.branch_mask();
    Sample {
        branch: l.branch,
        action: space.logit(l.branch, l.bit as usize),
        ret: l.target,
        adv: 1.0,
        mask,
    }
}

/// Where both branches are valid, PUN takes the one whose critic is higher: a logistic loss
/// on `(V_u − V_p) / BRANCH_TEMPERATURE` towards the teacher's branch, added into `g_out` (row
/// `row`, divided by `n` like the batch mean). Returns the loss.
fn branch_term(
    head: &super::net::HeadLayout,
    out: &[f32],
    g_out: &mut [f32],
    row: usize,
    unpack: bool,
    n: f32,
) -> f32 {
    let w = head.width;
    let z =
        (out[row * w + head.unpack_value] - out[row * w + head.pack_value]) / BRANCH_TEMPERATURE;
    let s = if unpack { 1.0 } else { -1.0 };
    // softplus(−s·z), d/dz = −s·σ(−s·z)
    let m = -s * z;
    let loss = if m > 0.0 {
        m + (-m).exp().ln_1p()
    } else {
        m.exp().ln_1p()
    };
    let sig = 1.0 / (1.0 + (-m).exp());
    let g = BRANCH_WEIGHT * -s * sig / (BRANCH_TEMPERATURE * n);
    g_out[row * w + head.unpack_value] += g;
    g_out[row * w + head.pack_value] -= g;
    BRANCH_WEIGHT * loss
}

/// Moves the actor's target of label `l` (row `row` of `g_out`) from the teacher's action
/// alone to `(1 − α)` of it and `α` spread over its scored alternatives by
/// `exp(−gap / τ)` (α = `cfg.soft_weight`, τ = `cfg.soft_temperature`): the cross-entropy's
/// gradient `p − t` is `p − e_a` from [`a2c_loss`] plus `α (e_a − q)`, divided by `n`.
fn soft_term(
    head: &super::net::HeadLayout,
    space: &ActionSpace,
    l: &Label,
    cfg: &FitConfig,
    g_out: &mut [f32],
    row: usize,
    n: f32,
) {
    if l.soft.len() < 2 {
        return;
    }
    let tau = cfg.soft_temperature.max(1e-6);
    let mut q = [0.0f32; SOFT_MAX];
    let mut sum = 0.0;
    for (w, t) in q.iter_mut().zip(&l.soft) {
        *w = (-(t.gap as f32 / SOFT_GAP_SCALE) / tau).exp();
        sum += *w;
    }
    let start = match l.branch {
        Branch::Pack => head.pack.start,
        Branch::Unpack => head.unpack.start,
    };
    let g = &mut g_out[row * head.width..(row + 1) * head.width];
    let a = space.logit(l.branch, l.bit as usize);
    g[start + a] += cfg.soft_weight / n;
    for (w, t) in q.iter().zip(&l.soft) {
        let j = space.logit(l.branch, t.bit as usize);
        g[start + j] -= cfg.soft_weight * w / (sum * n);
    }
}

/// Scale of the critics' difference in the branch loss.
pub const BRANCH_TEMPERATURE: f32 = 0.05;
/// Weight of the branch loss next to the imitation and critic terms.
pub const BRANCH_WEIGHT: f32 = 1.0;

/// Trains `net` on `labels`: `cfg.epochs` passes in a seeded random order, Adam minibatches.
/// Returns the mean loss of each epoch.
pub fn fit(
    net: &mut Net,
    adam: &mut Adam,
    layout: &LabelLayout,
    labels: &[Label],
    cfg: &FitConfig,
) -> Vec<LossStats> {
    let space = layout.space();
    let ncfg = net.cfg.clone();
    let head = ncfg.head();
    let ol = layout.obs_len_with(ncfg.derived);
    let mut ws = Workspace::new();
    let mut grad = vec![0.0f32; net.params.len()];
    let mut g_out = Vec::new();
    let mut probs = Vec::new();
    let mut x = Vec::new();
    let mut samples: Vec<Sample> = Vec::new();
    let mut branch_rows: Vec<(usize, bool)> = Vec::new();
    // The mirrored view of each row shown this batch (`None`: the label itself).
    let mut shown: Vec<Option<Label>> = Vec::new();
    let mut view = None;
    let mut order: Vec<usize> = (0..labels.len()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xd157_111a);
    let coefs = LossCoefs {
        value: cfg.value_coef,
        entropy: 0.0,
    };
    let mut epochs = Vec::with_capacity(cfg.epochs);
    for _ in 0..cfg.epochs {
        for i in (1..order.len()).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        let mut sum = LossStats::default();
        let mut batches = 0usize;
        for chunk in order.chunks(cfg.batch.max(1)) {
            x.clear();
            samples.clear();
            shown.clear();
            branch_rows.clear();
            for &k in chunk {
                // Drawn only with mirrors: without, the pass order is what it always was.
                let view_of = if cfg.mirrors {
                    rng.random_range(0..4u8)
                } else {
                    0
                };
                let m = (view_of > 0)
                    .then(|| mirrored(&labels[k], layout, view_of & 1 == 1, view_of & 2 == 2))
                    .flatten();
                shown.push(m);
                let l = shown.last().and_then(Option::as_ref).unwrap_or(&labels[k]);
                let at = x.len();
                x.resize(at + ol, 0.0);
                layout.observe_into(l, ncfg.derived, &mut view, &mut x[at..]);
                if !l.pack_mask.is_empty() && !l.unpack_mask.is_empty() {
                    branch_rows.push((samples.len(), l.branch == Branch::Unpack));
                }
                samples.push(sample_of(l, &space));
            }
            let n = samples.len();
            let out = forward(&ncfg, &net.params, &x, n, &mut ws).to_vec();
            g_out.resize(out.len(), 0.0);
            let mut st = a2c_loss(&head, &space, coefs, &out, &samples, &mut g_out, &mut probs);
            if cfg.soft_weight > 0.0 {
                for (row, (&k, m)) in chunk.iter().zip(&shown).enumerate() {
                    let l = m.as_ref().unwrap_or(&labels[k]);
                    soft_term(&head, &space, l, cfg, &mut g_out, row, n as f32);
                }
            }
            let mut bl = 0.0;
            for &(row, unpack) in &branch_rows {
                bl += branch_term(&head, &out, &mut g_out, row, unpack, n as f32);
            }
            st.total += bl / n.max(1) as f32;
            grad.fill(0.0);
            backward(&ncfg, &net.params, &mut ws, &g_out, &mut grad);
            adam.step(&mut net.params, &mut grad, cfg.lr, cfg.max_grad_norm);
            sum.policy += st.policy;
            sum.value += st.value;
            sum.total += st.total;
            batches += 1;
        }
        let b = batches.max(1) as f32;
        epochs.push(LossStats {
            policy: sum.policy / b,
            value: sum.value / b,
            entropy: 0.0,
            total: sum.total / b,
        });
    }
    epochs
}

/// The imitation loss, critic error and agreement of `net` on `labels`.
pub fn stats(net: &Net, layout: &LabelLayout, labels: &[Label]) -> FitStats {
    let space = layout.space();
    let ncfg = net.cfg.clone();
    let head = ncfg.head();
    let ol = layout.obs_len_with(ncfg.derived);
    let mut ws = Workspace::new();
    let mut probs = Vec::new();
    let mut st = FitStats::default();
    let mut both = 0usize;
    let mut unpacks = 0usize;
    let mut scored_unpacks = 0usize;
    let mut view = None;
    let mut x = vec![0.0f32; ol * 256];
    for chunk in labels.chunks(256) {
        for (i, l) in chunk.iter().enumerate() {
            layout.observe_into(l, ncfg.derived, &mut view, &mut x[i * ol..(i + 1) * ol]);
        }
        let out = forward(
            &ncfg,
            &net.params,
            &x[..chunk.len() * ol],
            chunk.len(),
            &mut ws,
        );
        for (i, l) in chunk.iter().enumerate() {
            let row = &out[i * head.width..(i + 1) * head.width];
            let (range, vcol, mask) = match l.branch {
                Branch::Pack => (head.pack.clone(), head.pack_value, &l.pack_mask),
                Branch::Unpack => (head.unpack.clone(), head.unpack_value, &l.unpack_mask),
            };
            let logits = &row[range];
            probs.resize(logits.len(), 0.0);
            let a = space.logit(l.branch, l.bit as usize);
            if let Some(lse) =
                super::loss::masked_softmax(logits, &space, l.branch, mask, &mut probs)
            {
                st.imitation += lse - logits[a];
            }
            st.value += (row[vcol] - l.target).powi(2);
            let branch = super::agent::choose_branch(
                !l.pack_mask.is_empty(),
                !l.unpack_mask.is_empty(),
                row[head.pack_value],
                row[head.unpack_value],
            );
            let pick = masked_argmax(logits, &space, l.branch, mask);
            if l.branch == Branch::Unpack {
                unpacks += 1;
                if !l.soft.is_empty() {
                    scored_unpacks += 1;
                    let near = l.soft.iter().any(|t| {
                        t.gap <= NEAR_GAP && pick == Some(space.logit(l.branch, t.bit as usize))
                    });
                    if near {
                        st.unpack_near_agreement += 1.0;
                    }
                }
            }
            if pick == Some(a) {
                st.action_agreement += 1.0;
                match l.branch {
                    Branch::Pack => st.pack_action_agreement += 1.0,
                    Branch::Unpack => st.unpack_action_agreement += 1.0,
                }
            }
            if branch == Some(l.branch) && pick == Some(a) {
                st.agreement += 1.0;
            }
            if !l.pack_mask.is_empty() && !l.unpack_mask.is_empty() {
                both += 1;
                if branch == Some(l.branch) {
                    st.branch_agreement += 1.0;
                }
            }
        }
    }
    let n = labels.len().max(1) as f32;
    st.imitation /= n;
    st.value /= n;
    st.agreement /= n;
    st.action_agreement /= n;
    st.branch_agreement /= both.max(1) as f32;
    st.pack_action_agreement /= (labels.len() - unpacks).max(1) as f32;
    st.unpack_action_agreement /= unpacks.max(1) as f32;
    st.unpack_share = unpacks as f32 / n;
    st.unpack_near_agreement /= scored_unpacks.max(1) as f32;
    st
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mdp::{HeuristicAgent, UnpackRule};
    use crate::world::dataset::{self, DatasetKind};

    fn cfg() -> EnvConfig {
        EnvConfig {
            buffer: 4,
            unpack_when_stuck: true,
            max_unpacks_per_item: 2,
            ..EnvConfig::default()
        }
    }

    /// Labels of a few episodes of a heuristic teacher with greedy unpacking.
    fn some_labels(n_episodes: usize) -> (LabelLayout, Vec<Label>) {
        let c = cfg();
        let mut all = Vec::new();
        for (k, seq) in dataset::generate_many(DatasetKind::Data2, c.dims, 40, n_episodes)
            .into_iter()
            .enumerate()
        {
            let mut env = PackUnpackEnv::new(c);
            env.reset(seq);
            let mut teacher = HeuristicAgent::new(
                crate::heuristics::by_name("floor", 0, 1).expect("floor"),
                UnpackRule::Greedy,
                0,
            );
            let mut student = PunAgent::untrained(&c, 32, k as u64);
            let ep = dagger_episode(
                &mut env,
                &mut teacher,
                &mut student,
                1.0,
                k as u64,
                k as u32,
            );
            assert!(ep.uti > 0.0);
            assert_eq!(ep.teacher_steps, ep.steps);
            all.extend(ep.labels);
        }
        (LabelLayout::of(&c), all)
    }

    #[test]
    fn labels_rebuild_the_observation_and_round_trip_through_the_file() {
        let c = cfg();
        let layout = LabelLayout::of(&c);
        let seq = dataset::generate(DatasetKind::Data2, c.dims, 3);
        let mut env = PackUnpackEnv::new(c);
        env.reset(seq);
        let mut teacher = HeuristicAgent::new(
            crate::heuristics::by_name("floor", 0, 1).expect("floor"),
            UnpackRule::Greedy,
            0,
        );
        let mut want = vec![0.0; env.obs_len()];
        let mut got = vec![0.0; env.obs_len()];
        // With placement planes: the agent rebuilds them from the env's observation, the
        // label from its record, and the two agree.
        let derived = super::super::features::PER_ORIENT * layout.orientations;
        let mut agent_obs = vec![0.0; layout.obs_len_with(derived)];
        let mut label_obs = vec![0.0; layout.obs_len_with(derived)];
        // With unpack planes too: the agent builds them from the env's bin and the label from
        // its record's view, and the two agree.
        let both = DerivedSets {
            orientations: layout.orientations,
            unpack: 2,
        }
        .len();
        let untrained = match PunAgent::untrained(&c, 16, 3).backend() {
            super::super::agent::Backend::Native { net, .. } => (**net).clone(),
            _ => unreachable!("untrained agents are native"),
        };
        let mut with_unpack = PunAgent::native(
            untrained.with_derived(both).expect("widened"),
            c.dims,
            c.rotation,
        )
        .expect("agent");
        let mut both_obs = vec![0.0; layout.obs_len_with(both)];
        let mut unpack_lit = 0;
        let mut labels = Vec::new();
        let mut lit = 0;
        while let Some(a) = teacher.act(&env) {
            let l = label_of(&env, a, 7);
            env.observe(&mut want);
            layout.observe(&l, &mut got);
            assert_eq!(want, got, "the record holds the whole observation");
            super::super::agent::adapt_observation(
                &want,
                c.dims,
                c.buffer,
                c.buffer,
                derived,
                &mut agent_obs,
            );
            layout.observe_with(&l, derived, &mut label_obs);
            assert_eq!(agent_obs, label_obs, "placement planes");
            let n = c.dims.cells();
            lit += label_obs[4 * n..(4 + derived) * n]
                .iter()
                .filter(|&&v| v > 0.0)
                .count();
            assert_eq!(&agent_obs[..4 * n], &want[..4 * n]);
            assert_eq!(&agent_obs[(4 + derived) * n..], &want[4 * n..]);
            with_unpack.decide(&env).expect("decides");
            layout.observe_with(&l, both, &mut both_obs);
            assert_eq!(
                with_unpack.last_observation(),
                &both_obs[..],
                "unpack planes"
            );
            assert_eq!(
                &both_obs[..(4 + derived) * n],
                &label_obs[..(4 + derived) * n]
            );
            let unpackable = both_obs[(4 + derived) * n..(5 + derived) * n]
                .iter()
                .filter(|&&v| v == 1.0)
                .count();
            assert_eq!(unpackable, env.unpack_mask().count(), "one corner per item");
            unpack_lit += unpackable;
            labels.push(l);
            if env.step(a).is_err() || env.is_done() {
                break;
            }
        }
        assert!(labels.len() > 5);
        assert!(lit > 0, "the placement planes were all zero");
        assert!(unpack_lit > 0, "no state had an item to unpack");
        assert!(labels.iter().any(|l| !l.buffer.is_empty()) || labels.len() > 10);
        let dir = std::env::temp_dir().join(format!("pun-labels-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        let path = dir.join("labels.bin");
        LabelFile::write(&path, &layout, &labels).expect("write");
        let bytes = std::fs::read(&path).expect("read back");
        assert_eq!(bytes.len(), HEADER_LEN + labels.len() * layout.record_len());
        assert_eq!(LabelFile::read(&path, &layout).expect("parse"), labels);
        // A different layout, a truncated record and a bad branch are refused, not misread.
        let other = LabelLayout {
            buffer: 12,
            ..layout
        };
        assert!(matches!(
            LabelFile::read(&path, &other),
            Err(LabelError::Layout { .. })
        ));
        assert!(matches!(
            LabelFile::parse(&bytes[..bytes.len() - 1], &layout, "t"),
            Err(LabelError::Record { .. })
        ));
        let mut bad = bytes.clone();
        let branch_at = HEADER_LEN + layout.record_len_of(1) - 11;
        bad[branch_at] = 9;
        assert!(matches!(
            LabelFile::parse(&bad, &layout, "t"),
            Err(LabelError::Record { index: 0, .. })
        ));
        // A version-1 file (the same records without the view) still reads, without views.
        let mut v1 = bytes[..HEADER_LEN].to_vec();
        v1[8..10].copy_from_slice(&1u16.to_le_bytes());
        v1[16..20].copy_from_slice(&(layout.record_len_of(1) as u32).to_le_bytes());
        for r in bytes[HEADER_LEN..].chunks(layout.record_len()) {
            v1.extend_from_slice(&r[..layout.record_len_of(1)]);
        }
        let read_v1 = LabelFile::parse(&v1, &layout, "v1").expect("version 1");
        assert_eq!(read_v1.len(), labels.len());
        assert!(read_v1.iter().zip(&labels).all(|(a, b)| a.view.is_none()
            && Label {
                view: None,
                ..b.clone()
            } == *a));
        // A floor above the height it lies under is refused.
        let mut high = bytes.clone();
        let floor_at = HEADER_LEN + layout.record_len_of(1) + 1;
        high[floor_at] = c.dims.h + 1;
        assert!(LabelFile::parse(&high, &layout, "t").is_err());
        let mut old = bytes;
        old[8] = 0;
        assert!(matches!(
            LabelFile::parse(&old, &layout, "t"),
            Err(LabelError::Version { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Labels of a searching teacher that keeps its alternatives (swaps of two offered, the
    /// chain planner on), acting on every step.
    fn searched_labels(n_episodes: usize) -> (EnvConfig, Vec<Label>) {
        searched_labels_with(
            EnvConfig {
                swap_unpacks: 2,
                ..cfg()
            },
            n_episodes,
        )
    }

    fn searched_labels_with(c: EnvConfig, n_episodes: usize) -> (EnvConfig, Vec<Label>) {
        use super::super::search::{ItemPrior, Scoring, SearchAgent};
        let prior = ItemPrior::generated(DatasetKind::Data2, c.dims, 50, 64);
        let mut all = Vec::new();
        for (k, seq) in dataset::generate_many(DatasetKind::Data2, c.dims, 77, n_episodes)
            .into_iter()
            .enumerate()
        {
            let mut teacher = SearchAgent::new(
                PunAgent::untrained(&c, 32, 3),
                Scoring::Room,
                prior.clone(),
                16,
                Vec::new(),
            )
            .with_swaps(0.1)
            .keeping_alternatives();
            let mut student = PunAgent::untrained(&c, 32, k as u64);
            let mut env = PackUnpackEnv::new(c);
            env.reset(seq);
            let ep = dagger_episode(&mut env, &mut teacher, &mut student, 1.0, 1, k as u32);
            all.extend(ep.labels);
        }
        (c, all)
    }

    #[test]
    fn a_mirrored_label_is_a_label_of_the_mirrored_state() {
        use crate::world::feasibility::FeasibilityMask;
        use crate::world::geometry::Item;
        use crate::world::heightmap::Heightmap;
        // The masks of the shipped networks (no heuristic masks: those prefer corners).
        let (c, labels) = searched_labels_with(
            EnvConfig {
                swap_unpacks: 2,
                heuristic_masks: false,
                ..cfg()
            },
            3,
        );
        let layout = LabelLayout::of(&c);
        let d = c.dims;
        let feasible = |l: &Label| {
            let mut hm = Heightmap::new(d);
            for (i, &h) in l.heights.iter().enumerate() {
                hm.set(i / d.w as usize, i % d.w as usize, h);
            }
            let mut m = FeasibilityMask::default();
            m.compute(
                &hm,
                Item::new(l.item[0], l.item[1], l.item[2]),
                c.rule,
                false,
            );
            m.mask
        };
        let (mut checked, mut unpacks) = (0, 0);
        for l in &labels {
            for (fx, fy) in [(true, false), (false, true), (true, true)] {
                let m = mirrored(l, &layout, fx, fy).expect("a version-3 label mirrors");
                assert_eq!(
                    mirrored(&m, &layout, fx, fy).as_ref(),
                    Some(l),
                    "twice: itself"
                );
                // The heights are the mirror image.
                let (bl, bw) = (d.l as usize, d.w as usize);
                for x in 0..bl {
                    for y in 0..bw {
                        let (sx, sy) = (
                            if fx { bl - 1 - x } else { x },
                            if fy { bw - 1 - y } else { y },
                        );
                        assert_eq!(m.heights[x * bw + y], l.heights[sx * bw + sy]);
                    }
                }
                // The pack mask is the mirrored state's own.
                assert_eq!(feasible(l), l.pack_mask);
                assert_eq!(feasible(&m), m.pack_mask, "{fx} {fy}");
                checked += 1;
                // Every liftable corner keeps its footprint; the teacher's action and its
                // alternatives stay in their branch's mask.
                assert_eq!(m.unpack_mask.count(), l.unpack_mask.count());
                let v = m.view.as_ref().expect("view");
                assert!(m.unpack_mask.iter().all(|b| v.corner[b][0] > 0));
                assert!(m.branch_mask().get(m.bit as usize));
                assert!(m.soft.iter().all(|t| m.branch_mask().get(t.bit as usize)));
                unpacks += usize::from(m.branch == Branch::Unpack);
            }
        }
        assert!(
            checked > 100 && unpacks > 0,
            "{checked} mirrors, {unpacks} unpacks"
        );
        // With rotation, or without footprints for an unpack label, there is no mirror.
        let rot = LabelLayout {
            orientations: 2,
            ..layout
        };
        assert!(mirrored(&labels[0], &rot, true, false).is_none());
        let mut blind = labels
            .iter()
            .find(|l| !l.unpack_mask.is_empty())
            .expect("an unpack mask")
            .clone();
        blind.view = None;
        assert!(mirrored(&blind, &layout, true, false).is_none());
    }

    #[test]
    fn a_searching_teacher_labels_its_alternatives_and_they_round_trip() {
        let (c, labels) = searched_labels(4);
        let layout = LabelLayout::of(&c);
        let soft: Vec<&Label> = labels.iter().filter(|l| !l.soft.is_empty()).collect();
        let soft_unpacks = soft.iter().filter(|l| l.branch == Branch::Unpack).count();
        println!(
            "{} labels, {} with alternatives ({} of them unpacks)",
            labels.len(),
            soft.len(),
            soft_unpacks
        );
        assert!(
            soft.len() > labels.len() / 4,
            "{} of {}",
            soft.len(),
            labels.len()
        );
        assert!(soft_unpacks > 0, "no unpack scored among alternatives");
        for l in &soft {
            let mask = l.branch_mask();
            // The teacher's action comes first; the rest follow, in its mask, each once,
            // gaps rising.
            assert_eq!((l.soft[0].bit, l.soft[0].gap), (l.bit, 0), "{l:?}");
            assert!(l.soft.len() >= 2 && l.soft.len() <= SOFT_MAX);
            assert!(l.soft.iter().all(|t| mask.get(t.bit as usize)));
            assert!(l.soft.windows(2).all(|w| w[0].gap <= w[1].gap));
            let mut bits: Vec<u16> = l.soft.iter().map(|t| t.bit).collect();
            bits.sort_unstable();
            bits.dedup();
            assert_eq!(bits.len(), l.soft.len());
        }
        let mut bytes = LabelFile::header(&layout).to_vec();
        for l in &labels {
            layout.encode(l, &mut bytes);
        }
        assert_eq!(
            LabelFile::parse(&bytes, &layout, "t").expect("parse"),
            labels
        );
        // A version-2 file (the records without the alternatives) reads without them.
        let mut v2 = bytes[..HEADER_LEN].to_vec();
        v2[8..10].copy_from_slice(&2u16.to_le_bytes());
        v2[16..20].copy_from_slice(&(layout.record_len_of(2) as u32).to_le_bytes());
        for r in bytes[HEADER_LEN..].chunks(layout.record_len()) {
            v2.extend_from_slice(&r[..layout.record_len_of(2)]);
        }
        let read_v2 = LabelFile::parse(&v2, &layout, "v2").expect("version 2");
        assert!(read_v2.iter().zip(&labels).all(|(a, b)| a.soft.is_empty()
            && Label {
                soft: Vec::new(),
                ..b.clone()
            } == *a));
        // An alternative outside its branch's mask is refused.
        let (k, l) = labels
            .iter()
            .enumerate()
            .find(|(_, l)| l.soft.len() >= 2)
            .expect("a label with alternatives");
        let mut bad = bytes.clone();
        let at = HEADER_LEN + k * layout.record_len() + layout.record_len_of(2) + 1 + 3;
        let outside = (0..layout.space().cells as u16)
            .find(|&b| !l.branch_mask().get(b as usize))
            .expect("a cell outside the mask");
        bad[at..at + 2].copy_from_slice(&outside.to_le_bytes());
        assert!(LabelFile::parse(&bad, &layout, "t").is_err());
        // So is one beyond any mask (found by the label_file fuzz target: it indexed past the
        // mask's words), and a label's own bit beyond it.
        bad[at..at + 2].copy_from_slice(&40_000u16.to_le_bytes());
        assert!(LabelFile::parse(&bad, &layout, "t").is_err());
        let mut far = bytes.clone();
        let bit_at = HEADER_LEN + k * layout.record_len() + layout.record_len_of(1) - 10;
        far[bit_at..bit_at + 2].copy_from_slice(&u16::MAX.to_le_bytes());
        assert!(LabelFile::parse(&far, &layout, "t").is_err());
    }

    #[test]
    fn soft_targets_spread_the_students_choice_over_the_teachers_alternatives() {
        let (c, labels) = searched_labels(3);
        let layout = LabelLayout::of(&c);
        let space = layout.space();
        let soft: Vec<Label> = labels.into_iter().filter(|l| l.soft.len() >= 3).collect();
        assert!(
            soft.len() > 20,
            "{} labels with three alternatives",
            soft.len()
        );
        // The probability the student gives the alternatives other than the teacher's action,
        // after a fit with and without soft targets from the same start.
        let others = |net: &Net| -> f32 {
            let ol = layout.obs_len_with(net.cfg.derived);
            let head = net.cfg.head();
            let mut x = vec![0.0; ol];
            let mut ws = Workspace::new();
            let mut probs = Vec::new();
            let mut total = 0.0;
            for l in &soft {
                layout.observe_with(l, net.cfg.derived, &mut x);
                let out = net.forward(&x, 1, &mut ws);
                let (range, mask) = match l.branch {
                    Branch::Pack => (head.pack.clone(), &l.pack_mask),
                    Branch::Unpack => (head.unpack.clone(), &l.unpack_mask),
                };
                let logits = &out[range];
                probs.resize(logits.len(), 0.0);
                super::super::loss::masked_softmax(logits, &space, l.branch, mask, &mut probs);
                total += l.soft[1..]
                    .iter()
                    .map(|t| probs[space.logit(l.branch, t.bit as usize)])
                    .sum::<f32>();
            }
            total / soft.len() as f32
        };
        let start = match PunAgent::untrained(&c, 64, 9).backend() {
            super::super::agent::Backend::Native { net, .. } => (**net).clone(),
            _ => unreachable!("untrained agents are native"),
        };
        let fitted = |soft_weight: f32| {
            let mut net = start.clone();
            let mut adam = Adam::new(net.params.len());
            let fc = FitConfig {
                epochs: 40,
                batch: 32,
                lr: 2e-3,
                soft_weight,
                soft_temperature: 1.0,
                ..FitConfig::default()
            };
            fit(&mut net, &mut adam, &layout, &soft, &fc);
            net
        };
        let (hard, spread) = (fitted(0.0), fitted(0.8));
        let (h, s) = (others(&hard), others(&spread));
        let st = stats(&spread, &layout, &soft);
        println!(
            "mass on the other alternatives: hard {h:.3}, soft {s:.3}; soft agreement {:.3}",
            st.action_agreement
        );
        assert!(s > h + 0.1, "hard {h}, soft {s}");
        // The teacher's own action stays the student's first choice on most labels.
        assert!(st.action_agreement > 0.5, "{st:?}");
    }

    #[test]
    fn a_short_round_of_distillation_lowers_the_loss_and_raises_agreement() {
        let (layout, labels) = some_labels(12);
        assert!(labels.len() > 100, "{} labels", labels.len());
        let c = cfg();
        let student = PunAgent::untrained(&c, 64, 5);
        let mut net = match student.backend() {
            super::super::agent::Backend::Native { net, .. } => (**net).clone(),
            _ => unreachable!("untrained agents are native"),
        };
        let before = stats(&net, &layout, &labels);
        let mut adam = Adam::new(net.params.len());
        let fc = FitConfig {
            epochs: 30,
            batch: 64,
            lr: 2e-3,
            ..FitConfig::default()
        };
        let losses = fit(&mut net, &mut adam, &layout, &labels, &fc);
        let after = stats(&net, &layout, &labels);
        assert!(
            after.imitation < 0.7 * before.imitation,
            "imitation loss {} -> {}",
            before.imitation,
            after.imitation
        );
        assert!(
            after.agreement > before.agreement + 0.2,
            "agreement {} -> {}",
            before.agreement,
            after.agreement
        );
        assert!(losses.last().map(|l| l.total) < losses.first().map(|l| l.total));
        // The same seed gives the same network.
        let mut again = match PunAgent::untrained(&c, 64, 5).backend() {
            super::super::agent::Backend::Native { net, .. } => (**net).clone(),
            _ => unreachable!(),
        };
        let mut adam2 = Adam::new(again.params.len());
        fit(&mut again, &mut adam2, &layout, &labels, &fc);
        assert_eq!(again.params, net.params);
    }
}
