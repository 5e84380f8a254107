//! The planner's front door: what plays a bin, parsed once from the names users type, and the
//! one constructor that turns it into an agent. `cell eval`, `cell run`, the soak and the
//! controller's planner thread all build their agents here.

use std::sync::Arc;

use crate::heuristics;
use crate::mdp::{Agent, EnvConfig, HeuristicAgent, UnpackRule};
use crate::pun::search::{Chain, ItemPrior, Scoring, SearchAgent};
use crate::pun::value::ValueModel;
use crate::pun::{PunAgent, RolloutAgent, RolloutSpec, UnpackMode, ROLLOUT_POLICY, SEARCH_POLICY};

/// An exported PUN model (ONNX, f32 or int8), shared by every agent built from it.
#[derive(Clone)]
pub struct ModelBytes(pub Arc<[u8]>);

impl std::fmt::Debug for ModelBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ModelBytes({} bytes)", self.0.len())
    }
}

impl From<&[u8]> for ModelBytes {
    fn from(b: &[u8]) -> Self {
        ModelBytes(Arc::from(b))
    }
}

/// The lookahead of `pun-search` ([`crate::pun::search`]).
#[derive(Clone, Debug)]
pub struct SearchSpec {
    pub k: usize,
    pub scoring: Scoring,
    pub prior: ItemPrior,
    /// A learned state value added to the room score, and its weight.
    pub value: Option<(ValueModel, f32)>,
    /// Weight of the wasted space after a placement, subtracted from its score.
    pub waste: f32,
    /// Proactive swaps and their margin (`None`: off).
    pub swap_margin: Option<f32>,
    /// What every unpack costs a plan ([`SearchAgent::with_unpack_cost`]; 0: nothing).
    pub unpack_cost: f32,
    /// The chain planner's budget and search.
    pub chain: Chain,
    /// The most work the chain planner spends in one decision
    /// ([`crate::pun::search::CHAIN_WORK`]'s units; `usize::MAX`: no cap; 0 stops it at
    /// its root).
    pub chain_work: usize,
    /// Heuristics whose placements the lookahead also tries (names of
    /// [`heuristics::by_name`]).
    pub helpers: Vec<String>,
}

impl SearchSpec {
    /// `pun` with this lookahead (its helpers seeded by `seed`).
    pub fn agent(
        &self,
        pun: PunAgent,
        seed: u64,
        min_item_side: u8,
    ) -> Result<SearchAgent, SpecError> {
        let mut helpers = Vec::with_capacity(self.helpers.len());
        for h in &self.helpers {
            let p = heuristics::by_name(h, seed, min_item_side)
                .ok_or_else(|| SpecError::UnknownHelper(h.clone()))?;
            helpers.push(HeuristicAgent::new(p, UnpackRule::None, seed));
        }
        let mut a = SearchAgent::new(pun, self.scoring, self.prior.clone(), self.k, helpers)
            .with_waste(self.waste)
            .with_chain(self.chain)
            .with_unpack_cost(self.unpack_cost)
            .with_chain_work(self.chain_work);
        if let Some(m) = self.swap_margin {
            a = a.with_swaps(m);
        }
        Ok(match &self.value {
            Some((m, w)) => a.with_value(m.clone(), *w),
            None => a,
        })
    }
}

/// Which kind of policy a name stands for, before its model and settings are known.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyKind {
    Heuristic,
    Pun(UnpackMode),
    Search,
    Rollout,
}

impl PolicyKind {
    /// `pun`, `pun-random-unpack`, `pun-pack-only`, `pun-search`, or a heuristic's name (checked
    /// when the agent is built).
    pub fn of(name: &str) -> PolicyKind {
        match UnpackMode::of_policy(name) {
            Some(m) => PolicyKind::Pun(m),
            None if name == SEARCH_POLICY => PolicyKind::Search,
            None if name == ROLLOUT_POLICY => PolicyKind::Rollout,
            None => PolicyKind::Heuristic,
        }
    }

    /// Whether it runs the PUN network (and so needs a model).
    pub fn is_pun(self) -> bool {
        self != PolicyKind::Heuristic
    }
}

/// What plays the bin.
#[derive(Clone, Debug)]
pub enum PolicySpec {
    /// A packing heuristic ([`heuristics::by_name`]) and its unpacking rule.
    Heuristic { name: String, unpack: UnpackRule },
    /// The PUN network alone, in one of its unpack modes.
    Pun {
        model: ModelBytes,
        mode: UnpackMode,
        /// Views of each state the network decides over ([`PunAgent::with_symmetries`]).
        views: usize,
        /// How much its unpack critic must beat its pack critic for it to unpack an item it
        /// could pack around ([`PunAgent::with_unpack_margin`]; 0: the paper's rule).
        unpack_margin: f32,
    },
    /// The PUN network with the lookahead.
    Search {
        model: ModelBytes,
        search: Box<SearchSpec>,
    },
    /// The PUN network improved by its own rollouts ([`crate::pun::rollout`]).
    Rollout {
        model: ModelBytes,
        rollout: RolloutSpec,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("unknown policy `{0}`")]
    UnknownPolicy(String),
    #[error("`{0}` is not a heuristic the lookahead can try")]
    UnknownHelper(String),
    #[error("policy `{0}` needs a PUN model")]
    NoModel(String),
    #[error("policy `{0}` needs its lookahead's settings")]
    NoSearch(String),
    #[error("policy `{0}` needs its rollouts' settings")]
    NoRollout(String),
    #[error("PUN model: {0}")]
    Model(String),
    #[error("policy `{0}` is not `pun-search`")]
    NotSearch(String),
}

impl PolicySpec {
    /// The spec a policy name stands for: a heuristic takes `unpack`, a PUN policy `model`,
    /// `pun-search` `model` and `search` as well.
    pub fn parse(
        name: &str,
        unpack: UnpackRule,
        model: Option<ModelBytes>,
        search: Option<SearchSpec>,
    ) -> Result<PolicySpec, SpecError> {
        Self::parse_with(name, unpack, model, search, None)
    }

    /// [`Self::parse`], with the rollouts' settings for `pun-rollout`.
    pub fn parse_with(
        name: &str,
        unpack: UnpackRule,
        model: Option<ModelBytes>,
        search: Option<SearchSpec>,
        rollout: Option<RolloutSpec>,
    ) -> Result<PolicySpec, SpecError> {
        let need_model = || model.clone().ok_or_else(|| SpecError::NoModel(name.into()));
        Ok(match PolicyKind::of(name) {
            PolicyKind::Heuristic => {
                if !heuristics::NAMES.contains(&name) {
                    return Err(SpecError::UnknownPolicy(name.into()));
                }
                PolicySpec::Heuristic {
                    name: name.into(),
                    unpack,
                }
            }
            PolicyKind::Pun(mode) => PolicySpec::Pun {
                model: need_model()?,
                mode,
                views: 1,
                unpack_margin: 0.0,
            },
            PolicyKind::Search => PolicySpec::Search {
                model: need_model()?,
                search: Box::new(search.ok_or_else(|| SpecError::NoSearch(name.into()))?),
            },
            PolicyKind::Rollout => PolicySpec::Rollout {
                model: need_model()?,
                rollout: rollout.ok_or_else(|| SpecError::NoRollout(name.into()))?,
            },
        })
    }

    /// The network alone over `views` views of each state (1, 2, 4 or 8; see
    /// [`PunAgent::with_symmetries`]); other policies are unchanged.
    pub fn with_views(mut self, n: usize) -> Self {
        if let PolicySpec::Pun { views, .. } = &mut self {
            *views = n;
        }
        self
    }

    /// The network alone with an unpack margin (see [`PunAgent::with_unpack_margin`]; checked
    /// when the agent is built); other policies are unchanged.
    pub fn with_unpack_margin(mut self, m: f32) -> Self {
        if let PolicySpec::Pun { unpack_margin, .. } = &mut self {
            *unpack_margin = m;
        }
        self
    }

    /// The name users type for it.
    pub fn name(&self) -> &str {
        match self {
            PolicySpec::Heuristic { name, .. } => name,
            PolicySpec::Pun { mode, .. } => mode.policy_name(),
            PolicySpec::Search { .. } => SEARCH_POLICY,
            PolicySpec::Rollout { .. } => ROLLOUT_POLICY,
        }
    }

    pub fn kind(&self) -> PolicyKind {
        PolicyKind::of(self.name())
    }

    /// The model, for a PUN policy.
    pub fn model(&self) -> Option<&ModelBytes> {
        match self {
            PolicySpec::Heuristic { .. } => None,
            PolicySpec::Pun { model, .. }
            | PolicySpec::Search { model, .. }
            | PolicySpec::Rollout { model, .. } => Some(model),
        }
    }

    /// The network alone, as this spec runs it (the search's own network for `pun-search`).
    pub fn pun_agent(&self, env: &EnvConfig, seed: u64) -> Result<Option<PunAgent>, SpecError> {
        let (model, mode, views, margin) = match self {
            PolicySpec::Heuristic { .. } => return Ok(None),
            PolicySpec::Pun {
                model,
                mode,
                views,
                unpack_margin,
            } => (model, *mode, *views, *unpack_margin),
            PolicySpec::Search { model, .. } | PolicySpec::Rollout { model, .. } => {
                (model, UnpackMode::Learned, 1, 0.0)
            }
        };
        let a = PunAgent::from_onnx(&model.0, env.dims, env.rotation)
            .map_err(|e| SpecError::Model(e.to_string()))?
            .with_symmetries(views)
            .and_then(|a| a.with_unpack_margin(margin))
            .map_err(|e| SpecError::Model(e.to_string()))?;
        Ok(Some(a.with_unpack_mode(mode, seed)))
    }

    /// The agent that plays under `env`, seeded by `seed`. For a PUN policy `env` must carry
    /// the masks the model was trained under (its `pun.env` metadata).
    pub fn agent(&self, env: &EnvConfig, seed: u64) -> Result<Box<dyn Agent>, SpecError> {
        match self {
            PolicySpec::Heuristic { name, unpack } => {
                let p = heuristics::by_name(name, seed, env.min_item_side)
                    .ok_or_else(|| SpecError::UnknownPolicy(name.clone()))?;
                Ok(Box::new(HeuristicAgent::new(p, *unpack, seed)))
            }
            PolicySpec::Pun { .. } => Ok(Box::new(self.pun_or_err(env, seed)?)),
            PolicySpec::Search { .. } => Ok(Box::new(self.search_agent(env, seed)?)),
            PolicySpec::Rollout { rollout, .. } => {
                let pun = self.pun_or_err(env, seed)?;
                Ok(Box::new(RolloutAgent::new(pun, rollout.clone(), seed)))
            }
        }
    }

    /// The lookahead itself, for a `pun-search` spec (the teacher of `cell distill` and
    /// `cell value`, which read its recordings and scored alternatives).
    pub fn search_agent(&self, env: &EnvConfig, seed: u64) -> Result<SearchAgent, SpecError> {
        match self {
            PolicySpec::Search { search, .. } => {
                let pun = self.pun_or_err(env, seed)?;
                search.agent(pun, seed, env.min_item_side)
            }
            _ => Err(SpecError::NotSearch(self.name().into())),
        }
    }

    fn pun_or_err(&self, env: &EnvConfig, seed: u64) -> Result<PunAgent, SpecError> {
        self.pun_agent(env, seed)?
            .ok_or_else(|| SpecError::NoModel(self.name().into()))
    }
}

/// The env a heuristic plays in, `cell eval`, `cell run` and the cell alike: greedy unpacking only ever
/// clears a stuck item's way, so it gets the stuck-only masks, which let it do so through
/// more than one unpack (`unpack_depth`).
pub fn heuristic_env(base: EnvConfig, unpack: UnpackRule) -> EnvConfig {
    EnvConfig {
        unpack_when_stuck: unpack == UnpackRule::Greedy,
        ..base
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_to_their_kinds_and_back() {
        assert_eq!(PolicyKind::of("pun"), PolicyKind::Pun(UnpackMode::Learned));
        assert_eq!(
            PolicyKind::of("pun-pack-only"),
            PolicyKind::Pun(UnpackMode::Never)
        );
        assert_eq!(PolicyKind::of("pun-search"), PolicyKind::Search);
        assert_eq!(PolicyKind::of("first-fit"), PolicyKind::Heuristic);
        let h = PolicySpec::parse("first-fit", UnpackRule::Greedy, None, None).expect("heuristic");
        assert_eq!(h.name(), "first-fit");
        assert!(h.model().is_none());
        assert!(matches!(
            PolicySpec::parse("no-such", UnpackRule::None, None, None),
            Err(SpecError::UnknownPolicy(_))
        ));
        assert!(matches!(
            PolicySpec::parse("pun", UnpackRule::None, None, None),
            Err(SpecError::NoModel(_))
        ));
        for name in UnpackMode::NAMES {
            let m = ModelBytes::from(&b"not onnx"[..]);
            let s = PolicySpec::parse(name, UnpackRule::None, Some(m), None).expect("pun");
            assert_eq!(s.name(), name);
            // The bytes are checked when the agent is built.
            assert!(matches!(
                s.agent(&EnvConfig::default(), 0),
                Err(SpecError::Model(_))
            ));
        }
        assert!(matches!(
            PolicySpec::parse(
                "pun-search",
                UnpackRule::None,
                Some(ModelBytes::from(&b""[..])),
                None
            ),
            Err(SpecError::NoSearch(_))
        ));
    }

    #[test]
    fn a_heuristic_spec_plays_like_the_heuristic_built_by_hand() {
        use crate::mdp::{run_episode, PackUnpackEnv};
        use crate::world::dataset::{self, DatasetKind};
        let env = EnvConfig {
            buffer: 2,
            ..EnvConfig::default()
        };
        let seq = dataset::generate(DatasetKind::Data2, env.dims, 4);
        let play = |a: &mut dyn Agent| {
            let mut e = PackUnpackEnv::new(env);
            e.reset(seq.clone());
            run_episode(&mut e, a).uti
        };
        let spec = PolicySpec::parse("first-fit", UnpackRule::Greedy, None, None).expect("spec");
        let mut a = spec.agent(&env, 3).expect("agent");
        let mut b = HeuristicAgent::new(
            heuristics::by_name("first-fit", 3, env.min_item_side).expect("first-fit"),
            UnpackRule::Greedy,
            3,
        );
        assert_eq!(play(a.as_mut()), play(&mut b));
    }
}
