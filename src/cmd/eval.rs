//! `cell eval`: packing policies over benchmark sequences, in parallel and deterministically.

use anyhow::{bail, Context};
use clap::Args;
use planner::dataset::{self, DatasetKind, Sequence};
use planner::episode::{run_pack_only, PackSettings};
use planner::heuristics;
use planner::mdp::{run_episode, EnvConfig, HeuristicAgent, PackUnpackEnv, UnpackRule};
use planner::metrics::{EpisodeResult, Summary};
use planner::{BinDims, Rule};
use rayon::prelude::*;

pub use super::episodes::{EvalSettings, FinalBin};
use planner::spec::heuristic_env;
use std::sync::atomic::{AtomicUsize, Ordering};

#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Comma-separated policy names (random, first-fit, floor, column, dbl, hm, corner-point,
    /// extreme-point, ems).
    #[arg(long, default_value = "first-fit,floor,column,dbl,hm")]
    pub policy: String,
    /// data1 | data2 | data3 | rs | PATH to a dataset file.
    #[arg(long, default_value = "data2")]
    pub dataset: String,
    /// Number of sequences (the standard test set is the first 2000).
    #[arg(long, default_value_t = 2000)]
    pub limit: usize,
    /// Seed for generated sequences and random policies.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Feasibility rule: code | paper | support:<threshold>.
    #[arg(long, default_value = "code")]
    pub rule: String,
    /// Allow the horizontal swap of items.
    #[arg(long)]
    pub rotation: bool,
    /// One JSON object per policy and line instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Generate the sequences even if the released file exists.
    #[arg(long)]
    pub generated: bool,
    /// Buffer capacity B for unpacked items (0: pack only).
    #[arg(long, default_value_t = 0)]
    pub buffer: usize,
    /// Unpacking rule of the heuristic agents: none | random | greedy.
    #[arg(long, default_value = "none")]
    pub unpack: String,
    #[command(flatten)]
    pub pun: super::pun_eval::PunArgs,
    /// Write a 3-D picture of the final bin of the first `--pictures-n` sequences of each
    /// policy here (`POLICY-K.png`).
    #[arg(long, value_name = "DIR")]
    pub pictures: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 4)]
    pub pictures_n: usize,
    /// PUN policies: play every sequence on one thread and time each decision (p50 / p99 / max,
    /// with the CPU's name), with a digest of the actions taken (equal digests: the same
    /// decisions).
    #[arg(long)]
    pub decision_times: bool,
}

/// The sequences a `--dataset` value names, and the dataset's display name.
pub fn load_sequences(
    spec: &str,
    limit: usize,
    seed: u64,
    dims: BinDims,
    rotation: bool,
    force_generated: bool,
) -> anyhow::Result<(String, Option<DatasetKind>, Vec<Sequence>)> {
    if let Some(kind) = DatasetKind::parse(spec) {
        let file = (!force_generated)
            .then(|| kind.released_file().zip(dataset::shared_datasets_dir()))
            .flatten()
            .map(|(f, dir)| dir.join(f))
            .filter(|p| p.exists() && dims == BinDims::STANDARD);
        let seqs = match file {
            Some(path) => {
                let mut s = dataset::load(&path, dims, rotation)?;
                s.truncate(limit);
                s
            }
            None => {
                if kind.released_file().is_some() && !force_generated {
                    log::info!(
                        "{}: released file not found, generating sequences",
                        kind.name()
                    );
                }
                dataset::generate_many(kind, dims, seed, limit)
            }
        };
        return Ok((kind.name().to_string(), Some(kind), seqs));
    }
    let path = std::path::Path::new(spec);
    if !path.exists() {
        bail!("--dataset {spec:?}: not data1|data2|data3|rs and no such file");
    }
    let mut s = dataset::load(path, dims, rotation).with_context(|| format!("loading {spec}"))?;
    s.truncate(limit);
    Ok((spec.to_string(), None, s))
}

/// PUN paper Table 1 (Uti on DATA-1 / DATA-2 / DATA-3), where the paper has the heuristic.
fn paper_figure(policy: &str, kind: Option<DatasetKind>) -> Option<f64> {
    let col = match kind? {
        DatasetKind::Data1 => 0,
        DatasetKind::Data2 => 1,
        DatasetKind::Data3 => 2,
        DatasetKind::Rs => return None,
    };
    let row: [f64; 3] = match policy {
        "random" => [0.363, 0.348, 0.366],
        "column" => [0.629, 0.566, 0.571],
        "floor" => [0.634, 0.557, 0.568],
        "first-fit" => [0.611, 0.571, 0.572],
        "corner-point" => [0.662, 0.654, 0.641],
        "extreme-point" => [0.667, 0.584, 0.586],
        "ems" => [0.669, 0.652, 0.649],
        "pun" => [0.855, 0.826, 0.830],
        _ => return None,
    };
    Some(row[col])
}

/// The environment a heuristic plays every sequence of an evaluation in.
fn settings_env(s: &EvalSettings) -> EnvConfig {
    let cfg = EnvConfig {
        rule: s.pack.rule,
        rotation: s.pack.rotation,
        heuristic_masks: false,
        ..EnvConfig::bins(s.pack.dims, s.buffer, s.min_side)
    }
    .unpack_limits(s.max_unpacks_per_item, s.unpack_depth);
    heuristic_env(cfg, s.unpack)
}

/// Sequence `k` played by heuristic `name` (checked by the caller): its result and final bin.
fn play_heuristic(
    name: &str,
    env: &mut PackUnpackEnv,
    k: usize,
    seq: &Sequence,
    s: &EvalSettings,
) -> FinalBin {
    let seed = s.seed.wrapping_add(k as u64);
    let policy = heuristics::by_name(name, seed, s.min_side).expect("policy name checked above");
    if s.buffer == 0 && s.unpack == UnpackRule::None {
        let mut policy = policy;
        let (result, bin) = run_pack_only(policy.as_mut(), seq, s.pack);
        FinalBin {
            result,
            repacked: vec![false; bin.items().len()],
            bin,
            buffer: Vec::new(),
        }
    } else {
        env.reset(seq.clone());
        let mut agent = HeuristicAgent::new(policy, s.unpack, seed);
        let r = run_episode(env, &mut agent);
        FinalBin::of(r, env)
    }
}

/// The first sequences played again one at a time by heuristic `name`, for pictures.
pub fn final_bins(name: &str, seqs: &[Sequence], s: EvalSettings) -> anyhow::Result<Vec<FinalBin>> {
    if heuristics::by_name(name, 0, 1).is_none() {
        bail!("unknown policy {name:?}");
    }
    let mut env = PackUnpackEnv::new(settings_env(&s));
    Ok(seqs
        .iter()
        .enumerate()
        .map(|(k, seq)| play_heuristic(name, &mut env, k, seq, &s))
        .collect())
}

/// Runs `policy` over every sequence on all cores; results are in sequence order whatever the
/// thread count, and random choices are seeded per sequence.
///
/// With `buffer = 0` and no unpacking this is the pack-only episode of the foundation; otherwise
/// the heuristic packs and the unpacking rule acts in the pack-and-unpack MDP (physics masks
/// only, so the heuristic sees every feasible placement).
pub fn evaluate(
    name: &str,
    seqs: &[Sequence],
    s: EvalSettings,
    progress: &AtomicUsize,
) -> anyhow::Result<Vec<EpisodeResult>> {
    if heuristics::by_name(name, 0, 1).is_none() {
        bail!(
            "unknown policy {name:?}; known: {}",
            heuristics::NAMES.join(", ")
        );
    }
    let total = seqs.len();
    let cfg = settings_env(&s);
    Ok(seqs
        .par_iter()
        .enumerate()
        .map_init(
            || PackUnpackEnv::new(cfg),
            |env, (k, seq)| {
                let r = play_heuristic(name, env, k, seq, &s).result;
                let done = progress.fetch_add(1, Ordering::Relaxed) + 1;
                if total >= 1000 && done.is_multiple_of((total / 4).max(1)) {
                    eprintln!("  {name}: {done}/{total} sequences");
                }
                r
            },
        )
        .collect())
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let rule: Rule = args.rule.parse()?;
    let unpack: UnpackRule = args.unpack.parse().map_err(anyhow::Error::msg)?;
    let settings = PackSettings {
        dims: BinDims::STANDARD,
        rule,
        rotation: args.rotation,
    };
    let (ds_name, kind, seqs) = load_sequences(
        &args.dataset,
        args.limit,
        args.seed,
        settings.dims,
        args.rotation,
        args.generated,
    )?;
    let min_side = seqs
        .iter()
        .flatten()
        .map(|i| i.min_side())
        .min()
        .unwrap_or(1);
    if !args.json {
        println!(
            "dataset {ds_name}: {} sequences, rule {rule}, rotation {}, buffer {}, unpack {}",
            seqs.len(),
            if args.rotation { "on" } else { "off" },
            args.buffer,
            args.unpack
        );
        println!(
            "{:<14} {:>6} {:>6} {:>6} {:>8}   {:>9}",
            "policy", "Uti", "Num", "Sta", "unpacks", "paper Uti"
        );
    }
    for name in args
        .policy
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
    {
        let progress = AtomicUsize::new(0);
        let es = EvalSettings {
            pack: settings,
            buffer: args.buffer,
            unpack,
            seed: args.seed,
            min_side,
            max_unpacks_per_item: args.pun.max_unpacks_per_item,
            unpack_depth: args.pun.depth(),
        };
        let started = std::time::Instant::now();
        let mut times = None;
        let results = if super::pun_eval::is_pun(name) && args.decision_times {
            let (r, t) = super::pun_eval::evaluate_timed(name, &seqs, &es, kind, &args.pun)?;
            times = Some(t);
            r
        } else if super::pun_eval::is_pun(name) {
            super::pun_eval::evaluate(name, &seqs, &es, kind, &args.pun)?
        } else {
            evaluate(name, &seqs, es, &progress)?
        };
        if let Some(dir) = &args.pictures {
            let first = &seqs[..args.pictures_n.min(seqs.len())];
            let bins = if super::pun_eval::is_pun(name) {
                super::pun_eval::final_bins(name, first, &es, kind, &args.pun)?
            } else {
                final_bins(name, first, es)?
            };
            write_pictures(dir, &ds_name, name, first, &bins)?;
        }
        let wall = started.elapsed().as_secs_f64();
        let s = Summary::of(&results);
        if args.json {
            let mut obj = serde_json::json!({
                "policy": name, "dataset": ds_name, "n": s.n,
                "uti": s.uti, "num": s.num, "sta": s.sta,
                "buffer": args.buffer, "unpack": args.unpack, "unpacks": s.unpacks,
            });
            if let Some(t) = &times {
                let [p50, p99, max] = t.quantiles_ms();
                obj["decisions"] = t.ns.len().into();
                obj["p50_ms"] = p50.into();
                obj["p99_ms"] = p99.into();
                obj["max_ms"] = max.into();
                obj["digest"] = format!("{:016x}", t.digest).into();
                obj["wall_s"] = wall.into();
                obj["cpu"] = super::bench::cpu_name().into();
            }
            println!("{obj}");
        } else {
            let paper = paper_figure(name, kind)
                .map(|v| format!("{v:.3}"))
                .unwrap_or_else(|| "-".into());
            println!(
                "{:<14} {:>6.3} {:>6.2} {:>6.3} {:>8.2}   {:>9}",
                name, s.uti, s.num, s.sta, s.unpacks, paper
            );
            if let Some(t) = &times {
                let [p50, p99, max] = t.quantiles_ms();
                println!(
                    "  {} decisions on one thread of {}: p50 {p50:.2} ms, p99 {p99:.2} ms, max {max:.2} ms; {wall:.1} s; actions digest {:016x}",
                    t.ns.len(),
                    super::bench::cpu_name(),
                    t.digest
                );
            }
        }
    }
    Ok(())
}

/// `POLICY-K.png` for each final bin: boxes coloured by their place in the sequence.
fn write_pictures(
    dir: &std::path::Path,
    dataset: &str,
    policy: &str,
    seqs: &[Sequence],
    bins: &[FinalBin],
) -> anyhow::Result<()> {
    use cell::pictures::{png, ramp, Box3, Picture};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (k, (fb, seq)) in bins.iter().zip(seqs).enumerate() {
        let (r, bin, repacked) = (&fb.result, &fb.bin, &fb.repacked);
        let last = seq.len().saturating_sub(1).max(1) as f64;
        let boxes: Vec<Box3> = bin
            .items()
            .iter()
            .enumerate()
            .map(|(i, it)| {
                let p = it.placement;
                Box3 {
                    at: [p.x, p.y, p.z],
                    size: [p.size.l, p.size.w, p.size.h],
                    colour: ramp(f64::from(it.seq) / last),
                    // Unpacked and packed again: outlined in white, as in `cell run --out`.
                    outline: repacked
                        .get(i)
                        .copied()
                        .unwrap_or(false)
                        .then_some([255, 255, 255]),
                }
            })
            .collect();
        let buffer: Vec<Box3> = fb
            .buffer
            .iter()
            .map(|it| Box3 {
                at: [0, 0, 0],
                size: [it.item.l, it.item.w, it.item.h],
                colour: ramp(f64::from(it.seq) / last),
                outline: None,
            })
            .collect();
        let caption = [
            format!("{dataset}  SEQUENCE {k}  POLICY {policy}"),
            format!(
                "UTI {:.3}  ITEMS {} OF {}  UNPACKS {}",
                r.uti,
                r.num,
                seq.len(),
                r.unpacks
            ),
        ];
        let hi = seq.len().to_string();
        let pic = Picture {
            dims: bin.dims(),
            boxes: &boxes,
            buffer: Some(&buffer),
            caption: &caption,
            key: Some(("SEQUENCE", "1", &hi)),
            // The outline's key where the picture has one.
            swatches: if repacked.contains(&true) {
                &[([255, 255, 255], "OUTLINED: UNPACKED, PACKED AGAIN")]
            } else {
                &[]
            },
            alert: None,
        };
        let path = dir.join(format!("{policy}-{k:03}.png"));
        std::fs::write(&path, png(&pic)?).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
