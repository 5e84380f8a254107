//! `cell soak`: many simulated bins with random faults, every bin checked
//! ([`sim_hw::cell::soak`]). Prints a summary; a failing bin's plan (seed, bin, faults, why)
//! goes to `--out` with its cycle log, and `cell soak --seed S --only-bin K --record LOG` plays
//! it again alone for `cell replay LOG`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use sim_hw::cell::soak::{run_bin, BinOutcome, BinPlan, SoakSummary, CELL_KINDS, KINDS, PHASES};

use super::run::RunArgs;

#[derive(Args, Debug)]
pub struct SoakArgs {
    /// Bins to run.
    #[arg(long, default_value_t = 100)]
    pub bins: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Faults per simulated minute (a Poisson process; one in ten comes with a second).
    #[arg(long, default_value_t = 2.0)]
    pub fault_rate: f64,
    /// data1 | data2 | data3 | PATH: one sequence per bin.
    #[arg(long, default_value = "data1")]
    pub dataset: String,
    /// Any policy `cell run` takes.
    #[arg(long, default_value = "first-fit")]
    pub policy: String,
    #[arg(long, default_value_t = 2)]
    pub buffer: usize,
    #[arg(long, default_value = "greedy")]
    pub unpack: String,
    /// Bins played at once (each on its own simulated cell).
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Simulated seconds a bin may take before it counts as hung.
    #[arg(long, default_value_t = 3600.0)]
    pub max_sim_seconds: f64,
    /// Wall seconds a bin may take before it counts as hung.
    #[arg(long, default_value_t = 300.0)]
    pub wall_limit: f64,
    /// Where failing bins' plans and logs go.
    #[arg(long, default_value = "soak-failures")]
    pub out: PathBuf,
    /// Play only this bin of the soak (to reproduce a failure).
    #[arg(long)]
    pub only_bin: Option<u64>,
    /// With --only-bin: record its cycle log here.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// The summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Put a fault-injecting proxy on the RTDE link (`sim_hw::netfault`) and draw faults on
    /// the wire too (drops, delays, duplicates, split and truncated packages, cuts).
    #[arg(long)]
    pub net_faults: bool,
    #[command(flatten)]
    pub pun: super::pun_eval::PunArgs,
}

fn plans(args: &SoakArgs) -> anyhow::Result<Vec<BinPlan>> {
    if !(args.fault_rate >= 0.0 && args.fault_rate.is_finite()) {
        bail!("--fault-rate {}: a rate >= 0", args.fault_rate);
    }
    if !(args.wall_limit > 0.0 && args.wall_limit.is_finite()) {
        bail!("--wall-limit {}: seconds > 0", args.wall_limit);
    }
    let bins = match args.only_bin {
        Some(k) => k as usize + 1,
        None => args.bins,
    };
    if bins == 0 {
        bail!("--bins must be positive");
    }
    let run = RunArgs {
        sim: true,
        config: None,
        dataset: args.dataset.clone(),
        bins,
        seed: args.seed,
        policy: args.policy.clone(),
        buffer: args.buffer,
        unpack: args.unpack.clone(),
        record: None,
        out: None,
        json: false,
        camera_noise: false,
        camera_holes: None,
        pun: args.pun.clone(),
        max_sim_seconds: args.max_sim_seconds,
        status: None,
        status_linger: 0.0,
    };
    let mut template = super::run::sim_spec(&run)?;
    template.cell.net_faults = args.net_faults;
    let manifests = template.cell.manifests.clone();
    if manifests.len() < bins {
        bail!(
            "--dataset {}: {} sequences for {bins} bins",
            args.dataset,
            manifests.len()
        );
    }
    let wall = Duration::from_secs_f64(args.wall_limit);
    Ok(manifests
        .into_iter()
        .enumerate()
        .filter(|(k, _)| args.only_bin.is_none_or(|b| b as usize == *k))
        .map(|(k, m)| BinPlan::new(&template, m, args.seed, k as u64, args.fault_rate, wall))
        .collect())
}

/// What a failing bin leaves behind: enough to play it again.
#[derive(serde::Serialize)]
struct FailureFile<'a> {
    seed: u64,
    bin: u64,
    policy: &'a str,
    dataset: &'a str,
    fault_rate: f64,
    reproduce: String,
    faults: Vec<(u64, String)>,
    outcome: &'a BinOutcome,
}

pub fn run(args: SoakArgs) -> anyhow::Result<()> {
    let plans = plans(&args)?;
    let period = plans.first().map_or(0.002, |p| p.spec.controller.period_s);
    if let Some(k) = args.only_bin {
        let progress = AtomicU64::new(0);
        let o = run_bin(&plans[0], args.record.as_deref(), &progress);
        println!("{}", serde_json::to_string(&o)?);
        if !o.failures.is_empty() {
            bail!("bin {k}: {}", o.failures.join("; "));
        }
        return Ok(());
    }
    let started = Instant::now();
    let n = plans.len();
    let workers = args.workers.clamp(1, 16).min(n);
    let queue = Arc::new(Mutex::new(plans.into_iter()));
    let progress: Arc<Vec<AtomicU64>> = Arc::new((0..workers).map(|_| AtomicU64::new(0)).collect());
    let (tx, rx) = crossbeam_channel::unbounded::<(BinOutcome, BinPlan)>();
    let mut handles = Vec::new();
    for w in 0..workers {
        let (queue, progress, tx) = (queue.clone(), progress.clone(), tx.clone());
        handles.push(std::thread::spawn(move || loop {
            let next = queue.lock().ok().and_then(|mut q| q.next());
            let Some(plan) = next else { break };
            let o = run_bin(&plan, None, &progress[w]);
            if tx.send((o, plan)).is_err() {
                break;
            }
        }));
    }
    drop(tx);
    // The hang watchdog: a worker whose tick counter stands still for the wall limit is stuck
    // inside a step (the bin's own wall check runs between steps).
    let mut seen = vec![(0u64, Instant::now()); workers];
    let mut summary = SoakSummary {
        period_s: period,
        ..SoakSummary::default()
    };
    let mut max_wall = 0.0f64;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    loop {
        match rx.recv_timeout(Duration::from_secs(1)) {
            Ok((o, plan)) => {
                max_wall = max_wall.max(o.wall_s);
                summary.add(&o);
                if !o.failures.is_empty() {
                    write_failure(&args, &plan, &o)?;
                } else if summary.bins.is_multiple_of(50) {
                    log::info!(
                        "soak: {} of {n} bins, {} faults, {} safe stops, {} failed",
                        summary.bins,
                        summary.total_faults(),
                        summary.total_stops(),
                        summary.failed_bins.len()
                    );
                }
            }
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
        }
        for (w, p) in progress.iter().enumerate() {
            let v = p.load(Ordering::Relaxed);
            if v != seen[w].0 {
                seen[w] = (v, Instant::now());
            } else if seen[w].1.elapsed().as_secs_f64() > args.wall_limit {
                print_summary(&args, &summary, started, max_wall)?;
                bail!(
                    "soak: worker {w} made no progress for {:.0} s (a hang inside a control step)",
                    args.wall_limit
                );
            }
        }
    }
    for h in handles {
        let _ = h.join();
    }
    print_summary(&args, &summary, started, max_wall)?;
    if !summary.failed_bins.is_empty() {
        bail!(
            "soak: {} of {} bins failed: {:?} (plans and logs in {})",
            summary.failed_bins.len(),
            summary.bins,
            summary.failed_bins,
            args.out.display()
        );
    }
    Ok(())
}

fn write_failure(args: &SoakArgs, plan: &BinPlan, o: &BinOutcome) -> anyhow::Result<()> {
    let k = plan.index;
    log::error!("soak: bin {k} failed: {}", o.failures.join("; "));
    let log = args.out.join(format!("bin-{k}.log"));
    let file = FailureFile {
        seed: args.seed,
        bin: k,
        policy: &args.policy,
        dataset: &args.dataset,
        fault_rate: args.fault_rate,
        reproduce: format!(
            "cell soak --seed {} --dataset {} --policy {} --buffer {} --fault-rate {}{} --only-bin {k} --record {}",
            args.seed,
            args.dataset,
            args.policy,
            args.buffer,
            args.fault_rate,
            if args.net_faults { " --net-faults" } else { "" },
            log.display()
        ),
        faults: plan
            .spec
            .faults
            .iter()
            .map(|(t, f)| (*t, format!("{f:?}")))
            .collect(),
        outcome: o,
    };
    std::fs::write(
        args.out.join(format!("bin-{k}.json")),
        serde_json::to_string_pretty(&file)?,
    )?;
    // The same bin again, recorded (a run is a pure function of its plan), unless it hung.
    if !o.failures.iter().any(|f| f.starts_with("hang")) {
        let again = run_bin(plan, Some(&log), &AtomicU64::new(0));
        if again.failures != o.failures {
            log::error!(
                "soak: bin {k} played again failed differently: {:?}",
                again.failures
            );
        }
    }
    Ok(())
}

fn print_summary(
    args: &SoakArgs,
    s: &SoakSummary,
    started: Instant,
    max_wall: f64,
) -> anyhow::Result<()> {
    let period = s.period_s;
    if args.json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    println!(
        "soak: {} bins ({} policy, B = {}, seed {}), {:.1} simulated hours in {:.0} s wall (slowest bin {:.1} s)",
        s.bins,
        args.policy,
        args.buffer,
        args.seed,
        s.sim_ticks as f64 * period / 3600.0,
        started.elapsed().as_secs_f64(),
        max_wall
    );
    println!(
        "faults: {} injected ({} ticks with two at once)",
        s.total_faults(),
        s.doubles
    );
    let kinds = if args.net_faults {
        KINDS.len()
    } else {
        CELL_KINDS
    };
    for (k, name) in KINDS.iter().enumerate().take(kinds) {
        println!("  {name:<28} {:>7}", s.faults[k]);
    }
    println!("faults by phase (and the share of time in it):");
    let ticks: u64 = s.phase_ticks.iter().sum();
    for (k, name) in PHASES.iter().enumerate() {
        println!(
            "  {name:<28} {:>7}   {:>5.1} %",
            s.phases[k],
            100.0 * s.phase_ticks[k] as f64 / ticks.max(1) as f64
        );
    }
    println!("safe stops: {}", s.total_stops());
    for i in controller::interlock::Interlock::ALL {
        let n = s.stops[i.code() as usize];
        if n > 0 {
            println!("  {:<28} {n:>7}", format!("{i:?}"));
        }
    }
    println!(
        "recoveries: {}, longest stop {:.1} s simulated",
        s.recoveries,
        s.max_recovery_ticks as f64 * period
    );
    if args.net_faults {
        println!(
            "wire: {} faults broke the link while the cell worked, each stopped within {} ticks ({:.0} ms); {} stale state packages passed over",
            s.link_breaks,
            s.max_link_stop_ticks,
            s.max_link_stop_ticks as f64 * period * 1e3,
            s.stale_skipped
        );
    }
    println!(
        "items: {} ordered, {} shipped, {} rejected, {} returned undelivered, {} lost; mean uti {:.3}",
        s.items,
        s.shipped,
        s.rejected,
        s.returned,
        s.lost,
        s.uti_sum / s.bins.max(1) as f64
    );
    println!(
        "bins closed early as diverged from the model: {}; bins whose model differs from the world only where the camera saw holes: {}",
        s.diverged_bins, s.unseen_mismatch_bins
    );
    println!("failed bins: {} {:?}", s.failed_bins.len(), s.failed_bins);
    Ok(())
}
