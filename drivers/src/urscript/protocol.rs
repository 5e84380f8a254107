//! Register numbers and codes of our register protocol (upper range, 24..=47).

/// `input_int_register_N`: the command.
pub const IN_COMMAND: usize = 24;
/// `input_int_register_N`: sequence number; a new command carries a new number.
pub const IN_SEQUENCE: usize = 25;
/// `input_int_register_N`: heartbeat, written every cycle, watched by `rtde_set_watchdog`.
pub const IN_HEARTBEAT: usize = 26;
/// `input_double_register_24..=29`: target (joints in rad, or pose x y z rx ry rz).
pub const IN_TARGET: usize = 24;
/// `input_double_register_N`: speed (rad/s for movej, m/s for movel).
pub const IN_SPEED: usize = 30;
/// `input_double_register_N`: acceleration.
pub const IN_ACCEL: usize = 31;
/// `input_double_register_N`: reserved for a command argument (the suction command that used it
/// is gone: the valve has one writer, the host's RTDE standard digital output).
pub const IN_ARG: usize = 33;

/// `output_int_register_N`: program state.
pub const OUT_STATE: usize = 24;
/// `output_int_register_N`: last acknowledged sequence number.
pub const OUT_ACK: usize = 25;
/// `output_int_register_N`: error code of the last command.
pub const OUT_ERROR: usize = 26;

/// A command of the program.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    Idle,
    MoveJ,
    MoveL,
    Stop,
    Quit,
}

impl Command {
    pub const fn code(self) -> i32 {
        match self {
            Command::Idle => 0,
            Command::MoveJ => 1,
            Command::MoveL => 2,
            Command::Stop => 3,
            // 4 was a suction command: the suction valve has one writer, the host's RTDE
            // `standard_digital_output` (`drivers::io`), so the program no longer drives it.
            Command::Quit => 255,
        }
    }
    pub const fn from_code(c: i32) -> Option<Self> {
        Some(match c {
            0 => Command::Idle,
            1 => Command::MoveJ,
            2 => Command::MoveL,
            3 => Command::Stop,
            255 => Command::Quit,
            _ => return None,
        })
    }
}

/// The program's state register.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScriptState {
    /// Not running, or not yet reported.
    Unknown,
    Ready,
    Busy,
    Done,
    Error,
}

impl ScriptState {
    pub const fn code(self) -> i32 {
        match self {
            ScriptState::Unknown => 0,
            ScriptState::Ready => 1,
            ScriptState::Busy => 2,
            ScriptState::Done => 3,
            ScriptState::Error => 4,
        }
    }
    pub const fn from_code(c: i32) -> Self {
        match c {
            1 => ScriptState::Ready,
            2 => ScriptState::Busy,
            3 => ScriptState::Done,
            4 => ScriptState::Error,
            _ => ScriptState::Unknown,
        }
    }
}

/// Error codes the program reports in `output_int_register_26`.
pub mod error_code {
    pub const NONE: i32 = 0;
    /// The command code is not one the program knows.
    pub const UNKNOWN_COMMAND: i32 = 1;
    /// The target lies outside the configured limits (the robot protective-stops).
    pub const OUTSIDE_LIMITS: i32 = 2;
    /// No inverse kinematics solution for a linear target.
    pub const UNREACHABLE: i32 = 3;
    /// The move was interrupted by a safety stop.
    pub const SAFETY_STOP: i32 = 4;
    /// A speed, acceleration or target is not a usable number (NaN, infinite, not positive).
    pub const BAD_ARGUMENT: i32 = 5;
}
