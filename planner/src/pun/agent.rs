//! The PUN agent: observation and masks of the MDP in, an [`Action`] out.
//!
//! Decision rule (paper §3.1): both branches are evaluated; the behaviour is the branch with the
//! higher value (pack on ties); a branch with no valid action is never chosen, and with neither
//! valid the episode is over. Within the branch the position is the arg-max of the masked logits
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
use crate::world::geometry::BinDims;
use crate::world::heightmap::CellMask;

use super::features::{DerivedSets, UnpackView};
use super::infer::{ModelError, TractNet};
use super::loss::{masked_argmax, masked_softmax, ActionSpace, Branch};
use super::net::{Net, NetConfig, Workspace};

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

/// The behaviour of a state: the valid branch with the higher value (pack on ties).
pub fn choose_branch(pack_valid: bool, unpack_valid: bool, vp: f32, vu: f32) -> Option<Branch> {
    match (pack_valid, unpack_valid) {
        (true, true) => Some(if vu > vp {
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
    #[error(
        "model has {got} derived planes, not a count of placement (and unpack) planes for {orientations} orientation(s)"
    )]
    Derived { got: usize, orientations: usize },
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
        })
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
        Ok(match &mut self.backend {
            Backend::Native { net, ws } => {
                let head = net.cfg.head();
                let out = net.forward(&self.obs, 1, ws);
                (out[head.pack_value], out[head.unpack_value])
            }
            Backend::Tract(t) => {
                let o = t.run(&self.obs)?;
                (o.pack_value, o.unpack_value)
            }
        })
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
        let (pack_logits, vp, unpack_logits, vu): (&[f32], f32, &[f32], f32) =
            match &mut self.backend {
                Backend::Native { net, ws } => {
                    let head = net.cfg.head();
                    let out = net.forward(&self.obs, 1, ws);
                    (
                        &out[head.pack.clone()],
                        out[head.pack_value],
                        &out[head.unpack.clone()],
                        out[head.unpack_value],
                    )
                }
                Backend::Tract(t) => {
                    let o = t.run(&self.obs)?;
                    (
                        &o.pack_logits,
                        o.pack_value,
                        &o.unpack_logits,
                        o.unpack_value,
                    )
                }
            };
        self.pack_logits.clear();
        self.pack_logits.extend_from_slice(pack_logits);
        let Some(branch) = choose_branch(pack_valid, unpack_valid, vp, vu) else {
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
