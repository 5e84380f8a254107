//! The control step in virtual time against stepped mock hardware: exact tick counts for the
//! watchdog, the heartbeat and the move timeout; every robot interlock trips a safe stop with
//! its reason code, and the documented recovery resumes.

use controller::config::ControllerConfig;
use controller::io::*;
use controller::ur::{robot_mode, runtime_state, safety_mode};
use controller::{Controller, Interlock, ItemLocation, Phase};
use planner::geometry::{BinDims, Item, MAX_CELLS};

#[derive(Clone)]
struct Harness {
    c: Controller,
    tick: u64,
    robot: RobotInputs,
    outs: Vec<Outputs>,
}

fn ok_robot() -> RobotInputs {
    RobotInputs {
        link_up: true,
        fresh: true,
        timestamp: 0.0,
        tcp_pose: [0.4, 0.0, 0.4, std::f64::consts::PI, 0.0, 0.0],
        robot_mode: robot_mode::RUNNING,
        safety_mode: safety_mode::NORMAL,
        safety_status_bits: 0,
        runtime_state: runtime_state::PLAYING,
        vacuum: false,
        photo_eye: false,
        link: LinkEvent::Idle,
    }
}

const ITEM: Item = Item { l: 2, w: 3, h: 2 };

impl Harness {
    fn new() -> Harness {
        let cfg = ControllerConfig::sim_default(BinDims::STANDARD, 2);
        cfg.validate().unwrap();
        Harness {
            c: Controller::new(cfg),
            tick: 0,
            robot: ok_robot(),
            outs: Vec::new(),
        }
    }

    fn step_with(&mut self, f: impl FnOnce(&mut Inputs)) -> Outputs {
        let mut inp = Inputs::idle(self.tick);
        self.robot.timestamp = self.tick as f64 * 0.002;
        inp.robot = self.robot;
        f(&mut inp);
        let out = self.c.step(&inp);
        self.robot.link = LinkEvent::Idle;
        self.tick += 1;
        self.outs.push(out);
        out
    }

    fn step(&mut self) -> Outputs {
        self.step_with(|_| {})
    }

    fn last_plan_id(&self) -> u32 {
        self.outs
            .iter()
            .rev()
            .find_map(|o| o.plan)
            .map(|p| p.id())
            .unwrap()
    }

    fn answer(&mut self, kind: DecisionKind, seq: u32, spot: BinSpot) -> Outputs {
        let id = self.last_plan_id();
        self.step_with(|i| {
            i.decision = Some(Decision {
                id,
                kind,
                seq,
                item: ITEM,
                spot,
            })
        })
    }

    fn frame(&mut self, heights: &[u8]) -> Outputs {
        let mut h = [0u8; MAX_CELLS];
        h[..heights.len()].copy_from_slice(heights);
        let tick = self.tick;
        self.step_with(|i| {
            i.bin = Some(BinObs {
                frame: tick as u32,
                captured: tick,
                holes: 0,
                heights: h,
            })
        })
    }

    /// A frame of the empty bin with the first `holes` cells unseen.
    fn holey_frame(&mut self, holes: usize) -> Outputs {
        let mut h = [0u8; MAX_CELLS];
        h[..holes].fill(HOLE);
        let tick = self.tick;
        self.step_with(|i| {
            i.bin = Some(BinObs {
                frame: tick as u32,
                captured: tick,
                holes: holes as u16,
                heights: h,
            })
        })
    }

    /// Startup → new bin (3 items) → observe (empty) → decide → pack decision → fetch item
    /// → the first move issued.
    fn reach_first_move(&mut self) -> Outputs {
        self.step();
        assert_eq!(self.c.phase(), Phase::NewBin);
        self.answer(DecisionKind::BinStarted { items: 3 }, 0, BinSpot::default());
        assert_eq!(self.c.phase(), Phase::Observe);
        self.frame(&[0; 100]);
        assert_eq!(self.c.phase(), Phase::Decide);
        let spot = BinSpot {
            x: 0,
            y: 0,
            z: 0,
            size: ITEM,
            swapped: false,
        };
        self.answer(DecisionKind::Fetch, 0, BinSpot::default());
        assert_eq!(self.c.phase(), Phase::Fetch);
        let o = self.step();
        assert!(o.conveyor, "conveyor runs until the photo-eye");
        self.robot.photo_eye = true;
        self.step();
        assert_eq!(self.c.ledger().location(0), Some(ItemLocation::AtPick));
        let o = self.step_with(|i| {
            i.item = Some(ItemObs {
                frame: 1,
                item: ITEM,
            })
        });
        assert_eq!(self.c.phase(), Phase::Decide);
        assert!(
            matches!(
                o.plan,
                Some(PlanRequest::Arrived {
                    item: ITEM,
                    step: 0,
                    ..
                })
            ),
            "the planner is told of the measured item: {:?}",
            o.plan
        );
        self.answer(DecisionKind::Pack, 0, spot);
        assert_eq!(self.c.phase(), Phase::Move);
        let o = self.step();
        assert!(matches!(o.command, Some(MotionCommand::MoveL { .. })));
        o
    }

    /// Completes moves until the grip; returns with the item gripped and the lift issued.
    fn reach_carrying(&mut self) {
        self.reach_first_move();
        self.robot.link = LinkEvent::Done; // above the item
        let o = self.step();
        assert!(matches!(o.command, Some(MotionCommand::MoveL { .. })));
        self.robot.link = LinkEvent::Done; // at the item
        self.step();
        let o = self.step();
        assert!(o.suction);
        self.robot.vacuum = true;
        let o = self.step();
        assert!(
            matches!(o.command, Some(MotionCommand::MoveL { .. })),
            "lift"
        );
        assert_eq!(self.c.ledger().location(0), Some(ItemLocation::Gripper));
    }
}

#[test]
fn watchdog_trips_after_exactly_the_configured_missed_packets() {
    let mut h = Harness::new();
    let n = h.c.config().watchdog_packets;
    h.reach_first_move();
    h.robot.fresh = false;
    for k in 1..n {
        h.step();
        assert_eq!(h.c.missed_packets(), k);
        assert_eq!(h.c.phase(), Phase::Move, "no trip after {k} missed packets");
    }
    let o = h.step();
    assert_eq!(h.c.interlock(), Some(Interlock::RtdeWatchdog));
    assert_eq!(o.command, Some(MotionCommand::Stop { a: 5.0 }));
    // A late packet whose timestamp shows the gap also counts.
    let mut g = Harness::new();
    g.reach_first_move();
    g.tick += n as u64; // n packets never arrived
    g.step();
    assert_eq!(g.c.interlock(), Some(Interlock::RtdeWatchdog));
    let mut g = Harness::new();
    g.reach_first_move();
    g.tick += n as u64 - 1;
    g.step();
    assert_eq!(g.c.interlock(), None);
}

#[test]
fn timestamps_off_the_scale_neither_panic_nor_trip_the_watchdog() {
    // Found by fuzzing the cycle log: a timestamp of −1.8e308 after a normal one made the gap
    // i64::MIN − 1 (an overflow). Bad timestamps count no gap; the watchdog still counts
    // missing packets.
    let mut h = Harness::new();
    h.reach_first_move();
    // Not numbers, or so far off that no number of periods spans them: no gap is counted.
    for bad in [
        f64::MIN,
        f64::MAX,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ] {
        h.step_with(|i| i.robot.timestamp = bad);
        assert_eq!(h.c.interlock(), None, "timestamp {bad}");
        h.step();
        assert_eq!(h.c.interlock(), None, "after timestamp {bad}");
    }
    // A finite jump of 10^302 periods is a gap like any other: a safe stop.
    let mut j = Harness::new();
    j.reach_first_move();
    j.step_with(|i| i.robot.timestamp = -1e300);
    j.step();
    assert_eq!(j.c.interlock(), Some(Interlock::RtdeWatchdog));
    let n = h.c.config().watchdog_packets;
    h.robot.fresh = false;
    for _ in 0..n {
        h.step();
    }
    assert_eq!(h.c.interlock(), Some(Interlock::RtdeWatchdog));
}

#[test]
fn heartbeat_has_the_configured_period() {
    let mut cfg = ControllerConfig::sim_default(BinDims::STANDARD, 0);
    cfg.heartbeat_ticks = 4;
    let mut c = Controller::new(cfg);
    let beats: Vec<u64> = (0..20)
        .filter(|&t| {
            let mut i = Inputs::idle(t);
            i.robot = ok_robot();
            c.step(&i).heartbeat
        })
        .collect();
    assert_eq!(beats, vec![0, 4, 8, 12, 16]);
}

#[test]
fn a_move_that_does_not_finish_trips_its_timeout_at_the_exact_tick() {
    let mut h = Harness::new();
    h.reach_first_move();
    let issued = h.tick - 1;
    let limit = h.c.config().move_timeout_ticks as u64;
    while h.c.phase() == Phase::Move {
        h.robot.link = LinkEvent::Busy;
        h.step();
        assert!(h.tick - 1 <= issued + limit);
    }
    assert_eq!(h.tick - 1, issued + limit, "tripped at issue + timeout");
    assert_eq!(h.c.interlock(), Some(Interlock::MoveTimeout));
}

fn trip_and_recover(
    set: impl Fn(&mut RobotInputs),
    clear: impl Fn(&mut RobotInputs),
    why: Interlock,
) {
    let mut h = Harness::new();
    h.reach_carrying();
    set(&mut h.robot);
    let o = h.step();
    assert_eq!(h.c.phase(), Phase::Stopped, "{why:?}");
    assert_eq!(h.c.interlock(), Some(why));
    // The code the cycle log records decodes back to this interlock (what replay reads).
    assert_eq!(Interlock::from_code(why.code()), Some(why));
    assert!(o.suction, "{why:?}: the carried item is held, not dropped");
    assert_eq!(h.c.ledger().location(0), Some(ItemLocation::Gripper));
    // Resume is refused while the cause persists.
    h.step_with(|i| i.signals.resume = true);
    assert_eq!(h.c.phase(), Phase::Stopped);
    clear(&mut h.robot);
    h.step_with(|i| i.signals.resume = true);
    assert_ne!(h.c.phase(), Phase::Stopped, "{why:?}: recovery resumes");
    if why.bin_uncertain() {
        // The bin camera looks again first, then the interrupted move is redone.
        assert_eq!(h.c.phase(), Phase::Observe);
        h.frame(&[0; 100]);
        assert_eq!(h.c.phase(), Phase::Move);
        let o = h.step();
        assert!(
            matches!(o.command, Some(MotionCommand::MoveL { .. })),
            "{why:?}"
        );
    } else {
        let o = h.step();
        assert!(matches!(o.command, Some(MotionCommand::MoveL { .. })));
    }
    assert_eq!(h.c.ledger().location(0), Some(ItemLocation::Gripper));
}

#[test]
fn every_robot_interlock_trips_with_its_reason_and_recovers() {
    trip_and_recover(
        |r| r.safety_mode = safety_mode::PROTECTIVE_STOP,
        |r| r.safety_mode = safety_mode::NORMAL,
        Interlock::ProtectiveStop,
    );
    trip_and_recover(
        |r| r.safety_mode = safety_mode::ROBOT_EMERGENCY_STOP,
        |r| r.safety_mode = safety_mode::NORMAL,
        Interlock::EmergencyStop,
    );
    trip_and_recover(
        |r| r.safety_mode = 5,
        |r| r.safety_mode = safety_mode::NORMAL,
        Interlock::SafetyStop,
    );
    trip_and_recover(
        |r| r.robot_mode = 5,
        |r| r.robot_mode = robot_mode::RUNNING,
        Interlock::RobotNotRunning,
    );
    trip_and_recover(
        |r| r.runtime_state = 4,
        |r| r.runtime_state = runtime_state::PLAYING,
        Interlock::ProgramNotPlaying,
    );
    trip_and_recover(
        |r| r.link_up = false,
        |r| r.link_up = true,
        Interlock::RtdeDisconnected,
    );
}

#[test]
fn vacuum_loss_while_carrying_stops_and_the_item_goes_to_the_reject_lane() {
    let mut h = Harness::new();
    h.reach_carrying();
    h.robot.vacuum = false;
    let o = h.step();
    assert_eq!(h.c.interlock(), Some(Interlock::VacuumLost));
    assert!(!o.suction);
    assert_eq!(h.c.ledger().location(0), Some(ItemLocation::Reject));
    let c = h.c.ledger().census();
    assert_eq!(c.total(), 3);
    // Recovery: look at the bin again, then the planner drops the item from its model and
    // packing goes on with the next decision.
    let mut lost_then_on = h.clone();
    let mut lost_and_mismatch = h.clone();
    h.step_with(|i| i.signals.resume = true);
    assert_eq!(h.c.phase(), Phase::Observe);
    h.frame(&[0; 100]);
    assert_eq!(h.c.phase(), Phase::Reconcile);
    assert!(matches!(
        h.outs.iter().rev().find_map(|o| o.plan),
        Some(PlanRequest::Lost { seq: 0, .. })
    ));
    h.answer(
        DecisionKind::Reconciled { moved: false },
        0,
        BinSpot::default(),
    );
    assert_eq!(h.c.phase(), Phase::Decide);
    assert!(matches!(
        h.outs.iter().rev().find_map(|o| o.plan),
        Some(PlanRequest::Decide { .. })
    ));
    assert_eq!(h.c.ledger().location(0), Some(ItemLocation::Reject));
    // A planner that cannot drop it: the bin is closed as before.
    lost_then_on.step_with(|i| i.signals.resume = true);
    lost_then_on.frame(&[0; 100]);
    lost_then_on.answer(DecisionKind::Unexplained, 0, BinSpot::default());
    assert!(matches!(
        lost_then_on.c.phase(),
        Phase::Clear | Phase::Exchange
    ));
    for _ in 0..3 {
        lost_then_on.step();
    }
    assert_eq!(lost_then_on.c.phase(), Phase::Exchange);
    assert_eq!(lost_then_on.c.ledger().rejected_total, 1);
    assert_eq!(lost_then_on.c.ledger().returned, 2);
    // A frame that also disagrees with the model is reconciled after the item is dropped.
    lost_and_mismatch.step_with(|i| i.signals.resume = true);
    let mut seen = [0u8; 100];
    seen[99] = 3;
    lost_and_mismatch.frame(&seen);
    lost_and_mismatch.answer(
        DecisionKind::Reconciled { moved: false },
        0,
        BinSpot::default(),
    );
    assert_eq!(lost_and_mismatch.c.phase(), Phase::Reconcile);
    assert!(matches!(
        lost_and_mismatch.outs.iter().rev().find_map(|o| o.plan),
        Some(PlanRequest::Reconcile { .. })
    ));
    assert!(lost_and_mismatch.c.plan_frame().is_some());
}

#[test]
fn a_target_outside_the_zones_is_refused_before_it_is_sent() {
    let mut cfg = ControllerConfig::sim_default(BinDims::STANDARD, 0);
    cfg.geometry.conveyor_pick = [0.9, 0.9, 0.0];
    let mut h = Harness::new();
    h.c = Controller::new(cfg);
    h.step();
    h.answer(DecisionKind::BinStarted { items: 3 }, 0, BinSpot::default());
    h.frame(&[0; 100]);
    let spot = BinSpot {
        size: ITEM,
        ..BinSpot::default()
    };
    h.answer(DecisionKind::Fetch, 0, BinSpot::default());
    h.robot.photo_eye = true;
    h.step();
    h.step_with(|i| {
        i.item = Some(ItemObs {
            frame: 1,
            item: ITEM,
        })
    });
    h.answer(DecisionKind::Pack, 0, spot);
    let o = h.step();
    assert_eq!(h.c.interlock(), Some(Interlock::TargetOutsideZone));
    assert_eq!(o.command, None, "nothing was sent");
}

#[test]
fn a_stale_camera_trips_and_a_mismatched_item_is_refused() {
    let mut h = Harness::new();
    h.step();
    h.answer(DecisionKind::BinStarted { items: 3 }, 0, BinSpot::default());
    let t = h.c.config().camera_timeout_ticks;
    for _ in 0..t {
        h.step();
    }
    assert_eq!(h.c.interlock(), Some(Interlock::StaleCamera));
    h.step_with(|i| i.signals.resume = true);
    assert_eq!(h.c.phase(), Phase::Observe);
    h.frame(&[0; 100]);
    assert_eq!(h.c.phase(), Phase::Decide);
    h.answer(DecisionKind::Fetch, 0, BinSpot::default());
    h.robot.photo_eye = true;
    h.step();
    // Larger than the bin either way round.
    let wrong = Item { l: 11, w: 11, h: 3 };
    h.step_with(|i| {
        i.item = Some(ItemObs {
            frame: 1,
            item: wrong,
        })
    });
    assert_eq!(h.c.interlock(), Some(Interlock::ItemMismatch));
    assert_eq!(h.c.ledger().location(0), Some(ItemLocation::AtPick));
}

#[test]
fn config_validation_names_the_field() {
    let mut cfg = ControllerConfig::sim_default(BinDims::STANDARD, 2);
    cfg.speed = f64::NAN;
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("`speed`"), "{e}");
    let mut cfg = ControllerConfig::sim_default(BinDims::STANDARD, 9);
    cfg.geometry.grid_m = 0.03;
    assert!(cfg.validate().unwrap_err().to_string().contains("`buffer`"));
}

#[test]
fn shutdown_finishes_the_move_under_way_then_stops_the_program() {
    let mut h = Harness::new();
    h.reach_first_move();
    let o = h.step_with(|i| i.signals.shutdown = true);
    assert_eq!(h.c.phase(), Phase::Move, "the move under way goes on");
    assert!(!o.stop_program);
    for _ in 0..10 {
        h.step();
        assert_eq!(h.c.phase(), Phase::Move);
    }
    h.robot.link = LinkEvent::Done;
    let o = h.step();
    assert_eq!(h.c.interlock(), Some(Interlock::Shutdown));
    assert!(o.stop_program, "the robot program is stopped");
    assert_eq!(o.command, None, "no new move after the one that finished");
    h.step();
    assert_eq!(h.c.phase(), Phase::Finished);
}

#[test]
fn holes_that_stay_after_the_operator_resumed_are_taken_for_shadows_but_a_blind_camera_still_stops()
{
    let start = || {
        let mut h = Harness::new();
        h.step();
        h.answer(DecisionKind::BinStarted { items: 3 }, 0, BinSpot::default());
        assert_eq!(h.c.phase(), Phase::Observe);
        h
    };
    let mut h = start();
    // More than a quarter of the cells unseen stops the cell.
    h.holey_frame(26);
    assert_eq!(h.c.interlock(), Some(Interlock::CameraHoles));
    // The operator resumes; the camera shows holes again (the stacks' shadows, which stay as
    // long as the stacks do): the frame is accepted now, up to half of the cells unseen.
    h.step_with(|i| i.signals.resume = true);
    assert_eq!(h.c.phase(), Phase::Observe);
    h.holey_frame(50);
    assert_eq!(
        h.c.interlock(),
        None,
        "the acknowledged holes do not stop again"
    );
    assert_eq!(h.c.phase(), Phase::Decide);

    // A camera more than half blind stops the cell, resumed or not.
    let mut blind = start();
    blind.holey_frame(51);
    assert_eq!(blind.c.interlock(), Some(Interlock::CameraHoles));
    blind.step_with(|i| i.signals.resume = true);
    assert_eq!(blind.c.phase(), Phase::Observe);
    blind.holey_frame(51);
    assert_eq!(blind.c.interlock(), Some(Interlock::CameraHoles));
    // Up to a quarter is a frame to judge the bin by, without any stop.
    let mut few = start();
    few.holey_frame(25);
    assert_eq!(few.c.interlock(), None);
    assert_eq!(few.c.phase(), Phase::Decide);
}
