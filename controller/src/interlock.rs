//! The interlocks of the cell: every reason the control step stops safely, each with its own
//! code in the cycle log.

/// Why the cell stopped safely. `code()` is what the log records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Interlock {
    RobotNotRunning = 1,
    ProtectiveStop = 2,
    EmergencyStop = 3,
    SafetyStop = 4,
    ProgramNotPlaying = 5,
    RtdeWatchdog = 6,
    RtdeDisconnected = 7,
    TargetOutsideZone = 8,
    SpeedLimit = 9,
    GripFailed = 10,
    VacuumLost = 11,
    MoveTimeout = 12,
    StaleCamera = 13,
    ProgramError = 14,
    PlannerTimeout = 15,
    ItemMismatch = 16,
    LedgerInconsistent = 17,
    ConveyorEmpty = 18,
    CameraHoles = 19,
    Shutdown = 20,
    /// The bin camera shows a bin the planner's model cannot explain (an item is missing).
    BinMismatch = 21,
}

impl Interlock {
    pub const ALL: [Interlock; 21] = [
        Interlock::RobotNotRunning,
        Interlock::ProtectiveStop,
        Interlock::EmergencyStop,
        Interlock::SafetyStop,
        Interlock::ProgramNotPlaying,
        Interlock::RtdeWatchdog,
        Interlock::RtdeDisconnected,
        Interlock::TargetOutsideZone,
        Interlock::SpeedLimit,
        Interlock::GripFailed,
        Interlock::VacuumLost,
        Interlock::MoveTimeout,
        Interlock::StaleCamera,
        Interlock::ProgramError,
        Interlock::PlannerTimeout,
        Interlock::ItemMismatch,
        Interlock::LedgerInconsistent,
        Interlock::ConveyorEmpty,
        Interlock::CameraHoles,
        Interlock::Shutdown,
        Interlock::BinMismatch,
    ];

    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn from_code(c: u8) -> Option<Interlock> {
        Interlock::ALL.iter().copied().find(|i| i.code() == c)
    }

    pub fn name(self) -> &'static str {
        match self {
            Interlock::RobotNotRunning => "robot-not-running",
            Interlock::ProtectiveStop => "protective-stop",
            Interlock::EmergencyStop => "emergency-stop",
            Interlock::SafetyStop => "safety-stop",
            Interlock::ProgramNotPlaying => "program-not-playing",
            Interlock::RtdeWatchdog => "rtde-watchdog",
            Interlock::RtdeDisconnected => "rtde-disconnected",
            Interlock::TargetOutsideZone => "target-outside-zone",
            Interlock::SpeedLimit => "speed-limit",
            Interlock::GripFailed => "grip-failed",
            Interlock::VacuumLost => "vacuum-lost",
            Interlock::MoveTimeout => "move-timeout",
            Interlock::StaleCamera => "stale-camera",
            Interlock::ProgramError => "program-error",
            Interlock::PlannerTimeout => "planner-timeout",
            Interlock::ItemMismatch => "item-mismatch",
            Interlock::LedgerInconsistent => "ledger-inconsistent",
            Interlock::ConveyorEmpty => "conveyor-empty",
            Interlock::CameraHoles => "camera-holes",
            Interlock::Shutdown => "shutdown",
            Interlock::BinMismatch => "bin-mismatch",
        }
    }

    /// Whether the stop leaves the bin's contents uncertain (the bin camera must look again
    /// before anything is placed).
    pub fn bin_uncertain(self) -> bool {
        matches!(
            self,
            Interlock::ProtectiveStop
                | Interlock::EmergencyStop
                | Interlock::SafetyStop
                | Interlock::VacuumLost
                | Interlock::MoveTimeout
                | Interlock::ProgramError
                | Interlock::BinMismatch
        )
    }
}

impl std::fmt::Display for Interlock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.name(), self.code())
    }
}
