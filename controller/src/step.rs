//! The control step and the task sequencer.
//!
//! [`Controller::step`] is called once per RTDE packet. It reads no clock (time is the tick
//! count), draws no randomness, takes no lock and allocates nothing: the state is a fixed-size
//! struct set up by [`Controller::new`].

use crate::config::ControllerConfig;
use crate::interlock::Interlock;
use crate::io::*;
use crate::ledger::{ItemLocation, Ledger};
use crate::ur::{robot_mode, runtime_state, safety_mode};
use planner::geometry::MAX_CELLS;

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

impl Controller {
    fn ask(&mut self, out: &mut Outputs, make: impl FnOnce(u32) -> PlanRequest) {
        if self.plan.pending.is_none() && self.plan.decision.is_none() {
            let r = make(self.plan.next_request);
            self.plan.next_request = self.plan.next_request.wrapping_add(1);
            self.plan.pending = Some(r);
            self.seq.ticks_in_phase = 0;
            out.plan = Some(r);
        }
    }

    fn planner_overdue(&mut self, out: &mut Outputs) -> bool {
        if self.plan.pending.is_some() && self.seq.ticks_in_phase >= self.cfg.planner_timeout_ticks
        {
            self.trip(Interlock::PlannerTimeout, out);
            return true;
        }
        false
    }

    fn request_new_bin(&mut self, out: &mut Outputs) {
        self.set_phase(Phase::NewBin);
        self.plan.pending = None;
        self.plan.decision = None;
        let bin = self.bins.bins_started;
        self.ask(out, |id| PlanRequest::NewBin { id, bin });
    }

    fn on_new_bin(&mut self, out: &mut Outputs) {
        let bin = self.bins.bins_started;
        self.ask(out, |id| PlanRequest::NewBin { id, bin });
        let Some(d) = self.plan.decision.take() else {
            self.planner_overdue(out);
            return;
        };
        match d.kind {
            DecisionKind::BinStarted { items } => {
                let dims = self.cfg.geometry.bin;
                self.ledger.start_bin(
                    items as usize,
                    dims.l as u32 * dims.w as u32 * dims.h as u32,
                );
                self.bins.bin_index = self.bins.bins_started;
                self.bins.bins_started += 1;
                self.plan.lost = None;
                self.bins.bin_items = items;
                self.bins.decisions_done = 0;
                self.bins.unpacks = 0;
                self.bins.faults = 0;
                self.plan.diverged = false;
                self.seen.floor = [0; MAX_CELLS];
                self.seen.holes_acknowledged = false;
                self.seen.plan_frame = None;
                self.order.arrived = None;
                self.order.arrivals = 0;
                self.order.last_placed = NO_SEQ;
                self.bins.bin_started_tick = self.seq.tick;
                self.seq.resume_phase = Phase::Decide;
                self.start_observe();
            }
            DecisionKind::Finished => self.set_phase(Phase::Finished),
            _ => {}
        }
    }

    fn start_observe(&mut self) {
        self.seen.observe_since = self.seq.tick;
        self.set_phase(Phase::Observe);
    }

    /// The heightmap the bin should show: the ledger's items and the accepted obstacles.
    fn expected_into(&self, out: &mut [u8; MAX_CELLS]) {
        let d = self.cfg.geometry.bin;
        self.ledger.expected_heights(d.l, d.w, out);
        for (e, f) in out.iter_mut().zip(&self.seen.floor) {
            *e = (*e).max(*f);
        }
    }

    /// The frame a [`PlanRequest::Reconcile`] asked this tick is about (the runner sends it
    /// with the request).
    pub fn plan_frame(&self) -> Option<&BinObs> {
        self.seen.plan_frame.as_ref()
    }

    /// The bin camera confirms the expected heightmap; if it does not, the planner reconciles
    /// its model with what is seen and packing goes on from there.
    fn on_observe(&mut self, out: &mut Outputs) {
        let fresh = self
            .seen
            .latest_bin
            .filter(|b| b.captured >= self.seen.observe_since)
            .filter(|b| {
                self.seq.tick.saturating_sub(b.captured) <= self.cfg.camera_max_age_ticks as u64
            });
        let Some(frame) = fresh else {
            if self.seq.ticks_in_phase >= self.cfg.camera_timeout_ticks {
                self.trip(Interlock::StaleCamera, out);
            }
            return;
        };
        let d = self.cfg.geometry.bin;
        let n = d.l as usize * d.w as usize;
        let holes_allowed = if self.seen.holes_acknowledged {
            n / 2
        } else {
            n / 4
        };
        if frame.holes as usize > holes_allowed {
            log::debug!(
                "tick {}: {} of {n} cells unseen (frame of tick {}): {:?}",
                self.seq.tick,
                frame.holes,
                frame.captured,
                &frame.heights[..n]
            );
            self.trip(Interlock::CameraHoles, out);
            return;
        }
        let mut expected = [0u8; MAX_CELLS];
        self.expected_into(&mut expected);
        self.seen.expected = expected;
        let tol = self.cfg.height_tolerance;
        let matches = frame.heights[..n]
            .iter()
            .zip(&self.seen.expected[..n])
            .all(|(&a, &b)| a == HOLE || a.abs_diff(b) <= tol);
        if !matches {
            log::debug!(
                "tick {}: bin differs from the expected heightmap: seen {:?}, expected {:?}",
                self.seq.tick,
                &frame.heights[..n],
                &self.seen.expected[..n]
            );
            self.bins.faults += 1;
            let next = self.seq.resume_phase;
            let task_resumes = next == Phase::Move && self.motion.task.is_some();
            if !(task_resumes
                || matches!(next, Phase::NewBin | Phase::Exchange)
                || self.plan.diverged)
            {
                self.seen.plan_frame = Some(frame);
                self.set_phase(Phase::Reconcile);
                self.on_reconcile(out);
                return;
            }
            self.plan.diverged = true;
        }
        self.after_observe(out);
    }

    fn after_observe(&mut self, out: &mut Outputs) {
        let next = self.seq.resume_phase;
        self.seq.resume_phase = Phase::Decide;
        match next {
            Phase::Move if self.motion.task.is_some() => self.set_phase(Phase::Move),
            Phase::NewBin => self.request_new_bin(out),
            Phase::Exchange => self.set_phase(Phase::Exchange),
            _ if self.plan.diverged => self.start_clear(),
            // The item at the pick position is measured (again) and announced to the planner.
            Phase::Fetch if self.plan.lost.is_none() => self.set_phase(Phase::Fetch),
            _ if self.plan.lost.is_some() => {
                self.set_phase(Phase::Reconcile);
                self.on_reconcile(out);
            }
            _ => {
                self.set_phase(Phase::Decide);
                self.on_decide(out);
            }
        }
    }

    /// The planner rebuilds its model from the frame: the item placed last may have slipped
    /// (the ledger follows it), and what is higher than the items becomes an obstacle.
    fn on_reconcile(&mut self, out: &mut Outputs) {
        let (bin, step, last) = (
            self.bins.bin_index,
            self.bins.decisions_done,
            self.order.last_placed,
        );
        let lost = self.plan.lost;
        self.ask(out, |id| match lost {
            Some(seq) => PlanRequest::Lost { id, bin, step, seq },
            None => PlanRequest::Reconcile {
                id,
                bin,
                step,
                last,
            },
        });
        let Some(d) = self.plan.decision.take() else {
            self.planner_overdue(out);
            return;
        };
        if lost.is_some() {
            self.plan.lost = None;
            if !matches!(d.kind, DecisionKind::Reconciled { .. }) {
                log::warn!("the planner cannot drop item {lost:?}: the bin is closed");
                self.plan.diverged = true;
            }
            if self.order.last_placed == lost.unwrap_or(NO_SEQ) {
                self.order.last_placed = NO_SEQ;
            }
            // A frame that disagreed with the model waits for its own reconciliation.
            if self.seen.plan_frame.is_some() && !self.plan.diverged {
                self.on_reconcile(out);
                return;
            }
            self.seen.plan_frame = None;
            self.after_observe(out);
            return;
        }
        match d.kind {
            DecisionKind::Reconciled { moved } => {
                if moved {
                    if !matches!(self.ledger.location(d.seq), Some(ItemLocation::Bin(_))) {
                        self.trip(Interlock::LedgerInconsistent, out);
                        return;
                    }
                    self.ledger.move_to(d.seq, ItemLocation::Bin(d.spot));
                }
                if let Some(f) = self.seen.plan_frame.take() {
                    let mut expected = [0u8; MAX_CELLS];
                    self.expected_into(&mut expected);
                    let d = self.cfg.geometry.bin;
                    let n = d.l as usize * d.w as usize;
                    let cells = f.heights[..n].iter().zip(&expected[..n]);
                    for (fl, (&s, &e)) in self.seen.floor.iter_mut().zip(cells) {
                        if s != HOLE && s > e {
                            *fl = s;
                        } else if s != HOLE && s < *fl && *fl <= d.h {
                            // The planner explained a frame that sees lower than an obstacle
                            // accepted before (one entered under an item since unpacked): it
                            // is gone. Never below the rim's height from above it (the
                            // transit height keeps clear of what stood above the rim).
                            *fl = s;
                        }
                    }
                }
                self.bins.reconciles += 1;
                self.after_observe(out);
            }
            DecisionKind::Unexplained => {
                self.seen.plan_frame = None;
                self.trip(Interlock::BinMismatch, out);
            }
            _ => {}
        }
    }

    fn on_decide(&mut self, out: &mut Outputs) {
        let (bin, step) = (self.bins.bin_index, self.bins.decisions_done);
        match self.order.arrived {
            Some((_, item)) => self.ask(out, |id| PlanRequest::Arrived {
                id,
                bin,
                step,
                item,
            }),
            None => self.ask(out, |id| PlanRequest::Decide { id, bin, step }),
        }
        let Some(d) = self.plan.decision.take() else {
            self.planner_overdue(out);
            return;
        };
        log::trace!("tick {}: decision {:?}", self.seq.tick, d);
        self.order.arrived = None;
        match d.kind {
            DecisionKind::Fetch => {
                if self.ledger.at_pick().is_some() {
                    // The planner asks for a new item while one waits at the pick position.
                    self.trip(Interlock::LedgerInconsistent, out);
                    return;
                }
                self.seen.item_arrived = false;
                self.seen.latest_item = None;
                self.set_phase(Phase::Fetch);
            }
            DecisionKind::Pack => match self.ledger.location(d.seq) {
                Some(ItemLocation::AtPick) => {
                    self.bins.decisions_done += 1;
                    let t = self.pack_task(&d, self.conveyor_top(d.item.h), false);
                    self.start_task(t);
                }
                Some(ItemLocation::Buffer(k)) => {
                    self.bins.decisions_done += 1;
                    let t = self.pack_task(&d, self.slot_top(k, d.item.h), false);
                    self.start_task(t);
                }
                _ => self.trip(Interlock::LedgerInconsistent, out),
            },
            DecisionKind::Unpack => {
                let slot = self.ledger.free_slot(self.cfg.buffer as u8);
                let in_bin = matches!(self.ledger.location(d.seq), Some(ItemLocation::Bin(_)));
                let Some(slot) = slot.filter(|_| in_bin) else {
                    self.trip(Interlock::LedgerInconsistent, out);
                    return;
                };
                self.bins.decisions_done += 1;
                self.bins.unpacks += 1;
                let s = d.spot;
                let t = Task {
                    kind: TaskKind::Unpack,
                    seq: d.seq,
                    item_h: s.size.h,
                    from: self.bin_top(&s),
                    from_swapped: s.swapped,
                    to: self.slot_top(slot, s.size.h),
                    to_swapped: false,
                    dest: ItemLocation::Buffer(slot),
                    transit_z: 0.0,
                };
                self.start_task(t);
            }
            DecisionKind::BinFull | DecisionKind::Finished => self.start_clear(),
            DecisionKind::Unexplained => self.trip(Interlock::LedgerInconsistent, out),
            DecisionKind::BinStarted { .. } | DecisionKind::Reconciled { .. } => {}
        }
    }

    /// The conveyor runs until the photo-eye sees the next item; the conveyor camera measures
    /// it, and the planner is told of it ([`PlanRequest::Arrived`]).
    fn on_fetch(&mut self, inp: &Inputs, out: &mut Outputs) {
        if !self.seen.item_arrived {
            if inp.robot.photo_eye {
                self.held.conveyor = false;
                self.seen.item_arrived = true;
                // An item already at the pick position (a retry after a stop) keeps its number.
                let seq = match self.ledger.at_pick() {
                    Some(seq) => seq,
                    None => {
                        let seq = self.order.arrivals;
                        self.order.arrivals += 1;
                        seq
                    }
                };
                if !self.ledger.move_to(seq, ItemLocation::AtPick) {
                    // More items than the order has.
                    self.trip(Interlock::LedgerInconsistent, out);
                    return;
                }
                self.order.fetch_seq = seq;
                self.seq.ticks_in_phase = 0;
            } else {
                self.held.conveyor = true;
                if self.seq.ticks_in_phase >= self.cfg.conveyor_timeout_ticks {
                    self.trip(Interlock::ConveyorEmpty, out);
                }
            }
            return;
        }
        let Some(m) = self.seen.latest_item else {
            if self.seq.ticks_in_phase >= self.cfg.camera_timeout_ticks {
                self.trip(Interlock::StaleCamera, out);
            }
            return;
        };
        if !self.cfg.geometry.bin.fits(m.item, true) {
            // Nothing the bin can take (the camera's measurer refuses such items too).
            self.trip(Interlock::ItemMismatch, out);
            return;
        }
        self.ledger.set_item(self.order.fetch_seq, m.item);
        self.order.arrived = Some((self.order.fetch_seq, m.item));
        self.set_phase(Phase::Decide);
        self.on_decide(out);
    }

    fn conveyor_top(&self, h: u8) -> [f64; 3] {
        let p = self.cfg.geometry.conveyor_pick;
        [p[0], p[1], p[2] + h as f64 * self.cfg.geometry.grid_m]
    }

    fn slot_top(&self, k: u8, h: u8) -> [f64; 3] {
        let g = &self.cfg.geometry;
        let p = g
            .buffer_slots
            .get(k as usize)
            .copied()
            .unwrap_or([f64::NAN; 3]);
        [p[0], p[1], p[2] + h as f64 * g.grid_m]
    }

    fn bin_top(&self, s: &BinSpot) -> [f64; 3] {
        self.cfg.geometry.bin_point(
            s.x as f64 + s.size.l as f64 / 2.0,
            s.y as f64 + s.size.w as f64 / 2.0,
            s.z as f64 + s.size.h as f64,
        )
    }

    fn pack_task(&self, d: &Decision, from: [f64; 3], from_swapped: bool) -> Task {
        Task {
            kind: TaskKind::Pack,
            seq: d.seq,
            item_h: d.item.h,
            from,
            from_swapped,
            to: self.bin_top(&d.spot),
            to_swapped: d.spot.swapped,
            dest: ItemLocation::Bin(d.spot),
            transit_z: 0.0,
        }
    }

    /// Transit height: above the rim, the tallest stack and every buffered item, plus the
    /// carried item and the clearance.
    fn transit_z(&self, carried_h: u8) -> f64 {
        let g = &self.cfg.geometry;
        let d = g.bin;
        let mut hm = [0u8; MAX_CELLS];
        self.expected_into(&mut hm);
        let n = d.l as usize * d.w as usize;
        let tallest = hm[..n].iter().copied().max().unwrap_or(0);
        let mut top = (g.bin_origin[2] + g.rim_m).max(g.bin_origin[2] + tallest as f64 * g.grid_m);
        for (k, slot) in g.buffer_slots.iter().enumerate() {
            if let Some(seq) = self.ledger.in_slot(k as u8) {
                let h = self.ledger.get(seq).map_or(0, |e| e.item.h);
                top = top.max(slot[2] + h as f64 * g.grid_m);
            }
        }
        for e in self.ledger.entries() {
            if e.location == ItemLocation::AtPick {
                top = top.max(g.conveyor_pick[2] + e.item.h as f64 * g.grid_m);
            }
        }
        top + carried_h as f64 * g.grid_m + g.clearance_m
    }

    fn start_task(&mut self, mut t: Task) {
        t.transit_z = self.transit_z(t.item_h);
        self.motion.task = Some(t);
        self.motion.step = TaskStep::AboveFrom;
        self.motion.awaiting = false;
        self.set_phase(Phase::Move);
    }

    fn pose(&self, p: [f64; 3], swapped: bool) -> [f64; 6] {
        let g = &self.cfg.geometry;
        let r = if swapped {
            g.tool_down_swapped
        } else {
            g.tool_down
        };
        [p[0], p[1], p[2], r[0], r[1], r[2]]
    }

    /// Checks a target against the zones and limits; trips if it fails.
    fn issue_move(&mut self, pose: [f64; 6], out: &mut Outputs) {
        let (v, a) = (self.cfg.speed, self.cfg.accel);
        let p = [pose[0], pose[1], pose[2]];
        if !pose.iter().all(|x| x.is_finite())
            || !self.cfg.geometry.zones.iter().any(|z| z.contains(&p))
        {
            self.trip(Interlock::TargetOutsideZone, out);
            return;
        }
        if v > self.cfg.max_speed || a > self.cfg.max_accel {
            self.trip(Interlock::SpeedLimit, out);
            return;
        }
        log::trace!(
            "tick {}: task step {:?} move to {:?}",
            self.seq.tick,
            self.motion.step,
            p
        );
        out.command = Some(MotionCommand::MoveL { pose, v, a });
        self.motion.awaiting = true;
        self.seq.ticks_in_phase = 0;
    }

    fn on_move(&mut self, inp: &Inputs, out: &mut Outputs) {
        let Some(t) = self.motion.task else {
            self.set_phase(Phase::Decide);
            return;
        };
        let ev = inp.robot.link;
        if self.motion.awaiting {
            match ev {
                LinkEvent::Done => {
                    self.motion.awaiting = false;
                    self.motion.step = self.motion.step.next();
                    self.seq.ticks_in_phase = 0;
                }
                LinkEvent::Error(_) | LinkEvent::Aborted => {
                    log::debug!("tick {}: link reported {ev:?}", self.seq.tick);
                    self.trip(Interlock::ProgramError, out);
                    return;
                }
                _ => {
                    if self.seq.ticks_in_phase >= self.cfg.move_timeout_ticks {
                        self.trip(Interlock::MoveTimeout, out);
                    }
                    return;
                }
            }
            if self.held.shutdown {
                return;
            }
        }
        let above_from = [t.from[0], t.from[1], t.transit_z];
        let above_to = [t.to[0], t.to[1], t.transit_z];
        match self.motion.step {
            TaskStep::AboveFrom => self.issue_move(self.pose(above_from, t.from_swapped), out),
            TaskStep::AtFrom => self.issue_move(self.pose(t.from, t.from_swapped), out),
            TaskStep::Grip => {
                self.held.suction = true;
                if inp.robot.vacuum {
                    self.motion.gripped = true;
                    self.ledger.move_to(t.seq, ItemLocation::Gripper);
                    self.motion.step = TaskStep::Lift;
                    self.seq.ticks_in_phase = 0;
                    self.issue_move(self.pose(above_from, t.from_swapped), out);
                } else if self.seq.ticks_in_phase >= self.cfg.grip_timeout_ticks {
                    self.held.suction = false;
                    self.trip(Interlock::GripFailed, out);
                }
            }
            TaskStep::Lift => self.issue_move(self.pose(above_from, t.from_swapped), out),
            TaskStep::AboveTo => self.issue_move(self.pose(above_to, t.to_swapped), out),
            TaskStep::AtTo => self.issue_move(self.pose(t.to, t.to_swapped), out),
            TaskStep::Release => {
                if self.held.suction {
                    self.held.suction = false;
                    self.motion.gripped = false;
                    self.ledger.move_to(t.seq, t.dest);
                    self.seq.ticks_in_phase = 0;
                } else if self.seq.ticks_in_phase >= self.cfg.release_ticks && !inp.robot.vacuum {
                    self.motion.step = TaskStep::Retreat;
                    self.issue_move(self.pose(above_to, t.to_swapped), out);
                } else if self.seq.ticks_in_phase >= self.cfg.grip_timeout_ticks {
                    self.trip(Interlock::VacuumLost, out);
                }
            }
            _ => {
                // Done: the bin camera confirms the result (the reject lane is not watched).
                self.motion.task = None;
                self.motion.step = TaskStep::Done;
                self.order.last_placed = if t.kind == TaskKind::Pack {
                    t.seq
                } else {
                    NO_SEQ
                };
                match t.kind {
                    TaskKind::Reject => self.on_clear(out),
                    _ => {
                        self.seq.resume_phase = Phase::Decide;
                        self.start_observe();
                    }
                }
            }
        }
    }

    fn start_clear(&mut self) {
        self.set_phase(Phase::Clear);
    }

    /// Bin full: leftovers (the item at pick, then the buffer from the top) go to the reject
    /// lane, then the bin is exchanged.
    fn on_clear(&mut self, out: &mut Outputs) {
        let g = &self.cfg.geometry;
        let reject = g.reject;
        let grid = g.grid_m;
        let next = self
            .ledger
            .entries()
            .iter()
            .position(|e| e.location == ItemLocation::AtPick)
            .map(|i| (i as u32, self.conveyor_top(self.ledger.entries()[i].item.h)))
            .or_else(|| {
                let (k, seq) = (0..crate::config::MAX_BUFFER_SLOTS as u8)
                    .rev()
                    .find_map(|k| self.ledger.in_slot(k).map(|seq| (k, seq)))?;
                let h = self.ledger.get(seq)?.item.h;
                Some((seq, self.slot_top(k, h)))
            });
        match next {
            Some((seq, from)) => {
                let h = self.ledger.get(seq).map_or(0, |e| e.item.h);
                let t = Task {
                    kind: TaskKind::Reject,
                    seq,
                    item_h: h,
                    from,
                    from_swapped: false,
                    to: [reject[0], reject[1], reject[2] + h as f64 * grid],
                    to_swapped: false,
                    dest: ItemLocation::Reject,
                    transit_z: 0.0,
                };
                self.start_task(t);
            }
            None => {
                let c = self.ledger.census();
                self.bins.last_report = BinReport {
                    bin: self.bins.bin_index,
                    uti: self.ledger.utilization(),
                    items: c.bin,
                    unpacks: self.bins.unpacks,
                    faults: self.bins.faults,
                    ticks: self.seq.tick - self.bins.bin_started_tick,
                    diverged: self.plan.diverged,
                };
                self.bins.bins_done += 1;
                let mut model = [0u8; MAX_CELLS];
                self.expected_into(&mut model);
                self.bins.last_bin_heights = model;
                self.ledger.close_bin();
                self.held.exchange = true;
                self.set_phase(Phase::Exchange);
                let _ = out;
            }
        }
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
}
