//! The simulated controller's state and one tick of it: motion, modes, IO, the register
//! protocol of our program, the heartbeat watchdog and safety stops.

use drivers::io::{PHOTO_EYE_INPUT, SUCTION_OUTPUT, VACUUM_INPUT};
use drivers::rtde::InputValues;
use drivers::urscript::program::DEFAULT_STOP_DECEL;
use drivers::urscript::protocol::{self as proto, error_code, Command, ScriptState};

use super::kinematics::{forward, from_pose_vector, inverse_nearest};
use super::motion::{tcp_pose, Motion, MotionFault, Path};

/// `robot_mode` values.
pub mod robot_mode {
    pub const POWER_OFF: i32 = 3;
    pub const POWER_ON: i32 = 4;
    pub const IDLE: i32 = 5;
    pub const RUNNING: i32 = 7;
}

/// `safety_mode` values.
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
}

/// `runtime_state` values.
pub mod runtime_state {
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
    pub const PAUSED: u32 = 4;
}

/// Limits a target must respect; a target outside them protective-stops the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub joint_min: [f64; 6],
    pub joint_max: [f64; 6],
    /// Axis-aligned box the flange position must stay in (base frame, metres).
    pub tcp_min: [f64; 3],
    pub tcp_max: [f64; 3],
    pub max_joint_speed: f64,
    pub max_joint_accel: f64,
    pub max_tcp_speed: f64,
    pub max_tcp_accel: f64,
}

/// The smallest speed or acceleration a move is planned with.
pub const MIN_RATE: f64 = 1e-3;

/// A [`Limits`] value no move could respect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LimitsError {
    #[error("limit `{0}` is not a finite number")]
    NotFinite(&'static str),
    #[error("limit `{0}`: minimum above maximum")]
    Inverted(&'static str),
    #[error("limit `{0}` is below the smallest rate {MIN_RATE}")]
    TooSmall(&'static str),
}

impl Limits {
    /// Checks every bound is finite, every minimum at most its maximum and every rate at least
    /// [`MIN_RATE`].
    pub fn validate(&self) -> Result<(), LimitsError> {
        let pairs = self
            .joint_min
            .iter()
            .zip(&self.joint_max)
            .map(|p| ("joint_min/joint_max", p))
            .chain(
                self.tcp_min
                    .iter()
                    .zip(&self.tcp_max)
                    .map(|p| ("tcp_min/tcp_max", p)),
            );
        for (name, (lo, hi)) in pairs {
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(LimitsError::NotFinite(name));
            }
            if lo > hi {
                return Err(LimitsError::Inverted(name));
            }
        }
        for (name, rate) in [
            ("max_joint_speed", self.max_joint_speed),
            ("max_joint_accel", self.max_joint_accel),
            ("max_tcp_speed", self.max_tcp_speed),
            ("max_tcp_accel", self.max_tcp_accel),
        ] {
            if !rate.is_finite() {
                return Err(LimitsError::NotFinite(name));
            }
            if rate < MIN_RATE {
                return Err(LimitsError::TooSmall(name));
            }
        }
        Ok(())
    }
}

/// `x` limited to `lo..=hi`, or `None` where `f64::clamp` would panic (a NaN bound, `lo > hi`)
/// or `x` itself is NaN.
pub fn bounded(x: f64, lo: f64, hi: f64) -> Option<f64> {
    if x.is_nan() || lo.is_nan() || hi.is_nan() || lo > hi {
        return None;
    }
    Some(x.max(lo).min(hi))
}

impl Default for Limits {
    fn default() -> Self {
        let two_pi = 2.0 * std::f64::consts::PI;
        Limits {
            joint_min: [-two_pi; 6],
            joint_max: [two_pi; 6],
            tcp_min: [-0.9, -0.9, -0.05],
            tcp_max: [0.9, 0.9, 1.0],
            max_joint_speed: std::f64::consts::PI,
            max_joint_accel: 15.0,
            max_tcp_speed: 1.0,
            max_tcp_accel: 5.0,
        }
    }
}

/// Our program as the simulated controller runs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Program {
    /// `rtde_set_watchdog` minimum frequency of the heartbeat (Hz); 0 disables.
    pub watchdog_hz: f64,
    /// Seconds since an input package last set the heartbeat register.
    pub heartbeat_age: f64,
    /// Quit arrived during a move: the program ends once the arm has braked to rest.
    pub quitting: bool,
}

/// The whole simulated controller state.
#[derive(Debug, Clone)]
pub struct Robot {
    pub time: f64,
    pub ticks: u64,
    pub q: [f64; 6],
    pub qd: [f64; 6],
    pub tcp_pose: [f64; 6],
    pub tcp_speed: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    pub digital_outputs: u8,
    pub configurable_outputs: u8,
    pub tool_outputs: u8,
    pub digital_inputs: u8,
    pub speed_slider: f64,
    pub inputs: InputValues,
    pub output_int: [i32; 48],
    pub output_double: [f64; 48],
    pub limits: Limits,
    pub program: Option<Program>,
    /// Name shown by the dashboard (`load`, or the script's name).
    pub loaded_program: Option<String>,
    pub motion: Option<Motion>,
    pub item_under_cup: bool,
    pub vacuum_lost: bool,
    pub photo_eye: bool,
    /// Controller time of the last protective stop.
    pub protective_stop_at: Option<f64>,
    /// Times the heartbeat watchdog stopped the program.
    pub watchdog_trips: u32,
}

impl Robot {
    pub fn new(q: [f64; 6], limits: Limits, powered: bool) -> Self {
        let tcp = tcp_pose(&q);
        Robot {
            time: 0.0,
            ticks: 0,
            q,
            qd: [0.0; 6],
            tcp_pose: tcp,
            tcp_speed: [0.0; 6],
            robot_mode: if powered {
                robot_mode::RUNNING
            } else {
                robot_mode::POWER_OFF
            },
            safety_mode: safety_mode::NORMAL,
            runtime_state: runtime_state::STOPPED,
            digital_outputs: 0,
            configurable_outputs: 0,
            tool_outputs: 0,
            digital_inputs: 0,
            speed_slider: 1.0,
            inputs: InputValues::default(),
            output_int: [0; 48],
            output_double: [0.0; 48],
            limits,
            program: None,
            loaded_program: None,
            motion: None,
            item_under_cup: false,
            vacuum_lost: false,
            photo_eye: false,
            protective_stop_at: None,
            watchdog_trips: 0,
        }
    }

    /// `safety_status_bits` for the current safety mode.
    pub fn safety_status_bits(&self) -> u32 {
        match self.safety_mode {
            safety_mode::NORMAL => 1,
            safety_mode::PROTECTIVE_STOP => (1 << 2) | (1 << 10),
            safety_mode::ROBOT_EMERGENCY_STOP => (1 << 6) | (1 << 7) | (1 << 10),
            _ => 1 << 10,
        }
    }

    /// `robot_status_bits`: power on, program running.
    pub fn robot_status_bits(&self) -> u32 {
        let power = self.robot_mode >= robot_mode::POWER_ON;
        let running = self.runtime_state == runtime_state::PLAYING;
        u32::from(power) | (u32::from(running) << 1)
    }

    pub fn script_state(&self) -> ScriptState {
        ScriptState::from_code(self.output_int[proto::OUT_STATE])
    }

    fn set_script(&mut self, state: ScriptState, error: i32) {
        self.output_int[proto::OUT_STATE] = state.code();
        self.output_int[proto::OUT_ERROR] = error;
    }

    /// Applies an input package's standard outputs, honouring the masks.
    pub fn apply_output_masks(&mut self, v: &InputValues) {
        let m = v.standard_digital_output_mask;
        self.digital_outputs = (self.digital_outputs & !m) | (v.standard_digital_output & m);
        let m = v.configurable_digital_output_mask;
        self.configurable_outputs =
            (self.configurable_outputs & !m) | (v.configurable_digital_output & m);
        let m = v.tool_digital_output_mask;
        self.tool_outputs = (self.tool_outputs & !m) | (v.tool_digital_output & m);
        if v.speed_slider_mask & 1 != 0 && v.speed_slider_fraction.is_finite() {
            self.speed_slider = v.speed_slider_fraction.clamp(0.0, 1.0);
        }
    }

    /// Our program arrived on the script port.
    pub fn start_program(&mut self, name: &str, watchdog_hz: f64) -> Result<(), &'static str> {
        if self.robot_mode != robot_mode::RUNNING || self.safety_mode != safety_mode::NORMAL {
            return Err("robot not running");
        }
        self.program = Some(Program {
            watchdog_hz,
            heartbeat_age: 0.0,
            quitting: false,
        });
        self.loaded_program = Some(name.to_owned());
        self.runtime_state = runtime_state::PLAYING;
        // A command left in the registers from before is not executed again.
        self.output_int[proto::OUT_ACK] = self.inputs.int_registers[proto::IN_SEQUENCE];
        self.set_script(ScriptState::Ready, error_code::NONE);
        Ok(())
    }

    /// Ends the program (quit, watchdog, dashboard stop, emergency stop).
    pub fn stop_program(&mut self) {
        self.program = None;
        self.motion = None;
        self.runtime_state = runtime_state::STOPPED;
        self.set_script(ScriptState::Unknown, self.output_int[proto::OUT_ERROR]);
    }

    /// Protective stop: motion ends, the program pauses.
    pub fn protective_stop(&mut self) {
        if self.safety_mode == safety_mode::PROTECTIVE_STOP {
            return;
        }
        log::info!("sim UR5: protective stop at t={:.3}", self.time);
        self.safety_mode = safety_mode::PROTECTIVE_STOP;
        self.protective_stop_at = Some(self.time);
        self.motion = None;
        self.qd = [0.0; 6];
        if self.runtime_state == runtime_state::PLAYING {
            self.runtime_state = runtime_state::PAUSED;
        }
        if self.program.is_some() && self.script_state() == ScriptState::Busy {
            self.set_script(ScriptState::Error, error_code::SAFETY_STOP);
        }
    }

    /// Emergency stop: motion ends, the program stops, the arm is powered but braked.
    pub fn emergency_stop(&mut self) {
        log::info!("sim UR5: emergency stop at t={:.3}", self.time);
        self.safety_mode = safety_mode::ROBOT_EMERGENCY_STOP;
        self.stop_program();
        self.robot_mode = robot_mode::IDLE;
        self.qd = [0.0; 6];
    }

    /// Releases an emergency stop (the button pulled out): the arm needs power-on again.
    pub fn release_emergency_stop(&mut self) {
        if self.safety_mode == safety_mode::ROBOT_EMERGENCY_STOP {
            self.safety_mode = safety_mode::NORMAL;
            self.robot_mode = robot_mode::POWER_OFF;
        }
    }

    /// Dashboard `unlock protective stop`; refused within 5 s of the stop.
    pub fn unlock_protective_stop(&mut self) -> bool {
        match self.protective_stop_at {
            Some(at) if self.safety_mode == safety_mode::PROTECTIVE_STOP => {
                if self.time - at < 5.0 {
                    return false;
                }
                self.safety_mode = safety_mode::NORMAL;
                self.protective_stop_at = None;
                true
            }
            _ => self.safety_mode == safety_mode::NORMAL,
        }
    }

    fn target_in_limits(&self, q: &[f64; 6]) -> bool {
        let l = &self.limits;
        let joints_ok = (0..6).all(|i| q[i] >= l.joint_min[i] && q[i] <= l.joint_max[i]);
        let t = forward(q);
        let p = [t[(0, 3)], t[(1, 3)], t[(2, 3)]];
        let tcp_ok = (0..3).all(|i| p[i] >= l.tcp_min[i] && p[i] <= l.tcp_max[i]);
        joints_ok && tcp_ok
    }

    /// Speed and acceleration of a move within `max_v`, `max_a`; `None` when a request or a
    /// limit is not a usable number.
    fn rates(speed: f64, accel: f64, max_v: f64, max_a: f64) -> Option<(f64, f64)> {
        Some((
            bounded(speed, MIN_RATE, max_v)?,
            bounded(accel, MIN_RATE, max_a)?,
        ))
    }

    /// Starts the mover thread's move, or reports why not.
    fn start_move(&mut self, motion: Option<Result<Motion, MotionFault>>) {
        match motion {
            Some(Ok(m)) => {
                self.motion = Some(m);
                self.set_script(ScriptState::Busy, error_code::NONE);
            }
            Some(Err(e)) => {
                log::warn!("sim UR5: move refused: {e}");
                self.set_script(ScriptState::Error, error_code::BAD_ARGUMENT);
            }
            None => {
                log::warn!("sim UR5: move refused: speed, acceleration or limits unusable");
                self.set_script(ScriptState::Error, error_code::BAD_ARGUMENT);
            }
        }
    }

    /// `kill` of the mover thread, then `stopj(a)`/`stopl(a)`: the move in progress brakes
    /// along its path at `a` (the program's default for a non-positive request), bounded by
    /// the acceleration limit of the move's kind. Returns whether a move was braking.
    fn brake_move(&mut self, accel: f64) -> bool {
        let l = self.limits;
        let Some(m) = self.motion.as_mut() else {
            return false;
        };
        let requested = if accel > 0.0 && accel.is_finite() {
            accel
        } else {
            DEFAULT_STOP_DECEL
        };
        let max = match m.path() {
            Path::Joint { .. } => l.max_joint_accel,
            Path::Linear { .. } => l.max_tcp_accel,
        };
        // Unusable limits: the move's own deceleration, which is within the limits it was
        // planned with.
        let rate = m.brake(bounded(requested, MIN_RATE, max));
        log::info!("sim UR5: stop during a move, braking at {rate:.3}");
        true
    }

    /// Runs one command of our program.
    fn execute(&mut self, cmd: Command) {
        let r = &self.inputs.double_registers;
        let target: [f64; 6] = std::array::from_fn(|i| r[proto::IN_TARGET + i]);
        let (speed, accel) = (r[proto::IN_SPEED], r[proto::IN_ACCEL]);
        let l = self.limits;
        match cmd {
            Command::Idle => {}
            Command::MoveJ => {
                if !self.target_in_limits(&target) {
                    self.set_script(ScriptState::Error, error_code::OUTSIDE_LIMITS);
                    self.protective_stop();
                    return;
                }
                let motion = Self::rates(speed, accel, l.max_joint_speed, l.max_joint_accel)
                    .map(|(v, a)| Motion::joint(self.q, target, v, a));
                self.start_move(motion);
            }
            Command::MoveL => {
                let Some(goal) = inverse_nearest(&from_pose_vector(&target), &self.q) else {
                    self.set_script(ScriptState::Error, error_code::UNREACHABLE);
                    return;
                };
                if !self.target_in_limits(&goal) {
                    self.set_script(ScriptState::Error, error_code::OUTSIDE_LIMITS);
                    self.protective_stop();
                    return;
                }
                let motion = Self::rates(speed, accel, l.max_tcp_speed, l.max_tcp_accel)
                    .map(|(v, a)| Motion::linear(&self.tcp_pose, &target, v, a));
                self.start_move(motion);
            }
            Command::Stop => {
                if self.brake_move(accel) {
                    // Busy until the arm is at rest (the main loop is inside stopj/stopl).
                    self.set_script(ScriptState::Busy, error_code::NONE);
                } else {
                    self.set_script(ScriptState::Done, error_code::NONE);
                }
            }
            Command::Suction => {
                let m = 1u8 << SUCTION_OUTPUT;
                if r[proto::IN_ARG] != 0.0 {
                    self.digital_outputs |= m;
                } else {
                    self.digital_outputs &= !m;
                }
                self.set_script(ScriptState::Done, error_code::NONE);
            }
            Command::Quit => {
                if self.brake_move(accel) {
                    self.set_script(ScriptState::Busy, error_code::NONE);
                    if let Some(p) = self.program.as_mut() {
                        p.quitting = true;
                    }
                } else {
                    self.stop_program();
                }
            }
        }
    }

    /// The register protocol, once per tick while the program plays: the main loop of the
    /// program. Moves run in the mover thread ([`Robot::motion`]); while one runs only Stop and
    /// Quit are taken, any other command waits unacknowledged until the move has ended. While
    /// a stop brakes, the main loop is inside `stopj`/`stopl` and reads nothing.
    fn run_program(&mut self) {
        if self.motion.as_ref().is_some_and(Motion::is_braking) {
            return;
        }
        let cmd_code = self.inputs.int_registers[proto::IN_COMMAND];
        let seq = self.inputs.int_registers[proto::IN_SEQUENCE];
        if cmd_code == Command::Idle.code() {
            if matches!(self.script_state(), ScriptState::Done | ScriptState::Error) {
                self.set_script(ScriptState::Ready, error_code::NONE);
            }
            return;
        }
        if seq == self.output_int[proto::OUT_ACK] {
            return;
        }
        let cmd = Command::from_code(cmd_code);
        if self.motion.is_some() && !matches!(cmd, Some(Command::Stop | Command::Quit)) {
            return;
        }
        self.output_int[proto::OUT_ACK] = seq;
        match cmd {
            Some(cmd) => self.execute(cmd),
            None => self.set_script(ScriptState::Error, error_code::UNKNOWN_COMMAND),
        }
    }

    /// An input package set the heartbeat register.
    pub fn heartbeat_seen(&mut self) {
        if let Some(p) = self.program.as_mut() {
            p.heartbeat_age = 0.0;
        }
    }

    /// Advances the controller by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        self.time += dt;
        self.ticks += 1;
        if let Some(p) = self.program.as_mut() {
            p.heartbeat_age += dt;
            if p.watchdog_hz > 0.0 && p.heartbeat_age > 1.0 / p.watchdog_hz + 1e-9 {
                log::warn!("sim UR5: heartbeat watchdog stopped the program");
                self.watchdog_trips += 1;
                self.stop_program();
            }
        }
        if self.program.is_some()
            && self.runtime_state == runtime_state::PLAYING
            && self.safety_mode == safety_mode::NORMAL
        {
            self.run_program();
        }
        let prev_q = self.q;
        let prev_pose = self.tcp_pose;
        if self.robot_mode == robot_mode::RUNNING && self.safety_mode == safety_mode::NORMAL {
            if let Some(mut m) = self.motion.take() {
                match m.step(&self.q, dt * self.speed_slider.max(0.0)) {
                    Ok((q, done)) => {
                        self.q = q;
                        if done {
                            if self.script_state() == ScriptState::Busy {
                                self.set_script(ScriptState::Done, error_code::NONE);
                            }
                            if self.program.as_ref().is_some_and(|p| p.quitting) {
                                self.stop_program();
                            }
                        } else {
                            self.motion = Some(m);
                        }
                    }
                    Err(_) => {
                        self.set_script(ScriptState::Error, error_code::UNREACHABLE);
                        self.protective_stop();
                    }
                }
            }
        }
        self.tcp_pose = tcp_pose(&self.q);
        for ((qd, q), p) in self.qd.iter_mut().zip(&self.q).zip(&prev_q) {
            *qd = (q - p) / dt;
        }
        for ((v, x), p) in self
            .tcp_speed
            .iter_mut()
            .zip(&self.tcp_pose)
            .zip(&prev_pose)
            .take(3)
        {
            *v = (x - p) / dt;
        }
        self.update_inputs();
    }

    /// Digital inputs from the cell: vacuum follows suction with an item under the cup.
    pub fn update_inputs(&mut self) {
        let suction = self.digital_outputs & (1 << SUCTION_OUTPUT) != 0;
        let vacuum = suction && self.item_under_cup && !self.vacuum_lost;
        let mut di = self.digital_inputs & !((1 << VACUUM_INPUT) | (1 << PHOTO_EYE_INPUT));
        di |= u8::from(vacuum) << VACUUM_INPUT;
        di |= u8::from(self.photo_eye) << PHOTO_EYE_INPUT;
        self.digital_inputs = di;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: [f64; 6] = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];

    fn command(r: &mut Robot, cmd: Command, seq: i32, target: [f64; 6]) {
        r.inputs.int_registers[proto::IN_COMMAND] = cmd.code();
        r.inputs.int_registers[proto::IN_SEQUENCE] = seq;
        for (i, t) in target.iter().enumerate() {
            r.inputs.double_registers[proto::IN_TARGET + i] = *t;
        }
        r.inputs.double_registers[proto::IN_SPEED] = 1.0;
        r.inputs.double_registers[proto::IN_ACCEL] = 2.0;
    }

    #[test]
    fn movej_runs_to_target_and_reports_done() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        r.start_program("cell", 0.0).unwrap();
        let mut target = HOME;
        target[0] = 0.5;
        command(&mut r, Command::MoveJ, 1, target);
        r.step(0.002);
        assert_eq!(r.script_state(), ScriptState::Busy);
        assert_eq!(r.output_int[proto::OUT_ACK], 1);
        for _ in 0..2000 {
            r.step(0.002);
        }
        assert_eq!(r.script_state(), ScriptState::Done);
        assert!((r.q[0] - 0.5).abs() < 1e-9);
        r.inputs.int_registers[proto::IN_COMMAND] = 0;
        r.step(0.002);
        assert_eq!(r.script_state(), ScriptState::Ready);
    }

    #[test]
    fn target_outside_limits_protective_stops() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        r.start_program("cell", 0.0).unwrap();
        let mut target = HOME;
        target[0] = 7.0;
        command(&mut r, Command::MoveJ, 1, target);
        r.step(0.002);
        assert_eq!(r.safety_mode, safety_mode::PROTECTIVE_STOP);
        assert_eq!(r.runtime_state, runtime_state::PAUSED);
        assert_eq!(r.output_int[proto::OUT_ERROR], error_code::OUTSIDE_LIMITS);
        assert!(!r.unlock_protective_stop());
        for _ in 0..2600 {
            r.step(0.002);
        }
        assert!(r.unlock_protective_stop());
        assert_eq!(r.safety_mode, safety_mode::NORMAL);
    }

    #[test]
    fn watchdog_stops_program_without_heartbeat() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        r.start_program("cell", 10.0).unwrap();
        for _ in 0..50 {
            r.heartbeat_seen();
            r.step(0.002);
        }
        assert_eq!(r.runtime_state, runtime_state::PLAYING);
        for _ in 0..51 {
            r.step(0.002);
        }
        assert_eq!(r.runtime_state, runtime_state::STOPPED);
        assert_eq!(r.watchdog_trips, 1);
    }

    /// Starts a long joint move of joint 0 and runs it `ticks` ticks; returns the target.
    fn moving(r: &mut Robot, ticks: u32) -> [f64; 6] {
        r.start_program("cell", 0.0).unwrap();
        let mut target = HOME;
        target[0] = 2.0;
        command(r, Command::MoveJ, 1, target);
        for _ in 0..ticks {
            r.step(0.002);
        }
        assert_eq!(r.script_state(), ScriptState::Busy);
        target
    }

    #[test]
    fn stop_mid_move_brakes_within_the_acceleration_limit() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        // 1 rad/s reached after 0.5 s at 2 rad/s²; cruise a while.
        let target = moving(&mut r, 400);
        let v0 = r.qd[0];
        assert!((v0 - 1.0).abs() < 1e-6, "cruising at 1 rad/s: {v0}");
        // A far harder stop than the arm may do: braking is held to max_joint_accel (15).
        command(&mut r, Command::Stop, 2, HOME);
        r.inputs.double_registers[proto::IN_ACCEL] = 1000.0;
        let mut prev = r.qd[0];
        let mut ticks = 0;
        loop {
            r.step(0.002);
            ticks += 1;
            let dv = prev - r.qd[0];
            assert!(
                dv <= 15.0 * 0.002 + 1e-9,
                "tick {ticks}: {dv} rad/s in one tick"
            );
            prev = r.qd[0];
            if r.script_state() != ScriptState::Busy {
                break;
            }
            assert!(ticks < 1000, "never stopped");
        }
        assert_eq!(r.script_state(), ScriptState::Done);
        assert_eq!(r.output_int[proto::OUT_ACK], 2);
        assert!(r.motion.is_none());
        // Not an instant halt: 1 rad/s at 15 rad/s² takes 1/15 s, about 33 ticks.
        assert!((32..=35).contains(&ticks), "{ticks} ticks");
        assert!(r.q[0] < target[0] - 0.5, "stopped well short: {}", r.q[0]);
        r.step(0.002);
        assert_eq!(r.qd[0], 0.0);
    }

    #[test]
    fn other_commands_wait_while_a_move_runs() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        let target = moving(&mut r, 10);
        command(&mut r, Command::Suction, 2, HOME);
        r.inputs.double_registers[proto::IN_ARG] = 1.0;
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ACK], 1, "not acknowledged yet");
        assert_eq!(r.digital_outputs & (1 << SUCTION_OUTPUT), 0);
        while r.motion.is_some() {
            r.step(0.002);
        }
        assert!((r.q[0] - target[0]).abs() < 1e-9);
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ACK], 2);
        assert_ne!(r.digital_outputs & (1 << SUCTION_OUTPUT), 0);
    }

    #[test]
    fn quit_mid_move_brakes_then_ends_the_program() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        moving(&mut r, 400);
        command(&mut r, Command::Quit, 2, HOME);
        r.inputs.double_registers[proto::IN_ACCEL] = 4.0;
        r.step(0.002);
        assert!(r.program.is_some(), "still braking");
        let mut ticks = 1;
        while r.program.is_some() {
            r.step(0.002);
            ticks += 1;
            assert!(ticks < 1000);
        }
        // 1 rad/s at 4 rad/s²: 0.25 s.
        assert!((124..=127).contains(&ticks), "{ticks}");
        assert_eq!(r.runtime_state, runtime_state::STOPPED);
        assert!(r.motion.is_none());
    }

    #[test]
    fn unusable_limits_and_rates_are_errors_not_panics() {
        // `speed.clamp(1e-3, max)` panicked for a maximum below 1e-3 or NaN.
        let limits = Limits {
            max_joint_speed: 0.0,
            max_tcp_accel: f64::NAN,
            ..Limits::default()
        };
        assert_eq!(
            limits.validate(),
            Err(LimitsError::TooSmall("max_joint_speed"))
        );
        let mut r = Robot::new(HOME, limits, true);
        r.start_program("cell", 0.0).unwrap();
        let mut target = HOME;
        target[0] = 0.5;
        command(&mut r, Command::MoveJ, 1, target);
        r.step(0.002);
        assert_eq!(r.script_state(), ScriptState::Error);
        assert_eq!(r.output_int[proto::OUT_ERROR], error_code::BAD_ARGUMENT);
        assert!(r.motion.is_none());
        assert_eq!(r.q, HOME);
        r.inputs.int_registers[proto::IN_COMMAND] = 0;
        r.step(0.002);
        let mut pose = r.tcp_pose;
        pose[2] -= 0.05;
        command(&mut r, Command::MoveL, 2, pose);
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ERROR], error_code::BAD_ARGUMENT);
        assert!(r.motion.is_none());

        // NaN speed or acceleration from the host: refused, the arm stays put.
        let mut r = Robot::new(HOME, Limits::default(), true);
        r.start_program("cell", 0.0).unwrap();
        command(&mut r, Command::MoveJ, 1, target);
        r.inputs.double_registers[proto::IN_ACCEL] = f64::NAN;
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ERROR], error_code::BAD_ARGUMENT);
        assert_eq!(r.q, HOME);

        // A stop with a NaN deceleration still brakes (at the program's default), within limits.
        let mut r = Robot::new(HOME, Limits::default(), true);
        moving(&mut r, 400);
        command(&mut r, Command::Stop, 2, HOME);
        r.inputs.double_registers[proto::IN_ACCEL] = f64::NAN;
        let mut ticks = 0;
        while r.motion.is_some() {
            r.step(0.002);
            ticks += 1;
            assert!(ticks < 1000);
        }
        // 1 rad/s at DEFAULT_STOP_DECEL (2 rad/s²): 0.5 s.
        assert!((249..=252).contains(&ticks), "{ticks}");

        // Speed slider: NaN is ignored rather than freezing the arm.
        let v = InputValues {
            speed_slider_mask: 1,
            speed_slider_fraction: f64::NAN,
            ..InputValues::default()
        };
        r.apply_output_masks(&v);
        assert_eq!(r.speed_slider, 1.0);

        for (spoil, err) in [
            (
                (|l: &mut Limits| l.joint_min[3] = f64::NAN) as fn(&mut Limits),
                LimitsError::NotFinite("joint_min/joint_max"),
            ),
            (
                |l: &mut Limits| l.tcp_min[0] = 2.0,
                LimitsError::Inverted("tcp_min/tcp_max"),
            ),
            (
                |l: &mut Limits| l.max_tcp_speed = f64::INFINITY,
                LimitsError::NotFinite("max_tcp_speed"),
            ),
        ] {
            let mut l = Limits::default();
            spoil(&mut l);
            assert_eq!(l.validate(), Err(err));
        }
        assert_eq!(Limits::default().validate(), Ok(()));
        assert_eq!(bounded(f64::NAN, 0.0, 1.0), None);
        assert_eq!(bounded(0.5, 1.0, 0.0), None);
        assert_eq!(bounded(0.5, 0.0, f64::NAN), None);
        assert_eq!(bounded(5.0, 0.0, 1.0), Some(1.0));
    }

    #[test]
    fn vacuum_follows_suction_only_with_item_under_cup() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        r.digital_outputs = 1 << SUCTION_OUTPUT;
        r.step(0.002);
        assert_eq!(r.digital_inputs & (1 << VACUUM_INPUT), 0);
        r.item_under_cup = true;
        r.step(0.002);
        assert_ne!(r.digital_inputs & (1 << VACUUM_INPUT), 0);
        r.vacuum_lost = true;
        r.step(0.002);
        assert_eq!(r.digital_inputs & (1 << VACUUM_INPUT), 0);
    }
}
