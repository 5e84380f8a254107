//! `cell value`: learns a state value for `pun-search` from its own episodes on generated
//! sequences (one round of policy iteration), and writes it for `--value`.

use anyhow::{anyhow, Context};
use clap::Args;
use planner::dataset::{self, DatasetKind};
use planner::geometry::BinDims;
use planner::mdp::{run_episode, EnvConfig, PackUnpackEnv};
use planner::pun::value::{self, FitSettings, ValueFile};
use planner::Rule;
use rayon::prelude::*;
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct ValueArgs {
    /// data1 | data2 | data3: the generator of the training sequences.
    #[arg(long, default_value = "data2")]
    pub dataset: String,
    /// Episodes played to collect states.
    #[arg(long, default_value_t = 4000)]
    pub episodes: usize,
    /// Seed of the generated sequences (keep it apart from evaluation seeds).
    #[arg(long, default_value_t = 7_000_000)]
    pub seed: u64,
    /// Buffer capacity B.
    #[arg(long, default_value_t = 12)]
    pub buffer: usize,
    /// Training epochs over the collected states.
    #[arg(long, default_value_t = 6)]
    pub epochs: usize,
    /// Chance per placement of taking a random one of the lookahead's candidates instead of
    /// the best, so the value also learns states off the agent's path.
    #[arg(long, default_value_t = 0.15)]
    pub explore: f32,
    /// Write the collected states and targets here (binary), for refits with `--data`.
    #[arg(long)]
    pub save_data: Option<PathBuf>,
    /// Fit on states collected before (`--save-data`) instead of playing episodes.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Output file (JSON).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub pun: super::pun_eval::PunArgs,
}

pub fn run(args: ValueArgs) -> anyhow::Result<()> {
    let kind = DatasetKind::parse(&args.dataset)
        .ok_or_else(|| anyhow!("--dataset {}: not data1|data2|data3|rs", args.dataset))?;
    let dims = BinDims::STANDARD;
    let seqs = dataset::generate_many(kind, dims, args.seed, args.episodes);
    let base = EnvConfig {
        dims,
        rule: Rule::Code,
        rotation: false,
        buffer: args.buffer,
        min_item_side: kind.min_side(),
        ..EnvConfig::default()
    };
    let bytes = super::pun_eval::model_bytes(&args.pun, Some(kind))?;
    let env = super::pun_eval::env_for_model(&bytes, &args.pun, base);
    super::pun_eval::search_agent(&args.pun, Some(kind), &env, 0)?;
    let cells = dims.cells();
    let f = value::feature_len(cells);
    let t0 = std::time::Instant::now();
    let (x, y, policy_uti) = match &args.data {
        Some(p) => {
            let (x, y) = read_data(p, f)?;
            (x, y, f64::NAN)
        }
        None => collect(&args, kind, &env, &seqs, cells)?,
    };
    if let Some(p) = &args.save_data {
        write_data(p, f, &x, &y)?;
    }
    let collect_s = t0.elapsed().as_secs_f64();
    log::info!("{} states in {collect_s:.0} s", y.len());
    let uti = policy_uti;
    let settings = FitSettings {
        epochs: args.epochs,
        ..FitSettings::default()
    };
    let (model, report) = value::fit(&x, &y, cells, &settings);
    println!(
        "states {}, held-out mse {:.5} (mean predictor {:.5}), collect {collect_s:.0} s, fit {:.0} s",
        y.len(),
        report.heldout_mse.last().copied().unwrap_or(f64::NAN),
        report.heldout_mse_of_mean,
        t0.elapsed().as_secs_f64() - collect_s
    );
    let meta = serde_json::json!({
        "dataset": kind.name(), "episodes": args.episodes, "seed": args.seed,
        "buffer": args.buffer, "states": y.len(), "policy_uti": uti, "explore": args.explore,
        "fit": settings, "report": report,
        "played_with_value": if args.pun.no_value { "none".to_string() } else {
            args.pun.value.as_ref().map_or("embedded".to_string(), |p| p.display().to_string())
        },
    });
    std::fs::write(&args.out, ValueFile::of(&model, meta).to_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    Ok(())
}

/// Plays `seqs` with pun-search (exploring) and returns the states after its placements, the
/// gain still to come from each, and the mean final utilization.
fn collect(
    args: &ValueArgs,
    kind: DatasetKind,
    env: &EnvConfig,
    seqs: &[planner::dataset::Sequence],
    cells: usize,
) -> anyhow::Result<(Vec<f32>, Vec<f32>, f64)> {
    let f = value::feature_len(cells);
    let played: Vec<(Vec<f32>, f64)> = seqs
        .par_iter()
        .enumerate()
        .map_init(
            || {
                super::pun_eval::search_agent(&args.pun, Some(kind), env, 0)
                    .map(|a| (a.recording(), PackUnpackEnv::new(*env)))
            },
            |state, (k, seq)| {
                let (agent, e) = state.as_mut().map_err(|e| anyhow!("{e}"))?;
                e.reset(seq.clone());
                agent.take_recorded();
                agent.explore(args.explore, args.seed.wrapping_add(k as u64));
                let r = run_episode(e, agent);
                Ok((agent.take_recorded(), r.uti))
            },
        )
        .collect::<anyhow::Result<_>>()?;
    let mut x = Vec::new();
    let mut y = Vec::new();
    let mut uti = 0.0;
    for (rows, fin) in &played {
        uti += fin;
        for r in rows.chunks_exact(f) {
            x.extend_from_slice(r);
            y.push((*fin as f32 - r[cells]).max(0.0));
        }
    }
    let mean = uti / played.len().max(1) as f64;
    log::info!("{} episodes, mean Uti {mean:.3} (exploring)", played.len());
    Ok((x, y, mean))
}

const DATA_MAGIC: &[u8; 8] = b"VALDATA1";

fn write_data(p: &std::path::Path, f: usize, x: &[f32], y: &[f32]) -> anyhow::Result<()> {
    let mut out = Vec::with_capacity(24 + 4 * (x.len() + y.len()));
    out.extend_from_slice(DATA_MAGIC);
    out.extend_from_slice(&(f as u64).to_le_bytes());
    out.extend_from_slice(&(y.len() as u64).to_le_bytes());
    for v in x.iter().chain(y) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(p, out).with_context(|| format!("writing {}", p.display()))
}

fn read_data(p: &std::path::Path, f: usize) -> anyhow::Result<(Vec<f32>, Vec<f32>)> {
    let b = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    let word = |i: usize| -> Option<u64> {
        b.get(8 + 8 * i..16 + 8 * i)
            .and_then(|s| s.try_into().ok())
            .map(u64::from_le_bytes)
    };
    let (Some(ff), Some(n)) = (word(0), word(1)) else {
        anyhow::bail!("{}: truncated header", p.display());
    };
    if &b[..8.min(b.len())] != DATA_MAGIC || ff as usize != f {
        anyhow::bail!("{}: not value data with {f} features", p.display());
    }
    let n = n as usize;
    let body = &b[24..];
    if body.len() != 4 * n * (f + 1) {
        anyhow::bail!("{}: size does not match its header", p.display());
    }
    let all: Vec<f32> = body
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let (x, y) = all.split_at(n * f);
    Ok((x.to_vec(), y.to_vec()))
}
