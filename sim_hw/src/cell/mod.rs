//! The simulated cell behind the controller's hardware traits: the simulated UR5 over loopback
//! RTDE in lockstep, a conveyor with a photo-eye, a world of boxes (bin, buffer, gripper,
//! reject lane), ideal depth cameras (the heightmap the scene has, no noise), an operator who
//! exchanges bins and performs the documented recoveries, and fault injection.
//!
//! Everything advances with the control ticks, so a run is a pure function of its settings.

pub mod session;
mod world;

pub use world::{FinishedBin, World};

use controller::config::CellGeometry;
use controller::hw::{BinCamera, CellPanel, Conveyor, ConveyorCamera, RobotLink, Suction};
use controller::io::{BinObs, CellSignals, ItemObs, Outputs, RobotInputs};
use drivers::cell_link::UrLink;
use drivers::rtde::ClientConfig;
use planner::dataset::Sequence;
use planner::geometry::MAX_CELLS;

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
}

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
    Program(&'static str),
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
}

impl SimCell {
    /// Starts the simulated UR5 (lockstep, e-Series 500 Hz, powered), connects, starts the
    /// program.
    pub fn start(cfg: SimCellConfig, move_timeout_ticks: u32) -> Result<SimCell, SimCellError> {
        let mut limits = crate::ur5::Limits::default();
        // The table is 0.3 m below the robot's base.
        limits.tcp_min[2] = -0.35;
        let sim = spawn(SimConfig {
            clock: Clock::Lockstep,
            model: ControllerModel::ESeries,
            powered: true,
            limits,
            ..SimConfig::default()
        })?;
        sim.with_robot(|r| r.start_program("cell", 5.0))
            .map_err(SimCellError::Program)?;
        let link = UrLink::connect(
            sim.rtde_addr(),
            ClientConfig {
                read_timeout: std::time::Duration::from_secs(5),
                ..ClientConfig::default()
            },
            500.0,
            move_timeout_ticks,
        )?;
        let world = World::new(cfg.geometry.clone(), cfg.manifests.clone());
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
        }
    }

    /// The operator's documented recovery, one action per tick while the robot is not ready:
    /// clear a vacuum fault and put a dropped item in the reject lane, release an emergency
    /// stop and power on, unlock a protective stop (refused for 5 s), restart the program;
    /// then press resume.
    fn operate(&mut self, tick: u64) -> bool {
        let s = self.link.state();
        let stopped = s.safety_mode != 1 || s.robot_mode != 7 || s.runtime_state != 2;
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
                if safety == 7 || safety == 6 {
                    r.release_emergency_stop();
                } else if safety == 3 {
                    r.unlock_protective_stop();
                } else if mode != 7 {
                    r.robot_mode = 7;
                } else if runtime == 4 {
                    r.runtime_state = 2;
                } else if runtime != 2 {
                    let _ = r.start_program("cell", 5.0);
                }
            });
            return false;
        }
        true
    }

    fn bin_frame(&mut self, tick: u64) -> Option<BinObs> {
        if !tick.is_multiple_of(self.cfg.camera_period as u64) || tick < self.camera_frozen_until {
            return None;
        }
        self.frame += 1;
        let mut heights = [0u8; MAX_CELLS];
        let n = self.world.heights().len();
        heights[..n].copy_from_slice(self.world.heights());
        Some(BinObs {
            frame: self.frame,
            captured: tick,
            holes: 0,
            heights,
        })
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
        if !tick.is_multiple_of(self.cfg.camera_period as u64) {
            return None;
        }
        self.world.at_pick().map(|item| ItemObs {
            frame: self.frame,
            item,
        })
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
        let robot_bad = st.safety_mode != 1 || st.robot_mode != 7 || st.runtime_state != 2;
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
struct IkThread {
    tx: std::sync::mpsc::SyncSender<[f64; 6]>,
    rx: std::sync::mpsc::Receiver<Option<[f64; 6]>>,
}

impl IkThread {
    fn spawn() -> std::io::Result<IkThread> {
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
    fn solve(&self, pose: [f64; 6]) -> Option<[f64; 6]> {
        self.tx.send(pose).ok()?;
        self.rx.recv().ok().flatten()
    }
}
