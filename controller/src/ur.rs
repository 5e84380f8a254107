//! The UR controller's status codes, as RTDE reports them (`robot_mode`, `safety_mode`,
//! `safety_status_bits`, `runtime_state`; Universal Robots' RTDE guide, summarised in
//! `../shared/robot/README.md`). Defined once here: the controller's interlocks, the host side
//! of the register protocol, the dashboard's reply tables and the simulated UR5 all use these.

/// `robot_mode` values.
pub mod robot_mode {
    pub const NO_CONTROLLER: i32 = -1;
    pub const DISCONNECTED: i32 = 0;
    pub const CONFIRM_SAFETY: i32 = 1;
    pub const BOOTING: i32 = 2;
    pub const POWER_OFF: i32 = 3;
    pub const POWER_ON: i32 = 4;
    pub const IDLE: i32 = 5;
    pub const BACKDRIVE: i32 = 6;
    pub const RUNNING: i32 = 7;
}

/// `safety_mode` values (the dashboard's `safetystatus` adds 10 and 11 on e-Series).
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const REDUCED: i32 = 2;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const RECOVERY: i32 = 4;
    pub const SAFEGUARD_STOP: i32 = 5;
    pub const SYSTEM_EMERGENCY_STOP: i32 = 6;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
    pub const VIOLATION: i32 = 8;
    pub const FAULT: i32 = 9;
    pub const AUTOMATIC_MODE_SAFEGUARD_STOP: i32 = 10;
    pub const SYSTEM_THREE_POSITION_ENABLING_STOP: i32 = 11;
}

/// Bits of `safety_status_bits`.
pub mod safety_status_bit {
    pub const NORMAL: u32 = 1 << 0;
    pub const REDUCED: u32 = 1 << 1;
    pub const PROTECTIVE_STOPPED: u32 = 1 << 2;
    pub const RECOVERY: u32 = 1 << 3;
    pub const SAFEGUARD_STOPPED: u32 = 1 << 4;
    pub const SYSTEM_EMERGENCY_STOPPED: u32 = 1 << 5;
    pub const ROBOT_EMERGENCY_STOPPED: u32 = 1 << 6;
    pub const EMERGENCY_STOPPED: u32 = 1 << 7;
    pub const VIOLATION: u32 = 1 << 8;
    pub const FAULT: u32 = 1 << 9;
    pub const STOPPED_DUE_TO_SAFETY: u32 = 1 << 10;
}

/// `runtime_state` values (the program's state).
pub mod runtime_state {
    pub const STOPPING: u32 = 0;
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
    pub const PAUSING: u32 = 3;
    pub const PAUSED: u32 = 4;
    pub const RESUMING: u32 = 5;
}
