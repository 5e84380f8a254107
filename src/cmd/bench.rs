//! `cell bench`: the control step's compute time (p50 / p99 / p99.9 / max, replayed from a
//! recorded simulated run) and simulated items per wall-clock second.

use anyhow::Context;
use clap::Args;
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
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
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
