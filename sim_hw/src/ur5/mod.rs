//! A simulated UR5 controller speaking real RTDE, the dashboard protocol and a script port on
//! loopback.
//!
//! Start it in-process with [`spawn`] (ports 0 pick free ones), or standalone with
//! `cell sim-ur5`. The returned [`SimHandle`] gives the bound addresses, the simulator's state,
//! hooks for the cell simulation (item under the cup, photo-eye) and fault injection.
//!
//! Two clocks ([`Clock`]): real time on an absolute schedule at 500 Hz (e-Series) or 125 Hz
//! (CB3), or lockstep, where data package k+1 is sent only after an input data package
//! answered package k, and the controller time advances exactly one period per package.

pub mod dashboard;
pub mod fields;
pub mod kinematics;
pub mod motion;
pub mod robot;
pub mod rtde_server;
pub mod script;
pub mod urscript;

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drivers::rtde::ControllerVersion;

pub use robot::{Limits, LimitsError, Robot};

/// The controller generation the simulator pretends to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerModel {
    /// e-Series, software 5.11.1, 500 Hz.
    ESeries,
    /// CB3, software 3.15.8, 125 Hz.
    Cb3,
}

impl ControllerModel {
    /// Parses `5.11.1` / `3.15.8` (any 5.x or 3.x).
    pub fn from_version(v: &str) -> Option<Self> {
        match v.split('.').next()? {
            "5" => Some(ControllerModel::ESeries),
            "3" => Some(ControllerModel::Cb3),
            _ => None,
        }
    }

    pub fn version(self) -> ControllerVersion {
        match self {
            ControllerModel::ESeries => ControllerVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 108318,
            },
            ControllerModel::Cb3 => ControllerVersion {
                major: 3,
                minor: 15,
                bugfix: 8,
                build: 106339,
            },
        }
    }

    /// The controller's RTDE rate (Hz).
    pub fn frequency(self) -> f64 {
        match self {
            ControllerModel::ESeries => 500.0,
            ControllerModel::Cb3 => 125.0,
        }
    }

    /// The dashboard's `PolyscopeVersion` reply.
    pub fn polyscope_version(self) -> String {
        let v = self.version();
        let date = match self {
            ControllerModel::ESeries => "Mar 22 2021",
            ControllerModel::Cb3 => "Jun 28 2021",
        };
        format!(
            "URSoftware {}.{}.{}.{} ({date})",
            v.major, v.minor, v.bugfix, v.build
        )
    }
}

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Real time at the controller's rate on an absolute schedule.
    RealTime,
    /// One period per received input data package (see the module docs).
    Lockstep,
}

/// Everything a simulator is started with.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub model: ControllerModel,
    pub clock: Clock,
    /// Loopback ports; 0 picks a free one.
    pub rtde_port: u16,
    pub dashboard_port: u16,
    pub script_port: u16,
    pub bind_ip: std::net::IpAddr,
    pub limits: Limits,
    pub initial_q: [f64; 6],
    /// Start powered on with brakes released (robot mode RUNNING) instead of POWER_OFF.
    pub powered: bool,
}

/// A comfortable start pose above the table.
pub const HOME_Q: [f64; 6] = {
    use std::f64::consts::FRAC_PI_2;
    [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0]
};

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            model: ControllerModel::ESeries,
            clock: Clock::RealTime,
            rtde_port: 0,
            dashboard_port: 0,
            script_port: 0,
            bind_ip: std::net::Ipv4Addr::LOCALHOST.into(),
            limits: Limits::default(),
            initial_q: HOME_Q,
            powered: false,
        }
    }
}

/// Faults the tests and the cell simulation can inject.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Faults {
    /// Data packages still to be withheld (physics keeps running).
    pub stall_packets: u64,
    /// Extra delay before each data package is sent.
    pub delay: Duration,
}

/// State shared by the simulator's threads.
pub(crate) struct Core {
    pub robot: Robot,
    pub rtde: rtde_server::Hub,
    pub faults: Faults,
    /// Data packages withheld by a stall.
    pub withheld: u64,
}

pub(crate) struct Shared {
    pub core: Mutex<Core>,
    pub model: ControllerModel,
    pub clock: Clock,
    pub period: f64,
    pub stop: AtomicBool,
}

impl Shared {
    /// Locks the core; a panicked holder does not make the state unusable.
    pub fn lock(&self) -> MutexGuard<'_, Core> {
        self.core.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Advances one period and sends the data packages of that tick.
pub(crate) fn tick(shared: &Shared, core: &mut Core) {
    core.robot.step(shared.period);
    if core.faults.stall_packets > 0 {
        core.faults.stall_packets -= 1;
        core.withheld += 1;
        return;
    }
    if !core.faults.delay.is_zero() {
        std::thread::sleep(core.faults.delay);
    }
    let Core { robot, rtde, .. } = core;
    rtde.broadcast(robot);
}

/// A snapshot of what the simulated robot is doing.
#[derive(Debug, Clone, PartialEq)]
pub struct SimState {
    pub time: f64,
    pub ticks: u64,
    pub q: [f64; 6],
    pub tcp_pose: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    pub digital_outputs: u8,
    pub digital_inputs: u8,
    pub program_running: bool,
    pub moving: bool,
    pub watchdog_trips: u32,
    /// Data packages sent over RTDE in total.
    pub packages_sent: u64,
    /// Data packages withheld by stalls.
    pub packages_withheld: u64,
    pub rtde_connections: usize,
}

/// A running simulator. Dropping it shuts it down.
pub struct SimHandle {
    shared: Arc<Shared>,
    rtde_addr: SocketAddr,
    dashboard_addr: SocketAddr,
    script_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

/// Starts a simulator: binds the three ports and starts its threads.
///
/// Limits no move could respect are refused ([`std::io::ErrorKind::InvalidInput`] carrying a
/// [`LimitsError`]).
pub fn spawn(cfg: SimConfig) -> std::io::Result<SimHandle> {
    cfg.limits
        .validate()
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let rtde = TcpListener::bind((cfg.bind_ip, cfg.rtde_port))?;
    let dash = TcpListener::bind((cfg.bind_ip, cfg.dashboard_port))?;
    let script = TcpListener::bind((cfg.bind_ip, cfg.script_port))?;
    let shared = Arc::new(Shared {
        core: Mutex::new(Core {
            robot: Robot::new(cfg.initial_q, cfg.limits, cfg.powered),
            rtde: rtde_server::Hub::default(),
            faults: Faults::default(),
            withheld: 0,
        }),
        model: cfg.model,
        clock: cfg.clock,
        period: 1.0 / cfg.model.frequency(),
        stop: AtomicBool::new(false),
    });
    let mut h = SimHandle {
        shared: shared.clone(),
        rtde_addr: rtde.local_addr()?,
        dashboard_addr: dash.local_addr()?,
        script_addr: script.local_addr()?,
        threads: Vec::new(),
    };
    h.threads
        .push(accept_loop(shared.clone(), rtde, rtde_server::serve)?);
    h.threads
        .push(accept_loop(shared.clone(), dash, dashboard::serve)?);
    h.threads
        .push(accept_loop(shared.clone(), script, script::serve)?);
    if cfg.clock == Clock::RealTime {
        let s = shared.clone();
        h.threads.push(
            std::thread::Builder::new()
                .name("sim-ur5-clock".into())
                .spawn(move || clock_loop(&s))?,
        );
    }
    log::info!(
        "sim UR5 ({:?}, {:?}): rtde {}, dashboard {}, script {}",
        cfg.model,
        cfg.clock,
        h.rtde_addr,
        h.dashboard_addr,
        h.script_addr
    );
    Ok(h)
}

fn accept_loop(
    shared: Arc<Shared>,
    listener: TcpListener,
    serve: fn(Arc<Shared>, TcpStream),
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("sim-ur5-accept".into())
        .spawn(move || {
            for conn in listener.incoming() {
                if shared.stop.load(Ordering::SeqCst) {
                    break;
                }
                match conn {
                    Ok(stream) => {
                        let s = shared.clone();
                        let spawned = std::thread::Builder::new()
                            .name("sim-ur5-conn".into())
                            .spawn(move || serve(s, stream));
                        if let Err(e) = spawned {
                            log::error!("sim UR5: cannot start a connection thread: {e}");
                        }
                    }
                    Err(e) => log::warn!("sim UR5: accept failed: {e}"),
                }
            }
        })
}

/// Real-time clock: one tick per period on an absolute schedule.
fn clock_loop(shared: &Shared) {
    let start = Instant::now();
    let period = Duration::from_secs_f64(shared.period);
    let mut k: u32 = 0;
    while !shared.stop.load(Ordering::SeqCst) {
        k = k.wrapping_add(1);
        let deadline = start + period * k;
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let mut core = shared.lock();
        tick(shared, &mut core);
    }
}

impl SimHandle {
    pub fn rtde_addr(&self) -> SocketAddr {
        self.rtde_addr
    }
    pub fn dashboard_addr(&self) -> SocketAddr {
        self.dashboard_addr
    }
    pub fn script_addr(&self) -> SocketAddr {
        self.script_addr
    }
    pub fn model(&self) -> ControllerModel {
        self.shared.model
    }

    /// What the robot is doing now.
    pub fn state(&self) -> SimState {
        let c = self.shared.lock();
        let r = &c.robot;
        SimState {
            time: r.time,
            ticks: r.ticks,
            q: r.q,
            tcp_pose: r.tcp_pose,
            robot_mode: r.robot_mode,
            safety_mode: r.safety_mode,
            runtime_state: r.runtime_state,
            digital_outputs: r.digital_outputs,
            digital_inputs: r.digital_inputs,
            program_running: r.program.is_some(),
            moving: r.motion.is_some() || r.coast.is_some(),
            watchdog_trips: r.watchdog_trips,
            packages_sent: c.rtde.packages_sent,
            packages_withheld: c.withheld,
            rtde_connections: c.rtde.connection_count(),
        }
    }

    /// Runs `f` on the robot model under the lock (for set-ups the other methods lack).
    pub fn with_robot<T>(&self, f: impl FnOnce(&mut Robot) -> T) -> T {
        f(&mut self.shared.lock().robot)
    }

    /// Advances `n` ticks and sends their packages (any clock; lockstep without a client).
    pub fn step(&self, n: u32) {
        for _ in 0..n {
            let mut core = self.shared.lock();
            tick(&self.shared, &mut core);
        }
    }

    /// Cell hook: an item is (or is no longer) under the suction cup.
    pub fn set_item_under_cup(&self, present: bool) {
        self.with_robot(|r| {
            r.item_under_cup = present;
            r.update_inputs();
        });
    }

    /// The pendant's mode switch (e-Series): Remote Control (`true`) or Local.
    pub fn set_remote_control(&self, remote: bool) {
        self.with_robot(|r| r.remote_control = remote);
    }

    /// Cell hook: the photo-eye sees an item.
    pub fn set_photo_eye(&self, blocked: bool) {
        self.with_robot(|r| {
            r.photo_eye = blocked;
            r.update_inputs();
        });
    }

    /// Fault: vacuum lost (the item drops) until cleared.
    pub fn set_vacuum_loss(&self, lost: bool) {
        self.with_robot(|r| {
            r.vacuum_lost = lost;
            r.update_inputs();
        });
    }

    /// Fault: protective stop now.
    pub fn protective_stop(&self) {
        self.with_robot(Robot::protective_stop);
    }

    /// Fault: emergency stop now.
    pub fn emergency_stop(&self) {
        self.with_robot(Robot::emergency_stop);
    }

    /// Pulls the emergency stop button out again; the arm then needs power on and brake release.
    pub fn release_emergency_stop(&self) {
        self.with_robot(Robot::release_emergency_stop);
    }

    /// Fault: closes every RTDE connection.
    pub fn drop_rtde_connections(&self) {
        self.shared.lock().rtde.drop_all();
    }

    /// Fault: withholds the next `n` data packages while time goes on.
    pub fn stall_packets(&self, n: u64) {
        self.shared.lock().faults.stall_packets = n;
    }

    /// Fault: delays every data package by `d` (zero clears it).
    pub fn delay_packets(&self, d: Duration) {
        self.shared.lock().faults.delay = d;
    }

    /// Stops every thread and closes the ports.
    pub fn shutdown(&mut self) {
        if self.shared.stop.swap(true, Ordering::SeqCst) {
            return;
        }
        self.shared.lock().rtde.drop_all();
        for addr in [self.rtde_addr, self.dashboard_addr, self.script_addr] {
            // Wakes the accept loop so it sees the stop flag.
            let _ = TcpStream::connect_timeout(&addr, Duration::from_millis(200));
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}
