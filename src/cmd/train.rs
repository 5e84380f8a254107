//! `cell train`: A2C training of PUN on generated sequences, with periodic held-back evaluation,
//! checkpoints, resume, a CSV and a PNG learning curve, and ONNX export (f32 and int8) at the end.
//!
//! Files in `--out DIR`: `checkpoint.bin` (network, Adam, counters), `curve.csv`, `curve.png`
//! (grey: training episodes, blue: held-back evaluation, utilization against environment steps),
//! `pun.onnx`, `pun-int8.onnx`, `run.json` (settings, wall time, final evaluation).

use anyhow::{bail, Context};
use clap::Args;
use planner::dataset::DatasetKind;
use planner::mdp::{EnvConfig, PackUnpackEnv, RewardKind};
use planner::metrics::Summary;
use planner::pun::agent::PunAgent;
use planner::pun::checkpoint::{Checkpoint, Header};
use planner::pun::curve::{self, CurvePoint};
use planner::pun::net::N_TRUNK;
use planner::pun::onnx::{self, Calibration};
use planner::pun::train::{self, TrainConfig, Trainer};
use planner::Rule;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// data1 | data2 | data3 (generated training sequences of that distribution), or mix (the
    /// three in turn; held-back evaluation on all three).
    #[arg(long, default_value = "data1")]
    pub dataset: String,
    /// Buffer capacity B.
    #[arg(long, default_value_t = 12)]
    pub buffer: usize,
    /// Environment steps to train for.
    #[arg(long, default_value_t = 1_000_000)]
    pub steps: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from `OUT/checkpoint.bin`.
    #[arg(long)]
    pub resume: bool,
    /// Feasibility rule: code | paper | support:<threshold>.
    #[arg(long, default_value = "code")]
    pub rule: String,
    #[arg(long)]
    pub rotation: bool,
    /// Reward: wasted | wasted-delta | constant | final-volume | item-count | volume.
    #[arg(long, default_value = "wasted")]
    pub reward: String,
    /// Offer unpacking only when the current item fits nowhere.
    #[arg(long)]
    pub unpack_when_stuck: bool,
    /// How often one item may be unpacked in a bin (0: no limit). Default: as `cell eval` plays
    /// (2) with `--init`, no limit without it.
    #[arg(long)]
    pub max_unpacks_per_item: Option<u8>,
    /// How many items may be unpacked in a row for one stuck item. Default: as `cell eval` plays
    /// the network alone with `--init` (the depth its model records, else 2), 1 without it.
    /// Recorded in the exported model (`pun.env`).
    #[arg(long)]
    pub unpack_depth: Option<u8>,
    /// Cost of one unpack under `--reward volume`, as a fraction of the bin volume.
    #[arg(long, default_value_t = 0.0)]
    pub unpack_cost: f32,
    /// Weight α of the wasted-space ratio.
    #[arg(long, default_value_t = 0.5)]
    pub alpha: f32,
    /// Train without the heuristic action masks (physics only): PUN-no-constraint.
    #[arg(long)]
    pub no_heuristic_masks: bool,
    /// Trunk widths, five comma-separated numbers.
    #[arg(long, default_value = "128,128,128,128,128")]
    pub hidden: String,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f32,
    #[arg(long, default_value_t = 1e-4)]
    pub lr_final: f32,
    /// Parallel environments.
    #[arg(long, default_value_t = 10)]
    pub envs: usize,
    /// Rollout length per update (n of the n-step returns).
    #[arg(long, default_value_t = 5)]
    pub n_steps: usize,
    #[arg(long, default_value_t = 0.95)]
    pub gamma: f32,
    #[arg(long, default_value_t = 0.01)]
    pub entropy: f32,
    #[arg(long, default_value_t = 0.5)]
    pub value_coef: f32,
    /// Probability of taking the lower-valued branch while training.
    #[arg(long, default_value_t = 0.05)]
    pub branch_eps: f32,
    /// Evaluate (and checkpoint) every this many environment steps.
    #[arg(long, default_value_t = 50_000)]
    pub eval_every: u64,
    /// Held-back sequences per evaluation.
    #[arg(long, default_value_t = 100)]
    pub eval_seqs: usize,
    /// Behaviour-cloning steps before A2C: a heuristic teacher with greedy unpacking acts and
    /// the network learns to imitate it.
    #[arg(long, default_value_t = 0)]
    pub imitate_steps: u64,
    /// Teacher heuristic of the imitation phase (default per dataset: hm on DATA-1, floor on
    /// DATA-2, ems on DATA-3).
    #[arg(long)]
    pub teacher: Option<String>,
    /// Export the parameters of the best held-back evaluation instead of the last ones.
    #[arg(long)]
    pub export_best: bool,
    /// Stop cleanly after this many minutes of wall time (checkpoint and export included).
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Fine-tune a trained network instead of starting fresh: `shipped` (the embedded model of
    /// the dataset) or an ONNX file (f32). Its layout (trunk, cell convolution, derived planes)
    /// and the masks recorded in its `pun.env` are kept (`--hidden`, `--no-heuristic-masks` and
    /// `--unpack-when-stuck` are then ignored); a distilled network's critics predict the final
    /// utilization, which `--reward final-volume --gamma 1` trains them towards.
    #[arg(long)]
    pub init: Option<String>,
    /// Stop after this many environment steps (the learning rate still decays over `--steps`):
    /// a run stopped by `--max-minutes` is made again exactly by naming the step it stopped at.
    #[arg(long)]
    pub stop_at: Option<u64>,
    /// From this many environment steps on, keep the mean of the parameters at every evaluation
    /// (Polyak averaging of the noisy A2C iterates; kept in `OUT/average.bin` across resumes)
    /// and export that mean instead of the last (or best) parameters.
    #[arg(long)]
    pub average_from: Option<u64>,
}

/// The running sum of the parameters at the evaluations averaged so far (`--average-from`).
/// Sums in f64, in the order of the evaluations, so a resumed run averages to the same bits.
struct ParamAverage {
    sum: Vec<f64>,
    count: u64,
}

const AVERAGE_MAGIC: &[u8; 8] = b"PUNAVG01";

impl ParamAverage {
    fn new(n: usize) -> ParamAverage {
        ParamAverage {
            sum: vec![0.0; n],
            count: 0,
        }
    }

    fn add(&mut self, params: &[f32]) {
        for (s, &p) in self.sum.iter_mut().zip(params) {
            *s += f64::from(p);
        }
        self.count += 1;
    }

    /// The mean (`None` before the first evaluation averaged).
    fn mean(&self) -> Option<Vec<f32>> {
        (self.count > 0).then(|| {
            self.sum
                .iter()
                .map(|s| (s / self.count as f64) as f32)
                .collect()
        })
    }

    fn save(&self, path: &Path) -> anyhow::Result<()> {
        let mut b = Vec::with_capacity(16 + 8 * self.sum.len());
        b.extend_from_slice(AVERAGE_MAGIC);
        b.extend_from_slice(&self.count.to_le_bytes());
        for s in &self.sum {
            b.extend_from_slice(&s.to_le_bytes());
        }
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, b).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
    }

    fn load(path: &Path, n: usize) -> anyhow::Result<ParamAverage> {
        let b = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        if b.len() != 16 + 8 * n || &b[..8] != AVERAGE_MAGIC {
            bail!(
                "{} is not the parameter average of this network",
                path.display()
            );
        }
        let mut c = [0u8; 8];
        c.copy_from_slice(&b[8..16]);
        let sum = b[16..]
            .chunks_exact(8)
            .map(|w| {
                let mut x = [0u8; 8];
                x.copy_from_slice(w);
                f64::from_le_bytes(x)
            })
            .collect();
        Ok(ParamAverage {
            sum,
            count: u64::from_le_bytes(c),
        })
    }
}

/// The network and masks `--init` names.
fn init_net(
    init: &str,
    kind: DatasetKind,
    base: EnvConfig,
    depth: Option<u8>,
) -> anyhow::Result<(planner::pun::Net, EnvConfig)> {
    let bytes: std::borrow::Cow<'static, [u8]> = if init == "shipped" {
        // Under a rule with a network of its own that network, else the code-rule one.
        let (stem, b) =
            super::pun_eval::default_entry(Some(kind), false, base.rule).ok_or_else(|| {
                anyhow::anyhow!("--init shipped: no model embedded for {}", kind.name())
            })?;
        log::info!("--init shipped: the embedded {stem}.onnx");
        b.into()
    } else {
        std::fs::read(init)
            .with_context(|| format!("--init {init}"))?
            .into()
    };
    let net = onnx::import_f32(&bytes).map_err(|e| anyhow::anyhow!("--init {init}: {e}"))?;
    let env = match onnx::env_of(&bytes) {
        Some(t) => EnvConfig {
            heuristic_masks: t.heuristic_masks,
            unpack_when_stuck: t.unpack_when_stuck,
            swap_unpacks: t.swap_unpacks,
            // As `cell eval` plays the network alone (`base` holds the flag, else the default).
            unpack_depth: super::pun_eval::PunArgs {
                unpack_depth: depth,
                ..Default::default()
            }
            .depth_of_model(super::pun_eval::NETWORK_POLICY, Some(t)),
            ..base
        },
        // A first-generation model: trained under the heuristic masks.
        None => EnvConfig {
            heuristic_masks: true,
            unpack_when_stuck: false,
            swap_unpacks: 0,
            ..base
        },
    };
    if planner::pun::agent::model_buffer(&net.cfg, env.dims).is_none() {
        bail!("--init {init}: its inputs do not fit a {:?} bin", env.dims);
    }
    PunAgent::native(net.clone(), env.dims, env.rotation)
        .map_err(|e| anyhow::anyhow!("--init {init}: {e}"))?;
    Ok((net, env))
}

fn parse_hidden(s: &str) -> anyhow::Result<[usize; N_TRUNK]> {
    let v: Vec<usize> = s
        .split(',')
        .map(|t| t.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--hidden {s:?}"))?;
    if v.len() != N_TRUNK || v.contains(&0) {
        bail!("--hidden needs {N_TRUNK} positive widths, got {s:?}");
    }
    let mut out = [0; N_TRUNK];
    out.copy_from_slice(&v);
    Ok(out)
}

/// The MDP settings of a run.
pub fn env_config(args: &TrainArgs, kind: DatasetKind) -> anyhow::Result<EnvConfig> {
    let rule: Rule = args.rule.parse()?;
    let reward: RewardKind = args.reward.parse().map_err(anyhow::Error::msg)?;
    if args.buffer > planner::mdp::MAX_BUFFER {
        bail!("--buffer at most {}", planner::mdp::MAX_BUFFER);
    }
    // A fine-tuned network is trained in the MDP `cell eval` plays it in.
    let eval = super::pun_eval::PunArgs::default();
    let free = EnvConfig::default();
    let (per_item, depth) = if args.init.is_some() {
        (eval.max_unpacks_per_item, eval.depth())
    } else {
        (free.max_unpacks_per_item, free.unpack_depth)
    };
    let per_item = args.max_unpacks_per_item.unwrap_or(per_item);
    let depth = args.unpack_depth.unwrap_or(depth);
    if depth == 0 {
        bail!("--unpack-depth must be at least 1");
    }
    Ok(EnvConfig {
        rule,
        rotation: args.rotation,
        reward,
        alpha: args.alpha,
        heuristic_masks: !args.no_heuristic_masks,
        unpack_cost: args.unpack_cost,
        unpack_when_stuck: args.unpack_when_stuck,
        ..EnvConfig::dataset(kind, args.buffer)
    }
    .unpack_limits(per_item, depth))
}

fn run_spec(args: &TrainArgs) -> serde_json::Value {
    serde_json::json!({
        "dataset": args.dataset, "buffer": args.buffer, "seed": args.seed, "rule": args.rule,
        "rotation": args.rotation, "reward": args.reward, "alpha": args.alpha,
        "unpack_cost": args.unpack_cost, "unpack_when_stuck": args.unpack_when_stuck,
        "max_unpacks_per_item": args.max_unpacks_per_item, "unpack_depth": args.unpack_depth,
        "heuristic_masks": !args.no_heuristic_masks, "hidden": args.hidden, "lr": args.lr,
        "lr_final": args.lr_final, "envs": args.envs, "n_steps": args.n_steps,
        "gamma": args.gamma, "entropy": args.entropy, "value_coef": args.value_coef,
        "branch_eps": args.branch_eps, "steps": args.steps,
        "imitate_steps": args.imitate_steps, "teacher": args.teacher,
        "export_best": args.export_best, "init": args.init, "stop_at": args.stop_at,
        "average_from": args.average_from,
    })
}

fn checkpoint(t: &Trainer, args: &TrainArgs) -> Checkpoint {
    Checkpoint {
        header: Header {
            net: t.net.cfg.clone(),
            progress: t.progress.clone(),
            adam_t: t.adam.t,
            run: run_spec(args),
        },
        net: t.net.clone(),
        adam: t.adam.clone(),
    }
}

/// Observations of the states the arg-max policy visits on `n` calibration sequences (seeds
/// disjoint from training, the held-back set and the test sets).
pub fn calibration_states(
    net: &planner::pun::Net,
    env_cfg: EnvConfig,
    kind: DatasetKind,
    n: usize,
) -> anyhow::Result<Vec<f32>> {
    let mut agent = PunAgent::native(net.clone(), env_cfg.dims, env_cfg.rotation)?;
    let mut env = PackUnpackEnv::new(env_cfg);
    let mut states = Vec::new();
    let mut obs = vec![0.0; env.obs_len()];
    let mut model_obs = vec![0.0; net.cfg.obs_len];
    let model_b = planner::pun::agent::model_buffer(&net.cfg, env_cfg.dims)
        .ok_or_else(|| anyhow::anyhow!("the model's inputs do not fit a {:?} bin", env_cfg.dims))?;
    for seq in planner::dataset::generate_many(kind, env_cfg.dims, 2_000_000, n) {
        env.reset(seq);
        while !env.is_done() {
            env.observe(&mut obs);
            planner::pun::agent::adapt_observation(
                &obs,
                env_cfg.dims,
                env_cfg.buffer,
                model_b,
                net.cfg.derived,
                &mut model_obs,
            );
            states.extend_from_slice(&model_obs);
            let Some(d) = agent.decide(&env)? else { break };
            env.step(d.action)?;
        }
    }
    Ok(states)
}

fn export(t: &Trainer, kind: DatasetKind, out: &Path) -> anyhow::Result<()> {
    let env = onnx::ModelEnv {
        heuristic_masks: t.cfg.env.heuristic_masks,
        unpack_when_stuck: t.cfg.env.unpack_when_stuck,
        swap_unpacks: t.cfg.env.swap_unpacks,
        unpack_depth: t.cfg.env.unpack_depth,
        rule: onnx::ModelEnv::rule_field(t.cfg.env.rule),
    };
    let tag = |bytes: Vec<u8>| {
        onnx::with_env(&bytes, env).ok_or_else(|| anyhow::anyhow!("exported model does not decode"))
    };
    std::fs::write(out.join("pun.onnx"), tag(onnx::export_f32(&t.net))?)?;
    let (int8, _, _) = int8_export(&t.net, t.cfg.env, kind, CALIBRATION_SEQUENCES, Some(env))?;
    std::fs::write(out.join("pun-int8.onnx"), int8)?;
    Ok(())
}

/// Calibration sequences of an int8 export.
pub const CALIBRATION_SEQUENCES: usize = 50;

/// The int8 export of `net`, calibrated on the states of `n` calibration sequences
/// ([`calibration_states`]) under `env_cfg`, tagged with `env` if given; with its calibration and
/// the number of states it was calibrated on.
pub fn int8_export(
    net: &planner::pun::Net,
    env_cfg: EnvConfig,
    kind: DatasetKind,
    n: usize,
    env: Option<onnx::ModelEnv>,
) -> anyhow::Result<(Vec<u8>, Calibration, usize)> {
    let states = calibration_states(net, env_cfg, kind, n)?;
    let calib = Calibration::from_states(net, &states);
    let mut bytes = onnx::export_int8(net, &calib);
    if let Some(env) = env {
        bytes = onnx::with_env(&bytes, env)
            .ok_or_else(|| anyhow::anyhow!("exported model does not decode"))?;
    }
    Ok((bytes, calib, states.len() / net.cfg.obs_len.max(1)))
}

fn write_plot(out: &Path) -> anyhow::Result<()> {
    let png = learning_curve_png(&out.join("curve.csv"))?;
    std::fs::write(out.join("curve.png"), png)?;
    Ok(())
}

/// The learning-curve plot of a training run's `curve.csv`: training utilization (grey) and
/// held-back evaluation utilization (blue) against environment steps.
pub fn learning_curve_png(csv: &Path) -> anyhow::Result<Vec<u8>> {
    let pts = curve::read_csv(csv)?;
    let train: Vec<(f64, f64)> = pts
        .iter()
        .filter(|p| p.train_uti > 0.0)
        .map(|p| (p.env_steps as f64, p.train_uti))
        .collect();
    let eval: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| (p.env_steps as f64, p.eval_uti))
        .collect();
    let xmax = pts.iter().map(|p| p.env_steps).max().unwrap_or(1).max(1);
    let ticks: Vec<f64> = (0..=4).map(|k| (xmax * k / 4) as f64).collect();
    cell::plotting::plot_xy(
        &[(train, [150, 150, 150]), (eval, [30, 80, 220])],
        &ticks,
        (0.0, 1.0),
        &cell::plotting::Labels {
            title: "PUN training (A2C): utilization",
            x: "environment steps",
            y: "utilization (volume packed / bin)",
            legend: &["training episodes", "held-back evaluation"],
        },
    )
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let mix = args.dataset == "mix";
    let Some(kind) = DatasetKind::parse(if mix { "data1" } else { &args.dataset })
        .filter(|k| *k != DatasetKind::Rs)
    else {
        bail!("--dataset must be data1, data2, data3 or mix");
    };
    let mut env_cfg = env_config(&args, kind)?;
    let init = match &args.init {
        Some(i) if mix => bail!("--init {i}: not with --dataset mix"),
        Some(i) => {
            let (net, env) = init_net(i, kind, env_cfg, args.unpack_depth)?;
            env_cfg = env;
            Some(net)
        }
        None => None,
    };
    let mut cfg = TrainConfig::new(kind, env_cfg, args.seed, args.steps);
    if mix {
        cfg.mix = vec![DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3];
    }
    cfg.hidden = parse_hidden(&args.hidden)?;
    cfg.lr = args.lr;
    cfg.lr_final = args.lr_final;
    cfg.n_envs = args.envs.max(1);
    cfg.n_steps = args.n_steps.max(1);
    cfg.gamma = args.gamma;
    cfg.coefs.entropy = args.entropy;
    cfg.coefs.value = args.value_coef;
    cfg.branch_eps = args.branch_eps;
    cfg.imitate_steps = args.imitate_steps;
    if let Some(t) = &args.teacher {
        if planner::heuristics::by_name(t, 0, 1).is_none() {
            bail!(
                "--teacher {t:?}: not a heuristic ({})",
                planner::heuristics::NAMES.join(", ")
            );
        }
        cfg.teacher = Some(t.clone());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let ckpt_path = args.out.join("checkpoint.bin");
    let csv_path = args.out.join("curve.csv");
    let want = init
        .as_ref()
        .map_or_else(|| cfg.net_config(), |n| n.cfg.clone());
    let mut t = if args.resume {
        let c = Checkpoint::load(&ckpt_path)?;
        if c.header.net != want {
            bail!(
                "checkpoint network {:?} differs from the requested one",
                c.header.net
            );
        }
        log::info!(
            "resuming at update {} ({} env steps)",
            c.header.progress.updates,
            c.header.progress.env_steps
        );
        Trainer::with_state(cfg, c.net, c.adam, c.header.progress)
    } else {
        if csv_path.exists() {
            std::fs::remove_file(&csv_path)?;
        }
        match init {
            Some(net) => {
                let adam = planner::pun::optim::Adam::new(net.params.len());
                Trainer::with_state(cfg, net, adam, train::Progress::default())
            }
            None => Trainer::new(cfg),
        }
    };
    let held: Vec<planner::dataset::Sequence> = if mix {
        cfg_mix_held(&env_cfg, args.eval_seqs)
    } else {
        train::held_out(kind, &env_cfg, args.eval_seqs)
    };
    let start = Instant::now();
    let mut next_eval = if args.resume {
        t.progress.env_steps + args.eval_every
    } else {
        0
    };
    let mut recent: Vec<f64> = Vec::new();
    let mut last = train::UpdateStats::default();
    let deadline = args.max_minutes.map(|m| m * 60.0);
    let mut best: Option<(f64, planner::pun::net::Net)> = None;
    let avg_path = args.out.join("average.bin");
    let mut average = match args.average_from {
        Some(_) if args.resume && avg_path.exists() => {
            Some(ParamAverage::load(&avg_path, t.net.params.len())?)
        }
        Some(_) => Some(ParamAverage::new(t.net.params.len())),
        None => None,
    };
    let last_step = args.stop_at.map_or(args.steps, |s| s.min(args.steps));
    log::info!(
        "training PUN on {} B={} ({} parameters, {} envs × {} steps per update) for {} env steps",
        kind.name(),
        args.buffer,
        t.net.params.len(),
        t.cfg.n_envs,
        t.cfg.n_steps,
        args.steps
    );
    loop {
        let done = t.progress.env_steps >= last_step
            || deadline.is_some_and(|d| start.elapsed().as_secs_f64() >= d);
        if t.progress.env_steps >= next_eval || done {
            let s: Summary = t.evaluate(&held);
            let train_uti = if recent.is_empty() {
                0.0
            } else {
                recent.iter().sum::<f64>() / recent.len() as f64
            };
            let p = CurvePoint {
                updates: t.progress.updates,
                env_steps: t.progress.env_steps,
                episodes: t.progress.episodes,
                wall_s: start.elapsed().as_secs_f64(),
                train_uti,
                eval_uti: s.uti,
                eval_num: s.num,
                eval_unpacks: s.unpacks,
                loss: last_loss(&last),
                entropy: last.loss.entropy,
                lr: t.lr(),
            };
            eprintln!(
                "[{:>6.0}s] steps {:>9}/{} episodes {:>7}  train Uti {:.3}  held-out Uti {:.3} Num {:.1} unpacks {:.2}  entropy {:.3}",
                p.wall_s, p.env_steps, args.steps, p.episodes, p.train_uti, p.eval_uti,
                p.eval_num, p.eval_unpacks, p.entropy
            );
            if best.as_ref().is_none_or(|(u, _)| s.uti > *u) {
                best = Some((s.uti, t.net.clone()));
            }
            recent.clear();
            if let (Some(a), Some(from)) = (average.as_mut(), args.average_from) {
                if t.progress.env_steps >= from {
                    a.add(&t.net.params);
                    a.save(&avg_path)?;
                }
            }
            curve::append_csv(&csv_path, &[p])?;
            write_plot(&args.out)?;
            checkpoint(&t, &args).save(&ckpt_path)?;
            next_eval = t.progress.env_steps + args.eval_every;
        }
        if done {
            break;
        }
        last = t.update();
        recent.extend(t.take_finished().iter().map(|r| r.uti));
    }
    if let Some(mean) = average.as_ref().and_then(ParamAverage::mean) {
        log::info!(
            "exporting the mean of the parameters at {} evaluations",
            average.as_ref().map_or(0, |a| a.count)
        );
        t.net.params = mean;
    } else if args.export_best {
        if let Some((u, net)) = best {
            log::info!("exporting the best held-back parameters (Uti {u:.3})");
            t.net = net;
        }
    }
    export(&t, kind, &args.out)?;
    let final_eval = t.evaluate(&held);
    let wall = start.elapsed().as_secs_f64();
    let run = serde_json::json!({
        "settings": run_spec(&args),
        "wall_s": wall,
        "updates": t.progress.updates,
        "env_steps": t.progress.env_steps,
        "episodes": t.progress.episodes,
        "held_out": {"n": final_eval.n, "uti": final_eval.uti, "num": final_eval.num,
                     "sta": final_eval.sta, "unpacks": final_eval.unpacks},
    });
    std::fs::write(
        args.out.join("run.json"),
        serde_json::to_string_pretty(&run)?,
    )?;
    eprintln!(
        "done in {wall:.0}s: held-out Uti {:.3}; wrote {}/pun.onnx and pun-int8.onnx",
        final_eval.uti,
        args.out.display()
    );
    Ok(())
}

/// Held-back sequences of the three distributions, a third each.
fn cfg_mix_held(env: &EnvConfig, n: usize) -> Vec<planner::dataset::Sequence> {
    [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3]
        .iter()
        .flat_map(|k| train::held_out(*k, env, n.div_ceil(3)))
        .collect()
}

fn last_loss(s: &train::UpdateStats) -> f32 {
    s.loss.total
}
