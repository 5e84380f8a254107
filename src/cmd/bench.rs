//! `cell bench`: the control step's compute time (p50 / p99 / p99.9 / max, replayed from a
//! recorded simulated run) and simulated items per wall-clock second.

use std::time::Instant;

use anyhow::{anyhow, Context};
use clap::Args;
use planner::dataset::DatasetKind;
use planner::mdp::{EnvConfig, PackUnpackEnv};
use planner::pun::agent::PunAgent;
use planner::pun::infer::{Int8Path, TractNet};
use sim_hw::cell::session::SimSession;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Bins to simulate.
    #[arg(long, default_value_t = 2)]
    pub bins: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Buffer slots.
    #[arg(long, default_value_t = 2)]
    pub buffer: usize,
    /// The planner's policy (pun, or a heuristic with greedy unpacking).
    #[arg(long, default_value = "pun")]
    pub policy: String,
    /// Instead of the simulated cell: the embedded f32 and int8 networks alone, side by side
    /// (p50 / p99 per decision, the ratio, the matrix kernel tract picked, arg-max agreement).
    #[arg(long)]
    pub net: bool,
    /// With `--net`: also print each node's median time in one data set's plans.
    #[arg(long)]
    pub profile: bool,
    /// With `--net`: the data sets whose models are timed.
    #[arg(long, default_value = "data1,data2,data3")]
    pub datasets: String,
    /// With `--net`: timed runs per model.
    #[arg(long, default_value_t = 4000)]
    pub runs: usize,
    /// Instead of the simulated cell: the control loop's wake-up latency (absolute deadlines
    /// on CLOCK_MONOTONIC at `--hz`), with and without SCHED_FIFO, with and without a
    /// competing load on every core, side by side (p50 / p99 / p99.9 / max).
    #[arg(long)]
    pub jitter: bool,
    /// With `--jitter`: seconds per variant.
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// With `--jitter`: loop rate.
    #[arg(long, default_value_t = 500.0)]
    pub hz: f64,
    /// With `--jitter`: SCHED_FIFO priority of the measuring thread.
    #[arg(long, default_value_t = 80)]
    pub priority: u8,
    /// With `--jitter`: also measure each variant waking this many µs early and spinning to
    /// the deadline (`drivers::realtime::wait_until_ns`; 0: not).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.net {
        return net_bench(&args);
    }
    if args.jitter {
        return jitter_bench(&args);
    }
    let run_args = super::run::RunArgs {
        sim: true,
        config: None,
        dataset: "data1".into(),
        bins: args.bins,
        seed: args.seed,
        policy: args.policy.clone(),
        buffer: args.buffer,
        unpack: "greedy".into(),
        record: None,
        out: None,
        json: false,
        camera_noise: false,
        camera_holes: None,
        pun: Default::default(),
        max_sim_seconds: 3600.0,
        status: None,
        status_linger: 0.0,
    };
    let spec = super::run::sim_spec(&run_args)?;
    let period = spec.controller.period_s;
    let log = std::env::temp_dir().join(format!("cell-bench-{}.log", std::process::id()));
    let started = std::time::Instant::now();
    let mut s = SimSession::start(spec, Some(&log))?;
    let mut items = 0u32;
    s.run(|r| items += r.items as u32);
    let wall = started.elapsed().as_secs_f64();
    let ticks = s.runner.tick;
    s.finish_log()?;
    drop(s);
    println!(
        "simulated: {items} items in {:.0} s simulated, {wall:.2} s wall: {:.1} items/s, {:.0} ticks/s",
        ticks as f64 * period,
        items as f64 / wall,
        ticks as f64 / wall
    );
    let f = std::fs::File::open(&log).with_context(|| format!("opening {}", log.display()))?;
    let mut t = controller::replay::time_steps(std::io::BufReader::new(f))?;
    let _ = std::fs::remove_file(&log);
    t.sort_unstable();
    let q = |p: f64| t[((t.len() - 1) as f64 * p) as usize] as f64 / 1000.0;
    println!(
        "control step ({} steps at {:.0} Hz): p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.2} µs",
        t.len(),
        1.0 / period,
        q(0.5),
        q(0.99),
        q(0.999),
        q(1.0)
    );
    Ok(())
}

/// Observations of mid-episode states: the f32 network plays held-back generated sequences of
/// `kind` (seeds from 7 000 000), every state it decides on is kept, up to `n`.
fn observations(
    kind: DatasetKind,
    f32_bytes: &[u8],
    n: usize,
) -> anyhow::Result<(Vec<Vec<f32>>, Vec<PackUnpackEnv>)> {
    let env_cfg = EnvConfig::dataset(kind, 12);
    let env_cfg = super::pun_eval::env_for_model(
        f32_bytes,
        &Default::default(),
        super::pun_eval::NETWORK_POLICY,
        env_cfg,
    );
    let mut agent = PunAgent::from_onnx(f32_bytes, env_cfg.dims, false)
        .map_err(|e| anyhow!("f32 model: {e}"))?;
    let mut obs = Vec::with_capacity(n);
    let mut envs = Vec::new();
    let mut seed = 7_000_000u64;
    while obs.len() < n && seed < 7_000_000 + 10 * n as u64 {
        let mut env = PackUnpackEnv::new(env_cfg);
        env.reset(planner::dataset::generate(kind, env_cfg.dims, seed));
        seed += 1;
        while !env.is_done() && obs.len() < n {
            let Some(d) = agent.decide(&env).map_err(|e| anyhow!("{e}"))? else {
                break;
            };
            obs.push(agent.last_observation().to_vec());
            if envs.len() < n / 4 {
                envs.push(env.clone());
            }
            if env.step(d.action).is_err() {
                break;
            }
        }
    }
    Ok((obs, envs))
}

fn embedded(name: &str) -> anyhow::Result<&'static [u8]> {
    super::pun_eval::embedded_models()
        .iter()
        .find(|(s, _)| *s == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| anyhow!("model {name} is not embedded in this build"))
}

/// The kernel names in the ops' descriptions of a plan (tract names the matrix kernel it picked).
fn kernels(net: &TractNet) -> String {
    let mut ks: Vec<String> = Vec::new();
    for n in net.model().nodes() {
        let op = n.op().name().to_string();
        if op.starts_with("PunQ") && !ks.contains(&op) {
            ks.push(op);
        }
        if let Some(info) = n
            .op()
            .info()
            .ok()
            .filter(|_| n.op().name().contains("MatMul"))
        {
            for line in info {
                for word in line.split(|c: char| !(c.is_alphanumeric() || c == '_')) {
                    if word.contains("mmm") && !ks.iter().any(|k| k == word) {
                        ks.push(word.to_string());
                    }
                }
            }
        }
    }
    if ks.is_empty() {
        "(none named)".into()
    } else {
        ks.join(",")
    }
}

fn percentile(t: &mut [u64], q: f64) -> f64 {
    t.sort_unstable();
    t[((t.len() - 1) as f64 * q) as usize] as f64 / 1000.0
}

/// Wake-up latencies (ns) of `n` periods of a loop at `period_ns` on a thread of its own,
/// under SCHED_FIFO at `fifo` if given; `Err` when the policy is refused.
fn wakeups(n: usize, period_ns: u64, fifo: Option<u8>, spin_ns: u64) -> anyhow::Result<Vec<u64>> {
    use drivers::realtime::{monotonic_ns, set_fifo, wait_until_ns};
    std::thread::spawn(move || -> anyhow::Result<Vec<u64>> {
        if let Some(p) = fifo {
            set_fifo(i32::from(p)).context("SCHED_FIFO")?;
        }
        let mut lat = Vec::with_capacity(n);
        let t0 = monotonic_ns() + period_ns;
        for k in 0..n as u64 {
            let deadline = t0 + k * period_ns;
            wait_until_ns(deadline, spin_ns);
            lat.push(monotonic_ns().saturating_sub(deadline));
        }
        Ok(lat)
    })
    .join()
    .map_err(|_| anyhow!("the measuring thread panicked"))?
}

/// `cell bench --jitter`.
fn jitter_bench(args: &BenchArgs) -> anyhow::Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    if !(args.hz.is_finite() && args.hz > 0.0 && args.hz <= 10_000.0) {
        anyhow::bail!("--hz {}: 0 to 10 000", args.hz);
    }
    if !(1..=99).contains(&args.priority) {
        anyhow::bail!("--priority {}: 1 to 99", args.priority);
    }
    let period_ns = (1e9 / args.hz) as u64;
    let n = ((args.seconds * args.hz) as usize).max(10);
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    println!(
        "wake-up latency at {} Hz, {n} periods ({:.0} s) a variant, {cores} cores; load: one \
         busy thread per core (memory traffic over 8 MiB each)",
        args.hz, args.seconds
    );
    println!(
        "{:<40} {:>9} {:>9} {:>9} {:>9}",
        "variant", "p50 µs", "p99 µs", "p99.9 µs", "max µs"
    );
    for load in [false, true] {
        let stop = Arc::new(AtomicBool::new(false));
        let hogs: Vec<_> = (0..if load { cores } else { 0 })
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut v = vec![1u64; 1 << 20];
                    let mut i = 0usize;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..4096 {
                            i = (i + 4099) & ((1 << 20) - 1);
                            v[i] = v[i].wrapping_mul(6364136223846793005).wrapping_add(1);
                        }
                    }
                    std::hint::black_box(v);
                })
            })
            .collect();
        let spins: &[u64] = if args.spin_us > 0 {
            &[0, args.spin_us]
        } else {
            &[0]
        };
        for (fifo, &spin) in [None, Some(args.priority)]
            .into_iter()
            .flat_map(|f| spins.iter().map(move |s| (f, s)))
        {
            let name = format!(
                "{}{}, {}",
                if fifo.is_some() {
                    format!("SCHED_FIFO {}", args.priority)
                } else {
                    "normal policy".into()
                },
                if spin > 0 {
                    format!(", spin {spin} µs")
                } else {
                    String::new()
                },
                if load { "under load" } else { "idle" }
            );
            match wakeups(n, period_ns, fifo, spin * 1000) {
                Ok(mut lat) => println!(
                    "{name:<40} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
                    percentile(&mut lat, 0.5),
                    percentile(&mut lat, 0.99),
                    percentile(&mut lat, 0.999),
                    percentile(&mut lat, 1.0)
                ),
                Err(e) => {
                    println!("{name:<40} not measured: {e:#} (needs CAP_SYS_NICE or RLIMIT_RTPRIO)")
                }
            }
        }
        stop.store(true, Ordering::Relaxed);
        for h in hogs {
            let _ = h.join();
        }
    }
    Ok(())
}

/// `cell bench --net`.
fn net_bench(args: &BenchArgs) -> anyhow::Result<()> {
    println!("cpu: {}", cpu_name());
    for ds in args.datasets.split(',').filter(|d| !d.is_empty()) {
        let kind = DatasetKind::parse(ds).ok_or_else(|| anyhow!("--datasets: {ds}?"))?;
        let f32_bytes = embedded(&format!("pun-{}", kind.name()))?;
        let int8_bytes = embedded(&format!("pun-{}-int8", kind.name()))?;
        let mut f = TractNet::from_bytes(f32_bytes).map_err(|e| anyhow!("{e}"))?;
        let mut q = TractNet::from_bytes(int8_bytes).map_err(|e| anyhow!("{e}"))?;
        let mut qt =
            TractNet::from_bytes_with(int8_bytes, Int8Path::Tract).map_err(|e| anyhow!("{e}"))?;
        let (obs, envs) = observations(kind, f32_bytes, 400)?;
        anyhow::ensure!(!obs.is_empty(), "no states to time");
        // The fused ops compute the file's own arithmetic: compare with tract's kernels.
        let mut fused_vs_tract = 0.0f32;
        for o in &obs {
            let a = q.run(o).map_err(|e| anyhow!("{e}"))?.clone();
            let b = qt.run(o).map_err(|e| anyhow!("{e}"))?;
            for (x, y) in a
                .pack_logits
                .iter()
                .chain(&a.unpack_logits)
                .chain([&a.pack_value, &a.unpack_value])
                .zip(
                    b.pack_logits
                        .iter()
                        .chain(&b.unpack_logits)
                        .chain([&b.pack_value, &b.unpack_value]),
                )
            {
                fused_vs_tract = fused_vs_tract.max((x - y).abs());
            }
        }
        // Warm all three, then alternate so that the machine's noise falls on all alike.
        let mut nets = [&mut f, &mut qt, &mut q];
        for o in obs.iter().take(50) {
            for n in nets.iter_mut() {
                n.run(o).map_err(|e| anyhow!("{e}"))?;
            }
        }
        let mut times: [Vec<u64>; 3] = std::array::from_fn(|_| Vec::with_capacity(args.runs));
        for i in 0..args.runs {
            let o = &obs[i % obs.len()];
            for (n, t) in nets.iter_mut().zip(times.iter_mut()) {
                let s = Instant::now();
                std::hint::black_box(n.run(o).map_err(|e| anyhow!("{e}"))?);
                t.push(s.elapsed().as_nanos() as u64);
            }
        }
        let [mut tf, mut tt, mut tq] = times;
        let (f50, f99) = (percentile(&mut tf, 0.5), percentile(&mut tf, 0.99));
        let (t50, t99) = (percentile(&mut tt, 0.5), percentile(&mut tt, 0.99));
        let (q50, q99) = (percentile(&mut tq, 0.5), percentile(&mut tq, 0.99));
        // Arg-max agreement of the whole agents (masks, branch choice) on the same states.
        let env_cfg = envs.first().map(|e| *e.config());
        let mut same = 0usize;
        if let Some(cfg) = env_cfg {
            let mut af =
                PunAgent::from_onnx(f32_bytes, cfg.dims, false).map_err(|e| anyhow!("{e}"))?;
            let mut aq =
                PunAgent::from_onnx(int8_bytes, cfg.dims, false).map_err(|e| anyhow!("{e}"))?;
            for env in &envs {
                let a = af
                    .decide(env)
                    .map_err(|e| anyhow!("{e}"))?
                    .map(|d| d.action);
                let b = aq
                    .decide(env)
                    .map_err(|e| anyhow!("{e}"))?
                    .map(|d| d.action);
                same += usize::from(a == b);
            }
        }
        println!(
            "{}: f32 p50 {f50:.1} µs p99 {f99:.1} µs [{}] | int8 on tract's kernels p50 {t50:.1} µs p99 {t99:.1} µs [{}] | int8 fused p50 {q50:.1} µs p99 {q99:.1} µs [{}] | int8/f32 p50: tract's {:.2}, fused {:.2} | fused vs tract's int8: largest |difference| {fused_vs_tract:.2e} | file int8/f32 {:.2} | same action (fused int8, f32) {}/{} | {} runs each, alternated",
            kind.name(),
            kernels(&f),
            kernels(&qt),
            kernels(&q),
            t50 / f50,
            q50 / f50,
            int8_bytes.len() as f64 / f32_bytes.len() as f64,
            same,
            envs.len(),
            args.runs,
        );
        if args.profile {
            for (label, net) in [
                ("f32", &mut f),
                ("int8 (tract's kernels)", &mut qt),
                ("int8 (fused)", &mut q),
            ] {
                let prof = net.profile(&obs[0], 500).map_err(|e| anyhow!("{e}"))?;
                let total: u64 = prof.iter().map(|p| p.median_ns).sum();
                println!(
                    "  {label} plan of {}: {} nodes, sum of medians {:.1} µs",
                    kind.name(),
                    prof.len(),
                    total as f64 / 1000.0
                );
                println!("  | node | op | median µs | tract's description |");
                for p in prof {
                    println!(
                        "  | {} | {} | {:.2} | {} |",
                        p.name,
                        p.op,
                        p.median_ns as f64 / 1000.0,
                        p.info.replace('|', "/")
                    );
                }
            }
        }
    }
    Ok(())
}

/// The CPU's model name (from /proc/cpuinfo) and whether it has AVX-512 / VNNI.
pub fn cpu_name() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let name = info
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .and_then(|r| r.split(':').nth(1))
        })
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let flags = info
        .lines()
        .find_map(|l| l.strip_prefix("flags").and_then(|r| r.split(':').nth(1)))
        .unwrap_or("");
    let has = |f: &str| flags.split_whitespace().any(|x| x == f);
    let mut ext = Vec::new();
    for f in [
        "avx2",
        "fma",
        "avx512f",
        "avx512_vnni",
        "avx_vnni",
        "amx_int8",
    ] {
        if has(f) {
            ext.push(f);
        }
    }
    format!("{name} ({})", ext.join(" "))
}
