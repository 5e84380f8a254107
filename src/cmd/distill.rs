//! `cell distill`: expert iteration. PUN's network learns from `pun-search`
//! ([`planner::pun::distill`]): rounds of DAgger episodes labelled by the search, training on
//! every label so far, evaluation of the network alone on held-back generated sequences, the
//! best round kept. Every round checkpoints into `--out`; `--resume` continues a run there.
//!
//! Why one long file (793 lines): the CLI of one training procedure, its rounds, fit-only and
//! diagnosis modes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use clap::Args;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use planner::dataset::{self, DatasetKind};
use planner::mdp::{run_episode, EnvConfig, PackUnpackEnv};
use planner::metrics::Summary;
use planner::pun::distill::{self, FitConfig, Label, LabelFile, LabelLayout};
use planner::pun::optim::Adam;
use planner::pun::{onnx, Net, PunAgent};

use super::pun_eval::{self, PunArgs};

/// First seed of the distillation episodes (disjoint from the test set's `0..`, the trainer's
/// `1 << 40 ..` and the held-back `1 000 000 ..`).
pub const DISTILL_SEED: u64 = 3 << 40;
/// First seed of the held-back sequences a round is judged on.
pub const DISTILL_HELD_OUT: u64 = 6_000_000;

#[derive(Args, Debug)]
pub struct DistillArgs {
    /// data1, data2 or data3 (generated sequences).
    #[arg(long, default_value = "data2")]
    pub dataset: String,
    #[arg(long, default_value_t = 12)]
    pub buffer: usize,
    /// Rounds to reach (with --resume: in all, counting those done).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Episodes labelled per round.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// The teacher's share of the steps, per round (comma-separated; the last repeats).
    #[arg(long, default_value = "1.0,0.5,0.3")]
    pub teacher_share: String,
    /// Passes over the aggregated labels per round.
    #[arg(long, default_value_t = 4)]
    pub epochs: usize,
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f32,
    /// Held-back generated sequences the network alone is evaluated on after each round.
    #[arg(long, default_value_t = 100)]
    pub held_back: usize,
    /// The student's start: "shipped" (the embedded model of the dataset) or "fresh".
    #[arg(long, default_value = "shipped")]
    pub init: String,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The run's folder: labels.bin, net.ckpt, state.json, round-N.onnx, best.onnx, curve.csv/png.
    #[arg(long)]
    pub out: PathBuf,
    /// A new run starts with the labels of this file (another run's `labels.bin`, same layout).
    #[arg(long)]
    pub seed_labels: Option<PathBuf>,
    /// Continue the run in --out.
    #[arg(long)]
    pub resume: bool,
    /// No labelling: train a student from --init on the labels in --out for --epochs passes,
    /// judging it on the held-back sequences every --eval-every passes (for choosing the
    /// training settings; writes `fit-only.onnx`, the best of those judged).
    #[arg(long)]
    pub fit_only: bool,
    #[arg(long, default_value_t = 5)]
    pub eval_every: usize,
    /// With --fit-only: the learning rate falls linearly over the passes, to a tenth at the
    /// last (a step per --eval-every block).
    #[arg(long)]
    pub lr_decay: bool,
    /// Channels of a cell convolution beside the dense trunk (`planner::pun::net::CellConv`;
    /// 0: the MLP alone). With `--init shipped` the conv is added to the shipped MLP, starting
    /// at zero so the student starts as the shipped network.
    #[arg(long, default_value_t = 0)]
    pub conv: usize,
    /// The student also sees the placement planes (`planner::pun::features`: landing
    /// height, gap, support and contact of the current item at every cell). Added to a
    /// shipped network without them, they start with zero weights (it plays as shipped).
    #[arg(long)]
    pub placement_planes: bool,
    /// No training: plays the --held-back sequences with the steps shared between the
    /// teacher and the --init student in each of the ways of `distill::Mix` (teacher alone,
    /// student alone, teacher's branch with the student's cell, teacher's unpacks with the
    /// student's packs, the student's unpacks with the teacher's packs) and prints their
    /// figures: where the student loses to the teacher.
    #[arg(long)]
    pub diagnose: bool,
    /// The student also sees the unpack planes (`planner::pun::features::unpack_planes`: for
    /// every item it can unpack, its size, what lies under it and where the current item
    /// would land once it is out); needs --placement-planes. Added to a shipped network
    /// without them, they start with zero weights. Labels of a version-1 file carry no
    /// items and are left out of the fit.
    #[arg(long)]
    pub unpack_planes: bool,
    /// With the unpack planes, the swap planes too (`features::unpack_planes_at` level 2:
    /// where each item taken out could go back once the current item is in its corner).
    #[arg(long)]
    pub swap_planes: bool,
    /// Share of the actor's target spread over the alternatives the teacher scored for a label
    /// (its pack candidates, its first unpacks of a swap, the chain planner's first steps),
    /// weighted by `exp(−gap / --soft-temperature)` below the best (0: the teacher's action
    /// alone). The teacher keeps them whatever this says (label file version 3).
    #[arg(long, default_value_t = 0.0)]
    pub soft_weight: f32,
    #[arg(long, default_value_t = distill::SOFT_TEMPERATURE)]
    pub soft_temperature: f32,
    /// Show each label mirrored at random along x, y or both in every pass (the rules are
    /// symmetric: four labels for one; `planner::pun::distill::mirrored`).
    #[arg(long)]
    pub mirrors: bool,
    /// Trunk widths of a fresh student (comma-separated, five).
    #[arg(long)]
    pub hidden: Option<String>,
    /// Who labels the states: `pun-search` (the lookahead over the shipped network), or
    /// `pun-rollout` (the round's own student improved by its rollouts,
    /// `planner::pun::rollout`: every label is a choice the student can follow; its settings
    /// are `--rollout-k` and `--rollout-futures`).
    #[arg(long, default_value = planner::pun::SEARCH_POLICY)]
    pub teacher: String,
    /// The teacher's settings (pun-search's flags; defaults are the dataset's).
    #[command(flatten)]
    pub pun: PunArgs,
}

/// One round's figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RoundRecord {
    pub round: usize,
    pub teacher_share: f32,
    pub episodes: usize,
    /// Labels added this round and in all.
    pub new_labels: usize,
    pub labels: usize,
    /// Utilization of the DAgger episodes (mixed behaviour).
    pub behaviour_uti: f64,
    pub imitation: f32,
    pub agreement: f32,
    /// The network alone on the held-back sequences.
    pub held_uti: f64,
    pub held_num: f64,
    pub held_unpacks: f64,
    pub label_s: f64,
    pub fit_s: f64,
}

/// What `--resume` reads back.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunState {
    pub dataset: String,
    pub buffer: usize,
    pub seed: u64,
    pub rounds_done: usize,
    pub best_round: Option<usize>,
    /// The best round's figure (before the first round: the start's).
    pub best_uti: f64,
    /// The network alone before the first round.
    pub start_uti: f64,
    pub history: Vec<RoundRecord>,
    /// The teacher's policy name (runs before it was recorded: `pun-search`).
    #[serde(default = "search_teacher")]
    pub teacher: String,
}

fn search_teacher() -> String {
    planner::pun::SEARCH_POLICY.into()
}

fn shares(s: &str) -> anyhow::Result<Vec<f32>> {
    let v: Vec<f32> = s
        .split(',')
        .filter(|x| !x.trim().is_empty())
        .map(|x| x.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("--teacher-share: {e}"))?;
    if v.is_empty() || v.iter().any(|x| !(0.0..=1.0).contains(x)) {
        bail!("--teacher-share: shares between 0 and 1, comma-separated");
    }
    Ok(v)
}

/// The MDP both teacher and student play: the dataset's, with the shipped model's masks and
/// pun-search's swaps.
pub fn distill_env(kind: DatasetKind, buffer: usize, args: &PunArgs) -> anyhow::Result<EnvConfig> {
    let base = EnvConfig::dataset(kind, buffer);
    let bytes = pun_eval::model_bytes(args, Some(kind), base.rule)?;
    let env = pun_eval::env_for_model(&bytes, args, planner::pun::SEARCH_POLICY, base);
    Ok(pun_eval::search_env(args, env))
}

fn held_back(kind: DatasetKind, env: &EnvConfig, n: usize) -> Vec<dataset::Sequence> {
    dataset::generate_many(kind, env.dims, DISTILL_HELD_OUT, n)
}

/// The network alone (arg-max) on `seqs`, on all cores.
pub fn evaluate_alone(net: &Net, env: EnvConfig, seqs: &[dataset::Sequence]) -> Summary {
    let results: Vec<_> = seqs
        .par_iter()
        .map_init(
            || PunAgent::native(net.clone(), env.dims, env.rotation).ok(),
            |agent, seq| {
                let a = agent.as_mut()?;
                let mut e = PackUnpackEnv::new(env);
                e.reset(seq.clone());
                Some(run_episode(&mut e, a))
            },
        )
        .collect();
    Summary::of(&results.into_iter().flatten().collect::<Vec<_>>())
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(v)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn export(net: &Net, env: &EnvConfig) -> anyhow::Result<Vec<u8>> {
    let menv = onnx::ModelEnv {
        heuristic_masks: env.heuristic_masks,
        unpack_when_stuck: env.unpack_when_stuck,
        swap_unpacks: env.swap_unpacks,
        unpack_depth: 0,
        rule: onnx::ModelEnv::rule_field(env.rule),
    };
    onnx::with_env(&onnx::export_f32(net), menv).ok_or_else(|| anyhow!("export does not decode"))
}

fn save_net(path: &Path, net: &Net, adam: &Adam, rounds: usize) -> anyhow::Result<()> {
    let ck = planner::pun::checkpoint::Checkpoint {
        header: planner::pun::checkpoint::Header {
            net: net.cfg.clone(),
            progress: planner::pun::train::Progress {
                updates: rounds as u64,
                ..Default::default()
            },
            adam_t: adam.t,
            run: serde_json::json!({"distill_rounds": rounds}),
        },
        net: net.clone(),
        adam: adam.clone(),
    };
    ck.save(path).map_err(|e| anyhow!("{e}"))
}

fn curve_png(history: &[RoundRecord], start: f64, teacher: Option<f64>) -> anyhow::Result<Vec<u8>> {
    use cell::plotting::{plot_xy, Labels, PALETTE};
    let mut alone = vec![(0.0, start)];
    alone.extend(history.iter().map(|r| (r.round as f64, r.held_uti)));
    let agree: Vec<(f64, f64)> = history
        .iter()
        .map(|r| (r.round as f64, r.agreement as f64))
        .collect();
    let mut series = vec![(alone, PALETTE[0]), (agree, PALETTE[1])];
    if let Some(t) = teacher {
        series.push((vec![(0.0, t), (history.len().max(1) as f64, t)], PALETTE[6]));
    }
    let ticks: Vec<f64> = (0..=history.len()).map(|r| r as f64).collect();
    plot_xy(
        &series,
        &ticks,
        (0.4, 1.0),
        &Labels {
            title: "Expert iteration: the network alone by round",
            x: "round (0: the starting network)",
            y: "utilization / agreement (0-1)",
            legend: &[
                "network alone, held-back utilization",
                "agreement with the teacher",
                "teacher (pun-search)",
            ],
        },
    )
}

/// The student before the first round.
fn initial_net(
    args: &DistillArgs,
    kind: DatasetKind,
    layout: &LabelLayout,
    env: &EnvConfig,
) -> anyhow::Result<Net> {
    let hidden = match &args.hidden {
        None => planner::pun::NetConfig::DEFAULT_HIDDEN,
        Some(h) => {
            let v: Vec<usize> = h
                .split(',')
                .map(|x| x.trim().parse::<usize>())
                .collect::<Result<_, _>>()
                .map_err(|e| anyhow!("--hidden: {e}"))?;
            <[usize; planner::pun::net::N_TRUNK]>::try_from(v.as_slice())
                .ok()
                .filter(|w| w.iter().all(|&x| (1..=4096).contains(&x)))
                .ok_or_else(|| anyhow!("--hidden: five widths from 1 to 4096"))?
        }
    };
    let conv = (args.conv > 0).then_some(planner::pun::net::CellConv {
        channels: args.conv.min(256),
        l: env.dims.l as usize,
        w: env.dims.w as usize,
    });
    // The placement planes the student sees (0: the paper's observation).
    if (args.unpack_planes || args.swap_planes) && !args.placement_planes {
        bail!("--unpack-planes and --swap-planes need --placement-planes");
    }
    let derived = if args.placement_planes {
        planner::pun::features::DerivedSets {
            orientations: layout.orientations,
            unpack: if args.swap_planes {
                2
            } else {
                u8::from(args.unpack_planes)
            },
        }
        .len()
    } else {
        0
    };
    let net = match args.init.as_str() {
        "shipped" if args.hidden.is_none() => {
            let bytes = pun_eval::model_bytes(&args.pun, Some(kind), planner::Rule::Code)?;
            let mlp = onnx::import_f32(&bytes).map_err(|e| anyhow!("the shipped model: {e}"))?;
            let net = if conv.is_some() && mlp.cfg.conv.is_none() {
                let mut cfg = mlp.cfg.clone();
                cfg.conv = conv;
                let mut net = Net::new(cfg, args.seed);
                net.params[..mlp.params.len()].copy_from_slice(&mlp.params);
                net
            } else {
                mlp
            };
            // Placement planes added to a shipped network start with zero weights, so the
            // student starts as the shipped network.
            if derived > net.cfg.derived {
                net.with_derived(derived).ok_or_else(|| {
                    anyhow!("--placement-planes / --unpack-planes: cannot widen the shipped model")
                })?
            } else {
                net
            }
        }
        "shipped" => bail!("--hidden needs --init fresh"),
        "fresh" => Net::new(
            planner::pun::NetConfig {
                obs_len: layout.obs_len_with(derived),
                hidden,
                pack_actions: layout.orientations * env.dims.cells(),
                unpack_actions: env.dims.cells(),
                conv,
                derived,
            },
            args.seed,
        ),
        other => bail!("--init {other}: shipped or fresh"),
    };
    Ok(net)
}

/// The labels a student can learn from: all of them, or for a student with unpack planes
/// those that carry the items (a version-1 label does not).
fn usable<'a>(net: &Net, labels: &'a [Label]) -> std::borrow::Cow<'a, [Label]> {
    let unpack =
        planner::pun::features::DerivedSets::of(net.cfg.derived).is_some_and(|s| s.unpack > 0);
    if !unpack || labels.iter().all(|l| l.view.is_some()) {
        return std::borrow::Cow::Borrowed(labels);
    }
    let kept: Vec<Label> = labels
        .iter()
        .filter(|l| l.view.is_some())
        .cloned()
        .collect();
    log::warn!(
        "{} of {} labels carry no items (a version-1 file): left out of the fit",
        labels.len() - kept.len(),
        labels.len()
    );
    std::borrow::Cow::Owned(kept)
}

/// `--diagnose`.
fn diagnose(
    args: &DistillArgs,
    kind: DatasetKind,
    env: &EnvConfig,
    layout: &LabelLayout,
    held: &[dataset::Sequence],
) -> anyhow::Result<()> {
    let net = initial_net(args, kind, layout, env)?;
    pun_eval::search_agent(&args.pun, Some(kind), env, args.seed)?;
    let labels_path = args.out.join("labels.bin");
    if labels_path.exists() {
        let labels = LabelFile::read(&labels_path, layout).map_err(|e| anyhow!("{e}"))?;
        let labels = usable(&net, &labels);
        let st = distill::stats(&net, layout, &labels);
        println!(
            "on the {} labels of {}: imitation {:.3}, agreement {:.3}; branch {:.3}; \
             cell where the teacher packed {:.3}, where it unpacked ({:.0} % of the labels) {:.3} \
             (within a near tie of the teacher's scores {:.3})",
            labels.len(),
            labels_path.display(),
            st.imitation,
            st.agreement,
            st.branch_agreement,
            st.pack_action_agreement,
            100.0 * st.unpack_share,
            st.unpack_action_agreement,
            st.unpack_near_agreement
        );
    }
    println!(
        "{} held-back sequences, Uti / Num / unpacks, teacher's share of the steps",
        held.len()
    );
    for mix in distill::Mix::ALL {
        let t0 = Instant::now();
        let runs: Vec<(planner::metrics::EpisodeResult, f32)> = held
            .par_iter()
            .map_init(
                || {
                    let teacher = pun_eval::search_agent(&args.pun, Some(kind), env, args.seed);
                    let student = PunAgent::native(net.clone(), env.dims, env.rotation);
                    (teacher, student)
                },
                |(teacher, student), seq| {
                    let (Ok(teacher), Ok(student)) = (teacher.as_mut(), student.as_mut()) else {
                        return Err(anyhow!("cannot build the teacher or the student"));
                    };
                    let mut pe = PackUnpackEnv::new(*env);
                    pe.reset(seq.clone());
                    Ok(distill::mixed_episode(&mut pe, teacher, student, mix))
                },
            )
            .collect::<anyhow::Result<_>>()?;
        let results: Vec<_> = runs.iter().map(|r| r.0).collect();
        let share = runs.iter().map(|r| r.1 as f64).sum::<f64>() / runs.len().max(1) as f64;
        let s = Summary::of(&results);
        println!(
            "{:<38} {:.4} / {:.2} / {:.2}   teacher {:.2}   {:.0} s",
            mix.name(),
            s.uti,
            s.num,
            s.unpacks,
            share,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// `--fit-only`.
fn fit_only(
    args: &DistillArgs,
    env: &EnvConfig,
    layout: &LabelLayout,
    held: &[dataset::Sequence],
) -> anyhow::Result<()> {
    let kind = DatasetKind::parse(&args.dataset).ok_or_else(|| anyhow!("--dataset"))?;
    let labels =
        LabelFile::read(&args.out.join("labels.bin"), layout).map_err(|e| anyhow!("{e}"))?;
    let mut net = initial_net(args, kind, layout, env)?;
    if net.cfg.obs_len != layout.obs_len_with(net.cfg.derived) {
        bail!(
            "the student takes {} inputs, the labels give {}",
            net.cfg.obs_len,
            layout.obs_len_with(net.cfg.derived)
        );
    }
    let mut adam = Adam::new(net.params.len());
    let start = evaluate_alone(&net, *env, held);
    println!(
        "fit-only: {} labels, {} parameters; start {:.4}",
        labels.len(),
        net.params.len(),
        start.uti
    );
    let mut best = (start.uti, None);
    let mut done = 0;
    while done < args.epochs {
        let n = args.eval_every.max(1).min(args.epochs - done);
        let t = Instant::now();
        let lr = if args.lr_decay {
            args.lr * (1.0 - 0.9 * done as f32 / args.epochs.max(1) as f32)
        } else {
            args.lr
        };
        let fc = FitConfig {
            epochs: n,
            batch: args.batch,
            lr,
            seed: args.seed.wrapping_add(done as u64),
            soft_weight: args.soft_weight,
            soft_temperature: args.soft_temperature,
            mirrors: args.mirrors,
            ..FitConfig::default()
        };
        let labels = usable(&net, &labels);
        let losses = distill::fit(&mut net, &mut adam, layout, &labels, &fc);
        done += n;
        let st = distill::stats(&net, layout, &labels);
        let alone = evaluate_alone(&net, *env, held);
        println!(
            "fit-only: {done} passes ({:.0} s): loss {:.3}, imitation {:.3}, agreement {:.3} (branch {:.3}, pack cell {:.3}, unpack cell {:.3}, within a near tie {:.3}); network alone {:.4} / {:.2} / {:.2}",
            t.elapsed().as_secs_f64(),
            losses.last().map_or(0.0, |l| l.total),
            st.imitation,
            st.agreement,
            st.branch_agreement,
            st.pack_action_agreement,
            st.unpack_action_agreement,
            st.unpack_near_agreement,
            alone.uti,
            alone.num,
            alone.unpacks
        );
        if alone.uti > best.0 {
            best = (alone.uti, Some(done));
            std::fs::write(args.out.join("fit-only.onnx"), export(&net, env)?)?;
        }
    }
    println!("fit-only: best {:.4} after {:?} passes", best.0, best.1);
    Ok(())
}

pub fn run(args: DistillArgs) -> anyhow::Result<()> {
    let kind = DatasetKind::parse(&args.dataset)
        .ok_or_else(|| anyhow!("--dataset must be data1, data2 or data3"))?;
    if args.buffer == 0 || args.buffer > planner::mdp::MAX_BUFFER {
        bail!("--buffer between 1 and {}", planner::mdp::MAX_BUFFER);
    }
    if args.episodes == 0 || args.held_back == 0 {
        bail!("--episodes and --held-back must be positive");
    }
    let shares = shares(&args.teacher_share)?;
    let env = distill_env(kind, args.buffer, &args.pun)?;
    if args.mirrors && env.heuristic_masks {
        bail!("--mirrors: the heuristic masks favour the origin, a mirrored label is no label");
    }
    let layout = LabelLayout::of(&env);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let labels_path = args.out.join("labels.bin");
    let state_path = args.out.join("state.json");
    let ckpt_path = args.out.join("net.ckpt");
    let held = held_back(kind, &env, args.held_back);

    if args.fit_only {
        return fit_only(&args, &env, &layout, &held);
    }
    if args.diagnose {
        return diagnose(&args, kind, &env, &layout, &held);
    }
    let (mut net, mut adam, mut labels, mut state) = if args.resume {
        let st: RunState = serde_json::from_slice(
            &std::fs::read(&state_path)
                .with_context(|| format!("--resume: reading {}", state_path.display()))?,
        )
        .with_context(|| format!("--resume: {}", state_path.display()))?;
        if st.teacher != args.teacher {
            bail!(
                "--resume: {} was labelled by {}, not {}",
                args.out.display(),
                st.teacher,
                args.teacher
            );
        }
        if st.dataset != kind.name() || st.buffer != args.buffer || st.seed != args.seed {
            bail!(
                "--resume: {} is a run of {} B={} seed {}, not this one",
                args.out.display(),
                st.dataset,
                st.buffer,
                st.seed
            );
        }
        let ck = planner::pun::checkpoint::Checkpoint::load(&ckpt_path)
            .map_err(|e| anyhow!("--resume: {e}"))?;
        let labels = LabelFile::read(&labels_path, &layout).map_err(|e| anyhow!("{e}"))?;
        log::info!(
            "resuming after round {} with {} labels",
            st.rounds_done,
            labels.len()
        );
        (ck.net, ck.adam, labels, st)
    } else {
        let net = initial_net(&args, kind, &layout, &env)?;
        if net.cfg.obs_len != layout.obs_len_with(net.cfg.derived) {
            bail!(
                "the student takes {} inputs, B={} gives {}",
                net.cfg.obs_len,
                args.buffer,
                layout.obs_len_with(net.cfg.derived)
            );
        }
        let start = evaluate_alone(&net, env, &held);
        println!(
            "start: network alone on {} held-back sequences: {:.4} / {:.2} / {:.2}",
            held.len(),
            start.uti,
            start.num,
            start.unpacks
        );
        let adam = Adam::new(net.params.len());
        let st = RunState {
            dataset: kind.name().into(),
            buffer: args.buffer,
            seed: args.seed,
            rounds_done: 0,
            best_round: None,
            best_uti: start.uti,
            start_uti: start.uti,
            history: Vec::new(),
            teacher: args.teacher.clone(),
        };
        let labels = match &args.seed_labels {
            Some(p) => LabelFile::read(p, &layout).map_err(|e| anyhow!("--seed-labels: {e}"))?,
            None => Vec::new(),
        };
        (net, adam, labels, st)
    };
    let rollout = match args.teacher.as_str() {
        planner::pun::SEARCH_POLICY => false,
        planner::pun::ROLLOUT_POLICY => true,
        t => bail!("--teacher {t}: pun-search or pun-rollout"),
    };
    // Fail early on a teacher that does not load.
    if !rollout {
        pun_eval::search_agent(&args.pun, Some(kind), &env, args.seed)?;
    }
    let rollouts = rollout.then(|| pun_eval::rollout_spec(&args.pun, Some(kind), env.dims));

    while state.rounds_done < args.rounds {
        let round = state.rounds_done + 1;
        let share = shares[(round - 1).min(shares.len() - 1)];
        let t0 = Instant::now();
        let first = (state.rounds_done * args.episodes) as u64;
        let student_net = net.clone();
        // The rollout teacher plays the round's student through tract (its f32 export).
        let student_onnx = rollouts
            .as_ref()
            .map(|spec| export(&net, &env).map(|bytes| (bytes, spec)))
            .transpose()?;
        let teacher_of = || -> anyhow::Result<Box<dyn planner::mdp::Agent>> {
            Ok(match &student_onnx {
                Some((bytes, spec)) => Box::new(
                    planner::pun::RolloutAgent::new(
                        PunAgent::from_onnx(bytes, env.dims, env.rotation)?,
                        (*spec).clone(),
                        args.seed,
                    )
                    .keeping_alternatives(),
                ),
                None => Box::new(
                    pun_eval::search_agent(&args.pun, Some(kind), &env, args.seed)?
                        .keeping_alternatives(),
                ),
            })
        };
        let eps: Vec<distill::EpisodeLabels> = (0..args.episodes as u64)
            .into_par_iter()
            .map_init(
                || {
                    let teacher = teacher_of();
                    let student = PunAgent::native(student_net.clone(), env.dims, env.rotation);
                    (teacher, student)
                },
                |(teacher, student), k| {
                    let (Ok(teacher), Ok(student)) = (teacher.as_mut(), student.as_mut()) else {
                        return Err(anyhow!("cannot build the teacher or the student"));
                    };
                    let e = first + k;
                    let seed = DISTILL_SEED
                        .wrapping_add(args.seed.wrapping_shl(32))
                        .wrapping_add(e);
                    let mut pe = PackUnpackEnv::new(env);
                    pe.reset(dataset::generate(kind, env.dims, seed));
                    Ok(distill::dagger_episode(
                        &mut pe,
                        teacher.as_mut(),
                        student,
                        share,
                        seed,
                        e as u32,
                    ))
                },
            )
            .collect::<anyhow::Result<_>>()?;
        let label_s = t0.elapsed().as_secs_f64();
        let new: Vec<Label> = eps.iter().flat_map(|e| e.labels.iter().cloned()).collect();
        let behaviour_uti = eps.iter().map(|e| e.uti).sum::<f64>() / eps.len().max(1) as f64;
        let new_labels = new.len();
        let with_alternatives = new.iter().filter(|l| !l.soft.is_empty()).count();
        let unpacks_with = new
            .iter()
            .filter(|l| !l.soft.is_empty() && l.branch == planner::pun::loss::Branch::Unpack)
            .count();
        labels.extend(new);
        LabelFile::write(&labels_path, &layout, &labels).map_err(|e| anyhow!("{e}"))?;
        println!(
            "round {round}: {} episodes, teacher share {share}, behaviour uti {behaviour_uti:.4}, {new_labels} new labels ({with_alternatives} with scored alternatives, {unpacks_with} of them unpacks; {} in all, {} bytes each), {label_s:.0} s",
            eps.len(),
            labels.len(),
            layout.record_len()
        );
        let t1 = Instant::now();
        let fc = FitConfig {
            epochs: args.epochs,
            batch: args.batch,
            lr: args.lr,
            seed: args.seed.wrapping_add(round as u64),
            soft_weight: args.soft_weight,
            soft_temperature: args.soft_temperature,
            mirrors: args.mirrors,
            ..FitConfig::default()
        };
        let used = usable(&net, &labels);
        let losses = distill::fit(&mut net, &mut adam, &layout, &used, &fc);
        let st = distill::stats(&net, &layout, &used);
        let fit_s = t1.elapsed().as_secs_f64();
        let alone = evaluate_alone(&net, env, &held);
        println!(
            "round {round}: fit {fit_s:.0} s, losses {:?}, imitation {:.3}, agreement {:.3} (pack cell {:.3}, unpack cell {:.3}, within a near tie {:.3}, branch {:.3}); network alone held-back {:.4} / {:.2} / {:.2}",
            losses.iter().map(|l| (l.total * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            st.imitation,
            st.agreement,
            st.pack_action_agreement,
            st.unpack_action_agreement,
            st.unpack_near_agreement,
            st.branch_agreement,
            alone.uti,
            alone.num,
            alone.unpacks
        );
        let bytes = export(&net, &env)?;
        std::fs::write(args.out.join(format!("round-{round}.onnx")), &bytes)?;
        // The best round so far (the start is not a round: `best.onnx` is always a student).
        if state.best_round.is_none() || alone.uti > state.best_uti {
            state.best_uti = alone.uti;
            state.best_round = Some(round);
            std::fs::write(args.out.join("best.onnx"), &bytes)?;
        }
        state.history.push(RoundRecord {
            round,
            teacher_share: share,
            episodes: eps.len(),
            new_labels,
            labels: labels.len(),
            behaviour_uti,
            imitation: st.imitation,
            agreement: st.agreement,
            held_uti: alone.uti,
            held_num: alone.num,
            held_unpacks: alone.unpacks,
            label_s,
            fit_s,
        });
        state.rounds_done = round;
        save_net(&ckpt_path, &net, &adam, round)?;
        write_json(&state_path, &state)?;
        let mut csv = String::from("round,network_alone,agreement\n");
        csv.push_str(&format!("0,{:.4},\n", state.start_uti));
        for r in &state.history {
            csv.push_str(&format!(
                "{},{:.4},{:.4}\n",
                r.round, r.held_uti, r.agreement
            ));
        }
        std::fs::write(args.out.join("curve.csv"), csv)?;
        std::fs::write(
            args.out.join("curve.png"),
            curve_png(&state.history, state.start_uti, None)?,
        )?;
    }
    println!(
        "best: round {:?}, network alone held-back {:.4} (start {:.4})",
        state.best_round, state.best_uti, state.start_uti
    );
    Ok(())
}
