//! The simulated controller's state and one tick of it: motion, modes, IO, the register
//! protocol of our program, the heartbeat watchdog and safety stops.
//!
//! Why one long file (1127 lines): one tick of the simulated controller; 420 lines are its tests.

use drivers::io::{PHOTO_EYE_INPUT, SUCTION_OUTPUT, VACUUM_INPUT};
use drivers::rtde::InputValues;
use drivers::urscript::protocol::{self as proto, ScriptState};
use drivers::urscript::ProgramParams;

use super::kinematics::{forward, from_pose_vector, inverse_nearest};
use super::motion::{tcp_pose, Motion, MotionFault, Path};
use super::urscript::{compile, CompileError, Interp, Machine, MoveKind, Status, Target};

/// The UR status codes (defined once, in `controller::ur`).
pub use controller::ur::{robot_mode, runtime_state, safety_mode, safety_status_bit};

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
            // The cell's table is 0.3 m below the robot's base: the tool may reach 0.35 m below
            // it (the deployed geometry, `deploy/cell.toml`, goes down to -0.10 m). A floor at
            // -0.05 m refused the real cell's buffer and bin targets on `cell sim-ur5`.
            tcp_min: [-0.9, -0.9, -0.35],
            tcp_max: [0.9, 0.9, 1.0],
            max_joint_speed: std::f64::consts::PI,
            max_joint_accel: 15.0,
            max_tcp_speed: 1.0,
            max_tcp_accel: 5.0,
        }
    }
}

/// A script the simulated controller runs (see [`super::urscript`]).
#[derive(Debug, Clone)]
pub struct Program {
    pub interp: Interp,
}

/// The heartbeat watchdog a program armed with `rtde_set_watchdog`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog {
    /// Minimum frequency of the heartbeat (Hz); 0 disables.
    pub hz: f64,
    /// What a missed heartbeat does (`"ignore"`, `"pause"` or `"stop"`).
    pub action: WatchdogAction,
    /// Seconds since an input package last set the heartbeat register.
    pub age: f64,
}

/// `rtde_set_watchdog`'s action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogAction {
    Ignore,
    Pause,
    Stop,
}

/// A motion a thread is waiting on, kept so that a protective stop can leave it pending and
/// `play` resume it, as UR's controller does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveRequest {
    pub id: u64,
    pub kind: MoveKind,
    pub target: Target,
    pub a: f64,
    pub v: f64,
}

/// Why a script was not started.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartError {
    #[error("robot not running")]
    NotRunning,
    #[error("invalid program parameters: {0}")]
    Params(&'static str),
    #[error("compile error: {0}")]
    Compile(#[from] CompileError),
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
    /// The watchdog the running program armed.
    pub watchdog: Option<Watchdog>,
    /// Why the last program stopped with an error (compile or runtime), as the controller
    /// would show it.
    pub program_error: Option<String>,
    /// The move in progress (or left pending by a protective stop).
    pub current_move: Option<MoveRequest>,
    /// Ids of moves: the last one started, the last one that ended.
    pub moves_started: u64,
    pub moves_ended: u64,
    /// Name shown by the dashboard (`load`, or the script's name).
    pub loaded_program: Option<String>,
    /// e-Series: the teach pendant's Remote Control mode. In Local mode the controller
    /// refuses scripts on its script ports and the dashboard's `play` and `load`.
    pub remote_control: bool,
    pub motion: Option<Motion>,
    /// The arm braking to rest after a stop that ended or paused the program (UR's stop
    /// categories: a protective stop is a category 2 stop, an emergency stop category 1, and
    /// a program stop or the heartbeat watchdog's "stop" brakes like `stopj`/`stopl`: the
    /// arm decelerates along its path, it does not halt on the spot). Nothing waits on it.
    pub coast: Option<Motion>,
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
            watchdog: None,
            program_error: None,
            current_move: None,
            moves_started: 0,
            moves_ended: 0,
            loaded_program: None,
            remote_control: true,
            motion: None,
            coast: None,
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
            safety_mode::NORMAL => safety_status_bit::NORMAL,
            safety_mode::PROTECTIVE_STOP => {
                safety_status_bit::PROTECTIVE_STOPPED | safety_status_bit::STOPPED_DUE_TO_SAFETY
            }
            safety_mode::ROBOT_EMERGENCY_STOP => {
                safety_status_bit::ROBOT_EMERGENCY_STOPPED
                    | safety_status_bit::EMERGENCY_STOPPED
                    | safety_status_bit::STOPPED_DUE_TO_SAFETY
            }
            _ => safety_status_bit::STOPPED_DUE_TO_SAFETY,
        }
    }

    /// `robot_status_bits`: power on, program running.
    pub fn robot_status_bits(&self) -> u32 {
        let power = self.robot_mode >= robot_mode::POWER_ON;
        let running = self.runtime_state == runtime_state::PLAYING;
        u32::from(power) | (u32::from(running) << 1)
    }

    /// The state our program reports in its output register.
    pub fn script_state(&self) -> ScriptState {
        ScriptState::from_code(self.output_int[proto::OUT_STATE])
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

    /// A script arrived (the script port, or the cell simulation in-process): compiled, then
    /// run from the next tick. It replaces a program that runs. The output registers keep
    /// what the previous program left in them, as on a real controller.
    pub fn start_script(&mut self, text: &str) -> Result<(), StartError> {
        if self.robot_mode != robot_mode::RUNNING || self.safety_mode != safety_mode::NORMAL {
            return Err(StartError::NotRunning);
        }
        let prog = match compile(text) {
            Ok(p) => p,
            Err(e) => {
                self.program_error = Some(format!("compile error: {e}"));
                return Err(e.into());
            }
        };
        self.stop_program();
        self.loaded_program = Some(prog.name.clone());
        self.program = Some(Program {
            interp: Interp::new(prog),
        });
        self.program_error = None;
        self.runtime_state = runtime_state::PLAYING;
        Ok(())
    }

    /// Starts our own program (`drivers::urscript::ProgramParams`) with this name and
    /// watchdog frequency: its text, run as the script port would run it.
    pub fn start_program(&mut self, name: &str, watchdog_hz: f64) -> Result<(), StartError> {
        let params = ProgramParams {
            name: name.to_owned(),
            watchdog_hz,
        };
        params.validate().map_err(StartError::Params)?;
        self.start_script(&params.render())
    }

    /// Ends the program (its end, a runtime error, the watchdog, dashboard stop, emergency
    /// stop): every thread ends and the arm stops.
    pub fn stop_program(&mut self) {
        self.program = None;
        self.watchdog = None;
        self.coast_to_rest();
        self.end_move();
        self.runtime_state = runtime_state::STOPPED;
    }

    /// The motion in progress brakes to rest along its path at the robot's limit deceleration
    /// for its kind (a move already braking at least as hard keeps its rate), as [`Self::coast`].
    fn coast_to_rest(&mut self) {
        let Some(mut m) = self.motion.take() else {
            return;
        };
        let l = self.limits;
        let max = match m.path() {
            Path::Joint { .. } => l.max_joint_accel,
            Path::Linear { .. } => l.max_tcp_accel,
        };
        let rate = m.brake(bounded(max, MIN_RATE, max));
        log::debug!("sim UR5: stopping, braking at {rate:.3}");
        self.coast = Some(m);
    }

    /// The motion in progress ends here (halted): nothing waits on it or resumes it.
    fn end_move(&mut self) {
        self.motion = None;
        self.current_move = None;
        self.moves_ended = self.moves_started;
    }

    /// Protective stop: the arm stops, the program pauses with its move pending.
    pub fn protective_stop(&mut self) {
        if self.safety_mode == safety_mode::PROTECTIVE_STOP {
            return;
        }
        log::info!("sim UR5: protective stop at t={:.3}", self.time);
        self.safety_mode = safety_mode::PROTECTIVE_STOP;
        self.protective_stop_at = Some(self.time);
        // A move that was braking (stopj/stopl) has ended; one that was running stays
        // pending in `current_move`, and `play` resumes it from where the arm came to rest.
        let braking = self.motion.as_ref().is_some_and(Motion::is_braking);
        self.coast_to_rest();
        if braking {
            self.end_move();
        }
        if self.runtime_state == runtime_state::PLAYING {
            self.runtime_state = runtime_state::PAUSED;
        }
    }

    /// Emergency stop: motion ends, the program stops, the arm is powered but braked.
    pub fn emergency_stop(&mut self) {
        log::info!("sim UR5: emergency stop at t={:.3}", self.time);
        self.safety_mode = safety_mode::ROBOT_EMERGENCY_STOP;
        self.stop_program();
        self.robot_mode = robot_mode::IDLE;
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

    /// The motion for a request from the arm's current state, or why the controller refuses
    /// it (the program then stops with that runtime error).
    fn plan(&mut self, kind: MoveKind, target: Target, a: f64, v: f64) -> Result<Motion, String> {
        let l = self.limits;
        let (goal, pose) = match (kind, target) {
            (MoveKind::Joint, Target::Joints(q)) => (q, tcp_pose(&q)),
            (_, Target::Pose(p)) => {
                let Some(q) = inverse_nearest(&from_pose_vector(&p), &self.q) else {
                    return Err("no inverse kinematics solution for the target".into());
                };
                (q, p)
            }
            (MoveKind::Linear, Target::Joints(q)) => (q, tcp_pose(&q)),
        };
        if !self.target_in_limits(&goal) {
            // UR: a target beyond the safety limits is a violation; the arm protective-stops.
            self.protective_stop();
            return Err("the target is outside the joint or tool limits".into());
        }
        let (max_v, max_a) = match kind {
            MoveKind::Joint => (l.max_joint_speed, l.max_joint_accel),
            MoveKind::Linear => (l.max_tcp_speed, l.max_tcp_accel),
        };
        // The controller limits speed and acceleration to what the safety settings allow.
        let (Some(v), Some(a)) = (bounded(v, MIN_RATE, max_v), bounded(a, MIN_RATE, max_a)) else {
            return Err("the speed and acceleration limits are not usable".into());
        };
        let m = match kind {
            MoveKind::Joint => Motion::joint(self.q, goal, v, a),
            MoveKind::Linear => Motion::linear(&self.tcp_pose, &pose, v, a),
        };
        m.map_err(|e: MotionFault| e.to_string())
    }

    /// `stopj(a)`/`stopl(a)`: the move in progress brakes along its path at `a`, bounded by
    /// the acceleration limit of the move's kind.
    fn brake_move(&mut self, accel: f64) {
        let l = self.limits;
        self.current_move = None;
        let Some(m) = self.motion.as_mut() else {
            return;
        };
        let max = match m.path() {
            Path::Joint { .. } => l.max_joint_accel,
            Path::Linear { .. } => l.max_tcp_accel,
        };
        // Unusable limits: the move's own deceleration, which is within the limits it was
        // planned with.
        let rate = m.brake(bounded(accel, MIN_RATE, max));
        log::info!("sim UR5: stop during a move, braking at {rate:.3}");
    }

    /// One frame of the program's threads; a move a protective stop left pending is planned
    /// again first (the program was resumed).
    fn run_program(&mut self) {
        let Some(mut prog) = self.program.take() else {
            return;
        };
        if self.motion.is_none() {
            if let Some(req) = self.current_move {
                match self.plan(req.kind, req.target, req.a, req.v) {
                    Ok(m) => {
                        log::info!("sim UR5: resuming the pending move");
                        self.motion = Some(m);
                    }
                    Err(why) => {
                        self.fail(prog.interp.name(), &format!("resuming a move: {why}"));
                        return;
                    }
                }
            }
        }
        match prog.interp.tick(self) {
            Ok(Status::Running) => self.program = Some(prog),
            Ok(Status::Finished) => {
                log::info!("sim UR5: program {} ended", prog.interp.name());
                self.stop_program();
            }
            Err(e) => self.fail(prog.interp.name(), &e.to_string()),
        }
    }

    /// A runtime error: the program stops, the error is kept for the dashboard and logs.
    fn fail(&mut self, name: &str, why: &str) {
        log::warn!("sim UR5: runtime error in {name}: {why}");
        self.program_error = Some(format!("runtime error: {why}"));
        self.stop_program();
    }

    /// An input package set the heartbeat register.
    pub fn heartbeat_seen(&mut self) {
        if let Some(w) = self.watchdog.as_mut() {
            w.age = 0.0;
        }
    }

    /// Advances the controller by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        self.time += dt;
        self.ticks += 1;
        let mut tripped = None;
        if let Some(w) = self.watchdog.as_mut() {
            w.age += dt;
            if w.hz > 0.0 && w.age > 1.0 / w.hz + 1e-9 && w.action != WatchdogAction::Ignore {
                w.age = 0.0;
                tripped = Some(w.action);
            }
        }
        if let Some(action) = tripped {
            log::warn!("sim UR5: heartbeat watchdog ({action:?})");
            self.watchdog_trips += 1;
            if action == WatchdogAction::Stop {
                self.stop_program();
            } else {
                self.runtime_state = runtime_state::PAUSED;
                self.motion = None;
            }
        }
        // A program (re)started while the arm still brakes from a stop waits for rest.
        if self.program.is_some()
            && self.runtime_state == runtime_state::PLAYING
            && self.safety_mode == safety_mode::NORMAL
            && self.coast.is_none()
        {
            self.run_program();
        }
        let prev_q = self.q;
        let prev_pose = self.tcp_pose;
        // Braking after a stop goes on whatever the modes (it is the stop itself); a move
        // starts only once the arm is at rest.
        if let Some(mut m) = self.coast.take() {
            // No joint solution further along a linear path: at rest where it is.
            if let Ok((q, done)) = m.step(&self.q, dt) {
                self.q = q;
                if !done {
                    self.coast = Some(m);
                }
            }
        } else if self.robot_mode == robot_mode::RUNNING && self.safety_mode == safety_mode::NORMAL
        {
            if let Some(mut m) = self.motion.take() {
                match m.step(&self.q, dt * self.speed_slider.max(0.0)) {
                    Ok((q, done)) => {
                        self.q = q;
                        if done {
                            self.end_move();
                        } else {
                            self.motion = Some(m);
                        }
                    }
                    Err(e) => {
                        // No joint solution along a linear path: the arm stops there.
                        let name = self.loaded_program.clone().unwrap_or_default();
                        self.protective_stop();
                        self.fail(&name, &format!("during a move: {e}"));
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

/// What the program's built-ins reach of the controller.
impl Machine for Robot {
    fn time(&self) -> f64 {
        self.time
    }
    fn input_int(&self, register: usize) -> i32 {
        self.inputs.int_registers[register]
    }
    fn input_float(&self, register: usize) -> f64 {
        self.inputs.double_registers[register]
    }
    fn set_output_int(&mut self, register: usize, value: i32) {
        self.output_int[register] = value;
    }
    fn set_output_float(&mut self, register: usize, value: f64) {
        self.output_double[register] = value;
    }
    fn set_digital_out(&mut self, n: u8, on: bool) {
        let m = 1u8 << n;
        if on {
            self.digital_outputs |= m;
        } else {
            self.digital_outputs &= !m;
        }
    }
    fn digital_in(&self, n: u8) -> bool {
        self.digital_inputs & (1 << n) != 0
    }
    fn set_watchdog(&mut self, variable: &str, hz: f64, action: &str) -> Result<(), String> {
        let watched = format!("input_int_register_{}", proto::IN_HEARTBEAT);
        if variable != watched {
            return Err(format!(
                "the simulated controller's RTDE heartbeat is {watched}, not {variable}"
            ));
        }
        if !(hz.is_finite() && hz >= 0.0) {
            return Err(format!("{hz} is not a frequency"));
        }
        let action = match action {
            "ignore" => WatchdogAction::Ignore,
            "pause" => WatchdogAction::Pause,
            "stop" => WatchdogAction::Stop,
            other => return Err(format!("unknown action \"{other}\"")),
        };
        self.watchdog = Some(Watchdog {
            hz,
            action,
            age: 0.0,
        });
        Ok(())
    }
    fn start_move(
        &mut self,
        kind: MoveKind,
        target: Target,
        a: f64,
        v: f64,
    ) -> Result<u64, String> {
        if self.motion.is_some() {
            return Err("another motion is in progress".into());
        }
        let m = self.plan(kind, target, a, v)?;
        self.moves_started += 1;
        let id = self.moves_started;
        self.motion = Some(m);
        self.current_move = Some(MoveRequest {
            id,
            kind,
            target,
            a,
            v,
        });
        Ok(id)
    }
    fn move_done(&self, id: u64) -> bool {
        self.moves_ended >= id
    }
    fn brake(&mut self, _kind: MoveKind, a: f64) {
        self.brake_move(a);
    }
    fn moving(&self) -> bool {
        self.motion.is_some()
    }
    fn joints(&self) -> [f64; 6] {
        self.q
    }
    fn tcp_pose(&self) -> [f64; 6] {
        self.tcp_pose
    }
    fn message(&mut self, text: &str) {
        log::info!("sim UR5 textmsg: {text}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::urscript::protocol::{error_code, Command};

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

    /// A watchdog these tests never feed and never reach: 0.01 Hz, a deadline of 100 s (the
    /// program refuses 0, which would arm none).
    const SLOW_WATCHDOG_HZ: f64 = 0.01;

    /// Our program, started and through its first frame (ready for a command).
    fn started(r: &mut Robot, watchdog_hz: f64) {
        r.start_program("cell", watchdog_hz).unwrap();
        r.step(0.002);
        assert_eq!(r.script_state(), ScriptState::Ready);
    }

    #[test]
    fn movej_runs_to_target_and_reports_done() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        started(&mut r, SLOW_WATCHDOG_HZ);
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
        started(&mut r, SLOW_WATCHDOG_HZ);
        let mut target = HOME;
        target[0] = 7.0;
        command(&mut r, Command::MoveJ, 1, target);
        r.step(0.002);
        // The controller's fault, not a code of our program: the arm protective-stops and
        // the program stops with a runtime error.
        assert_eq!(r.safety_mode, safety_mode::PROTECTIVE_STOP);
        assert_eq!(r.runtime_state, runtime_state::STOPPED);
        assert!(r.program.is_none());
        let why = r.program_error.clone().unwrap_or_default();
        assert!(why.contains("outside the joint or tool limits"), "{why}");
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
        started(&mut r, 10.0);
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
        started(r, SLOW_WATCHDOG_HZ);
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
    fn an_emergency_stop_or_a_program_stop_brakes_the_arm_to_rest_instead_of_halting_it() {
        for how in ["emergency stop", "program stop"] {
            let mut r = Robot::new(HOME, Limits::default(), true);
            moving(&mut r, 400);
            let (v0, q0) = (r.qd[0], r.q[0]);
            assert!(v0 > 0.5, "{how}: moving at {v0}");
            if how == "emergency stop" {
                r.emergency_stop();
            } else {
                r.stop_program();
            }
            assert!(r.program.is_none() && r.motion.is_none(), "{how}");
            r.step(0.002);
            assert!(r.q[0] > q0, "{how}: halted on the spot");
            let mut ticks = 1;
            while r.coast.is_some() {
                r.step(0.002);
                ticks += 1;
            }
            // At the 15 rad/s² limit: v0 / a seconds, v0² / 2a radians.
            let a = Limits::default().max_joint_accel;
            assert!(
                (f64::from(ticks) * 0.002 - v0 / a).abs() < 0.01,
                "{how}: {ticks}"
            );
            assert!((r.q[0] - q0 - v0 * v0 / (2.0 * a)).abs() < 0.005, "{how}");
            let at = r.q;
            r.step(0.002);
            assert_eq!(r.q, at, "{how}: at rest");
            assert_eq!(r.qd, [0.0; 6], "{how}");
        }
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
        command(&mut r, Command::MoveJ, 2, HOME);
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ACK], 1, "not acknowledged yet");
        while r.motion.is_some() {
            r.step(0.002);
        }
        assert!((r.q[0] - target[0]).abs() < 1e-9);
        // The mover sets its flag the next frame, the main loop joins it the frame after and
        // takes the waiting command at once.
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ACK], 1);
        r.step(0.002);
        assert_eq!(r.output_int[proto::OUT_ACK], 2);
        assert_eq!(r.output_int[proto::OUT_STATE], ScriptState::Busy.code());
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
        started(&mut r, SLOW_WATCHDOG_HZ);
        let mut target = HOME;
        target[0] = 0.5;
        command(&mut r, Command::MoveJ, 1, target);
        r.step(0.002);
        // The controller cannot plan it: a runtime error stops the program.
        assert!(r.program.is_none());
        let why = r.program_error.clone().unwrap_or_default();
        assert!(why.contains("limits are not usable"), "{why}");
        assert!(r.motion.is_none());
        assert_eq!(r.q, HOME);
        let mut r = Robot::new(HOME, limits, true);
        started(&mut r, SLOW_WATCHDOG_HZ);
        let mut pose = r.tcp_pose;
        pose[2] -= 0.05;
        command(&mut r, Command::MoveL, 1, pose);
        r.step(0.002);
        assert!(r.program.is_none());
        assert!(r.motion.is_none());

        // NaN speed or acceleration from the host: our program refuses it with its own error
        // code before it reaches movej, and the arm stays put.
        let mut r = Robot::new(HOME, Limits::default(), true);
        started(&mut r, SLOW_WATCHDOG_HZ);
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
    fn a_protective_stop_pauses_the_program_with_its_move_pending_and_play_resumes_it() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        let target = moving(&mut r, 400);
        let speed = r.qd[0];
        let at_stop = r.q[0];
        r.protective_stop();
        assert_eq!(r.runtime_state, runtime_state::PAUSED);
        assert!(r.motion.is_none(), "the move is off the arm");
        // A category 2 stop: the arm brakes along its path at the joint limit's deceleration
        // (v² / 2a further on), it does not halt on the spot.
        assert!(r.coast.is_some());
        let mut ticks = 0;
        while r.coast.is_some() {
            r.step(0.002);
            ticks += 1;
            assert!(ticks < 500, "never came to rest");
        }
        let at = r.q[0];
        let a = Limits::default().max_joint_accel;
        let want = speed * speed / (2.0 * a);
        assert!(
            ((at - at_stop) - want).abs() < 0.01 + want * 0.1,
            "braked {} rad, v²/2a = {want}",
            at - at_stop
        );
        assert!(at < target[0] - 0.3);
        for _ in 0..100 {
            r.step(0.002);
        }
        assert_eq!(r.q[0], at, "paused: nothing moves");
        assert_eq!(
            r.script_state(),
            ScriptState::Busy,
            "the program still waits on it"
        );
        // The operator unlocks (after 5 s) and presses play: the abandoned move goes on to
        // its target before the program takes another command.
        r.time += 5.0;
        assert!(r.unlock_protective_stop());
        r.runtime_state = runtime_state::PLAYING;
        let mut ticks = 0;
        while r.script_state() != ScriptState::Done {
            r.step(0.002);
            ticks += 1;
            assert!(ticks < 5000, "never finished");
        }
        assert!((r.q[0] - target[0]).abs() < 1e-9, "{}", r.q[0]);
        // Stopping the program instead drops it (what the cell does: stop, then resend).
        let mut r = Robot::new(HOME, Limits::default(), true);
        moving(&mut r, 400);
        r.protective_stop();
        while r.coast.is_some() {
            r.step(0.002);
        }
        let at = r.q[0];
        r.time += 5.0;
        assert!(r.unlock_protective_stop());
        r.stop_program();
        started(&mut r, SLOW_WATCHDOG_HZ);
        for _ in 0..200 {
            r.step(0.002);
        }
        assert_eq!(r.q[0], at);
    }

    #[test]
    fn a_script_that_does_not_compile_is_not_started_and_says_why() {
        let mut r = Robot::new(HOME, Limits::default(), true);
        let old_style = format!("{}cell_program()\n", ProgramParams::default().render());
        let e = r.start_script(&old_style).unwrap_err();
        assert!(
            matches!(e, StartError::Compile(CompileError::OutsideProgram { .. })),
            "{e}"
        );
        assert!(r.program.is_none());
        assert_eq!(r.runtime_state, runtime_state::STOPPED);
        assert!(r
            .program_error
            .as_deref()
            .unwrap_or("")
            .contains("outside def"));
        // A runtime error is kept too, and the program stops.
        r.start_script("def f():\n  x = nothing\nend\n").unwrap();
        assert_eq!(r.runtime_state, runtime_state::PLAYING);
        r.step(0.002);
        assert_eq!(r.runtime_state, runtime_state::STOPPED);
        assert!(r
            .program_error
            .as_deref()
            .unwrap_or("")
            .contains("`nothing`"));
    }

    #[test]
    fn the_deployed_cells_lowest_targets_are_within_the_default_limits() {
        // deploy/cell.toml: bin and buffer zones reach z = -0.10 m, tool pointing down.
        let r = Robot::new(HOME, Limits::default(), true);
        for p in [[0.5, 0.0, -0.10], [0.35, 0.40, -0.10], [-0.10, 0.55, -0.05]] {
            let pose = [p[0], p[1], p[2], std::f64::consts::PI, 0.0, 0.0];
            let q = inverse_nearest(&from_pose_vector(&pose), &HOME).expect("reachable");
            assert!(r.target_in_limits(&q), "{p:?}");
        }
        let below = [0.5, 0.0, -0.40, std::f64::consts::PI, 0.0, 0.0];
        let q = inverse_nearest(&from_pose_vector(&below), &HOME).expect("reachable");
        assert!(!r.target_in_limits(&q), "below the table");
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
