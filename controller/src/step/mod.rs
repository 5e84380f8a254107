//! The control step and the task sequencer: here the state, the step (observe, interlocks,
//! phase, outputs) and the safe stops; [`sequencer`] the phases between moves, [`moves`] the
//! pick-and-place and its geometry.
//!
//! [`Controller::step`] is called once per RTDE packet. It reads no clock (time is the tick
//! count), draws no randomness, takes no lock and allocates nothing: the state is a fixed-size
//! struct set up by [`Controller::new`].
//!
//! Why one long file (719 lines): the state and the step that owns it; the phases are in
//! `sequencer`, the moves in `moves`.

use crate::config::ControllerConfig;
use crate::interlock::Interlock;
use crate::io::*;
use crate::ledger::{ItemLocation, Ledger};
use crate::ur::{robot_mode, runtime_state, safety_mode};
use planner::geometry::MAX_CELLS;

mod moves;
mod sequencer;

/// What the sequencer is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the robot: running, safety normal, program playing, fresh data.
    Startup,
    /// Asked the planner for a new bin.
    NewBin,
    /// Waiting for a fresh bin frame to confirm the bin's contents.
    Observe,
    /// Asked the planner for the next action.
    Decide,
    /// Conveyor running until the photo-eye sees an item, then measuring it.
    Fetch,
    /// Executing a pick-and-place task.
    Move,
    /// The bin is full: moving leftovers to the reject lane.
    Clear,
    /// Waiting for the bin exchange.
    Exchange,
    /// Safe stop; see [`Controller::interlock`].
    Stopped,
    /// Every bin done (or shut down).
    Finished,
    /// The bin camera disagreed with the model: the planner reconciles its model with the frame.
    Reconcile,
}

impl Phase {
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// What a task does with its item.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskKind {
    Pack,
    Unpack,
    Reject,
}

/// A pick-and-place of one item.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Task {
    pub kind: TaskKind,
    pub seq: u32,
    pub item_h: u8,
    /// Tool position at the pick (top face centre) and its yaw (swapped or not).
    pub from: [f64; 3],
    pub from_swapped: bool,
    pub to: [f64; 3],
    pub to_swapped: bool,
    /// Where the ledger puts the item after release.
    pub dest: ItemLocation,
    pub transit_z: f64,
}

/// Steps of a task, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum TaskStep {
    /// Above the pick, at the transit height.
    AboveFrom = 0,
    /// Down onto the item.
    AtFrom = 1,
    /// Suction on until the vacuum holds.
    Grip = 2,
    /// Back up to the transit height.
    Lift = 3,
    /// Above the place.
    AboveTo = 4,
    /// Down to the place.
    AtTo = 5,
    /// Suction off until the vacuum is gone.
    Release = 6,
    /// Back up.
    Retreat = 7,
    /// Finished.
    Done = 8,
}

impl TaskStep {
    /// The step's number in the cycle log.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The step after this one (`Done` stays).
    fn next(self) -> TaskStep {
        use TaskStep::*;
        match self {
            AboveFrom => AtFrom,
            AtFrom => Grip,
            Grip => Lift,
            Lift => AboveTo,
            AboveTo => AtTo,
            AtTo => Release,
            Release => Retreat,
            Retreat | Done => Done,
        }
    }
}

/// One finished bin.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct BinReport {
    pub bin: u32,
    pub uti: f64,
    pub items: u16,
    pub unpacks: u32,
    pub faults: u32,
    pub ticks: u64,
    /// The bin was closed because its contents no longer agreed with the model (the model
    /// of it is known to be wrong).
    pub diverged: bool,
}

/// The controller state, grouped by what each part is about. Every part is fixed-size and
/// set up by [`Controller::new`]; the step only overwrites it.
#[derive(Clone, Debug)]
pub struct Controller {
    cfg: ControllerConfig,
    seq: Sequencing,
    link: RobotLink,
    plan: PlannerLink,
    seen: Perception,
    order: Order,
    motion: Motion,
    held: HeldOutputs,
    ledger: Ledger,
    bins: BinProgress,
    safety: Safety,
}

/// Where the sequencer is, and the time (ticks) it has been there.
#[derive(Clone, Debug)]
struct Sequencing {
    phase: Phase,
    /// Phase to go back to after a documented recovery.
    resume_phase: Phase,
    tick: u64,
    ticks_in_phase: u32,
}

/// The robot's data stream as the watchdog sees it.
#[derive(Clone, Debug)]
struct RobotLink {
    last_ts: Option<f64>,
    missed: u32,
}

/// The exchange with the planner thread.
#[derive(Clone, Debug)]
struct PlannerLink {
    next_request: u32,
    pending: Option<PlanRequest>,
    decision: Option<Decision>,
    /// The bin's contents no longer agree with the planner's model: close the bin.
    diverged: bool,
    /// An item that fell from the gripper (now in the reject lane) the planner has yet to drop
    /// from its model.
    lost: Option<u32>,
}

/// What the cameras showed, and what the bin camera is expected to show.
#[derive(Clone, Debug)]
struct Perception {
    latest_bin: Option<BinObs>,
    observe_since: u64,
    latest_item: Option<ItemObs>,
    item_arrived: bool,
    expected: [u8; MAX_CELLS],
    /// Heights the camera showed above the items (accepted obstacles), per cell.
    floor: [u8; MAX_CELLS],
    /// The operator resumed from a `camera-holes` stop in this bin: the camera's unseen cells
    /// are taken for shadows of the stacks (a nearly full bin hides cells between tall stacks
    /// from an oblique camera, frame after frame), so its frames are accepted with up to half
    /// of the cells unseen until the bin is exchanged. Without it the cell would stop at every
    /// look, for as long as the stacks stand (found by the soak).
    holes_acknowledged: bool,
    /// The frame a reconciliation is about.
    plan_frame: Option<BinObs>,
}

/// The conveyor's items of this bin's order.
#[derive(Clone, Debug)]
struct Order {
    /// The measured conveyor item the planner has not been told of yet.
    arrived: Option<(u32, planner::geometry::Item)>,
    /// Conveyor items delivered into this bin's order.
    arrivals: u32,
    /// Sequence number of the item being fetched.
    fetch_seq: u32,
    /// The item the last finished pack placed.
    last_placed: u32,
}

/// The pick-and-place under way.
#[derive(Clone, Debug)]
struct Motion {
    task: Option<Task>,
    step: TaskStep,
    /// A move was sent and has not finished.
    awaiting: bool,
    gripped: bool,
}

/// Outputs held from tick to tick.
#[derive(Clone, Debug)]
struct HeldOutputs {
    suction: bool,
    conveyor: bool,
    exchange: bool,
    stop_program: bool,
    shutdown: bool,
}

/// Bins started and finished, and this bin's counts.
#[derive(Clone, Debug)]
struct BinProgress {
    bin_index: u32,
    bins_started: u32,
    decisions_done: u32,
    bin_items: u16,
    bin_started_tick: u64,
    unpacks: u32,
    faults: u32,
    bins_done: u32,
    last_report: BinReport,
    /// Reconciliations of the model with the bin camera so far.
    reconciles: u32,
    /// The heightmap the model held for the last finished bin when it was closed (what its
    /// camera should have shown), `x·W + y`.
    last_bin_heights: [u8; MAX_CELLS],
}

/// The interlock state: the present safe stop and those so far.
#[derive(Clone, Debug)]
struct Safety {
    interlock: Option<Interlock>,
    trips: u32,
    /// The safe stops so far: (tick, reason); the first 32 are kept.
    trip_log: heapless::Vec<(u64, Interlock), 32>,
}

impl Controller {
    /// A controller for a validated config.
    pub fn new(cfg: ControllerConfig) -> Controller {
        Controller {
            cfg,
            seq: Sequencing {
                phase: Phase::Startup,
                resume_phase: Phase::Startup,
                tick: 0,
                ticks_in_phase: 0,
            },
            link: RobotLink {
                last_ts: None,
                missed: 0,
            },
            plan: PlannerLink {
                next_request: 1,
                pending: None,
                decision: None,
                diverged: false,
                lost: None,
            },
            seen: Perception {
                latest_bin: None,
                observe_since: 0,
                latest_item: None,
                item_arrived: false,
                expected: [0; MAX_CELLS],
                floor: [0; MAX_CELLS],
                holes_acknowledged: false,
                plan_frame: None,
            },
            order: Order {
                arrived: None,
                arrivals: 0,
                fetch_seq: 0,
                last_placed: NO_SEQ,
            },
            motion: Motion {
                task: None,
                step: TaskStep::AboveFrom,
                awaiting: false,
                gripped: false,
            },
            held: HeldOutputs {
                suction: false,
                conveyor: false,
                exchange: false,
                stop_program: false,
                shutdown: false,
            },
            ledger: Ledger::new(),
            bins: BinProgress {
                bin_index: 0,
                bins_started: 0,
                decisions_done: 0,
                bin_items: 0,
                bin_started_tick: 0,
                unpacks: 0,
                faults: 0,
                bins_done: 0,
                last_report: BinReport::default(),
                reconciles: 0,
                last_bin_heights: [0; MAX_CELLS],
            },
            safety: Safety {
                interlock: None,
                trips: 0,
                trip_log: heapless::Vec::new(),
            },
        }
    }

    /// The sequencer's phase.
    pub fn phase(&self) -> Phase {
        self.seq.phase
    }

    /// The safe stop the cell is in, if any.
    pub fn interlock(&self) -> Option<Interlock> {
        self.safety.interlock
    }

    /// The tick of the last step.
    pub fn tick(&self) -> u64 {
        self.seq.tick
    }

    /// The pick-and-place under way.
    pub fn task(&self) -> Option<Task> {
        self.motion.task
    }

    /// The step of the task under way (or of the last one).
    pub fn task_step(&self) -> TaskStep {
        self.motion.step
    }

    /// Where every item of the bin's order is.
    pub fn ledger(&self) -> &Ledger {
        &self.ledger
    }

    /// The bin being packed (0 before the first).
    pub fn bin_index(&self) -> u32 {
        self.bins.bin_index
    }

    /// Bins finished.
    pub fn bins_done(&self) -> u32 {
        self.bins.bins_done
    }

    /// The last finished bin.
    pub fn last_report(&self) -> BinReport {
        self.bins.last_report
    }

    /// Reconciliations of the model with the bin camera so far.
    pub fn reconciles(&self) -> u32 {
        self.bins.reconciles
    }

    /// Safe stops so far.
    pub fn trips(&self) -> u32 {
        self.safety.trips
    }

    /// The first 32 safe stops: (tick, reason).
    pub fn trip_log(&self) -> &[(u64, Interlock)] {
        &self.safety.trip_log
    }

    /// The heightmap the model held for the last finished bin when it was closed (what its
    /// camera should have shown), `x·W + y`.
    pub fn last_bin_heights(&self) -> &[u8; MAX_CELLS] {
        &self.bins.last_bin_heights
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Consecutive missed packets as the watchdog counts them.
    pub fn missed_packets(&self) -> u32 {
        self.link.missed
    }

    fn set_phase(&mut self, p: Phase) {
        self.seq.phase = p;
        self.seq.ticks_in_phase = 0;
    }

    /// The latest bin camera frame the controller received.
    pub fn latest_bin_frame(&self) -> Option<&BinObs> {
        self.seen.latest_bin.as_ref()
    }

    /// Number of items on this bin's manifest.
    pub fn bin_items(&self) -> u16 {
        self.bins.bin_items
    }

    /// Decisions carried out in this bin.
    pub fn decisions_done(&self) -> u32 {
        self.bins.decisions_done
    }

    /// One control step.
    pub fn step(&mut self, inp: &Inputs) -> Outputs {
        let mut out = Outputs::none();
        self.seq.tick = inp.tick;
        self.seq.ticks_in_phase = self.seq.ticks_in_phase.saturating_add(1);
        if let Some(b) = inp.bin {
            self.seen.latest_bin = Some(b);
        }
        if let Some(i) = inp.item {
            if self.seen.item_arrived {
                self.seen.latest_item = Some(i);
            }
        }
        if let (Some(d), Some(p)) = (inp.decision, self.plan.pending) {
            if d.id == p.id() {
                self.plan.decision = Some(d);
                self.plan.pending = None;
            }
        }
        let watchdog = self.update_watchdog(&inp.robot);
        out.heartbeat = inp.tick.is_multiple_of(self.cfg.heartbeat_ticks as u64);
        if inp.signals.shutdown {
            self.held.shutdown = true;
        }
        let active = !matches!(
            self.seq.phase,
            Phase::Startup | Phase::Stopped | Phase::Finished
        );
        if active {
            if let Some(r) = watchdog.or_else(|| self.check(&inp.robot)) {
                self.trip(r, &mut out);
            }
        }
        match self.seq.phase {
            Phase::Startup => {
                if robot_ok(&inp.robot) {
                    self.request_new_bin(&mut out);
                }
            }
            Phase::NewBin => self.on_new_bin(&mut out),
            Phase::Observe => self.on_observe(&mut out),
            Phase::Decide => self.on_decide(&mut out),
            Phase::Fetch => self.on_fetch(inp, &mut out),
            Phase::Move => self.on_move(inp, &mut out),
            Phase::Clear => self.on_clear(&mut out),
            Phase::Exchange => {
                if inp.signals.bin_ready {
                    self.held.exchange = false;
                    self.request_new_bin(&mut out);
                }
            }
            Phase::Stopped => self.on_stopped(inp),
            Phase::Reconcile => self.on_reconcile(&mut out),
            Phase::Finished => {}
        }
        if self.held.shutdown && !matches!(self.seq.phase, Phase::Stopped | Phase::Finished) {
            // Finish the move under way, then stop.
            let mid_move = self.seq.phase == Phase::Move && self.motion.awaiting;
            if !mid_move {
                self.trip(Interlock::Shutdown, &mut out);
            }
        }
        if self.seq.phase != Phase::Move || self.held.shutdown {
            if let Some(e) = self.ledger_problem() {
                self.trip(e, &mut out);
            }
        }
        out.suction = self.held.suction;
        out.conveyor = self.held.conveyor;
        out.exchange_request = self.held.exchange;
        out.stop_program = self.held.stop_program;
        out
    }

    fn ledger_problem(&self) -> Option<Interlock> {
        (!self.ledger.consistent()).then_some(Interlock::LedgerInconsistent)
    }

    fn update_watchdog(&mut self, r: &RobotInputs) -> Option<Interlock> {
        if !r.fresh {
            self.link.missed = self.link.missed.saturating_add(1);
        } else {
            // A timestamp that is not a number, or one from beyond the range of periods (bad
            // data on the wire: the fuzzer's find), counts no gap and is not kept.
            let gap = match self.link.last_ts {
                Some(prev) => {
                    let periods = ((r.timestamp - prev) / self.cfg.period_s).round();
                    if periods.is_finite() {
                        (periods as i64).saturating_sub(1)
                    } else {
                        0
                    }
                }
                None => 0,
            };
            if r.timestamp.is_finite() {
                self.link.last_ts = Some(r.timestamp);
            }
            // Packets we were told about neither by a tick nor by their data count too.
            self.link.missed = if gap > self.link.missed as i64 {
                gap.min(u32::MAX as i64) as u32
            } else {
                0
            };
            if self.link.missed < self.cfg.watchdog_packets {
                self.link.missed = 0;
            }
        }
        (self.link.missed >= self.cfg.watchdog_packets).then_some(Interlock::RtdeWatchdog)
    }

    /// The per-tick interlocks on the robot's state.
    fn check(&self, r: &RobotInputs) -> Option<Interlock> {
        if !r.link_up {
            return Some(Interlock::RtdeDisconnected);
        }
        if !r.fresh {
            return None;
        }
        match r.safety_mode {
            safety_mode::NORMAL => {}
            safety_mode::PROTECTIVE_STOP => return Some(Interlock::ProtectiveStop),
            safety_mode::SYSTEM_EMERGENCY_STOP | safety_mode::ROBOT_EMERGENCY_STOP => {
                return Some(Interlock::EmergencyStop)
            }
            _ => return Some(Interlock::SafetyStop),
        }
        if r.robot_mode != robot_mode::RUNNING {
            return Some(Interlock::RobotNotRunning);
        }
        if r.runtime_state != runtime_state::PLAYING {
            return Some(Interlock::ProgramNotPlaying);
        }
        if self.motion.gripped && !r.vacuum {
            return Some(Interlock::VacuumLost);
        }
        None
    }

    /// Safe stop: abort the motion, stop the conveyor, keep holding what is held.
    fn trip(&mut self, reason: Interlock, out: &mut Outputs) {
        if self.seq.phase == Phase::Stopped {
            return;
        }
        log::debug!("tick {}: safe stop, {reason}", self.seq.tick);
        log::trace!("ledger {:?}", self.ledger.entries());
        self.safety.trips += 1;
        let _ = self.safety.trip_log.push((self.seq.tick, reason));
        self.bins.faults += 1;
        if self.seq.phase == Phase::Move && self.motion.awaiting {
            out.command = Some(MotionCommand::Stop {
                a: self.cfg.max_accel,
            });
        }
        self.motion.awaiting = false;
        self.held.conveyor = false;
        if reason == Interlock::VacuumLost {
            // The item fell: the operator moves it to the reject lane before resuming; after
            // the bin camera has looked again the planner drops it from its model and packing
            // goes on (the bin is closed instead if the item is unknown or the planner cannot).
            match self.ledger.in_gripper() {
                Some(seq) => {
                    self.ledger.move_to(seq, ItemLocation::Reject);
                    self.plan.lost = Some(seq);
                }
                None => self.plan.diverged = true,
            }
            self.motion.gripped = false;
            self.held.suction = false;
            if self.seq.phase == Phase::Move {
                self.motion.task = None;
            }
        }
        let from = self.seq.phase;
        self.seq.resume_phase = match from {
            Phase::Move if self.motion.task.is_some() => Phase::Move,
            Phase::Move => Phase::Observe,
            Phase::Startup => Phase::Startup,
            // An observation continues with `resume_phase` once the bin is confirmed; a stop
            // during it keeps that (else a fetch interrupted twice would resume as a decision
            // with an item at the pick position the planner was never told of).
            Phase::Observe => self.seq.resume_phase,
            p => p,
        };
        if reason == Interlock::Shutdown {
            self.held.stop_program = true;
        }
        self.safety.interlock = Some(reason);
        self.set_phase(Phase::Stopped);
    }

    /// Documented recovery: the operator clears the cause and asks to resume once the robot is
    /// running, safety normal, program playing and the link fresh. A stop that leaves the bin
    /// uncertain first has the bin camera look again.
    fn on_stopped(&mut self, inp: &Inputs) {
        let Some(reason) = self.safety.interlock else {
            return;
        };
        if reason == Interlock::Shutdown {
            self.set_phase(Phase::Finished);
            return;
        }
        if self.held.shutdown {
            // Asked to stop while stopped safely for another reason: nothing moves; stop the
            // robot program and end.
            self.held.stop_program = true;
            self.set_phase(Phase::Finished);
            return;
        }
        if !(inp.signals.resume && robot_ok(&inp.robot) && self.link.missed == 0) {
            return;
        }
        if reason == Interlock::LedgerInconsistent && !self.ledger.consistent() {
            return;
        }
        self.safety.interlock = None;
        self.plan.pending = None;
        self.plan.decision = None;
        if reason == Interlock::GripFailed
            && !self.motion.gripped
            && self.motion.task.is_some_and(|t| t.kind == TaskKind::Unpack)
        {
            // The cup found nothing where the model has the item to unpack: the model of the
            // bin is wrong there, and trying again would fail again, stop after stop. The bin
            // is closed as it stands once the camera has looked.
            self.plan.diverged = true;
            self.motion.task = None;
            self.seq.resume_phase = Phase::Decide;
            self.start_observe();
            return;
        }
        if reason == Interlock::CameraHoles {
            self.seen.holes_acknowledged = true;
        }
        if reason == Interlock::BinMismatch {
            // The operator has seen the bin the model could not explain; asking the planner
            // again would stop again, and again. The bin is closed as it stands (what waits at
            // the pick position or in the buffer goes to the reject lane).
            self.plan.diverged = true;
        }
        let back = self.seq.resume_phase;
        match back {
            Phase::Move => {
                // Restart the interrupted step: from the top if nothing is held, else lift.
                if self.motion.gripped {
                    if self.motion.step < TaskStep::Lift {
                        self.motion.step = TaskStep::Lift;
                    }
                } else if self.motion.step <= TaskStep::Grip {
                    self.motion.step = TaskStep::AboveFrom;
                    self.held.suction = false;
                }
                self.motion.awaiting = false;
            }
            Phase::Fetch => {
                self.seen.item_arrived = false;
                self.seen.latest_item = None;
            }
            _ => {}
        }
        if reason.bin_uncertain()
            || reason == Interlock::StaleCamera
            || reason == Interlock::CameraHoles
        {
            self.start_observe();
            if back != Phase::Move {
                // A fetch goes on as a fetch: an item may wait at the pick position that the
                // planner has not been told of yet (resuming at Decide would have the planner
                // ask for another item and the ledger refuse it, stop after stop).
                self.seq.resume_phase = match back {
                    Phase::NewBin | Phase::Exchange | Phase::Startup | Phase::Fetch => back,
                    _ => Phase::Decide,
                };
            }
            // After observing, `on_observe` continues with `resume_phase`.
            return;
        }
        self.set_phase(back);
    }
}

fn robot_ok(r: &RobotInputs) -> bool {
    r.link_up
        && r.fresh
        && r.robot_mode == robot_mode::RUNNING
        && r.safety_mode == safety_mode::NORMAL
        && r.runtime_state == runtime_state::PLAYING
}
