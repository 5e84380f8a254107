//! The controller's hardware traits for a UR robot over RTDE: robot state in, register-protocol
//! commands, suction and conveyor outputs out. Used by the real cell and the simulated one.

use std::net::SocketAddr;

use controller::hw::{Conveyor, RobotLink, Suction};
use controller::io::{LinkEvent, MotionCommand, Outputs, RobotInputs};

use crate::io::{set_output, CellInputs, CONVEYOR_OUTPUT, SUCTION_OUTPUT};
use crate::rtde::{
    ClientConfig, InputRecipe, InputValues, RobotState, RtdeClient, RtdeError, HOST_INPUT_RECIPE,
    ROBOT_STATE_RECIPE,
};
use crate::urscript::host::STOP_BITS;
use crate::urscript::{send_program, HostEvent, HostProtocol, ProgramParams, Request};
use controller::ur::{robot_mode, runtime_state};

/// `runtime_state` of a program that is not running (neither playing nor paused).
const RUNTIME_STOPPED: u32 = 1;
/// `runtime_state` of a paused program (RTDE guide: 4, PAUSED).
const RUNTIME_PAUSED: u32 = 4;

/// A UR robot as the control loop sees it.
pub struct UrLink {
    addr: SocketAddr,
    cfg: ClientConfig,
    frequency: f64,
    client: Option<(RtdeClient, InputRecipe)>,
    state: RobotState,
    values: InputValues,
    host: HostProtocol,
    event: LinkEvent,
    suction: bool,
    conveyor: bool,
    /// Packets known not to come (lockstep simulation of a stall).
    skip: u64,
    /// Stale packages skipped on connections since closed.
    stale_skipped: u64,
    pub reconnects: u32,
    /// Where our program is sent again when a reconnect finds it stopped.
    program: Option<(SocketAddr, ProgramParams)>,
    /// A reconnect happened and the program has not been seen playing since.
    resend: bool,
    /// Times the program was sent again.
    pub resends: u32,
    /// Tick of the last try to send the program again (tries are a second apart).
    resend_tried: Option<u64>,
    /// The dashboard that stops a paused program (see [`UrLink::stop_paused_program_via`]).
    dashboard: Option<SocketAddr>,
    /// Tick of the last try to stop a paused program (tries are a second apart).
    dashboard_tried: Option<u64>,
    /// Times a paused program was stopped from the dashboard.
    pub paused_stops: u32,
    /// Our program has been seen playing since it was last (re)sent.
    was_playing: bool,
    /// The cell asked the program to quit: it is not sent again.
    quitting: bool,
}

/// The least time the set-up replies of the first connection are waited for, whatever the
/// streaming read timeout: a timeout of a few control periods suits the data stream, not a busy
/// controller's replies.
const SETUP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);
/// The same for a reconnect, which the control thread makes within a cycle (in its safe stop):
/// short, so that a controller slow to answer costs a few cycles, not seconds; a reconnect that
/// times out is tried again the next cycle.
const RECONNECT_SETUP_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(100);
/// After a send of the program, how many seconds it has to start playing before it is sent again.
const RESEND_GRACE_S: u64 = 3;

fn open(
    addr: SocketAddr,
    cfg: &ClientConfig,
    frequency: f64,
    setup_timeout: std::time::Duration,
) -> Result<(RtdeClient, InputRecipe), RtdeError> {
    let setup = ClientConfig {
        read_timeout: cfg.read_timeout.max(setup_timeout),
        ..*cfg
    };
    let (mut c, v) = connect_versioned(addr, &setup)?;
    // UR's RTDE guide: CB-series controllers serve 1-125 Hz, e-Series up to 500 Hz. A CB3
    // refuses more at setup without saying why; say it here.
    let max = v.max_frequency();
    if !(frequency > 0.0 && frequency <= max) {
        return Err(RtdeError::FrequencyTooHigh {
            asked: frequency,
            max,
            major: v.major,
        });
    }
    c.setup_outputs(frequency, &ROBOT_STATE_RECIPE)?;
    let inputs = c.setup_inputs(&HOST_INPUT_RECIPE)?;
    c.start()?;
    c.set_read_timeout(cfg.read_timeout)?;
    Ok((c, inputs))
}

/// Asks the controller at `addr` its software version over RTDE (and closes): what
/// [`ControllerVersion::max_frequency`] says it serves decides the control period when the
/// configuration leaves it to the controller.
pub fn probe_controller_version(
    addr: SocketAddr,
    cfg: &ClientConfig,
) -> Result<crate::rtde::ControllerVersion, RtdeError> {
    let (c, v) = connect_versioned(addr, cfg)?;
    c.shutdown();
    Ok(v)
}

/// Connected, protocol version agreed, and the controller's software version read.
fn connect_versioned(
    addr: SocketAddr,
    cfg: &ClientConfig,
) -> Result<(RtdeClient, crate::rtde::ControllerVersion), RtdeError> {
    let mut c = RtdeClient::connect(addr, cfg)?;
    c.negotiate_protocol_version()?;
    let v = c.controller_version()?;
    Ok((c, v))
}

impl UrLink {
    /// Connects and starts the data stream at `frequency` Hz.
    pub fn connect(
        addr: SocketAddr,
        cfg: ClientConfig,
        frequency: f64,
        move_timeout_ticks: u32,
    ) -> Result<UrLink, RtdeError> {
        let client = open(addr, &cfg, frequency, SETUP_TIMEOUT)?;
        Ok(UrLink {
            addr,
            cfg,
            frequency,
            client: Some(client),
            state: RobotState::default(),
            values: InputValues::default(),
            host: HostProtocol::new(0, move_timeout_ticks),
            event: LinkEvent::Idle,
            suction: false,
            conveyor: false,
            skip: 0,
            stale_skipped: 0,
            reconnects: 0,
            program: None,
            resend: false,
            resends: 0,
            resend_tried: None,
            dashboard: None,
            dashboard_tried: None,
            paused_stops: 0,
            was_playing: false,
            quitting: false,
        })
    }

    /// After a lost connection the robot's heartbeat watchdog has stopped our program, and
    /// dashboard `play` would play the loaded `.urp`, not our script: with this, a reconnect
    /// that finds the program stopped (robot running, no safety stop) sends it again to the
    /// script port at `script` (blocking, like the reconnect itself, while the cell is in its
    /// safe stop).
    pub fn resend_program_to(mut self, script: SocketAddr, params: ProgramParams) -> Self {
        self.program = Some((script, params));
        self
    }

    /// A protective or safeguard stop pauses a UR program with its move unfinished, and `play`
    /// (dashboard or pendant) goes on with that move, one the controller has abandoned (UR
    /// Dashboard Server and URScript manuals; `sim_hw`'s robot does the same). With this, a
    /// link that sees our program paused stops it through the dashboard at `dashboard`, so
    /// that nothing can resume the old motion, and sends the program again (as after a
    /// reconnect) once the robot is running with no stop active: the operator unlocks the
    /// stop at the pendant and resumes the cell, and never presses play. Needs
    /// [`UrLink::resend_program_to`]. Blocking (a dashboard round trip, bounded to 500 ms),
    /// and only while the cell is in its safe stop: a paused program always trips it.
    pub fn stop_paused_program_via(mut self, dashboard: SocketAddr) -> Self {
        self.dashboard = Some(dashboard);
        self
    }

    fn stop_if_paused(&mut self, tick: u64) {
        let (Some(addr), Some((_, params))) = (self.dashboard, self.program.as_ref()) else {
            return;
        };
        if self.state.runtime_state != RUNTIME_PAUSED {
            return;
        }
        let every = self.frequency.max(1.0) as u64;
        if self.dashboard_tried.is_some_and(|t| tick < t + every) {
            return;
        }
        self.dashboard_tried = Some(tick);
        let timeout = std::time::Duration::from_millis(500);
        match crate::dashboard::DashboardClient::connect(addr, timeout).and_then(|mut d| d.stop()) {
            Ok(()) => {
                self.paused_stops += 1;
                self.resend = true;
                log::info!(
                    "program {} paused (a safety stop left its move pending): stopped from the \
                     dashboard; it is sent again once the robot is ready",
                    params.name
                );
            }
            Err(e) => log::warn!("stopping the paused program from the dashboard {addr}: {e}"),
        }
    }

    /// A program that stopped after playing (an emergency stop, the heartbeat watchdog, a
    /// runtime error) is sent again once the robot is ready, unless the cell asked it to quit.
    fn note_program_stopped(&mut self) {
        match self.state.runtime_state {
            runtime_state::PLAYING => self.was_playing = true,
            RUNTIME_STOPPED if self.was_playing => {
                self.was_playing = false;
                if self.program.is_some() && !self.quitting && !self.resend {
                    log::info!("our program stopped: it is sent again once the robot is ready");
                    self.resend = true;
                }
            }
            _ => {}
        }
    }

    fn resend_if_stopped(&mut self, tick: u64) {
        if self.quitting {
            self.resend = false;
            return;
        }
        let s = &self.state;
        if s.runtime_state == runtime_state::PLAYING {
            self.resend = false;
            self.resend_tried = None;
            return;
        }
        let ready = s.robot_mode == robot_mode::RUNNING && s.safety_status_bits & STOP_BITS == 0;
        let Some((addr, params)) = self.program.as_ref() else {
            self.resend = false;
            return;
        };
        // Stopped, not paused: a paused program resumes with `play`.
        if !ready || s.runtime_state != RUNTIME_STOPPED {
            return;
        }
        // Tried once a second until the program plays: a send that failed, or one that was
        // cut short on the way and never started, is sent again (the cell is in its safe stop
        // meanwhile).
        let every = self.frequency.max(1.0) as u64;
        if self.resend_tried.is_some_and(|t| tick < t + every) {
            return;
        }
        self.resend_tried = Some(tick);
        match send_program(*addr, params, std::time::Duration::from_millis(500)) {
            Ok(()) => {
                self.resends += 1;
                self.host = self.host.restart();
                // A sent program gets a few seconds to compile and start before the next try.
                self.resend_tried = Some(tick + (RESEND_GRACE_S - 1) * every);
                log::info!("program {} sent again", params.name);
            }
            Err(e) => log::warn!("sending the program again (tried again in a second): {e}"),
        }
    }

    /// State packages passed over for a fresher one already received (late or repeated).
    pub fn stale_skipped(&self) -> u64 {
        self.stale_skipped + self.client.as_ref().map_or(0, |(c, _)| c.stale_skipped())
    }

    /// The last robot state received.
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The next `n` packets will not come (the lockstep simulator withholds them): do not wait.
    pub fn skip_packets(&mut self, n: u64) {
        self.skip = n;
    }

    /// Commands a joint move to `q` (used instead of a linear move where the caller has solved
    /// the inverse kinematics itself; the next [`RobotLink::write_command`] sends it).
    pub fn request_joint_move(&mut self, q: [f64; 6], v: f64, a: f64) {
        let r = Request::MoveJ { q, v, a };
        if self.host.request(r).is_err() {
            self.host = self.host.restart();
            let _ = self.host.request(r);
        }
    }

    /// Drops the connection (as a network fault would).
    pub fn disconnect(&mut self) {
        if let Some((c, _)) = self.client.take() {
            self.stale_skipped += c.stale_skipped();
            c.shutdown();
        }
    }
}

impl RobotLink for UrLink {
    fn read_state(&mut self, tick: u64, out: &mut RobotInputs) {
        if self.client.is_none() {
            match open(
                self.addr,
                &self.cfg,
                self.frequency,
                RECONNECT_SETUP_TIMEOUT,
            ) {
                Ok(c) => {
                    self.client = Some(c);
                    self.reconnects += 1;
                    // A program the cell asked to quit is never sent again.
                    self.resend = self.program.is_some() && !self.quitting;
                    // A new connection: the sequence and the move timeout carry on.
                    self.host = self.host.restart();
                }
                Err(e) => log::warn!("RTDE reconnect failed: {e}"),
            }
        }
        out.link_up = self.client.is_some();
        out.fresh = false;
        if self.skip > 0 {
            self.skip -= 1;
        } else if let Some((c, _)) = self.client.as_mut() {
            match c.receive_state(&mut self.state) {
                Ok(()) => {
                    out.fresh = true;
                    self.stop_if_paused(tick);
                    self.note_program_stopped();
                    if self.resend {
                        self.resend_if_stopped(tick);
                    }
                }
                Err(RtdeError::Timeout) => {}
                Err(e) => {
                    log::warn!("RTDE link lost: {e}");
                    self.disconnect();
                    out.link_up = false;
                }
            }
        }
        let s = &self.state;
        let io = CellInputs::from_state(s);
        out.timestamp = s.timestamp;
        out.tcp_pose = s.actual_tcp_pose;
        out.robot_mode = s.robot_mode;
        out.safety_mode = s.safety_mode;
        out.safety_status_bits = s.safety_status_bits;
        out.runtime_state = s.runtime_state;
        out.vacuum = io.vacuum;
        out.photo_eye = io.photo_eye;
        out.link = self.event;
    }

    fn write_command(&mut self, out: &Outputs) {
        match out.command {
            Some(MotionCommand::MoveL { pose, v, a }) => {
                let r = Request::MoveL { pose, v, a };
                if self.host.request(r).is_err() {
                    // A new command replaces one in progress; its timeout still applies.
                    self.host = self.host.restart();
                    let _ = self.host.request(r);
                }
            }
            Some(MotionCommand::Stop { a }) => {
                // Abandon whatever is in progress and stop; the program interrupts a move.
                self.host.interrupt(a);
            }
            None => {}
        }
        set_output(&mut self.values, SUCTION_OUTPUT, self.suction);
        set_output(&mut self.values, CONVEYOR_OUTPUT, self.conveyor);
        let Some((c, recipe)) = self.client.as_mut() else {
            self.event = LinkEvent::Idle;
            return;
        };
        self.event = match self.host.tick(&self.state, &mut self.values) {
            HostEvent::Idle => LinkEvent::Idle,
            HostEvent::Busy => LinkEvent::Busy,
            HostEvent::Done => LinkEvent::Done,
            HostEvent::Error(e) => LinkEvent::Error(e),
            HostEvent::Aborted(_) => LinkEvent::Aborted,
        };
        if out.stop_program {
            self.quitting = true;
            self.host.write_quit(&self.state, &mut self.values);
        }
        if let Err(e) = c.send_inputs(recipe, &self.values) {
            log::warn!("RTDE send failed: {e}");
            self.disconnect();
        }
    }
}

impl Suction for UrLink {
    fn set_suction(&mut self, on: bool) {
        self.suction = on;
    }
}

impl Conveyor for UrLink {
    fn set_running(&mut self, on: bool) {
        self.conveyor = on;
    }
}
