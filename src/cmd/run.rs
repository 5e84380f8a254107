//! `cell run`: the whole cell, simulated (`--sim`) or real (`--config cell.toml`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use controller::config::ControllerConfig;
use controller::step::BinReport;
use planner::dataset::DatasetKind;
use planner::geometry::BinDims;
use planner::mdp::{EnvConfig, UnpackRule};
use sim_hw::cell::session::{SimRunSpec, SimSession};
use sim_hw::cell::{CameraNoise, FinishedBin, SimCellConfig};

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Run the simulated cell (simulated UR5 over loopback RTDE, cameras, conveyor).
    #[arg(long)]
    pub sim: bool,
    /// The real cell's configuration (see deploy/cell.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// data1 | data2 | data3 | PATH: one sequence per bin.
    #[arg(long, default_value = "data1")]
    pub dataset: String,
    /// Number of bins.
    #[arg(long, default_value_t = 3)]
    pub bins: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// PUN: pun-search (PUN with a lookahead over the dataset's item distribution) | pun |
    /// pun-random-unpack | pun-pack-only (the model: --model, or the embedded one for the
    /// dataset, under the masks it was trained with; --unpack does not apply); or a packing
    /// heuristic (first-fit, floor, hm, ems, …) with the --unpack rule.
    #[arg(long, default_value = "pun-search")]
    pub policy: String,
    /// Buffer slots for unpacked items (0: pack only).
    #[arg(long, default_value_t = 2)]
    pub buffer: usize,
    /// Unpacking rule: none | random | greedy.
    #[arg(long, default_value = "greedy")]
    pub unpack: String,
    /// Record the binary cycle log here.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write a PNG of each finished bin here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// One JSON object per bin and for the summary.
    #[arg(long)]
    pub json: bool,
    /// Simulated cameras with D435i-like depth noise, holes and flying pixels (seeded by
    /// --seed); without it the depth is exact (quantised to 1 mm).
    #[arg(long)]
    pub camera_noise: bool,
    /// With --camera-noise: the share of depth pixels missing at random (default 0.005).
    #[arg(long)]
    pub camera_holes: Option<f64>,
    #[command(flatten)]
    pub pun: super::pun_eval::PunArgs,
    /// Give up after this many simulated seconds.
    #[arg(long, default_value_t = 3600.0)]
    pub max_sim_seconds: f64,
    /// Serve a live status page, `/metrics` (Prometheus) and `/healthz` here (read-only; off
    /// unless given; port 0 picks one, printed at start). A non-loopback address is served
    /// with a warning.
    #[arg(long, value_name = "ADDR")]
    pub status: Option<std::net::SocketAddr>,
    /// With --status: keep serving this many seconds after the run ends.
    #[arg(long, default_value_t = 0.0)]
    pub status_linger: f64,
}

/// The spec of a simulated run from the command line (public for the tests' use of the same
/// defaults through the binary).
pub fn sim_spec(args: &RunArgs) -> anyhow::Result<SimRunSpec> {
    let dims = BinDims::STANDARD;
    let unpack: UnpackRule = args.unpack.parse().map_err(anyhow::Error::msg)?;
    let (_, kind, seqs) =
        super::eval::load_sequences(&args.dataset, args.bins, args.seed, dims, false, false)?;
    if seqs.is_empty() {
        bail!("--dataset {}: no sequences", args.dataset);
    }
    if args.buffer > 4 {
        bail!(
            "--buffer {}: the simulated cell has 4 buffer slots",
            args.buffer
        );
    }
    let min_side = kind.map_or(1, DatasetKind::min_side);
    let controller = ControllerConfig::sim_default(dims, args.buffer);
    let max_ticks = (args.max_sim_seconds / controller.period_s) as u64;
    let mut cell = SimCellConfig::new(controller.geometry.clone(), seqs);
    if let Some(p) = args.camera_holes {
        if !(0.0..=1.0).contains(&p) || !args.camera_noise {
            bail!("--camera-holes {p}: a share in [0, 1], together with --camera-noise");
        }
    }
    if args.camera_noise {
        cell.camera_noise = CameraNoise::d435(args.seed, args.camera_holes);
    }
    let env = EnvConfig {
        heuristic_masks: false,
        ..EnvConfig::bins(dims, args.buffer, min_side)
    }
    .unpack_limits(args.pun.max_unpacks_per_item, args.pun.depth());
    let (policy, env) = super::pun_eval::cell_planner(&args.policy, unpack, &args.pun, kind, env)?;
    Ok(SimRunSpec {
        cell,
        controller,
        policy,
        seed: args.seed,
        env,
        faults: Vec::new(),
        max_ticks,
    })
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    match (&args.config, args.sim) {
        (Some(path), false) => super::run_real::run(path, args.record.as_deref()),
        (None, true) => run_sim(&args),
        _ => bail!("give exactly one of --sim and --config FILE"),
    }
}

fn run_sim(args: &RunArgs) -> anyhow::Result<()> {
    let spec = sim_spec(args)?;
    let period = spec.controller.period_s;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let (server, tap) = match args.status {
        Some(addr) => {
            let title = format!("{} {}", args.dataset, args.policy);
            let (server, tap) = cell::status::start(addr, BinDims::STANDARD, period, title)?;
            println!("status: http://{}/", server.addr);
            use std::io::Write as _;
            let _ = std::io::stdout().flush();
            (Some(server), Some(tap))
        }
        None => (None, None),
    };
    let started = std::time::Instant::now();
    let mut session = SimSession::start_tapped(spec, args.record.as_deref(), tap)?;
    if let Some(s) = &server {
        session.runner.time_cycles(s.timing.clone());
    }
    let mut reports: Vec<BinReport> = Vec::new();
    let json = args.json;
    session.run(|r| {
        if json {
            println!(
                "{}",
                serde_json::json!({
                    "bin": r.bin,
                    "uti": r.uti,
                    "items": r.items,
                    "unpacks": r.unpacks,
                    "sim_seconds": r.ticks as f64 * period,
                    "faults": r.faults,
                })
            );
        } else {
            println!(
                "bin {:>3}: uti {:.3}  items {:>3}  unpacks {:>2}  {:>7.1} s simulated  faults {}",
                r.bin,
                r.uti,
                r.items,
                r.unpacks,
                r.ticks as f64 * period,
                r.faults
            );
        }
        reports.push(*r);
    });
    let wall = started.elapsed().as_secs_f64();
    let ticks = session.runner.tick;
    let ctrl = session.controller();
    let interlock = ctrl.interlock().map(|i| i.name());
    let ledger = &ctrl.ledger();
    let (shipped, rejected, returned) = (ledger.shipped, ledger.rejected_total, ledger.returned);
    let trips = ctrl.trips();
    let finished = session.runner.hw.world.finished.clone();
    let perception = session.runner.hw.perception;
    let fuse_ms = perception.total_us as f64 / perception.frames.max(1) as f64 / 1000.0;
    let render_ms = perception.render_us as f64 / perception.frames.max(1) as f64 / 1000.0;
    let (records, dropped) = session.finish_log()?;
    if let Some(dir) = &args.out {
        let title = format!("{}  POLICY {}", args.dataset, args.policy);
        for b in &finished {
            let path = dir.join(format!("bin-{:03}.png", b.index));
            let report = reports.iter().find(|r| r.bin as usize == b.index);
            write_bin_png(&path, b, BinDims::STANDARD, report, &title)?;
        }
    }
    let n = reports.len().max(1) as f64;
    let mean = reports.iter().map(|r| r.uti).sum::<f64>() / n;
    let items: u32 = reports.iter().map(|r| r.items as u32).sum();
    let sim_s = ticks as f64 * period;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "summary": {
                    "bins": reports.len(), "mean_uti": mean, "items_packed": items,
                    "shipped": shipped, "rejected": rejected, "returned": returned,
                    "safe_stops": trips, "stopped_by": interlock,
                    "sim_seconds": sim_s, "wall_seconds": wall,
                    "items_per_wall_second": items as f64 / wall.max(1e-9),
                    "log_records": records, "log_dropped": dropped,
                    "bin_frames_fused": perception.frames,
                    "bin_frames_reused": perception.reused,
                    "fusion_ms_mean": fuse_ms,
                    "fusion_ms_max": perception.max_us as f64 / 1000.0,
                    "render_ms_mean": render_ms,
                }
            })
        );
    } else {
        println!(
            "{} bins, mean uti {:.3}, {} items packed ({} rejected, {} returned), {} safe stops; \
             {:.0} s simulated in {:.1} s wall ({:.1} items/s){}",
            reports.len(),
            mean,
            items,
            rejected,
            returned,
            trips,
            sim_s,
            wall,
            items as f64 / wall.max(1e-9),
            if args.record.is_some() {
                format!("; log: {records} records, {dropped} dropped")
            } else {
                String::new()
            }
        );
        println!(
            "bin camera: {} frames rendered ({:.2} ms mean) and fused ({:.2} ms mean, {:.2} ms \
             max), {} reused",
            perception.frames,
            render_ms,
            fuse_ms,
            perception.max_us as f64 / 1000.0,
            perception.reused
        );
    }
    if server.is_some() && args.status_linger > 0.0 {
        use std::io::Write as _;
        let _ = std::io::stdout().flush();
        std::thread::sleep(std::time::Duration::from_secs_f64(
            args.status_linger.min(3600.0),
        ));
    }
    drop(server);
    if let Some(i) = interlock {
        bail!("the cell stopped safely: {i}");
    }
    Ok(())
}

/// A 3-D picture of a finished bin: boxes coloured by arrival order, the re-packed ones
/// outlined in white, with its figures as the caption.
fn write_bin_png(
    path: &Path,
    b: &FinishedBin,
    dims: BinDims,
    report: Option<&BinReport>,
    title: &str,
) -> anyhow::Result<()> {
    use cell::pictures::{png, ramp, Box3, Picture};
    let last = b.boxes.iter().map(|x| x.arrival).max().unwrap_or(0).max(1);
    let boxes: Vec<Box3> = b
        .boxes
        .iter()
        .map(|x| Box3 {
            at: [x.x, x.y, x.z],
            size: [x.size.l, x.size.w, x.size.h],
            colour: ramp(f64::from(x.arrival) / f64::from(last)),
            outline: x.repacked.then_some([255, 255, 255]),
        })
        .collect();
    let mut caption = vec![format!("BIN {}  {title}", b.index)];
    if let Some(r) = report {
        caption.push(format!(
            "UTI {:.3}  ITEMS {}  UNPACKS {}",
            r.uti, r.items, r.unpacks
        ));
    }
    let hi = format!("{}", last + 1);
    let pic = Picture {
        dims,
        boxes: &boxes,
        buffer: Some(&[]),
        caption: &caption,
        key: Some(("ARRIVAL", "1", &hi)),
        swatches: &[([255, 255, 255], "OUTLINED: UNPACKED, PACKED AGAIN")],
        alert: None,
    };
    std::fs::write(path, png(&pic)?).with_context(|| format!("writing {}", path.display()))
}
