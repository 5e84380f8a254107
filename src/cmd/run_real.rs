//! `cell run --config cell.toml`: the real cell.
//!
//! The robot over RTDE (`drivers::cell_link::UrLink`: state in, the register protocol of our
//! URScript program, suction and conveyor on its digital outputs); our program is sent to the
//! script port at start. Cameras: the two D435i when built with the cargo feature `realsense`
//! (`drivers::realsense::cell`), or `cameras.source = "sim"` for hardware in the loop
//! (`sim_hw::cell::hil`: simulated conveyor, vacuum sensor and rendered cameras around the
//! real robot link). This file only wires the configuration to them.
//!
//! Signals: SIGTERM or SIGINT asks for a safe stop — the move under way finishes, the robot
//! program is stopped (register protocol, then the dashboard's `stop`), the cycle log is
//! flushed, exit 0. SIGUSR1 is the operator's resume after a safe stop.

use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context};
use controller::cell_config::{CameraSource, CellConfig};
use controller::hw::Hardware;
use controller::logger::LogSender;
use controller::planner_thread::{PlannerLink, PlannerSpec};
use controller::replay::LogHeader;
use controller::runner::Runner;
use controller::step::{Controller, Phase};
use drivers::cell_link::UrLink;
use drivers::panel::PanelFlags;
use drivers::rtde::ClientConfig;
use drivers::urscript::{send_program, ProgramParams};
use planner::geometry::BinDims;
use planner::mdp::{EnvConfig, UnpackRule};
use sim_hw::cell::hil::HilCell;

pub fn run(path: &Path, record: Option<&Path>) -> anyhow::Result<()> {
    let (cfg, cal) = CellConfig::load_with_calibration(path)?;
    let c = &cfg.controller;
    log::info!(
        "{}: valid; robot {}:{}, cameras {:?} ({} / {})",
        path.display(),
        cfg.robot.host,
        cfg.robot.rtde_port,
        cfg.cameras.source,
        cfg.cameras.bin_serial,
        cfg.cameras.conveyor_serial
    );
    let dims = c.geometry.bin;
    let unpack: UnpackRule = cfg.planner.unpack.parse().map_err(anyhow::Error::msg)?;
    let limits = super::pun_eval::PunArgs::default();
    let env = EnvConfig {
        heuristic_masks: false,
        ..EnvConfig::bins(
            BinDims {
                l: dims.l,
                w: dims.w,
                h: dims.h,
            },
            c.buffer,
            1,
        )
    }
    .unpack_limits(limits.max_unpacks_per_item, limits.depth());
    // A PUN policy's model is loaded (and refused) before the robot is touched.
    let args = super::pun_eval::PunArgs {
        model: cfg.model_path(path),
        quantized: cfg.planner.quantized,
        no_swaps: !cfg.planner.swaps,
        swap_margin: cfg.planner.swap_margin,
        unpack_cost: cfg.planner.unpack_cost.unwrap_or(0.0),
        views: cfg.planner.views,
        unpack_margin: cfg.planner.unpack_margin,
        ..Default::default()
    };
    let (policy, env) =
        super::pun_eval::cell_planner(&cfg.planner.policy, unpack, &args, None, env)
            .with_context(|| format!("{}: planner.model", path.display()))?;
    // Refuse an unusable camera source before touching the robot.
    let manifests = match cfg.cameras.source {
        CameraSource::Realsense => {
            if !cfg!(feature = "realsense") {
                bail!(
                    "{}: cameras.source = \"realsense\" needs the RealSense cameras, but this \
                     binary was built without the cargo feature `realsense`: rebuild with \
                     `cargo build --release --features realsense` (librealsense 2.56), or set \
                     cameras.source = \"sim\" for hardware in the loop",
                    path.display()
                );
            }
            None
        }
        CameraSource::Sim => {
            let (_, _, seqs) = super::eval::load_sequences(
                &cfg.sim.dataset,
                cfg.orders.bins as usize,
                cfg.sim.seed,
                dims,
                false,
                false,
            )?;
            Some(seqs)
        }
    };
    let orders: Vec<usize> = match &manifests {
        Some(m) => m.iter().map(|s| s.len()).collect(),
        None => vec![cfg.orders.items_per_bin as usize; cfg.orders.bins as usize],
    };
    let flags = PanelFlags::default();
    signals::install(&flags)?;

    let host: IpAddr = cfg.robot.host.parse().context("robot.host")?;
    let (rtde_port, script_port) = (cfg.robot.rtde_port, cfg.robot.script_port);
    let mut c = c.clone();
    if cfg.robot.period_from_controller {
        // CB3 serves RTDE at up to 125 Hz, e-Series at 500: run as fast as this one serves.
        let v = drivers::cell_link::probe_controller_version(
            SocketAddr::new(host, rtde_port),
            &ClientConfig::default(),
        )
        .with_context(|| format!("RTDE {host}:{rtde_port}: reading the controller version"))?;
        let period = 1.0 / v.max_frequency();
        if period != c.period_s {
            c = c.at_period(period);
        }
        println!(
            "cell: controller software {}.{}: control period {} ms (robot.period_from_controller)",
            v.major,
            v.minor,
            period * 1000.0
        );
    }
    let dashboard_port = cfg.robot.dashboard_port;
    let (period_s, move_timeout) = (c.period_s, c.move_timeout_ticks);
    // Called last, right before the loop: the robot's data stream must not queue up unread,
    // and the program arms its heartbeat watchdog as soon as it starts.
    let connect = move || -> anyhow::Result<UrLink> {
        let link = UrLink::connect(
            SocketAddr::new(host, rtde_port),
            ClientConfig {
                read_timeout: Duration::from_millis((period_s * 1000.0 * 2.0).ceil() as u64),
                ..ClientConfig::default()
            },
            1.0 / period_s,
            move_timeout,
        )
        .with_context(|| format!("RTDE {host}:{rtde_port}"))?
        // After a lost link the heartbeat watchdog has stopped the program: send it again.
        .resend_program_to(SocketAddr::new(host, script_port), ProgramParams::default())
        // A safety stop pauses the program with its move pending, and `play` would finish
        // that move: stop the paused program from the dashboard, then send it again.
        .stop_paused_program_via(SocketAddr::new(host, dashboard_port));
        // e-Series refuses scripts from the network in Local mode, silently for the sender.
        let dash = SocketAddr::new(host, dashboard_port);
        match drivers::dashboard::DashboardClient::connect(dash, Duration::from_secs(2))
            .and_then(|mut d| d.is_in_remote_control())
        {
            Ok(Some(false)) => anyhow::bail!(
                "the robot is in Local mode: switch the teach pendant to Remote Control, or it \
                 refuses our program on port {script_port}"
            ),
            Ok(_) => {}
            Err(e) => log::warn!("dashboard {dash}: {e}; Remote Control mode not checked"),
        }
        let params = ProgramParams::default();
        send_program(
            SocketAddr::new(host, script_port),
            &params,
            Duration::from_secs(5),
        )
        .with_context(|| format!("sending our program to {host}:{script_port}"))?;
        println!(
            "cell: connected to {host}:{rtde_port}, program {} sent; SIGTERM stops",
            params.name
        );
        Ok(link)
    };
    let planner = PlannerLink::spawn(
        PlannerSpec {
            policy,
            seed: cfg.planner.seed,
            env,
            orders,
        },
        None,
    )?;
    let log_path = record.map(Path::to_path_buf).or_else(|| cfg.log_path(path));
    let (status_server, tap) = match cfg.status.listen {
        Some(addr) => {
            let g = c.geometry.bin;
            let dims = planner::geometry::BinDims {
                l: g.l,
                w: g.w,
                h: g.h,
            };
            let (server, tap) =
                cell::status::start(addr, dims, c.period_s, cfg.planner.policy.clone())?;
            println!("cell: status page on http://{}/", server.addr);
            (Some(server), Some(tap))
        }
        None => (None, None),
    };
    let log = if log_path.is_some() || tap.is_some() {
        let header = LogHeader {
            config: c.clone(),
            run: serde_json::json!({
                "policy": cfg.planner.policy,
                "seed": cfg.planner.seed,
                "bins": cfg.orders.bins,
                "cameras": format!("{:?}", cfg.cameras.source),
            }),
        };
        let w: Box<dyn std::io::Write + Send> = match &log_path {
            Some(p) => Box::new(
                std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
            ),
            None => Box::new(std::io::sink()),
        };
        Some(LogSender::spawn_tapped(
            w,
            serde_json::to_string(&header)?,
            1 << 16,
            tap,
        )?)
    } else {
        None
    };
    let ctrl = Controller::new(c.clone());
    let dashboard = SocketAddr::new(host, cfg.robot.dashboard_port);
    let timing = status_server.as_ref().map(|s| s.timing.clone());
    match manifests {
        Some(m) => {
            let hw = HilCell::with_sim_cameras(connect, c.geometry.clone(), m, flags)?;
            drive(
                Runner::new(hw, ctrl, planner, log),
                c.period_s,
                dashboard,
                &cfg.realtime,
                timing,
            )
        }
        #[cfg(feature = "realsense")]
        None => {
            let hw = real_cell(&cfg, &cal, connect, flags)?;
            drive(
                Runner::new(hw, ctrl, planner, log),
                c.period_s,
                dashboard,
                &cfg.realtime,
                timing,
            )
        }
        #[cfg(not(feature = "realsense"))]
        None => {
            let _ = (&cal, connect);
            bail!("built without the cargo feature `realsense`")
        }
    }
}

/// The control loop until every bin is done or a stop was asked for; then the robot program
/// is stopped and the log closed.
fn drive<H: Hardware>(
    mut r: Runner<H>,
    period_s: f64,
    dashboard: SocketAddr,
    realtime: &drivers::realtime::RealtimeConfig,
    timing: Option<std::sync::Arc<controller::runner::CycleTiming>>,
) -> anyhow::Result<()> {
    if let Some(t) = timing {
        r.time_cycles(t);
    }
    // Every other thread (planner, logger, cameras, signals) exists by now and keeps the
    // normal policy: threads inherit the policy of the thread that creates them.
    if !realtime.is_empty() {
        let applied = drivers::realtime::apply(realtime);
        println!(
            "cell: control thread {}",
            if applied.all_ok() {
                format!("real-time as configured ({realtime:?})")
            } else {
                format!("at normal priority: {}", applied.refusals().join("; "))
            }
        );
    }
    let mut reported = 0;
    while r.ctrl.phase() != Phase::Finished {
        r.cycle();
        if r.ctrl.bins_done() > reported {
            reported = r.ctrl.bins_done();
            let b = r.ctrl.last_report();
            println!(
                "bin {:>3}: uti {:.3}  items {:>3}  unpacks {:>2}  {:>7.1} s  faults {}",
                b.bin,
                b.uti,
                b.items,
                b.unpacks,
                b.ticks as f64 * period_s,
                b.faults
            );
        }
    }
    // The step asked the program to quit (register protocol) on its way to Finished; send a
    // few more cycles' worth of that, then stop it from the dashboard as well.
    for _ in 0..10 {
        r.cycle();
    }
    stop_program(dashboard);
    let c = &r.ctrl;
    println!(
        "cell: stopped ({}), {} bins done, {} safe stops",
        c.interlock().map_or("finished", |i| i.name()),
        c.bins_done(),
        c.trips()
    );
    if let Some(log) = r.log.take() {
        let dropped = log.dropped();
        let n = log.finish().context("flushing the cycle log")?;
        println!("cell: log {n} records, {dropped} dropped");
    }
    Ok(())
}

fn stop_program(addr: SocketAddr) {
    match drivers::dashboard::DashboardClient::connect(addr, Duration::from_secs(2)) {
        Ok(mut d) => {
            if let Err(e) = d.stop() {
                log::warn!("dashboard stop: {e}");
            }
        }
        Err(e) => log::warn!("dashboard {addr}: {e}"),
    }
}

/// The two D435i and the robot link as the controller's hardware (`drivers::realsense::cell`).
/// The cameras start before the robot link: its data stream must not queue up unread.
#[cfg(feature = "realsense")]
fn real_cell(
    cfg: &CellConfig,
    cal: &calibration::CalibrationFile,
    connect: impl FnOnce() -> anyhow::Result<UrLink>,
    flags: PanelFlags,
) -> anyhow::Result<drivers::realsense::cell::RealCell> {
    use drivers::realsense::cell::{RealCameras, RealCell};
    let cameras = RealCameras::open(&cfg.cameras.bin_serial, &cfg.cameras.conveyor_serial, cal)?;
    Ok(RealCell::new(connect()?, cameras, flags))
}

/// SIGTERM/SIGINT (stop) and SIGUSR1 (resume). The handlers (signal-hook) only set flags the
/// control loop reads; the signals are blocked on every thread but one watcher thread, so no
/// socket read of the control loop is ever interrupted (a read with a timeout is not restarted
/// after a handler runs: it would fail with EINTR and look like a lost link).
mod signals {
    use super::PanelFlags;
    use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};

    fn mask(how: libc::c_int) -> std::io::Result<()> {
        // SAFETY: FFI edge. `set` is a plain C struct that sigemptyset initialises before any
        // other use; every pointer passed lives for the duration of its call, and
        // pthread_sigmask only changes the calling thread's signal mask.
        let rc = unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            for s in [SIGINT, SIGTERM, SIGUSR1] {
                libc::sigaddset(&mut set, s);
            }
            libc::pthread_sigmask(how, &set, std::ptr::null_mut())
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::from_raw_os_error(rc))
        }
    }

    /// Installs the handlers and the watcher thread; call before any other thread starts
    /// (threads inherit the blocked mask).
    pub fn install(flags: &PanelFlags) -> std::io::Result<()> {
        for s in [SIGTERM, SIGINT] {
            signal_hook::flag::register(s, flags.shutdown.clone())?;
        }
        signal_hook::flag::register(SIGUSR1, flags.resume.clone())?;
        mask(libc::SIG_BLOCK)?;
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(|| {
                if let Err(e) = mask(libc::SIG_UNBLOCK) {
                    log::warn!("signal watcher: {e}");
                }
                loop {
                    std::thread::park();
                }
            })?;
        Ok(())
    }
}
