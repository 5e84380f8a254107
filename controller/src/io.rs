//! What one control step consumes and produces. Every type is `Copy` and fixed-size.

use planner::geometry::{Item, MAX_CELLS};

/// What the robot link reported about the command in progress (from the register protocol).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LinkEvent {
    #[default]
    Idle,
    Busy,
    Done,
    /// The program reported an error code.
    Error(i32),
    /// The host protocol abandoned the command (safety stop, program not playing, timeout).
    Aborted,
}

impl LinkEvent {
    pub fn code(self) -> (u8, i32) {
        match self {
            LinkEvent::Idle => (0, 0),
            LinkEvent::Busy => (1, 0),
            LinkEvent::Done => (2, 0),
            LinkEvent::Error(e) => (3, e),
            LinkEvent::Aborted => (4, 0),
        }
    }
    pub fn from_code(c: u8, arg: i32) -> Option<LinkEvent> {
        Some(match c {
            0 => LinkEvent::Idle,
            1 => LinkEvent::Busy,
            2 => LinkEvent::Done,
            3 => LinkEvent::Error(arg),
            4 => LinkEvent::Aborted,
            _ => return None,
        })
    }
}

/// The robot's state as one RTDE packet gave it, plus the link's health.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RobotInputs {
    /// The link is connected.
    pub link_up: bool,
    /// A packet arrived for this tick.
    pub fresh: bool,
    /// Controller time of the packet (s).
    pub timestamp: f64,
    pub tcp_pose: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub safety_status_bits: u32,
    pub runtime_state: u32,
    pub vacuum: bool,
    pub photo_eye: bool,
    pub link: LinkEvent,
}

/// The conveyor camera's measurement of the item at the pick position (grid units, rounded up).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ItemObs {
    pub frame: u32,
    pub item: Item,
}

/// A bin cell the camera could not measure (occluded, no depth): unknown, never guessed.
pub const HOLE: u8 = u8::MAX;

/// The bin camera's heightmap (grid units), row-major over the bin's L×W cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BinObs {
    pub frame: u32,
    /// Tick at which the frame was captured.
    pub captured: u64,
    /// Cells the camera could not see (holes, [`HOLE`] in `heights`); more than a quarter of
    /// the bin is refused (a `camera-holes` stop), more than half once the operator has
    /// resumed from such a stop in this bin (the holes are then the stacks' shadows).
    pub holes: u16,
    pub heights: [u8; MAX_CELLS],
}

/// Operator and cell-level signals.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct CellSignals {
    /// The operator acknowledged a safe stop and asks to resume.
    pub resume: bool,
    /// An empty bin is in place (after an exchange request).
    pub bin_ready: bool,
    /// Stop requested (SIGTERM): finish the current move, then stop.
    pub shutdown: bool,
}

/// Everything a control step consumes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inputs {
    pub tick: u64,
    pub robot: RobotInputs,
    pub signals: CellSignals,
    /// A new conveyor-camera measurement, when one arrived this tick.
    pub item: Option<ItemObs>,
    /// A new bin-camera frame, when one arrived this tick.
    pub bin: Option<BinObs>,
    /// The planner's answer, when one arrived this tick.
    pub decision: Option<Decision>,
}

impl Inputs {
    pub fn idle(tick: u64) -> Inputs {
        Inputs {
            tick,
            robot: RobotInputs::default(),
            signals: CellSignals::default(),
            item: None,
            bin: None,
            decision: None,
        }
    }
}

/// A motion command for the robot program.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionCommand {
    MoveL { pose: [f64; 6], v: f64, a: f64 },
    Stop { a: f64 },
}

/// A question for the planner thread.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanRequest {
    /// Start bin number `bin` (an empty bin is in place).
    NewBin { id: u32, bin: u32 },
    /// The next action after `step` decisions of this bin were carried out (asking again
    /// with the same `step` gets the same answer).
    Decide { id: u32, bin: u32, step: u32 },
    /// As `Decide`, after the planner asked for the next conveyor item ([`DecisionKind::Fetch`]):
    /// it arrived and the conveyor camera measured it as `item`.
    Arrived {
        id: u32,
        bin: u32,
        step: u32,
        item: Item,
    },
    /// The bin camera's frame after `step` decisions differs from the model: reconcile the
    /// model with it (the frame travels with the request). `last` is the item placed last
    /// ([`NO_SEQ`] if none).
    Reconcile {
        id: u32,
        bin: u32,
        step: u32,
        last: u32,
    },
    /// Item `seq` left the cell after `step` decisions (it fell while carried and went to the
    /// reject lane): drop it from the model. Answered `Reconciled`, or `Unexplained` if the
    /// model cannot.
    Lost {
        id: u32,
        bin: u32,
        step: u32,
        seq: u32,
    },
}

/// "No item" in a sequence-number field.
pub const NO_SEQ: u32 = u32::MAX;

impl PlanRequest {
    pub fn id(&self) -> u32 {
        match *self {
            PlanRequest::NewBin { id, .. }
            | PlanRequest::Decide { id, .. }
            | PlanRequest::Arrived { id, .. }
            | PlanRequest::Reconcile { id, .. }
            | PlanRequest::Lost { id, .. } => id,
        }
    }
}

/// Where an item goes or comes from in the bin, in grid units.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BinSpot {
    pub x: u8,
    pub y: u8,
    pub z: u8,
    /// Sides as it lies in the bin.
    pub size: Item,
    pub swapped: bool,
}

impl Default for BinSpot {
    fn default() -> Self {
        BinSpot {
            x: 0,
            y: 0,
            z: 0,
            size: NO_ITEM,
            swapped: false,
        }
    }
}

/// The zero-sized placeholder item.
pub const NO_ITEM: Item = Item { l: 0, w: 0, h: 0 };

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecisionKind {
    /// A new bin was started with `items` items on the conveyor manifest.
    BinStarted { items: u16 },
    /// Pack item `seq` at `spot`.
    Pack,
    /// Take item `seq` from `spot` to the buffer.
    Unpack,
    /// Nothing more fits: exchange the bin.
    BinFull,
    /// No more bins to pack.
    Finished,
    /// The current item is the next one on the conveyor: bring it, measure it, and ask again
    /// ([`PlanRequest::Arrived`]).
    Fetch,
    /// The model now explains the bin camera's frame; if `moved`, item `seq` lies at `spot`.
    Reconciled { moved: bool },
    /// The frame cannot be explained from the items the model has (an item is missing).
    Unexplained,
}

/// The planner's answer (fixed size).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    pub id: u32,
    pub kind: DecisionKind,
    pub seq: u32,
    /// The item's sides as it arrived.
    pub item: Item,
    pub spot: BinSpot,
}

impl Outputs {
    pub fn none() -> Outputs {
        Outputs {
            command: None,
            suction: false,
            conveyor: false,
            exchange_request: false,
            stop_program: false,
            heartbeat: false,
            plan: None,
        }
    }
}

/// Everything a control step produces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outputs {
    /// A new motion command, issued this tick.
    pub command: Option<MotionCommand>,
    pub suction: bool,
    pub conveyor: bool,
    /// Asks the operator (or the cell) to exchange the full bin.
    pub exchange_request: bool,
    /// Stop the robot program (shutdown).
    pub stop_program: bool,
    /// Feed the robot-side watchdog this tick.
    pub heartbeat: bool,
    /// A question for the planner, asked this tick.
    pub plan: Option<PlanRequest>,
}
