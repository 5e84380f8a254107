//! PUN in `cell eval`: the model options, the embedded default models and the episode runner.
//!
//! Policy names: `pun` (the learned branches), `pun-random-unpack` (unpack positions uniform
//! among the masked candidates, the paper's PUN-random-unpacking), `pun-pack-only` (the packing
//! branch alone). Packing-only in the paper's sense is also `--buffer 0`; PUN without heuristic
//! masks and the reward variants are separately trained models passed with `--model`.
//!
//! Models: `--model PATH` loads an exported ONNX file (f32 or int8); without it the model
//! embedded by `build.rs` for the dataset is used (`models/pun-<dataset>.onnx`, or
//! `models/pun-<dataset>-int8.onnx` with `--quantized`; `models/pun.onnx` as the fallback).
//!
//! Why one long file (773 lines): the PUN options, every PUN policy's construction for `cell
//! eval` and its timed single-thread run; its tests are the last 70.

use anyhow::{anyhow, bail};
use clap::Args;
use planner::dataset::{DatasetKind, Sequence};
use planner::geometry::BinDims;
use planner::mdp::{run_episode, Agent as _, EnvConfig, PackUnpackEnv, UnpackRule};
use planner::metrics::EpisodeResult;
use planner::pun::onnx::ModelEnv;
use planner::pun::search::{default_chain, default_swap_margin, default_waste, Chain, ChainSearch};
use planner::pun::value::{ValueFile, ValueModel};
use planner::pun::{ItemPrior, PunAgent, SearchAgent, UnpackMode};
use planner::pun::{RolloutSpec, ROLLOUT_POLICY};
use planner::spec::{ModelBytes, PolicySpec, SearchSpec};
use planner::world::feasibility::Rule;
use rayon::prelude::*;
use std::path::PathBuf;

/// PUN options of `cell eval`.
#[derive(Args, Debug, Clone)]
pub struct PunArgs {
    /// PUN model file (ONNX from `cell train`); default: the embedded model for the dataset.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Use the int8 model (with --model, the file must be an int8 export).
    #[arg(long)]
    pub quantized: bool,
    /// Evaluate PUN without the heuristic action masks (physics masks only).
    #[arg(long)]
    pub no_heuristic_masks: bool,
    /// Offer PUN unpacking only when the current item fits nowhere (as the model was trained).
    #[arg(long)]
    pub unpack_when_stuck: bool,
    /// How often one item may be unpacked in a bin (0: no limit); ends pack/unpack cycles.
    /// Applies to every policy that unpacks (PUN and the heuristics' unpacking rules).
    #[arg(long, default_value_t = 2)]
    pub max_unpacks_per_item: u8,
    /// How many items may be unpacked in a row to make room for one stuck item (1: only one
    /// that frees it alone). Applies to PUN and to the heuristics' greedy unpacking. Default: 2, or
    /// for the network alone (`pun`) the depth its model records (`pun.env`).
    #[arg(long)]
    pub unpack_depth: Option<u8>,
    /// pun (the network alone): how many views of each state it decides over, their
    /// log-probabilities summed and values averaged: 1, 2 (the half turn), 4 (the bin's mirrors) or 8
    /// (and its transposes, square bins). Default: the dataset's
    /// (`planner::pun::symmetry::default_views`: 4 on DATA-1, else 1).
    #[arg(long)]
    pub views: Option<usize>,
    /// pun (the network alone): unpack an item it could pack around only when the unpack critic
    /// beats the pack critic by more than this (final utilization; 0: the paper's rule). Each
    /// unpack is two arm moves (`models/MODEL_CARD.md`, "An unpack margin for the network
    /// alone"). Default: the dataset's (`planner::pun::agent::default_unpack_margin`: 0.01 on
    /// DATA-1 and DATA-2 under the code rule, else 0).
    #[arg(long)]
    pub unpack_margin: Option<f32>,
    /// pun-search: placements from PUN's actor tried per packing decision.
    #[arg(long, default_value_t = 32)]
    pub search_k: usize,
    /// pun-search: how the state after a placement is scored: room (the next item's chance to
    /// fit, over the item prior), room-volume (its expected volume if it fits) or critic (PUN's
    /// pack critic).
    #[arg(long, default_value = "room")]
    pub search_score: String,
    /// pun-search: heuristics whose placements are tried too (comma-separated, e.g. floor,hm).
    #[arg(long, default_value = "")]
    pub search_with: String,
    /// pun-search: a learned state value (`cell value`) added to the room score; default: the
    /// embedded one for the dataset (`models/pun-<dataset>.pval`).
    #[arg(long)]
    pub value: Option<PathBuf>,
    /// pun-search: the weight of the value next to the room score.
    #[arg(long, default_value_t = planner::pun::search::VALUE_WEIGHT)]
    pub value_weight: f32,
    /// pun-search: no learned value (the room score alone).
    #[arg(long)]
    pub no_value: bool,
    /// pun-search: the next item's prior conditioned on the sequence's progress (volume seen,
    /// items to come), counted from this many generated sequences; 0: the plain item frequencies.
    #[arg(long, default_value_t = 0)]
    pub prior_cond: usize,
    /// pun-search: weight of the wasted space (r_w) after a placement, subtracted from its
    /// score; default: the dataset's (`planner::pun::search::default_waste`).
    #[arg(long)]
    pub waste_weight: Option<f32>,
    /// pun-search: the margin of a proactive swap. While the current item still fits, one item
    /// of the bin may be unpacked for it once (`EnvConfig::swap_unpacks`): when the best plan
    /// after the unpack (the item placed, then the unpacked one) scores this much more than the
    /// best direct placement. Default: the dataset's
    /// (`planner::pun::search::default_swap_margin`: 0.1 on DATA-1, 0.3 on DATA-2 and DATA-3).
    #[arg(long)]
    pub swap_margin: Option<f32>,
    /// pun-search: what every unpack costs a plan, in the plans' score units (the room left
    /// for the next item, about 1): the chain planner's plans and the proactive swaps lose this
    /// much per unpack, trading utilization for fewer arm moves (models/pareto-unpacks.png).
    /// (Not `cell train --unpack-cost`, the training reward's.)
    #[arg(long, default_value_t = 0.0)]
    pub unpack_cost: f32,
    /// pun-search: no proactive swaps (unpack only when the item is stuck).
    #[arg(long)]
    pub no_swaps: bool,
    /// pun-search: how many items one swap may set aside for an arriving item (1 to 3; the
    /// further unpacks are planned with the first).
    #[arg(long, default_value_t = planner::pun::search::SWAP_DEPTH)]
    pub swap_depth: u8,
    /// pun-search: node budget of the chain planner per decision (0: PUN decides chains).
    /// Default: the dataset's (`planner::pun::search::default_chain`: 100 on DATA-1, 400 on
    /// DATA-2, DATA-3 and RS).
    #[arg(long)]
    pub chain_nodes: Option<usize>,
    /// pun-search: the most work the chain planner spends in one decision, in placements
    /// scored (2 units against the item prior, 1 against one known item); 0: no limit but
    /// the node budget.
    #[arg(long, default_value_t = planner::pun::search::CHAIN_WORK)]
    pub chain_work: usize,
    /// pun-search: how the chain planner spends its budget: dfs (one depth-first pass) or lds
    /// (limited-discrepancy passes). Default: the dataset's (dfs on DATA-1, lds on DATA-2,
    /// DATA-3 and RS).
    #[arg(long)]
    pub chain_search: Option<ChainSearch>,
    /// pun-rollout: the network's best-rated placements tried beside its own action (every
    /// allowed unpack is tried too).
    #[arg(long, default_value_t = 4)]
    pub rollout_k: usize,
    /// pun-rollout: imagined continuations of the conveyor each candidate is played out on.
    #[arg(long, default_value_t = 2)]
    pub rollout_futures: usize,
    /// pun-rollout: how much better (mean final utilization) another candidate must play than
    /// the network's own action to be taken.
    #[arg(long, default_value_t = 0.0)]
    pub rollout_margin: f32,
}

/// The unpack depth of every policy whose model (if any) records none.
pub const DEFAULT_UNPACK_DEPTH: u8 = 2;

/// The network alone (arg-max over both branches): the policy that plays at its model's
/// recorded unpack depth.
pub const NETWORK_POLICY: &str = "pun";

impl PunArgs {
    /// [`PunArgs::unpack_depth`] as given, else [`DEFAULT_UNPACK_DEPTH`] (a model's own depth
    /// is applied by [`env_for_model`]).
    pub fn depth(&self) -> u8 {
        self.unpack_depth.unwrap_or(DEFAULT_UNPACK_DEPTH)
    }

    /// The unpack depth `policy` plays a model recording `trained` at: as given, else for the
    /// network alone (`pun`) the model's depth, else [`DEFAULT_UNPACK_DEPTH`]. The search keeps
    /// its own: its chain planner needs the deeper rule.
    pub fn depth_of_model(&self, policy: &str, trained: Option<ModelEnv>) -> u8 {
        match (self.unpack_depth, trained.map_or(0, |t| t.unpack_depth)) {
            (Some(d), _) => d,
            (None, d) if d > 0 && policy == NETWORK_POLICY => d,
            _ => DEFAULT_UNPACK_DEPTH,
        }
    }
}

impl Default for PunArgs {
    fn default() -> Self {
        PunArgs {
            model: None,
            quantized: false,
            no_heuristic_masks: false,
            unpack_when_stuck: false,
            max_unpacks_per_item: 2,
            unpack_depth: None,
            views: None,
            unpack_margin: None,
            search_k: 32,
            search_score: "room".into(),
            search_with: String::new(),
            value: None,
            value_weight: planner::pun::search::VALUE_WEIGHT,
            no_value: false,
            prior_cond: 0,
            waste_weight: None,
            swap_margin: None,
            unpack_cost: 0.0,
            no_swaps: false,
            swap_depth: planner::pun::search::SWAP_DEPTH,
            chain_nodes: None,
            chain_work: planner::pun::search::CHAIN_WORK,
            chain_search: None,
            rollout_k: 4,
            rollout_futures: 2,
            rollout_margin: 0.0,
        }
    }
}

/// Whether `name` is one of the PUN policies.
pub fn is_pun(name: &str) -> bool {
    planner::pun::is_policy(name)
}

/// The lookahead of `pun-search`: its item prior is the item distribution of 300 generated
/// sequences of the dataset (DATA-1 for a file of sequences or the real cell), its learned value
/// the one made for that dataset.
pub fn search_spec(
    args: &PunArgs,
    kind: Option<DatasetKind>,
    dims: BinDims,
) -> anyhow::Result<SearchSpec> {
    let kind = kind.unwrap_or(DatasetKind::Data1);
    Ok(SearchSpec {
        k: args.search_k,
        scoring: args.search_score.parse().map_err(anyhow::Error::msg)?,
        prior: if args.prior_cond > 0 {
            ItemPrior::generated_conditioned(kind, dims, 300, 64, args.prior_cond)
        } else {
            ItemPrior::generated(kind, dims, 300, 64)
        },
        value: value_model(args, kind, dims)?,
        waste: args.waste_weight.unwrap_or(default_waste(kind)),
        swap_margin: (!args.no_swaps)
            .then_some(args.swap_margin.unwrap_or(default_swap_margin(kind))),
        unpack_cost: if args.unpack_cost.is_finite() && args.unpack_cost >= 0.0 {
            args.unpack_cost
        } else {
            bail!("--unpack-cost {}: a finite number ≥ 0", args.unpack_cost)
        },
        chain_work: match args.chain_work {
            0 => usize::MAX,
            n => n,
        },
        chain: {
            let d = default_chain(kind);
            Chain {
                nodes: args.chain_nodes.unwrap_or(d.nodes),
                search: args.chain_search.unwrap_or(d.search),
            }
        },
        helpers: args
            .search_with
            .split(',')
            .filter(|h| !h.is_empty())
            .map(str::to_owned)
            .collect(),
    })
}

/// The rollouts of `pun-rollout`: their continuations are cut from generated sequences of the
/// dataset (DATA-1 for a file of sequences or the real cell).
pub fn rollout_spec(args: &PunArgs, kind: Option<DatasetKind>, dims: BinDims) -> RolloutSpec {
    let kind = kind.unwrap_or(DatasetKind::Data1);
    RolloutSpec {
        pack_k: args.rollout_k,
        futures: args.rollout_futures.max(1),
        margin: args.rollout_margin,
        bank: planner::dataset::generate_many(
            kind,
            dims,
            planner::pun::rollout::BANK_SEED,
            planner::pun::rollout::BANK_SIZE,
        )
        .into(),
    }
}

/// The learned value `args` name, or the embedded one for `kind`; none with `--no-value` or
/// when none was embedded. Its features follow the dataset's item prior, so a file made for
/// another dataset is refused.
pub fn value_model(
    args: &PunArgs,
    kind: DatasetKind,
    dims: BinDims,
) -> anyhow::Result<Option<(ValueModel, f32)>> {
    if args.no_value {
        return Ok(None);
    }
    let bytes: std::borrow::Cow<'static, [u8]> = match &args.value {
        Some(p) => std::fs::read(p)
            .map_err(|e| anyhow!("cannot read --value {}: {e}", p.display()))?
            .into(),
        None => match default_value(kind) {
            Some(b) => b.into(),
            None => return Ok(None),
        },
    };
    let file = ValueFile::from_bytes(&bytes).map_err(|e| anyhow!("value network: {e}"))?;
    if let Some(d) = file.meta.get("dataset").and_then(|d| d.as_str()) {
        if d != kind.name() {
            bail!(
                "the value network was made for {d}, the lookahead's item prior is {}",
                kind.name()
            );
        }
    }
    let model = ValueFile::model_from_bytes(&bytes, dims.cells())
        .map_err(|e| anyhow!("value network: {e}"))?;
    Ok(Some((model, args.value_weight)))
}

/// The value networks `build.rs` embedded: (file stem, bytes).
pub fn embedded_values() -> &'static [(&'static str, &'static [u8])] {
    include!(concat!(env!("OUT_DIR"), "/embedded_values.rs"))
}

/// The embedded value network for a dataset (`models/pun-<dataset>.pval`).
pub fn default_value(kind: DatasetKind) -> Option<&'static [u8]> {
    let name = format!("pun-{}", kind.name());
    embedded_values()
        .iter()
        .find(|(s, _)| *s == name)
        .map(|(_, b)| *b)
}

/// PUN with the lookahead (`pun-search`), built from the planner's spec as `cell eval` and
/// `cell run` build it.
pub fn search_agent(
    args: &PunArgs,
    kind: Option<DatasetKind>,
    env: &EnvConfig,
    seed: u64,
) -> anyhow::Result<SearchAgent> {
    let spec = eval_spec(planner::pun::SEARCH_POLICY, args, kind, env)?;
    Ok(spec.search_agent(env, seed)?)
}

/// The models `build.rs` embedded: (file stem, bytes).
pub fn embedded_models() -> &'static [(&'static str, &'static [u8])] {
    include!(concat!(env!("OUT_DIR"), "/embedded_models.rs"))
}

/// Bytes of the default model for a dataset.
pub fn default_model(
    kind: Option<DatasetKind>,
    quantized: bool,
    rule: Rule,
) -> Option<&'static [u8]> {
    default_entry(kind, quantized, rule).map(|(_, b)| b)
}

/// The default model for a dataset under `rule`, as (file stem, bytes): the dataset's network,
/// then (a file of sequences, the real cell) the DATA-1 one, which records its training masks,
/// then the first-generation `pun.onnx`; each under another rule than `code` first as the
/// network trained under that rule (`pun-data2-support-0.3.onnx` for `--rule support:0.3`), if
/// one is embedded.
pub fn default_entry(
    kind: Option<DatasetKind>,
    quantized: bool,
    rule: Rule,
) -> Option<(&'static str, &'static [u8])> {
    let suffix = if quantized { "-int8" } else { "" };
    let stems = kind
        .map(|k| format!("pun-{}", k.name()))
        .into_iter()
        .chain(std::iter::once("pun-data1".to_string()));
    let mut names = Vec::new();
    for stem in stems {
        if rule != Rule::Code {
            names.push(format!("{stem}-{}{suffix}", rule_tag(rule)));
        }
        names.push(format!("{stem}{suffix}"));
    }
    names.push(format!("pun{suffix}"));
    names
        .iter()
        .find_map(|n| embedded_models().iter().find(|(s, _)| s == n).copied())
}

/// `rule` as it appears in a model file's name: `support:0.3` is `support-0.3`.
pub fn rule_tag(rule: Rule) -> String {
    rule.to_string().replace(':', "-")
}

/// Loads the model `args` name as an agent.
pub fn load_agent(
    args: &PunArgs,
    kind: Option<DatasetKind>,
    env: &EnvConfig,
) -> anyhow::Result<PunAgent> {
    let bytes = model_bytes(args, kind, env.rule)?;
    let agent = PunAgent::from_onnx(&bytes, env.dims, env.rotation)?;
    if args.quantized && agent.name() != "pun-int8" {
        bail!("--quantized: the model is not an int8 export");
    }
    Ok(agent)
}

/// The unpack margin of the network alone (`--unpack-margin`, else the dataset's default under
/// `rule`): a finite number ≥ 0, and only for the learned unpack branch (`pun`); the other
/// policies play it at 0.
fn unpack_margin_of(
    args: &PunArgs,
    policy: &str,
    kind: Option<DatasetKind>,
    rule: Rule,
) -> anyhow::Result<f32> {
    let m = args
        .unpack_margin
        .unwrap_or(planner::pun::agent::default_unpack_margin(kind, rule));
    if !(m.is_finite() && m >= 0.0) {
        bail!("--unpack-margin {m}: a finite number ≥ 0");
    }
    Ok(
        if planner::pun::UnpackMode::of_policy(policy) == Some(planner::pun::UnpackMode::Learned) {
            m
        } else {
            0.0
        },
    )
}

/// The views the network alone decides over: `--views` (checked against the bin) or the
/// dataset's default.
fn views_of(args: &PunArgs, kind: Option<DatasetKind>, dims: BinDims) -> anyhow::Result<usize> {
    let n = args
        .views
        .unwrap_or(planner::pun::symmetry::default_views(kind));
    if planner::pun::symmetry::Frame::ensemble(n, dims).is_none() {
        bail!("--views {n}: 1, 2, 4 or (a square bin) 8");
    }
    Ok(n)
}

/// The bytes of the model `args` name (or the embedded default for `kind` under `rule`).
pub fn model_bytes(
    args: &PunArgs,
    kind: Option<DatasetKind>,
    rule: Rule,
) -> anyhow::Result<std::borrow::Cow<'static, [u8]>> {
    Ok(match &args.model {
        Some(p) => std::fs::read(p)
            .map_err(|e| anyhow!("cannot read --model {}: {e}", p.display()))?
            .into(),
        None => default_model(kind, args.quantized, rule)
            .ok_or_else(|| {
                anyhow!("no PUN model was embedded in this build (models/ is empty); pass --model")
            })?
            .into(),
    })
}

/// `base` with the masks the model was trained under (recorded in its `pun.env` metadata; a
/// model without it is a first-generation one, trained with the heuristic masks). The mask flags
/// can only narrow; the unpack depth is `policy`'s ([`PunArgs::depth_of_model`]).
pub fn env_for_model(bytes: &[u8], args: &PunArgs, policy: &str, base: EnvConfig) -> EnvConfig {
    let trained = planner::pun::onnx::env_of(bytes);
    let env = EnvConfig {
        heuristic_masks: !args.no_heuristic_masks && trained.is_none_or(|t| t.heuristic_masks),
        unpack_when_stuck: args.unpack_when_stuck || trained.is_some_and(|t| t.unpack_when_stuck),
        max_unpacks_per_item: args.max_unpacks_per_item,
        unpack_depth: args.depth_of_model(policy, trained),
        // A network distilled from a planner that swaps judges the swaps itself.
        swap_unpacks: if args.no_swaps {
            0
        } else {
            trained.map_or(base.swap_unpacks, |t| t.swap_unpacks.max(base.swap_unpacks))
        },
        ..base
    };

    if let Some(t) = trained {
        log::info!(
            "model trained with {t:?}: acting with heuristic_masks={} unpack_when_stuck={}",
            env.heuristic_masks,
            env.unpack_when_stuck
        );
    }
    let trained_rule = trained.map_or(Rule::Code, |t| t.trained_rule());
    if trained_rule != env.rule {
        log::warn!(
            "the model was trained under rule {trained_rule} and plays under rule {}: its masks \
             and placements were learned for the other rule",
            env.rule
        );
    }
    env
}

/// `env` as `pun-search` plays it: with proactive swaps offered unless `--no-swaps` (only under
/// stuck-only unpacking, which they extend).
pub fn search_env(args: &PunArgs, env: EnvConfig) -> EnvConfig {
    EnvConfig {
        swap_unpacks: if args.no_swaps || !env.unpack_when_stuck {
            0
        } else {
            args.swap_depth
                .clamp(1, planner::pun::search::MAX_SWAP as u8)
        },
        ..env
    }
}

/// The model and the MDP settings with which the cell's planner plays a PUN policy: the model
/// `args` name (or the embedded default for `kind`), checked to load, and `base` with its
/// training masks.
pub fn cell_model(
    args: &PunArgs,
    policy: &str,
    kind: Option<DatasetKind>,
    base: EnvConfig,
) -> anyhow::Result<(ModelBytes, EnvConfig)> {
    let bytes = model_bytes(args, kind, base.rule)?;
    let env = env_for_model(&bytes, args, policy, base);
    let agent = PunAgent::from_onnx(&bytes, env.dims, env.rotation)?;
    if args.quantized && agent.name() != "pun-int8" {
        bail!("--quantized: the model is not an int8 export");
    }
    Ok((ModelBytes::from(bytes.as_ref()), env))
}

/// The planner's spec of `policy` and the MDP settings it plays under, for `cell run --sim`
/// and `--config` alike: a PUN policy gets its model (checked to load) and, for `pun-search`,
/// the lookahead, and `base` with the model's training masks; a heuristic gets `base` as
/// [`planner::spec::heuristic_env`] makes it for its unpacking rule.
pub fn cell_planner(
    policy: &str,
    unpack: UnpackRule,
    args: &PunArgs,
    kind: Option<DatasetKind>,
    base: EnvConfig,
) -> anyhow::Result<(PolicySpec, EnvConfig)> {
    if !is_pun(policy) {
        let spec = PolicySpec::parse(policy, unpack, None, None)?;
        return Ok((spec, planner::spec::heuristic_env(base, unpack)));
    }
    let (model, env) = cell_model(args, policy, kind, base)?;
    let search = (policy == planner::pun::SEARCH_POLICY)
        .then(|| search_spec(args, kind, env.dims))
        .transpose()?;
    let env = if search.is_some() {
        search_env(args, env)
    } else {
        env
    };
    let rollout = (policy == ROLLOUT_POLICY).then(|| rollout_spec(args, kind, env.dims));
    let views = views_of(args, kind, env.dims)?;
    Ok((
        PolicySpec::parse_with(policy, unpack, Some(model), search, rollout)?
            .with_views(views)
            .with_unpack_margin(unpack_margin_of(args, policy, kind, env.rule)?),
        env,
    ))
}

/// The planner's spec of PUN variant `name` as `cell eval` plays it: the model `args` name (or
/// the embedded default for `kind`), checked to load, and for `pun-search` the lookahead.
fn eval_spec(
    name: &str,
    args: &PunArgs,
    kind: Option<DatasetKind>,
    env: &EnvConfig,
) -> anyhow::Result<PolicySpec> {
    // Fail early on a bad model (or a --quantized one that is not int8), before any worker.
    load_agent(args, kind, env)?;
    let model = ModelBytes::from(model_bytes(args, kind, env.rule)?.as_ref());
    let search = (name == planner::pun::SEARCH_POLICY)
        .then(|| search_spec(args, kind, env.dims))
        .transpose()?;
    let rollout = (name == ROLLOUT_POLICY).then(|| rollout_spec(args, kind, env.dims));
    let views = views_of(args, kind, env.dims)?;
    Ok(
        PolicySpec::parse_with(name, UnpackRule::None, Some(model), search, rollout)?
            .with_views(views)
            .with_unpack_margin(unpack_margin_of(args, name, kind, env.rule)?),
    )
}

/// Runs PUN variant `name` over every sequence on all cores; results in sequence order. Each
/// worker builds its own agent (one tract state) once, from the planner's spec; the
/// random-unpack variant is seeded per sequence.
pub fn evaluate(
    name: &str,
    seqs: &[Sequence],
    s: &super::episodes::EvalSettings,
    kind: Option<DatasetKind>,
    args: &PunArgs,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let (search, mode, env, spec) = prepared(name, s, kind, args)?;
    if search || name == ROLLOUT_POLICY {
        spec.agent(&env, s.seed)?;
        return seqs
            .par_iter()
            .map_init(
                || {
                    spec.agent(&env, s.seed)
                        .map(|a| (a, PackUnpackEnv::new(env)))
                },
                |state, seq| {
                    let (agent, e) = state.as_mut().map_err(|e| anyhow!("{e}"))?;
                    e.reset(seq.clone());
                    Ok(run_episode(e, agent.as_mut()))
                },
            )
            .collect();
    }
    seqs.par_iter()
        .enumerate()
        .map_init(
            || pun_of(&spec, &env, s.seed).map(|a| (a, PackUnpackEnv::new(env))),
            |state, (k, seq)| {
                let (agent, e) = state.as_mut().map_err(|e| anyhow!("{e}"))?;
                agent.set_unpack_mode(mode, s.seed.wrapping_add(k as u64));
                e.reset(seq.clone());
                Ok(run_episode(e, agent))
            },
        )
        .collect()
}

/// How long each decision of [`evaluate_timed`] took, and a digest of the actions taken (equal
/// digests: the same decisions, so a faster build can be checked to decide alike).
pub struct DecisionTimes {
    /// Nanoseconds per decision, in the order they were taken.
    pub ns: Vec<u64>,
    /// FNV-1a over every action of every episode, in order.
    pub digest: u64,
}

impl DecisionTimes {
    /// The p50, p99 and max of the decision times, in milliseconds (0 without decisions).
    pub fn quantiles_ms(&self) -> [f64; 3] {
        let mut t = self.ns.clone();
        t.sort_unstable();
        [0.5, 0.99, 1.0].map(|q| match t.len() {
            0 => 0.0,
            n => t[((n - 1) as f64 * q).round() as usize] as f64 / 1e6,
        })
    }
}

/// An agent whose every decision is timed and digested into [`DecisionTimes`].
struct Timed<'a> {
    agent: &'a mut dyn planner::mdp::Agent,
    times: &'a mut DecisionTimes,
}

impl planner::mdp::Agent for Timed<'_> {
    fn name(&self) -> &str {
        self.agent.name()
    }

    fn reset(&mut self, env: &PackUnpackEnv) {
        self.agent.reset(env);
    }

    fn act(&mut self, env: &PackUnpackEnv) -> Option<planner::mdp::Action> {
        let t = std::time::Instant::now();
        let a = self.agent.act(env);
        self.times.ns.push(t.elapsed().as_nanos() as u64);
        for b in a.map(action_bytes).into_iter().flatten() {
            self.times.digest = (self.times.digest ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
        a
    }
}

/// [`evaluate`] on the calling thread alone, one agent for every sequence, timing each
/// decision (`Agent::act`) with the monotonic clock.
pub fn evaluate_timed(
    name: &str,
    seqs: &[Sequence],
    s: &super::episodes::EvalSettings,
    kind: Option<DatasetKind>,
    args: &PunArgs,
) -> anyhow::Result<(Vec<EpisodeResult>, DecisionTimes)> {
    let (search, mode, env, spec) = prepared(name, s, kind, args)?;
    // The search (and rollouts) as one boxed agent; the network's variants seeded per sequence.
    let (mut boxed, mut pun) = if search || name == ROLLOUT_POLICY {
        (Some(spec.agent(&env, s.seed)?), None)
    } else {
        (None, Some(pun_of(&spec, &env, s.seed)?))
    };
    let mut e = PackUnpackEnv::new(env);
    let mut times = DecisionTimes {
        ns: Vec::new(),
        digest: 0xcbf2_9ce4_8422_2325,
    };
    let mut results = Vec::with_capacity(seqs.len());
    for (k, seq) in seqs.iter().enumerate() {
        let agent: &mut dyn planner::mdp::Agent = match (boxed.as_mut(), pun.as_mut()) {
            (Some(b), _) => b.as_mut(),
            (None, Some(p)) => {
                p.set_unpack_mode(mode, s.seed.wrapping_add(k as u64));
                p
            }
            (None, None) => bail!("no agent for {name}"),
        };
        e.reset(seq.clone());
        let mut timed = Timed {
            agent,
            times: &mut times,
        };
        results.push(run_episode(&mut e, &mut timed));
    }
    Ok((results, times))
}

/// An action as four bytes (kind, x, y, orientation) for [`DecisionTimes::digest`].
fn action_bytes(a: planner::mdp::Action) -> [u8; 4] {
    match a {
        planner::mdp::Action::Pack { x, y, o } => [0, x, y, o as u8],
        planner::mdp::Action::Unpack { x, y } => [1, x, y, 0],
    }
}

/// What [`evaluate`], [`evaluate_timed`] and [`final_bins`] play for PUN variant `name`:
/// whether it searches, its unpack mode, its env (with the search's swaps) and its spec.
fn prepared(
    name: &str,
    s: &super::episodes::EvalSettings,
    kind: Option<DatasetKind>,
    args: &PunArgs,
) -> anyhow::Result<(bool, UnpackMode, EnvConfig, PolicySpec)> {
    let (search, mode, env) = variant_env(name, s, kind, args)?;
    let env = if search { search_env(args, env) } else { env };
    let spec = eval_spec(name, args, kind, &env)?;
    Ok((search, mode, env, spec))
}

/// The network alone of a PUN spec.
fn pun_of(spec: &PolicySpec, env: &EnvConfig, seed: u64) -> anyhow::Result<PunAgent> {
    spec.pun_agent(env, seed)?
        .ok_or_else(|| anyhow!("{} is not a PUN policy", spec.name()))
}

/// PUN variant `name`: whether it searches, its unpack mode, and the environment it plays in
/// (under the masks its model records).
fn variant_env(
    name: &str,
    s: &super::episodes::EvalSettings,
    kind: Option<DatasetKind>,
    args: &PunArgs,
) -> anyhow::Result<(bool, UnpackMode, EnvConfig)> {
    let search = name == planner::pun::SEARCH_POLICY;
    let mode = match UnpackMode::of_policy(name) {
        Some(m) => m,
        None if search || name == ROLLOUT_POLICY => UnpackMode::Learned,
        None => bail!("unknown PUN variant {name:?}"),
    };
    let base = EnvConfig {
        rule: s.pack.rule,
        rotation: s.pack.rotation,
        ..EnvConfig::bins(s.pack.dims, s.buffer, s.min_side)
    };
    let env = match model_bytes(args, kind, base.rule) {
        Ok(b) => env_for_model(&b, args, name, base),
        Err(_) => base,
    };
    Ok((search, mode, env))
}

/// The first sequences played again one at a time by PUN variant `name` (as [`evaluate`]
/// plays them), for pictures: each result and final bin.
pub fn final_bins(
    name: &str,
    seqs: &[Sequence],
    s: &super::episodes::EvalSettings,
    kind: Option<DatasetKind>,
    args: &PunArgs,
) -> anyhow::Result<Vec<super::episodes::FinalBin>> {
    let (search, mode, env, spec) = prepared(name, s, kind, args)?;
    let mut out = Vec::with_capacity(seqs.len());
    if search {
        for seq in seqs {
            // A fresh agent per sequence, as each worker of `evaluate` starts one.
            let mut agent = spec.agent(&env, s.seed)?;
            let mut e = PackUnpackEnv::new(env);
            e.reset(seq.clone());
            let r = run_episode(&mut e, agent.as_mut());
            out.push(super::episodes::FinalBin::of(r, &e));
        }
        return Ok(out);
    }
    let mut agent = pun_of(&spec, &env, s.seed)?;
    let mut e = PackUnpackEnv::new(env);
    for (k, seq) in seqs.iter().enumerate() {
        agent.set_unpack_mode(mode, s.seed.wrapping_add(k as u64));
        e.reset(seq.clone());
        let r = run_episode(&mut e, &mut agent);
        out.push(super::episodes::FinalBin::of(r, &e));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every embedded file is a PUN export, and the default for each dataset is found.
    /// Also the real cell's default (no dataset) is a model that records its masks. A
    /// per-dataset model records the masks it was trained under, so `cell eval` and the cell use
    /// them (a model evaluated under other masks loses utilization silently).
    #[test]
    fn embedded_models_are_pun_exports_with_their_training_masks() {
        for (stem, bytes) in embedded_models() {
            assert!(
                planner::pun::onnx::config_of(bytes).is_some(),
                "{stem}: no PUN config"
            );
            if stem.starts_with("pun-data") {
                assert!(
                    planner::pun::onnx::env_of(bytes).is_some(),
                    "{stem}: no recorded training masks"
                );
            }
        }
        for k in [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3] {
            for q in [false, true] {
                // The models are committed: a build that embeds none is broken (a stale or
                // foreign build-script output), not a checkout without models.
                let bytes =
                    default_model(Some(k), q, Rule::Code).expect("the default model is embedded");
                let agent = PunAgent::from_onnx(bytes, planner::geometry::BinDims::STANDARD, false)
                    .expect("the default model loads");
                assert_eq!(agent.name() == "pun-int8", q, "{k:?} quantized={q}");
            }
        }
        let real = default_model(None, false, Rule::Code).expect("a default without a dataset");
        assert!(planner::pun::onnx::env_of(real).is_some());
    }

    /// Under `--rule support:0.3` each dataset picks the network fine-tuned under that rule
    /// (`pun-dataN-support-0.3[-int8].onnx`), which records the rule; under `code` the code-rule
    /// network, which records none; under a rule no network was trained for, the code-rule one.
    #[test]
    fn a_rule_picks_the_network_trained_under_it() {
        let support = Rule::Support(0.3);
        let mut named = 0;
        for (stem, bytes) in embedded_models() {
            let Some(base) = stem
                .strip_suffix("-support-0.3")
                .or_else(|| stem.strip_suffix("-support-0.3-int8"))
            else {
                continue;
            };
            named += 1;
            let rec = planner::pun::onnx::env_of(bytes).expect("records its masks");
            assert_eq!(rec.trained_rule(), support, "{stem}");
            let k = DatasetKind::parse(base.trim_start_matches("pun-")).expect("a dataset");
            let q = stem.ends_with("-int8");
            let picked = default_model(Some(k), q, support).expect("embedded");
            assert!(std::ptr::eq(picked, *bytes), "{stem} is not picked");
            let code = default_model(Some(k), q, Rule::Code).expect("embedded");
            assert!(!std::ptr::eq(code, *bytes));
            let code_env = planner::pun::onnx::env_of(code).expect("records its masks");
            assert_eq!(code_env.trained_rule(), Rule::Code, "{stem}'s code twin");
            let other = default_model(Some(k), q, Rule::Support(0.9)).expect("embedded");
            assert!(
                std::ptr::eq(other, code),
                "{stem}: support:0.9 falls back to code"
            );
        }
        // DATA-1, DATA-2 and DATA-3, f32 and int8.
        assert_eq!(named, 6, "networks trained under support:0.3 embedded");
        // A file of sequences (no dataset) under the rule: DATA-1's network trained under it.
        let d1 = default_model(Some(DatasetKind::Data1), false, support).expect("embedded");
        assert!(std::ptr::eq(
            default_model(None, false, support).expect("embedded"),
            d1
        ));
    }

    /// The network alone plays at the unpack depth its model records unless told otherwise;
    /// the search, and a model that records none, keep the default; the shipped DATA-2 network
    /// records depth 1 (chosen on held-back sequences), so `cell eval --policy pun` plays it so.
    #[test]
    fn the_network_alone_plays_at_its_models_unpack_depth() {
        let rec = ModelEnv {
            heuristic_masks: false,
            unpack_when_stuck: true,
            swap_unpacks: 2,
            unpack_depth: 1,
            rule: None,
        };
        let none = ModelEnv {
            unpack_depth: 0,
            ..rec
        };
        let d = PunArgs::default();
        let search = planner::pun::SEARCH_POLICY;
        assert_eq!(d.depth_of_model(NETWORK_POLICY, Some(rec)), 1);
        assert_eq!(d.depth_of_model(search, Some(rec)), DEFAULT_UNPACK_DEPTH);
        assert_eq!(
            d.depth_of_model(NETWORK_POLICY, Some(none)),
            DEFAULT_UNPACK_DEPTH
        );
        assert_eq!(d.depth_of_model(NETWORK_POLICY, None), DEFAULT_UNPACK_DEPTH);
        let given = PunArgs {
            unpack_depth: Some(3),
            ..PunArgs::default()
        };
        assert_eq!(given.depth_of_model(NETWORK_POLICY, Some(rec)), 3);
        assert_eq!(given.depth_of_model(search, None), 3);
        let base = EnvConfig::dataset(DatasetKind::Data2, 12);
        for q in [false, true] {
            let bytes = default_model(Some(DatasetKind::Data2), q, Rule::Code).expect("embedded");
            assert_eq!(
                env_for_model(bytes, &d, NETWORK_POLICY, base).unpack_depth,
                1
            );
            assert_eq!(env_for_model(bytes, &d, search, base).unpack_depth, 2);
        }
    }

    /// Every embedded value network loads for the standard bin and names the dataset it was
    /// made for; pun-search picks it up by default, leaves it out with `--no-value`, and refuses
    /// one made for another dataset's prior.
    #[test]
    fn embedded_values_load_and_match_their_dataset() {
        let dims = BinDims::STANDARD;
        assert!(!embedded_values().is_empty(), "no value network embedded");
        for (stem, bytes) in embedded_values() {
            let f = ValueFile::from_bytes(bytes).expect("a value file");
            let d = f.meta["dataset"].as_str().expect("its dataset");
            assert_eq!(*stem, format!("pun-{d}"));
            ValueFile::model_from_bytes(bytes, dims.cells()).expect("loads");
            let kind = DatasetKind::parse(d).expect("a dataset name");
            let args = PunArgs::default();
            assert!(value_model(&args, kind, dims).unwrap().is_some());
            let off = PunArgs {
                no_value: true,
                ..PunArgs::default()
            };
            assert!(value_model(&off, kind, dims).unwrap().is_none());
            let other = [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3]
                .into_iter()
                .find(|k| *k != kind)
                .unwrap();
            let dir = std::env::temp_dir().join(format!("cell-value-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let path = dir.join(format!("{stem}.pval"));
            std::fs::write(&path, bytes).unwrap();
            let foreign = PunArgs {
                value: Some(path.clone()),
                ..PunArgs::default()
            };
            let err = value_model(&foreign, other, dims).unwrap_err().to_string();
            assert!(err.contains("made for"), "{err}");
            let _ = std::fs::remove_file(&path);
        }
    }
}
