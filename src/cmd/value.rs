//! `cell value`: learns a state value for `pun-search` from its own episodes on generated
//! sequences (one round of policy iteration), and writes it for `--value`.

use anyhow::{anyhow, Context};
use clap::Args;
use planner::dataset::{self, DatasetKind};
use planner::geometry::BinDims;
use planner::mdp::{run_episode, EnvConfig, PackUnpackEnv};
use planner::pun::value::{self, FitSettings, ValueFile};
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
    /// Paired rollouts: at each lookahead decision with this chance, alternatives to the
    /// chosen placement are also played out to the end on the same future items, and the
    /// fit learns the differences (`--pair-weight`). Needs `--explore 0`.
    #[arg(long, default_value_t = 0.0)]
    pub branch_p: f32,
    /// Alternatives played out per paired decision.
    #[arg(long, default_value_t = 1)]
    pub branch_alts: usize,
    /// The alternatives are drawn from the lookahead's this many best candidates.
    #[arg(long, default_value_t = 5)]
    pub branch_top: usize,
    /// Weight of the paired loss in the fit (0: plain squared error).
    #[arg(long, default_value_t = 4.0)]
    pub pair_weight: f32,
    /// Learning rate of the fit.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f32,
    /// Start the fit from this value network instead of a new one.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Write the collected states and targets here (binary), for refits with `--data`.
    #[arg(long)]
    pub save_data: Option<PathBuf>,
    /// Fit on states collected before (`--save-data`) instead of playing episodes; repeat it
    /// to fit on the union of several collections (e.g. two rounds of policy iteration).
    #[arg(long)]
    pub data: Vec<PathBuf>,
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
    let base = EnvConfig::dataset(kind, args.buffer);
    let bytes = super::pun_eval::model_bytes(&args.pun, Some(kind), base.rule)?;
    let env = super::pun_eval::env_for_model(&bytes, &args.pun, planner::pun::SEARCH_POLICY, base);
    super::pun_eval::search_agent(&args.pun, Some(kind), &env, 0)?;
    let cells = dims.cells();
    let f = value::feature_len(cells);
    let t0 = std::time::Instant::now();
    if args.branch_p > 0.0 && args.explore > 0.0 {
        anyhow::bail!(
            "--branch-p compares alternatives under the agent's own policy: add --explore 0"
        );
    }
    let (x, y, gid, policy_uti) = if args.data.is_empty() {
        collect(&args, kind, &env, &seqs, cells)?
    } else {
        let (mut x, mut y, mut gid) = (Vec::new(), Vec::new(), Vec::new());
        for p in &args.data {
            let (px, py, pg) = read_data(p, f)?;
            // Groups of different files are different groups.
            let base = gid.iter().copied().max().map_or(0, |m: u32| m + 1);
            x.extend_from_slice(&px);
            y.extend_from_slice(&py);
            gid.extend(pg.iter().map(|&g| g + base));
        }
        (x, y, gid, f64::NAN)
    };
    if let Some(p) = &args.save_data {
        write_data(p, f, &x, &y, &gid)?;
    }
    let collect_s = t0.elapsed().as_secs_f64();
    log::info!("{} states in {collect_s:.0} s", y.len());
    let uti = policy_uti;
    let settings = FitSettings {
        epochs: args.epochs,
        lr: args.lr,
        pair_weight: args.pair_weight,
        ..FitSettings::default()
    };
    let init = match &args.init {
        Some(p) => {
            let b = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            Some(
                ValueFile::model_from_bytes(&b, cells)
                    .map_err(|e| anyhow!("{}: {e}", p.display()))?,
            )
        }
        None => None,
    };
    let (model, report) = value::fit_grouped(&x, &y, &gid, init, cells, &settings);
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
        "branch_p": args.branch_p, "branch_alts": args.branch_alts, "branch_top": args.branch_top,
        "init": args.init.as_ref().map(|p| p.display().to_string()),
        "fit": settings, "report": report,
        "data": args.data.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "played_with_value": if args.pun.no_value { "none".to_string() } else {
            args.pun.value.as_ref().map_or("embedded".to_string(), |p| p.display().to_string())
        },
    });
    std::fs::write(&args.out, ValueFile::of(&model, meta).to_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    Ok(())
}

/// Features (rows of [`value::feature_len`]), targets, group ids, mean final utilization.
type Collected = (Vec<f32>, Vec<f32>, Vec<u32>, f64);

/// Plays `seqs` with pun-search (exploring, or with paired rollouts) and returns the states
/// after its placements, the gain still to come from each, their group ids, and the mean
/// final utilization of the main episodes.
fn collect(
    args: &ValueArgs,
    kind: DatasetKind,
    env: &EnvConfig,
    seqs: &[planner::dataset::Sequence],
    cells: usize,
) -> anyhow::Result<Collected> {
    let f = value::feature_len(cells);
    let agent =
        || super::pun_eval::search_agent(&args.pun, Some(kind), env, 0).map(|a| a.recording());
    let played: Vec<Played> = seqs
        .par_iter()
        .enumerate()
        .map_init(
            || -> anyhow::Result<_> { Ok((agent()?, agent()?, PackUnpackEnv::new(*env))) },
            |state, (k, seq)| {
                let (main, alt, e) = state.as_mut().map_err(|e| anyhow!("{e}"))?;
                e.reset(seq.clone());
                Ok(play(args, main, alt, e, k, f))
            },
        )
        .collect::<anyhow::Result<_>>()?;
    let mut x = Vec::new();
    let mut y = Vec::new();
    let mut gid = Vec::new();
    let mut uti = 0.0;
    let (mut paired, mut gain) = (0usize, 0.0f64);
    // Group ids are unique over the collection: an episode's paired groups first, then one id
    // per row on its own.
    let mut next_gid = 0u32;
    for p in &played {
        uti += p.uti;
        let base = next_gid;
        next_gid += p.groups.iter().flatten().max().map_or(0, |&g| g + 1);
        for (i, r) in p.rows.chunks_exact(f).enumerate() {
            x.extend_from_slice(r);
            y.push((p.finals[i] - r[cells]).max(0.0));
            gid.push(match p.groups[i] {
                Some(g) => base + g,
                None => {
                    next_gid += 1;
                    next_gid - 1
                }
            });
        }
        paired += p.pairs.len();
        gain += p.pairs.iter().sum::<f64>();
    }
    let mean = uti / played.len().max(1) as f64;
    log::info!(
        "{} episodes, mean Uti {mean:.3}; {paired} alternatives played out, chosen minus alternative {:+.4} on average",
        played.len(),
        gain / paired.max(1) as f64
    );
    Ok((x, y, gid, mean))
}

/// One episode's rows: features, the final utilization each row's target comes from, its
/// group (paired decisions) and, per alternative, the chosen placement's final Uti minus its.
struct Played {
    rows: Vec<f32>,
    finals: Vec<f32>,
    groups: Vec<Option<u32>>,
    pairs: Vec<f64>,
    uti: f64,
}

/// Plays one episode on `e` with `main` (recording); with `--branch-p`, plays alternatives out
/// with `alt` on copies of the env, which hold the same future items.
fn play(
    args: &ValueArgs,
    main: &mut planner::pun::search::SearchAgent,
    alt: &mut planner::pun::search::SearchAgent,
    e: &mut PackUnpackEnv,
    k: usize,
    f: usize,
) -> Played {
    use planner::mdp::{pack_action_of_bit, Agent};
    use rand::{Rng, SeedableRng};
    let dims = e.config().dims;
    main.reset(e);
    main.take_recorded();
    alt.take_recorded();
    main.explore(args.explore, args.seed.wrapping_add(k as u64));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(k as u64) ^ 0x9A1B);
    // Alternatives' rows (features, final Uti, group) and the main rows that are in a group.
    let (mut alt_rows, mut alt_finals, mut alt_groups) = (Vec::new(), Vec::new(), Vec::new());
    let mut in_group: Vec<(usize, u32)> = Vec::new();
    let mut pairs_pending: Vec<f64> = Vec::new();
    let mut feat = Vec::new();
    while !e.is_done() {
        let Some(a) = main.act(e) else { break };
        let cands = main.last_candidates();
        let chosen = cands
            .iter()
            .find(|c| pack_action_of_bit(dims, c.1) == a)
            .map(|c| c.1);
        if let (Some(chosen), true) = (chosen, cands.len() > 1) {
            if args.branch_p > 0.0 && rng.random::<f32>() < args.branch_p {
                let mut pool: Vec<usize> = cands
                    .iter()
                    .map(|c| c.1)
                    .filter(|&b| b != chosen)
                    .take(args.branch_top.max(1))
                    .collect();
                let g = in_group.len() as u32;
                in_group.push((main.recorded_rows().saturating_sub(1), g));
                for _ in 0..args.branch_alts.min(pool.len()) {
                    let bit = pool.swap_remove(rng.random_range(0..pool.len()));
                    if !main.features_after(e, bit, &mut feat) {
                        continue;
                    }
                    let mut fork = e.clone();
                    if fork.step(pack_action_of_bit(dims, bit)).is_err() {
                        continue;
                    }
                    alt.take_recorded();
                    let fin = run_episode(&mut fork, alt).uti;
                    alt_rows.extend_from_slice(&feat);
                    alt_finals.push(fin as f32);
                    alt_groups.push(Some(g));
                    pairs_pending.push(fin);
                    // The alternative's own later states are on-policy rows too.
                    let later = alt.take_recorded();
                    alt_finals.extend(std::iter::repeat_n(fin as f32, later.len() / f));
                    alt_groups.extend(std::iter::repeat_n(None, later.len() / f));
                    alt_rows.extend_from_slice(&later);
                }
            }
        }
        if let Err(err) = e.step(a) {
            log::warn!("agent {} chose an invalid action: {err}", main.name());
            break;
        }
    }
    let uti = e.result().uti;
    let mut rows = main.take_recorded();
    let n = rows.len() / f;
    let mut finals = vec![uti as f32; n];
    let mut groups: Vec<Option<u32>> = vec![None; n];
    for &(r, g) in &in_group {
        if let Some(slot) = groups.get_mut(r) {
            *slot = Some(g);
        }
    }
    rows.extend_from_slice(&alt_rows);
    finals.extend_from_slice(&alt_finals);
    groups.extend_from_slice(&alt_groups);
    debug_assert_eq!(rows.len() / f, finals.len());
    Played {
        rows,
        finals,
        groups,
        pairs: pairs_pending.iter().map(|&a| uti - a).collect(),
        uti,
    }
}

/// States and targets; `VALDATA2` adds a u32 group id per row after the targets.
const DATA_MAGIC: &[u8; 8] = b"VALDATA1";
const DATA_MAGIC_GROUPED: &[u8; 8] = b"VALDATA2";

fn write_data(
    p: &std::path::Path,
    f: usize,
    x: &[f32],
    y: &[f32],
    gid: &[u32],
) -> anyhow::Result<()> {
    let mut out = Vec::with_capacity(24 + 4 * (x.len() + 2 * y.len()));
    out.extend_from_slice(DATA_MAGIC_GROUPED);
    out.extend_from_slice(&(f as u64).to_le_bytes());
    out.extend_from_slice(&(y.len() as u64).to_le_bytes());
    for v in x.iter().chain(y) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for g in gid.iter().take(y.len()) {
        out.extend_from_slice(&g.to_le_bytes());
    }
    std::fs::write(p, out).with_context(|| format!("writing {}", p.display()))
}

/// Reads [`write_data`]'s file (or an older one without groups: every row its own group).
fn read_data(p: &std::path::Path, f: usize) -> anyhow::Result<(Vec<f32>, Vec<f32>, Vec<u32>)> {
    let b = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    let word = |i: usize| -> Option<u64> {
        b.get(8 + 8 * i..16 + 8 * i)
            .and_then(|s| s.try_into().ok())
            .map(u64::from_le_bytes)
    };
    let (Some(ff), Some(n)) = (word(0), word(1)) else {
        anyhow::bail!("{}: truncated header", p.display());
    };
    let magic = &b[..8.min(b.len())];
    let grouped = magic == DATA_MAGIC_GROUPED;
    if !(grouped || magic == DATA_MAGIC) || ff as usize != f {
        anyhow::bail!("{}: not value data with {f} features", p.display());
    }
    let n = usize::try_from(n).map_err(|_| anyhow!("{}: row count too large", p.display()))?;
    let body = &b[24..];
    let cols = f + 1 + usize::from(grouped);
    if Some(body.len()) != n.checked_mul(cols).and_then(|v| v.checked_mul(4)) {
        anyhow::bail!("{}: size does not match its header", p.display());
    }
    let words = |bytes: &[u8]| -> Vec<[u8; 4]> {
        bytes
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect()
    };
    let all: Vec<f32> = words(&body[..4 * n * (f + 1)])
        .into_iter()
        .map(f32::from_le_bytes)
        .collect();
    let gid: Vec<u32> = if grouped {
        words(&body[4 * n * (f + 1)..])
            .into_iter()
            .map(u32::from_le_bytes)
            .collect()
    } else {
        (0..n as u32).collect()
    };
    if all.iter().any(|v| !v.is_finite()) {
        anyhow::bail!("{}: holds a non-finite value", p.display());
    }
    let (x, y) = all.split_at(n * f);
    Ok((x.to_vec(), y.to_vec(), gid))
}
