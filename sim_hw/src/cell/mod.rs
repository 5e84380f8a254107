//! The simulated cell behind the controller's hardware traits: the simulated UR5 over loopback
//! RTDE in lockstep, a conveyor with a photo-eye, a world of boxes (bin, buffer, gripper,
//! reject lane), two depth cameras rendered from the scene and read through the real
//! perception path ([`perception`]: `calibration`'s heightmap fusion and item measurement), an
//! operator who exchanges bins and performs the documented recoveries, and fault injection.
//!
//! Everything advances with the control ticks, so a run is a pure function of its settings.

pub mod hil;
pub mod perception;
pub mod session;
pub mod soak;
mod world;

pub use perception::CameraNoise;
pub use world::{BinBox, FinishedBin, World};

use controller::config::CellGeometry;
use controller::hw::{BinCamera, CellPanel, Conveyor, ConveyorCamera, RobotLink, Suction};
use controller::io::{BinObs, CellSignals, ItemObs, Outputs, RobotInputs};
use controller::ur::{robot_mode, runtime_state, safety_mode};
use drivers::cell_link::UrLink;
use drivers::rtde::ClientConfig;
use perception::{BinJob, Cameras, ItemJob, CAMERA_LATENCY_TICKS};
use planner::dataset::Sequence;
use planner::geometry::Item;

use crate::netfault::{FaultProxy, Framing, NetFault};
use crate::ur5::{spawn, Clock, ControllerModel, SimConfig, SimHandle};

/// Settings of the simulated cell.
#[derive(Clone, Debug)]
pub struct SimCellConfig {
    pub geometry: CellGeometry,
    /// One conveyor sequence per bin.
    pub manifests: Vec<Sequence>,
    /// Ticks the conveyor runs to bring the next item to the photo-eye.
    pub conveyor_ticks: u32,
    /// Ticks between camera frames.
    pub camera_period: u32,
    /// Ticks the operator needs to exchange a bin.
    pub exchange_ticks: u32,
    /// The operator performs the documented recovery after a safe stop by himself.
    pub auto_recover: bool,
    /// Ticks the operator waits before starting a recovery.
    pub recover_delay: u32,
    /// Depth noise of the simulated cameras.
    pub camera_noise: CameraNoise,
    /// The controller reaches the simulated UR5's RTDE port through a fault-injecting proxy
    /// ([`crate::netfault`]), so that [`Fault::Net`] can strike on the wire; its reads then
    /// time out after [`NET_FAULT_READ_TIMEOUT`].
    pub net_faults: bool,
}

/// The RTDE read timeout of a cell behind the fault proxy: a package held longer counts as
/// missed (and then comes late), as on a real network.
pub const NET_FAULT_READ_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(50);

impl SimCellConfig {
    pub fn new(geometry: CellGeometry, manifests: Vec<Sequence>) -> Self {
        SimCellConfig {
            geometry,
            manifests,
            conveyor_ticks: 250,
            camera_period: 15,
            exchange_ticks: 500,
            auto_recover: true,
            recover_delay: 100,
            camera_noise: CameraNoise::none(),
            net_faults: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimCellError {
    #[error("simulated UR5: {0}")]
    Sim(#[from] std::io::Error),
    #[error("RTDE: {0}")]
    Rtde(#[from] drivers::rtde::RtdeError),
    #[error("robot program: {0}")]
    Program(#[from] crate::ur5::robot::StartError),
    #[error("cameras: {0}")]
    Perception(#[from] perception::PerceptionError),
}

/// A fault to inject at a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    ProtectiveStop,
    EmergencyStop,
    VacuumLoss,
    Disconnect,
    /// Withhold this many packets.
    Stall(u64),
    /// The bin camera stops delivering for this many ticks.
    CameraFreeze(u32),
    /// Both cameras' frames have no depth at all (every pixel a hole) for this many ticks.
    CameraBlind(u32),
    /// The next item released into the bin lands this many cells off (x, y).
    Displace(i8, i8),
    /// A fault on the wire between the controller and the robot (needs
    /// [`SimCellConfig::net_faults`]).
    Net(NetFault),
}

/// Wall-clock cost of the bin camera's fusion, and of rendering its frames (informational).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PerceptionStats {
    pub frames: u64,
    /// Fusion (calibration::HeightmapFusion) alone.
    pub total_us: u64,
    pub max_us: u32,
    /// Rendering the depth frame.
    pub render_us: u64,
    /// Frames delivered again unchanged (noise-free camera, unchanged bin).
    pub reused: u64,
}

/// A noisy bin camera renders an unchanged bin again every this many frames.
const NOISY_REFRESH_FRAMES: u32 = 8;

// Fixed size on purpose: boxing the frame would allocate on the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
enum PendingBin {
    Cached(BinObs),
    /// Rendering on the camera thread, of this bin version; cacheable if noise-free.
    Thread {
        version: u64,
        cacheable: bool,
    },
}

/// The simulated cell.
pub struct SimCell {
    pub sim: SimHandle,
    pub link: UrLink,
    pub world: World,
    cfg: SimCellConfig,
    exchange_request: bool,
    exchange_ticks: u32,
    frame: u32,
    camera_frozen_until: u64,
    under_cup: bool,
    photo_eye: bool,
    vacuum_loss: bool,
    /// Tick of the last safe-stop-looking robot state, for the operator.
    recovering: Option<u64>,
    resume_pulse: bool,
    pub faults_injected: u32,
    /// Tool yaw of the last commanded move.
    yaw: f64,
    ik: IkThread,
    cameras: Cameras,
    blind_until: u64,
    pending_bin: Option<(u64, PendingBin)>,
    last_bin: Option<(u64, BinObs)>,
    /// Measurement of arrival number `.0`.
    measured: Option<(u64, Item)>,
    pending_item: Option<(u64, u64)>,
    pub perception: PerceptionStats,
    /// The fault proxy on the RTDE link, with [`SimCellConfig::net_faults`].
    pub proxy: Option<FaultProxy>,
}

impl SimCell {
    /// Starts the simulated UR5 (lockstep, e-Series 500 Hz, powered), connects, starts the
    /// program.
    pub fn start(cfg: SimCellConfig, move_timeout_ticks: u32) -> Result<SimCell, SimCellError> {
        // The default limits have the table 0.3 m below the robot's base.
        let limits = crate::ur5::Limits::default();
        let sim = spawn(SimConfig {
            clock: Clock::Lockstep,
            model: ControllerModel::ESeries,
            powered: true,
            limits,
            ..SimConfig::default()
        })?;
        sim.with_robot(|r| r.start_program("cell", 5.0))?;
        let (proxy, rtde, read_timeout) = if cfg.net_faults {
            let p = FaultProxy::spawn(sim.rtde_addr(), Framing::Rtde)?;
            let addr = p.addr();
            (Some(p), addr, NET_FAULT_READ_TIMEOUT)
        } else {
            // Lockstep: a package always comes; the timeout only bounds a machine's stall.
            (None, sim.rtde_addr(), std::time::Duration::from_secs(5))
        };
        let link = UrLink::connect(
            rtde,
            ClientConfig {
                read_timeout,
                ..ClientConfig::default()
            },
            500.0,
            move_timeout_ticks,
        )?;
        let world = World::new(cfg.geometry.clone(), cfg.manifests.clone());
        let cameras = Cameras::start(&cfg.geometry, cfg.camera_noise)?;
        Ok(SimCell {
            sim,
            link,
            world,
            cfg,
            exchange_request: false,
            exchange_ticks: 0,
            frame: 0,
            camera_frozen_until: 0,
            under_cup: false,
            photo_eye: false,
            vacuum_loss: false,
            recovering: None,
            resume_pulse: false,
            faults_injected: 0,
            yaw: 0.0,
            ik: IkThread::spawn()?,
            cameras,
            blind_until: 0,
            pending_bin: None,
            last_bin: None,
            measured: None,
            pending_item: None,
            perception: PerceptionStats::default(),
            proxy,
        })
    }

    pub fn inject(&mut self, f: Fault, tick: u64) {
        self.faults_injected += 1;
        match f {
            Fault::ProtectiveStop => self.sim.protective_stop(),
            Fault::EmergencyStop => self.sim.emergency_stop(),
            Fault::VacuumLoss => {
                self.vacuum_loss = true;
                self.sim.set_vacuum_loss(true);
            }
            Fault::Disconnect => self.sim.drop_rtde_connections(),
            Fault::Stall(n) => {
                self.sim.stall_packets(n);
                self.link.skip_packets(n);
            }
            Fault::CameraFreeze(n) => self.camera_frozen_until = tick + n as u64,
            Fault::CameraBlind(n) => self.blind_until = tick + n as u64,
            Fault::Displace(dx, dy) => self.world.displace_next(dx, dy),
            Fault::Net(f) => match &self.proxy {
                Some(p) => p.arm(f),
                None => log::warn!("sim cell: {f:?} needs the fault proxy (net_faults)"),
            },
        }
    }

    /// The operator's documented recovery, one action per tick while the robot is not ready:
    /// clear a vacuum fault and put a dropped item in the reject lane, release an emergency
    /// stop and power on, unlock a protective stop (refused for 5 s), restart the program;
    /// then press resume.
    fn operate(&mut self, tick: u64) -> bool {
        let s = self.link.state();
        let stopped = s.safety_mode != safety_mode::NORMAL
            || s.robot_mode != robot_mode::RUNNING
            || s.runtime_state != runtime_state::PLAYING;
        if self.recovering.is_none() && log::log_enabled!(log::Level::Debug) {
            log::debug!(
                "operator: recovering at tick {tick}, q = {:?}",
                self.sim.state().q
            );
        }
        let since = *self.recovering.get_or_insert(tick);
        if tick < since + self.cfg.recover_delay as u64 {
            return false;
        }
        if self.vacuum_loss {
            self.vacuum_loss = false;
            self.sim.set_vacuum_loss(false);
            self.world.clear_dropped();
            return false;
        }
        self.world.clear_dropped();
        if stopped {
            let (safety, mode, runtime) = (s.safety_mode, s.robot_mode, s.runtime_state);
            self.sim.with_robot(|r| {
                if safety == safety_mode::ROBOT_EMERGENCY_STOP
                    || safety == safety_mode::SYSTEM_EMERGENCY_STOP
                {
                    r.release_emergency_stop();
                } else if safety == safety_mode::PROTECTIVE_STOP {
                    r.unlock_protective_stop();
                } else if mode != robot_mode::RUNNING {
                    r.robot_mode = robot_mode::RUNNING;
                } else if runtime == runtime_state::PAUSED {
                    // Play would resume the move the controller abandoned at the stop (UR
                    // keeps it pending); the cell stops the program and sends it again.
                    r.stop_program();
                    let _ = r.start_program("cell", 5.0);
                } else if runtime != runtime_state::PLAYING {
                    let _ = r.start_program("cell", 5.0);
                }
            });
            return false;
        }
        true
    }

    /// The calibration the simulated cameras are placed by.
    pub fn calibration(&self) -> &calibration::CalibrationFile {
        &self.cameras.calibration
    }

    /// The bin camera: a frame every `camera_period` ticks, rendered and fused on its thread
    /// and delivered [`CAMERA_LATENCY_TICKS`] later. A noise-free camera looking at an
    /// unchanged bin would render the identical frame again, so its last result is reused
    /// (exactly); a noisy one re-renders every [`NOISY_REFRESH_FRAMES`] frames.
    fn bin_frame(&mut self, tick: u64) -> Option<BinObs> {
        let mut out = None;
        if let Some((at, p)) = self.pending_bin.filter(|(at, _)| tick >= *at) {
            let _ = at;
            self.pending_bin = None;
            out = match p {
                PendingBin::Cached(obs) => {
                    self.perception.reused += 1;
                    Some(obs)
                }
                PendingBin::Thread { version, cacheable } => self.cameras.bin.recv().map(|r| {
                    let s = &mut self.perception;
                    s.frames += 1;
                    s.total_us += r.fuse_us as u64;
                    s.max_us = s.max_us.max(r.fuse_us);
                    s.render_us += r.render_us as u64;
                    if cacheable {
                        self.last_bin = Some((version, r.obs));
                    }
                    r.obs
                }),
            };
        }
        let period = self.cfg.camera_period as u64;
        if !tick.is_multiple_of(period) || tick < self.camera_frozen_until {
            return out;
        }
        if self.pending_bin.is_some() {
            return out;
        }
        self.frame += 1;
        let blind = tick < self.blind_until;
        let version = self.world.version();
        let noisy = self.cfg.camera_noise.model.is_some();
        let cacheable = !blind;
        // A noisy camera renders a fresh frame of an unchanged bin every few periods only (its
        // frames differ by noise alone; rendering one costs milliseconds of wall time).
        let refresh = noisy && self.frame.is_multiple_of(NOISY_REFRESH_FRAMES);
        let pending = match self.last_bin {
            Some((v, mut obs)) if v == version && cacheable && !refresh => {
                obs.frame = self.frame;
                obs.captured = tick;
                PendingBin::Cached(obs)
            }
            _ => {
                let boxes = self.world.bin_boxes();
                let job = BinJob::of(self.frame, tick, boxes, blind);
                if !self.cameras.bin.send(job) {
                    log::warn!("sim cell: the bin camera thread is gone");
                    return out;
                }
                PendingBin::Thread { version, cacheable }
            }
        };
        self.pending_bin = Some((tick + CAMERA_LATENCY_TICKS, pending));
        out
    }

    /// The conveyor camera: once an item is at the pick position, frames are rendered and
    /// measured until one measurement succeeds; that measurement is then reported every
    /// `camera_period` ticks while the item stays there.
    fn item_frame(&mut self, tick: u64) -> Option<ItemObs> {
        let arrival = self.world.arrivals();
        if let Some((_, of)) = self.pending_item.filter(|(at, _)| tick >= *at) {
            self.pending_item = None;
            if let Some(Some(item)) = self.cameras.conveyor.recv() {
                if of == arrival {
                    self.measured = Some((of, item));
                }
            }
        }
        if !tick.is_multiple_of(self.cfg.camera_period as u64) {
            return None;
        }
        let at_pick = self.world.at_pick()?;
        match self.measured {
            Some((a, item)) if a == arrival => Some(ItemObs {
                frame: self.frame,
                item,
            }),
            _ => {
                if self.pending_item.is_none() {
                    let job = ItemJob {
                        frame: self.frame,
                        item: at_pick,
                        blind: tick < self.blind_until,
                    };
                    if self.cameras.conveyor.send(job) {
                        self.pending_item = Some((tick + CAMERA_LATENCY_TICKS, arrival));
                    }
                }
                None
            }
        }
    }
}

impl RobotLink for SimCell {
    fn read_state(&mut self, tick: u64, out: &mut RobotInputs) {
        self.link.read_state(tick, out);
        if out.fresh {
            let s = *self.link.state();
            let suction = s.digital_output(drivers::io::SUCTION_OUTPUT as u32);
            let conveyor = s.digital_output(drivers::io::CONVEYOR_OUTPUT as u32);
            let vacuum = s.digital_input(drivers::io::VACUUM_INPUT as u32);
            self.world.update(
                &s.actual_tcp_pose,
                self.yaw,
                suction,
                vacuum,
                conveyor,
                self.cfg.conveyor_ticks,
            );
            let cup = self.world.item_under_cup(&s.actual_tcp_pose);
            if cup != self.under_cup {
                self.under_cup = cup;
                self.sim.set_item_under_cup(cup);
            }
            let eye = self.world.at_pick().is_some();
            if eye != self.photo_eye {
                self.photo_eye = eye;
                self.sim.set_photo_eye(eye);
            }
        }
    }

    fn write_command(&mut self, out: &Outputs) {
        if let Some(controller::io::MotionCommand::MoveL { pose, .. }) = out.command {
            self.yaw = world::yaw_of(&pose);
            // Solve the target here, taking the solution nearest the home pose: the simulated
            // arm's linear moves follow the nearest solution step by step, which drifts into
            // flipped and wound-up configurations over a long run.
            match self.ik.solve(pose) {
                Some(q) => {
                    self.link.request_joint_move(q, 3.0, 12.0);
                    let mut o = *out;
                    o.command = None;
                    self.link.write_command(&o);
                    return;
                }
                None => log::warn!("sim cell: no inverse kinematics for {pose:?}"),
            }
        }
        self.link.write_command(out);
    }
}

impl BinCamera for SimCell {
    fn poll_bin(&mut self, tick: u64) -> Option<BinObs> {
        self.bin_frame(tick)
    }
}

impl ConveyorCamera for SimCell {
    fn poll_item(&mut self, tick: u64) -> Option<ItemObs> {
        self.item_frame(tick)
    }
}

impl Conveyor for SimCell {
    fn set_running(&mut self, on: bool) {
        self.link.set_running(on);
    }
}

impl Suction for SimCell {
    fn set_suction(&mut self, on: bool) {
        self.link.set_suction(on);
    }
}

impl CellPanel for SimCell {
    fn signals(&mut self, tick: u64) -> CellSignals {
        let mut s = CellSignals::default();
        if self.exchange_request {
            self.exchange_ticks += 1;
            if self.exchange_ticks == self.cfg.exchange_ticks {
                self.world.exchange_bin();
            }
            s.bin_ready = self.exchange_ticks >= self.cfg.exchange_ticks;
        } else {
            self.exchange_ticks = 0;
        }
        let st = self.link.state();
        let robot_bad = st.safety_mode != safety_mode::NORMAL
            || st.robot_mode != robot_mode::RUNNING
            || st.runtime_state != runtime_state::PLAYING;
        let want = self.resume_pulse || self.recovering.is_some() || robot_bad;
        if want && (self.cfg.auto_recover || self.resume_pulse) && self.operate(tick) {
            s.resume = true;
            self.recovering = None;
            self.resume_pulse = false;
        }
        s
    }

    fn set_exchange_request(&mut self, on: bool) {
        self.exchange_request = on;
    }
}

impl SimCell {
    pub fn auto_recover(&self) -> bool {
        self.cfg.auto_recover
    }

    /// Asks the operator to recover and press resume (the control loop is in a safe stop).
    pub fn press_resume(&mut self) {
        self.resume_pulse = true;
    }
}

/// The simulated arm's inverse kinematics, on a thread of its own: it is the robot
/// controller's work (and allocates), not the control thread's.
pub(crate) struct IkThread {
    tx: std::sync::mpsc::SyncSender<[f64; 6]>,
    rx: std::sync::mpsc::Receiver<Option<[f64; 6]>>,
}

impl IkThread {
    pub(crate) fn spawn() -> std::io::Result<IkThread> {
        let (tx, req) = std::sync::mpsc::sync_channel::<[f64; 6]>(1);
        let (ans, rx) = std::sync::mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("sim-ik".into())
            .spawn(move || {
                for pose in req {
                    let t = crate::ur5::kinematics::from_pose_vector(&pose);
                    let q = crate::ur5::kinematics::inverse_nearest(&t, &crate::ur5::HOME_Q);
                    if ans.send(q).is_err() {
                        break;
                    }
                }
            })?;
        // Set up the blocking receive's per-thread context now (it allocates once).
        let _ = rx.recv_timeout(std::time::Duration::from_millis(1));
        Ok(IkThread { tx, rx })
    }

    /// The joint solution nearest the home pose (waits for it: lockstep).
    pub(crate) fn solve(&self, pose: [f64; 6]) -> Option<[f64; 6]> {
        self.tx.send(pose).ok()?;
        self.rx.recv().ok().flatten()
    }
}
