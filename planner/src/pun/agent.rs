//! The PUN agent: observation and masks of the MDP in, an [`Action`] out.
//!
//! Decision rule (paper §3.1): both branches are evaluated; the behaviour is the branch with the
//! higher value (pack on ties; an agent given an unpack margin unpacks only when the unpack
//! critic is higher by more than it, [`PunAgent::with_unpack_margin`]); a branch with no valid
//! action is never chosen, and with neither valid the episode is over. Within the branch the position is the arg-max of the masked logits
//! (evaluation) or is sampled from their softmax (training). Masks are the environment's: the
//! agent never proposes an action whose mask bit is clear.
//!
//! The network runs either natively (the training code's forward) or through tract (f32 or int8
//! ONNX). A model trained with buffer capacity `B_m` accepts an environment with any `B`: the
//! observation's buffer slots are copied into the model's `B_m` slots (extra slots zero, extra
//! items dropped) and the fill ratio is kept as the environment reports it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mdp::{pack_action_of_bit, unpack_action_of_bit, Action, Agent, PackUnpackEnv};
use crate::world::dataset::DatasetKind;
use crate::world::feasibility::Rule;
use crate::world::geometry::{BinDims, MAX_CELLS};
use crate::world::heightmap::CellMask;

use super::features::{DerivedSets, UnpackView};
use super::infer::{ModelError, TractNet};
use super::loss::{masked_argmax, masked_softmax, ActionSpace, Branch};
use super::net::{Net, NetConfig, Workspace};
use super::symmetry::Frame;

/// What the unpack branch does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnpackMode {
    /// The learned unpack branch (PUN).
    Learned,
    /// Branch choice by value as usual, but the unpacked item is uniform among the valid
    /// candidates (the paper's PUN-random-unpacking).
    Random,
    /// Never unpack (packing-only).
    Never,
}

impl UnpackMode {
    /// The PUN policy names: `pun` (learned), `pun-random-unpack`, `pun-pack-only`.
    pub const NAMES: [&'static str; 3] = ["pun", "pun-random-unpack", "pun-pack-only"];

    /// The policy name of the variant (one of [`UnpackMode::NAMES`]).
    pub fn policy_name(self) -> &'static str {
        match self {
            UnpackMode::Learned => Self::NAMES[0],
            UnpackMode::Random => Self::NAMES[1],
            UnpackMode::Never => Self::NAMES[2],
        }
    }

    /// The variant a policy name stands for, `None` if it is not a PUN policy.
    pub fn of_policy(name: &str) -> Option<UnpackMode> {
        match name {
            "pun" => Some(UnpackMode::Learned),
            "pun-random-unpack" => Some(UnpackMode::Random),
            "pun-pack-only" => Some(UnpackMode::Never),
            _ => None,
        }
    }
}

/// Where the network runs.
pub enum Backend {
    Native { net: Box<Net>, ws: Box<Workspace> },
    Tract(Box<TractNet>),
}

impl Backend {
    pub fn config(&self) -> &NetConfig {
        match self {
            Backend::Native { net, .. } => &net.cfg,
            Backend::Tract(t) => t.config(),
        }
    }
}

/// One decision with what led to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    pub action: Action,
    pub branch: Branch,
    /// Logit index within the branch.
    pub logit: usize,
    pub pack_value: f32,
    pub unpack_value: f32,
}

/// The unpack margin the network alone (`pun`) plays with by default, by dataset and rule
/// ([`PunAgent::with_unpack_margin`]); chosen on two held-back sets of 1000 generated
/// sequences each (models/MODEL_CARD.md, "An unpack margin for the network alone"). Under the
/// code rule, 0.01 packs DATA-1 0.005 better with 15 % fewer unpacks and DATA-2 as well
/// (within 0.001) with 38 % fewer; it costs DATA-3 0.005 and the `support:0.3` networks
/// 0.002-0.004, so they keep 0. A file of sequences or the cell (no dataset) keeps 0.
pub fn default_unpack_margin(kind: Option<DatasetKind>, rule: Rule) -> f32 {
    match (kind, rule) {
        (Some(DatasetKind::Data1 | DatasetKind::Data2), Rule::Code) => UNPACK_MARGIN_CODE,
        _ => 0.0,
    }
}

/// [`default_unpack_margin`] on DATA-1 and DATA-2 under the code rule.
pub const UNPACK_MARGIN_CODE: f32 = 0.01;

/// The behaviour of a state: the valid branch with the higher value (pack on ties).
pub fn choose_branch(pack_valid: bool, unpack_valid: bool, vp: f32, vu: f32) -> Option<Branch> {
    choose_branch_with_margin(pack_valid, unpack_valid, vp, vu, 0.0)
}

/// [`choose_branch`] where unpacking must beat packing by more than `margin` (in the critics'
/// units, final utilization) while both branches are valid: an unpack costs two arm moves, so a
/// margin trades a little utilization for fewer of them. An item that fits nowhere is still
/// unpacked for.
pub fn choose_branch_with_margin(
    pack_valid: bool,
    unpack_valid: bool,
    vp: f32,
    vu: f32,
    margin: f32,
) -> Option<Branch> {
    match (pack_valid, unpack_valid) {
        (true, true) => Some(if vu > vp + margin {
            Branch::Unpack
        } else {
            Branch::Pack
        }),
        (true, false) => Some(Branch::Pack),
        (false, true) => Some(Branch::Unpack),
        (false, false) => None,
    }
}

/// Model buffer capacity from its observation length (`(4 + derived)·L·W + 3·B + 1`).
pub fn model_buffer(cfg: &NetConfig, dims: BinDims) -> Option<usize> {
    let base = cfg.planes() * dims.cells() + 1;
    (cfg.obs_len >= base && (cfg.obs_len - base).is_multiple_of(3))
        .then(|| (cfg.obs_len - base) / 3)
}

/// Copies an environment observation (the paper's layout, buffer capacity `env_b`) into the
/// layout of a model with capacity `model_b` and `derived` placement planes
/// ([`super::features`], rebuilt from the observation's heightmap and item maps, which hold
/// small integers over the bin's sides exactly).
pub fn adapt_observation(
    env_obs: &[f32],
    dims: BinDims,
    env_b: usize,
    model_b: usize,
    derived: usize,
    out: &mut [f32],
) {
    adapt_observation_with(env_obs, dims, env_b, model_b, derived, None, out);
}

/// [`adapt_observation`] with the state's [`UnpackView`] for a network that has unpack planes
/// (`None`: they are zeros).
pub fn adapt_observation_with(
    env_obs: &[f32],
    dims: BinDims,
    env_b: usize,
    model_b: usize,
    derived: usize,
    view: Option<&UnpackView>,
    out: &mut [f32],
) {
    let cells = dims.cells();
    let base = 4 * cells;
    out[..base].copy_from_slice(&env_obs[..base]);
    let start = base + derived * cells;
    if derived > 0 {
        let mut heights = [0u8; crate::world::geometry::MAX_CELLS];
        let unit = |v: f32, side: u8| (v * side as f32).round().clamp(0.0, 255.0) as u8;
        for (h, &v) in heights.iter_mut().zip(&env_obs[..cells]) {
            *h = unit(v, dims.h);
        }
        let item = if cells == 0 {
            [0; 3]
        } else {
            [
                unit(env_obs[cells], dims.l),
                unit(env_obs[2 * cells], dims.w),
                unit(env_obs[3 * cells], dims.h),
            ]
        };
        let sets = DerivedSets::of(derived).unwrap_or(DerivedSets::NONE);
        if sets.len() == derived {
            super::features::derived_planes(
                dims,
                &heights[..cells],
                item,
                sets,
                view,
                &mut out[base..start],
            );
        } else {
            out[base..start].fill(0.0);
        }
    }
    let slots = &mut out[start..start + 3 * model_b];
    slots.fill(0.0);
    let k = env_b.min(model_b);
    slots[..3 * k].copy_from_slice(&env_obs[base..base + 3 * k]);
    out[start + 3 * model_b] = env_obs[base + 3 * env_b];
}

static IDENTITY_ONLY: [Frame; 1] = [Frame::IDENTITY];

/// The PUN agent.
pub struct PunAgent {
    backend: Backend,
    space: ActionSpace,
    dims: BinDims,
    model_b: usize,
    env_obs: Vec<f32>,
    obs: Vec<f32>,
    probs: Vec<f32>,
    /// The pack logits of the last decision.
    pack_logits: Vec<f32>,
    unpack: UnpackMode,
    sample: bool,
    rng: ChaCha8Rng,
    name: String,
    /// The state's items for the unpack planes (`None`: the network has none).
    view: Option<Box<UnpackView>>,
    /// The views of a state the network is played over (identity only: one forward pass).
    frames: &'static [Frame],
    /// Scratch of the views: the observation in a frame, and per valid action (in mask order)
    /// its summed log-probability.
    frame_obs: Vec<f32>,
    acc: Vec<f32>,
    mapped: Vec<f32>,
    /// Scratch of the views: each unpackable item's corner and footprint.
    footprints: Vec<(u8, u8, u8, u8)>,
    /// How much higher the unpack critic must be than the pack critic for the agent to unpack
    /// while it could pack ([`choose_branch_with_margin`]; 0: the paper's rule).
    unpack_margin: f32,
}

/// Errors of building an agent.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(
        "model expects {got} pack actions but a {l}x{w} bin with rotation {rotation} has {want}"
    )]
    PackActions {
        got: usize,
        want: usize,
        l: u8,
        w: u8,
        rotation: bool,
    },
    #[error("model observation length {0} does not match a {1}x{2} bin")]
    ObsLen(usize, u8, u8),
    #[error("{n} views of a {l}x{w} bin: 1, 2, 4 (mirrors) or 8 (square bins) are possible")]
    Symmetries { n: usize, l: u8, w: u8 },
    #[error(
        "model has {got} derived planes, not a count of placement (and unpack) planes for {orientations} orientation(s)"
    )]
    Derived { got: usize, orientations: usize },
    #[error("an unpack margin must be a finite number ≥ 0, not {0}")]
    UnpackMargin(f32),
}

impl PunAgent {
    /// An agent over `backend` for bins of `dims` (rotation as trained).
    pub fn new(backend: Backend, dims: BinDims, rotation: bool) -> Result<PunAgent, AgentError> {
        let cfg = backend.config().clone();
        let space = ActionSpace {
            cells: dims.cells(),
            orientations: if rotation { 2 } else { 1 },
        };
        if cfg.pack_actions != space.pack_actions() || cfg.unpack_actions != space.cells {
            return Err(AgentError::PackActions {
                got: cfg.pack_actions,
                want: space.pack_actions(),
                l: dims.l,
                w: dims.w,
                rotation,
            });
        }
        let sets = DerivedSets::of(cfg.derived)
            .filter(|s| s.orientations == 0 || s.orientations == space.orientations);
        let Some(sets) = sets else {
            return Err(AgentError::Derived {
                got: cfg.derived,
                orientations: space.orientations,
            });
        };
        let model_b =
            model_buffer(&cfg, dims).ok_or(AgentError::ObsLen(cfg.obs_len, dims.l, dims.w))?;
        let name = match &backend {
            Backend::Native { .. } => "pun".to_string(),
            Backend::Tract(t) if t.is_quantized() => "pun-int8".to_string(),
            Backend::Tract(_) => "pun".to_string(),
        };
        Ok(PunAgent {
            backend,
            space,
            dims,
            model_b,
            env_obs: Vec::new(),
            obs: vec![0.0; cfg.obs_len],
            probs: Vec::new(),
            pack_logits: Vec::new(),
            unpack: UnpackMode::Learned,
            sample: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            name,
            view: (sets.unpack > 0).then(Box::default),
            frames: &IDENTITY_ONLY,
            frame_obs: Vec::new(),
            acc: Vec::new(),
            mapped: Vec::new(),
            footprints: Vec::new(),
            unpack_margin: 0.0,
        })
    }

    /// Plays the network over `n` views of each state (1, 2, 4, or 8 on a square bin; see
    /// [`super::symmetry`]) when it takes the arg-max: the views' masked log-probabilities are
    /// summed and their values averaged. Sampling agents (training) and networks with unpack
    /// planes play one view whatever `n` is.
    pub fn with_symmetries(mut self, n: usize) -> Result<PunAgent, AgentError> {
        self.frames = Frame::ensemble(n, self.dims).ok_or(AgentError::Symmetries {
            n,
            l: self.dims.l,
            w: self.dims.w,
        })?;
        Ok(self)
    }

    /// An agent that unpacks, while the current item could be packed, only when its unpack
    /// critic beats its pack critic by more than `margin` (a finite number ≥ 0; 0 is the paper's
    /// rule). Each unpack is two arm moves; `models/MODEL_CARD.md` ("An unpack margin for the
    /// network alone") has the curve of utilization against unpacks it gives.
    pub fn with_unpack_margin(mut self, margin: f32) -> Result<PunAgent, AgentError> {
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(AgentError::UnpackMargin(margin));
        }
        self.unpack_margin = margin;
        Ok(self)
    }

    /// Loads an exported ONNX model into tract.
    pub fn from_onnx(bytes: &[u8], dims: BinDims, rotation: bool) -> Result<PunAgent, AgentError> {
        let t = TractNet::from_bytes(bytes)?;
        PunAgent::new(Backend::Tract(Box::new(t)), dims, rotation)
    }

    /// An agent running `net` natively.
    pub fn native(net: Net, dims: BinDims, rotation: bool) -> Result<PunAgent, AgentError> {
        PunAgent::new(
            Backend::Native {
                net: Box::new(net),
                ws: Box::new(Workspace::new()),
            },
            dims,
            rotation,
        )
    }

    /// An agent on a freshly initialised network (trunk width `width`, no rotation) for envs
    /// of `cfg`'s bin and buffer: deterministic for its seed, for tests that need a PUN agent
    /// but no trained model.
    pub fn untrained(cfg: &crate::mdp::EnvConfig, width: usize, seed: u64) -> PunAgent {
        let space = ActionSpace {
            cells: cfg.dims.cells(),
            orientations: 1,
        };
        let net = Net::new(
            NetConfig {
                obs_len: crate::mdp::obs_len(cfg.dims, cfg.buffer),
                hidden: [width; super::net::N_TRUNK],
                pack_actions: space.pack_actions(),
                unpack_actions: space.unpack_actions(),
                conv: None,
                derived: 0,
            },
            seed,
        );
        PunAgent::new(
            Backend::Native {
                net: Box::new(net),
                ws: Box::new(Workspace::new()),
            },
            cfg.dims,
            false,
        )
        .expect("the network is built for these dims")
    }

    /// Sets the unpack variant (ablations) and renames the agent accordingly.
    pub fn with_unpack_mode(mut self, mode: UnpackMode, seed: u64) -> PunAgent {
        self.set_unpack_mode(mode, seed);
        self
    }

    /// [`PunAgent::with_unpack_mode`] in place (reseeds the agent's RNG).
    pub fn set_unpack_mode(&mut self, mode: UnpackMode, seed: u64) {
        self.unpack = mode;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let base = self
            .name
            .trim_end_matches("-random-unpack")
            .trim_end_matches("-pack-only")
            .to_string();
        let suffix = match mode {
            UnpackMode::Learned => "",
            UnpackMode::Random => "-random-unpack",
            UnpackMode::Never => "-pack-only",
        };
        self.name = format!("{base}{suffix}");
    }

    /// Sample positions from the policy instead of taking the arg-max.
    pub fn with_sampling(mut self, seed: u64) -> PunAgent {
        self.sample = true;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self
    }

    pub fn backend(&self) -> &Backend {
        &self.backend
    }

    /// The model-layout observation of the last decision.
    pub fn last_observation(&self) -> &[f32] {
        &self.obs
    }

    /// The pack logits of the last [`PunAgent::decide`].
    pub fn last_pack_logits(&self) -> &[f32] {
        &self.pack_logits
    }

    /// The action space.
    pub fn space(&self) -> &ActionSpace {
        &self.space
    }

    /// The critics' values (pack, unpack) of a state given as an env observation (buffer
    /// capacity `env_b`).
    pub fn values(&mut self, env_obs: &[f32], env_b: usize) -> Result<(f32, f32), ModelError> {
        let derived = self.backend.config().derived;
        adapt_observation(
            env_obs,
            self.dims,
            env_b,
            self.model_b,
            derived,
            &mut self.obs,
        );
        let h = forward(&mut self.backend, &self.obs)?;
        Ok((h.pack_value, h.unpack_value))
    }

    /// Runs the network on `env`'s state and picks the action; `Ok(None)` when no action is valid.
    pub fn decide(&mut self, env: &PackUnpackEnv) -> Result<Option<Decision>, ModelError> {
        self.decide_in(env, None)
    }

    /// [`Self::decide`] within `branch` where given (the other branch counts as not valid).
    pub fn decide_in(
        &mut self,
        env: &PackUnpackEnv,
        branch: Option<Branch>,
    ) -> Result<Option<Decision>, ModelError> {
        let pack_mask = env.pack_mask();
        let unpack_mask = env.unpack_mask();
        let pack_valid = !pack_mask.is_empty() && branch != Some(Branch::Unpack);
        let unpack_valid = !unpack_mask.is_empty()
            && self.unpack != UnpackMode::Never
            && branch != Some(Branch::Pack);
        if !pack_valid && !unpack_valid {
            return Ok(None);
        }
        self.env_obs.resize(env.obs_len(), 0.0);
        env.observe(&mut self.env_obs);
        if self.frames.len() > 1 && !self.sample && self.view.is_none() {
            return self.decide_over_views(env, pack_valid, unpack_valid);
        }
        let derived = self.backend.config().derived;
        if let Some(v) = self.view.as_mut() {
            v.fill(env.bin(), unpack_mask);
        }
        adapt_observation_with(
            &self.env_obs,
            self.dims,
            env.config().buffer,
            self.model_b,
            derived,
            self.view.as_deref(),
            &mut self.obs,
        );
        let h = forward(&mut self.backend, &self.obs)?;
        let (pack_logits, vp, unpack_logits, vu) = (h.pack, h.pack_value, h.unpack, h.unpack_value);
        self.pack_logits.clear();
        self.pack_logits.extend_from_slice(pack_logits);
        let Some(branch) =
            choose_branch_with_margin(pack_valid, unpack_valid, vp, vu, self.unpack_margin)
        else {
            return Ok(None);
        };
        let (logits, mask): (&[f32], &CellMask) = match branch {
            Branch::Pack => (pack_logits, pack_mask),
            Branch::Unpack => (unpack_logits, unpack_mask),
        };
        let logit = if branch == Branch::Unpack && self.unpack == UnpackMode::Random {
            let k = self.rng.random_range(0..mask.count());
            mask.iter().nth(k).map(|bit| self.space.logit(branch, bit))
        } else if self.sample {
            self.probs.resize(logits.len(), 0.0);
            masked_softmax(logits, &self.space, branch, mask, &mut self.probs);
            Some(sample_index(&self.probs, &mut self.rng))
        } else {
            masked_argmax(logits, &self.space, branch, mask)
        };
        let Some(logit) = logit else { return Ok(None) };
        let bit = self.space.bit(branch, logit);
        let action = match branch {
            Branch::Pack => pack_action_of_bit(self.dims, bit),
            Branch::Unpack => unpack_action_of_bit(self.dims, bit),
        };
        Ok(Some(Decision {
            action,
            branch,
            logit,
            pack_value: vp,
            unpack_value: vu,
        }))
    }
}

impl PunAgent {
    /// One forward pass over the environment observation (already in `self.env_obs`) seen
    /// in frame `f`.
    fn run_frame(
        &mut self,
        cfg: &crate::mdp::EnvConfig,
        f: Frame,
    ) -> Result<Heads<'_>, ModelError> {
        self.frame_obs.resize(self.env_obs.len(), 0.0);
        f.observation(cfg, &self.env_obs, &mut self.frame_obs);
        let derived = self.backend.config().derived;
        adapt_observation_with(
            &self.frame_obs,
            f.dims(self.dims),
            cfg.buffer,
            self.model_b,
            derived,
            None,
            &mut self.obs,
        );
        forward(&mut self.backend, &self.obs)
    }

    /// [`Self::decide_in`] over the agent's views: each view's log-probabilities over the
    /// valid actions of each branch (softmax over the mask in that view) and its values are
    /// summed, the branch is chosen on the mean values and the action is the arg-max of the
    /// summed log-probabilities (the lowest bit among equals). The pack logits kept for
    /// [`Self::last_pack_logits`] are the summed log-probabilities at the valid bits
    /// (`f32::MIN` elsewhere).
    fn decide_over_views(
        &mut self,
        env: &PackUnpackEnv,
        pack_valid: bool,
        unpack_valid: bool,
    ) -> Result<Option<Decision>, ModelError> {
        let cfg = *env.config();
        let dims = self.dims;
        let space = self.space;
        let pack_mask = env.pack_mask();
        let unpack_mask = env.unpack_mask();
        let item = env.current().map(|c| c.item);
        let n_pack = if item.is_some() { pack_mask.count() } else { 0 };
        let n_all = n_pack + unpack_mask.count();
        self.acc.clear();
        self.acc.resize(n_all, 0.0);
        let (mut vp, mut vu) = (0.0f32, 0.0f32);
        // Each unpackable item's corner and footprint, the same in every view.
        let mut footprints = std::mem::take(&mut self.footprints);
        footprints.clear();
        for bit in unpack_mask.iter() {
            let (x, y) = ((bit / dims.w as usize) as u8, (bit % dims.w as usize) as u8);
            let b = env.bin();
            let s = b.item_at_corner(x, y).map(|i| b.items()[i].placement.size);
            footprints.push((x, y, s.map_or(1, |s| s.l), s.map_or(1, |s| s.w)));
        }
        for &f in self.frames {
            let mut mapped = std::mem::take(&mut self.mapped);
            mapped.clear();
            let h = self.run_frame(&cfg, f)?;
            let (pl, ul) = (h.pack, h.unpack);
            vp += h.pack_value;
            vu += h.unpack_value;
            if let Some(it) = item {
                for bit in pack_mask.iter() {
                    let o = bit / MAX_CELLS;
                    let c = bit % MAX_CELLS;
                    let (x, y) = ((c / dims.w as usize) as u8, (c % dims.w as usize) as u8);
                    let (fl, fw) = if o == 0 { (it.l, it.w) } else { (it.w, it.l) };
                    let fb = f.pack_bit(dims, o, x, y, fl, fw);
                    mapped.push(
                        pl.get(space.logit(Branch::Pack, fb))
                            .copied()
                            .unwrap_or(f32::MIN),
                    );
                }
            }
            for &(x, y, fl, fw) in &footprints {
                let (fx, fy, _, _) = f.corner(dims, x, y, fl, fw);
                let fb = f.dims(dims).index(fx as usize, fy as usize);
                mapped.push(ul.get(fb).copied().unwrap_or(f32::MIN));
            }
            for range in [0..n_pack, n_pack..n_all] {
                let part = &mapped[range.clone()];
                let max = part.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let lse = max + part.iter().map(|&v| (v - max).exp()).sum::<f32>().ln();
                for (a, &v) in self.acc[range].iter_mut().zip(part) {
                    *a += v - lse;
                }
            }
            self.mapped = mapped;
        }
        self.footprints = footprints;
        let k = self.frames.len() as f32;
        let (vp, vu) = (vp / k, vu / k);
        self.pack_logits.clear();
        self.pack_logits.resize(space.pack_actions(), f32::MIN);
        for (bit, &a) in pack_mask.iter().zip(&self.acc[..n_pack]) {
            if let Some(l) = self.pack_logits.get_mut(space.logit(Branch::Pack, bit)) {
                *l = a;
            }
        }
        let Some(branch) = choose_branch_with_margin(
            pack_valid && n_pack > 0,
            unpack_valid,
            vp,
            vu,
            self.unpack_margin,
        ) else {
            return Ok(None);
        };
        let (mask, acc): (&CellMask, &[f32]) = match branch {
            Branch::Pack => (pack_mask, &self.acc[..n_pack]),
            Branch::Unpack => (unpack_mask, &self.acc[n_pack..]),
        };
        let bit = if branch == Branch::Unpack && self.unpack == UnpackMode::Random {
            let k = self.rng.random_range(0..mask.count());
            mask.iter().nth(k)
        } else {
            let mut best: Option<(usize, f32)> = None;
            for (bit, &a) in mask.iter().zip(acc) {
                if best.is_none_or(|(_, v)| a > v) {
                    best = Some((bit, a));
                }
            }
            best.map(|(b, _)| b)
        };
        let Some(bit) = bit else { return Ok(None) };
        let action = match branch {
            Branch::Pack => pack_action_of_bit(dims, bit),
            Branch::Unpack => unpack_action_of_bit(dims, bit),
        };
        Ok(Some(Decision {
            action,
            branch,
            logit: space.logit(branch, bit),
            pack_value: vp,
            unpack_value: vu,
        }))
    }
}

/// What one forward pass gives: the two branches' logits and values.
struct Heads<'a> {
    pack: &'a [f32],
    pack_value: f32,
    unpack: &'a [f32],
    unpack_value: f32,
}

/// `backend` on `obs` (the model layout).
fn forward<'a>(backend: &'a mut Backend, obs: &[f32]) -> Result<Heads<'a>, ModelError> {
    Ok(match backend {
        Backend::Native { net, ws } => {
            let head = net.cfg.head();
            let out = net.forward(obs, 1, ws);
            Heads {
                pack: &out[head.pack.clone()],
                pack_value: out[head.pack_value],
                unpack: &out[head.unpack.clone()],
                unpack_value: out[head.unpack_value],
            }
        }
        Backend::Tract(t) => {
            let o = t.run(obs)?;
            Heads {
                pack: &o.pack_logits,
                pack_value: o.pack_value,
                unpack: &o.unpack_logits,
                unpack_value: o.unpack_value,
            }
        }
    })
}

/// Index drawn from a probability vector (sums to 1) with one uniform draw; the last positive
/// entry absorbs rounding.
pub fn sample_index(probs: &[f32], rng: &mut impl Rng) -> usize {
    let u: f32 = rng.random();
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            acc += p;
            last = i;
            if u < acc {
                return i;
            }
        }
    }
    last
}

impl Agent for PunAgent {
    fn name(&self) -> &str {
        &self.name
    }

    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        match self.decide(env) {
            Ok(d) => d.map(|d| d.action),
            Err(e) => {
                log::error!("PUN model failed: {e}");
                None
            }
        }
    }
}
