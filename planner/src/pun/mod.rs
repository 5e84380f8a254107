//! PUN, the packing-and-unpacking network (Song et al.; `../shared/reference/pun-paper.txt`,
//! §3.1 and §4).
//!
//! * [`net`], [`loss`], [`optim`]: the two-branch network with a hand-written forward/backward,
//!   the actor-critic loss, Adam.
//! * [`train`]: A2C over the pack-and-unpack MDP ([`crate::mdp`]); [`checkpoint`], [`curve`].
//! * [`onnx`]: export of one file holding both branches, in f32 and int8.
//! * [`infer`]: tract inference with one optimized plan and one reusable state.
//! * [`qops`]: fused int8 dense and convolution ops for tract (the int8 files' fast path).
//! * [`agent`]: the decision rule, usable by `cell eval` and the controller's planner thread.
//! * [`search`]: PUN with a one-step lookahead through its critic.
//! * [`rollout`]: PUN improved by playing each candidate out with itself.
//! * [`distill`]: expert iteration, the network trained on what the search decides.
//! * [`features`]: placement planes, what packing the current item at each cell would do.

pub mod agent;
pub mod checkpoint;
pub mod curve;
pub mod distill;
pub mod features;
pub mod infer;
pub mod loss;
pub mod net;
pub mod onnx;
pub mod optim;
pub mod qops;
pub mod rollout;
pub mod rows;
pub mod search;
pub mod symmetry;
pub mod train;
pub mod value;

pub use agent::{AgentError, Decision, PunAgent, UnpackMode};
pub use infer::{HeadOutputs, ModelError, TractNet};
pub use loss::{ActionSpace, Branch, LossCoefs, Sample};
pub use net::{Net, NetConfig, Workspace};
pub use rollout::{RolloutAgent, RolloutSpec, ROLLOUT_POLICY};
pub use search::{ItemPrior, SearchAgent};

/// The policy name of PUN with the lookahead ([`search`]).
pub const SEARCH_POLICY: &str = "pun-search";

/// Whether `name` is a PUN policy: `pun`, `pun-search`, `pun-rollout`, `pun-random-unpack`,
/// `pun-pack-only`.
pub fn is_policy(name: &str) -> bool {
    UnpackMode::of_policy(name).is_some() || name == SEARCH_POLICY || name == ROLLOUT_POLICY
}
