//! The whole simulated cell: determinism, replay, equality with `cell eval`, and every
//! interlock tripped in simulation ending in a safe stop with the ledger intact.

#[path = "cell_support/mod.rs"]
mod cell_support;

use cell_support::*;
use controller::record::{write_header, write_record, LogReader, LogRecord};
use controller::replay::{replay, ReplayOutcome};
use controller::Interlock;
use planner::heuristics;
use planner::mdp::{run_episode, HeuristicAgent, PackUnpackEnv, UnpackRule};
use sim_hw::cell::session::{SimRunSpec, SimSession};
use sim_hw::cell::Fault;

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cell-sim-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn run(spec: SimRunSpec, record: Option<&std::path::Path>) -> (SimSession, Vec<f64>) {
    let mut s = SimSession::start(spec, record).expect("session starts");
    let mut utis = Vec::new();
    s.run(|r| utis.push(r.uti));
    let (_, dropped) = s.finish_log().unwrap();
    assert_eq!(dropped, 0);
    (s, utis)
}

#[test]
fn same_seed_same_log_replay_passes_and_an_altered_log_is_caught() {
    let (a, b) = (tmp("a.log"), tmp("b.log"));
    let (s1, u1) = run(spec(1, 3, 2, 14), Some(&a));
    let (_s2, u2) = run(spec(1, 3, 2, 14), Some(&b));
    assert_eq!(u1, u2);
    let (la, lb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(la.len(), lb.len());
    assert!(
        la == lb,
        "logs of two runs with the same seed are byte-identical"
    );
    assert!(s1.controller().bins_done() == 1);
    drop(s1);
    let outcome = replay(std::io::Cursor::new(&la)).unwrap();
    assert!(
        matches!(outcome, ReplayOutcome::Identical { cycles } if cycles > 1000),
        "{outcome:?}"
    );

    // Alter the suction output of one cycle in the middle: replay names that tick and field.
    let mut r = LogReader::open(std::io::Cursor::new(&la)).unwrap();
    let mut out = Vec::new();
    write_header(&mut out, &r.header.clone()).unwrap();
    let mut cycles = 0u64;
    let mut altered_tick = None;
    while let Some(mut rec) = r.next_record().unwrap() {
        if let LogRecord::Cycle(c) = &mut rec {
            cycles += 1;
            if cycles == 2000 {
                c.out_flags ^= 1;
                altered_tick = Some(c.tick);
            }
        }
        write_record(&mut out, &rec).unwrap();
    }
    let altered = tmp("altered.log");
    std::fs::write(&altered, &out).unwrap();
    match replay(std::io::Cursor::new(&out)).unwrap() {
        ReplayOutcome::Diverged { tick, field, .. } => {
            assert_eq!(Some(tick), altered_tick);
            assert_eq!(field, "out.flags");
        }
        o => panic!("altered log passed: {o:?}"),
    }
    // The binary says so and exits non-zero.
    let bin = env!("CARGO_BIN_EXE_cell");
    let ok = std::process::Command::new(bin)
        .args(["replay"])
        .arg(&a)
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let bad = std::process::Command::new(bin)
        .args(["replay"])
        .arg(&altered)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let msg = String::from_utf8_lossy(&bad.stderr);
    assert!(
        msg.contains(&format!("tick {}", altered_tick.unwrap())) && msg.contains("out.flags"),
        "{msg}"
    );
}

#[test]
fn without_noise_or_faults_each_bin_matches_cell_eval() {
    let m = manifests(2, 11, 40);
    let (s, utis) = run(spec_for(m.clone(), 11, 2), None);
    assert_eq!(utis.len(), 2);
    let mut env = PackUnpackEnv::new(env(2));
    for (k, seq) in m.iter().enumerate() {
        let seed = 11u64.wrapping_add(k as u64);
        let policy = heuristics::by_name("first-fit", seed, 1).unwrap();
        env.reset(seq.clone());
        let mut agent = HeuristicAgent::new(policy, UnpackRule::Greedy, seed);
        let r = run_episode(&mut env, &mut agent);
        assert_eq!(utis[k], r.uti, "bin {k}");
    }
    assert_eq!(s.controller().trips(), 0);
}

/// Runs one short bin with a fault; the cell stops safely with `why`, the operator recovers,
/// and at the end every item is accounted for.
fn fault_run(fault: Fault, at: u64, why: Interlock) -> SimSession {
    let mut spec = spec(1, 5, 2, 8);
    let total: usize = spec.cell.manifests.iter().map(|m| m.len()).sum();
    spec.faults = vec![(at, fault)];
    let (s, utis) = run(spec, None);
    let c = s.controller();
    assert!(
        c.trip_log().iter().any(|&(_, r)| r == why),
        "{fault:?}: expected {why:?}, got {:?}",
        c.trip_log()
    );
    assert_eq!(
        utis.len(),
        1,
        "{fault:?}: the bin was finished after recovery"
    );
    let l = &c.ledger();
    assert_eq!(
        (l.shipped + l.rejected_total + l.returned) as usize,
        total,
        "{fault:?}: every item is in the bin, the reject lane or not delivered"
    );
    let w = &s.runner.hw.world;
    assert_eq!(w.finished[0].boxes.len() as u32, l.shipped, "{fault:?}");
    assert!(w.dropped().is_none());
    s
}

#[test]
fn protective_stop_mid_move() {
    fault_run(Fault::ProtectiveStop, 2300, Interlock::ProtectiveStop);
}

#[test]
fn emergency_stop() {
    fault_run(Fault::EmergencyStop, 2300, Interlock::EmergencyStop);
}

#[test]
fn rtde_disconnect() {
    fault_run(Fault::Disconnect, 2300, Interlock::RtdeDisconnected);
}

#[test]
fn missed_packets_trip_the_watchdog() {
    fault_run(Fault::Stall(8), 2300, Interlock::RtdeWatchdog);
}

#[test]
fn stale_bin_camera() {
    // Frozen across the first observation of the empty bin.
    fault_run(Fault::CameraFreeze(2000), 0, Interlock::StaleCamera);
}

#[test]
fn vacuum_loss_while_carrying() {
    // Find a tick at which the first item is carried, then lose the vacuum there.
    let mut s = SimSession::start(spec(1, 5, 2, 8), None).unwrap();
    while !s.runner.hw.world.holding() {
        s.cycle();
        assert!(s.runner.tick < 20_000);
    }
    let at = s.runner.tick + 50;
    drop(s);
    let s = fault_run(Fault::VacuumLoss, at, Interlock::VacuumLost);
    // The fallen item went to the reject lane and the planner dropped it from its model: the
    // bin was packed on (not closed at the loss) with every other item of the order.
    let c = s.controller();
    let l = &c.ledger();
    assert_eq!(l.rejected_total, 1, "only the fallen item is rejected");
    assert_eq!(l.shipped + l.returned, 7);
    assert!(
        l.shipped >= 5,
        "packing went on after the loss ({} packed)",
        l.shipped
    );
}

#[test]
fn target_outside_the_zones_stops_before_moving() {
    let mut spec = spec(1, 5, 0, 4);
    spec.controller.geometry.conveyor_pick = [-0.7, 0.45, -0.30];
    spec.cell.geometry = spec.controller.geometry.clone();
    spec.cell.auto_recover = false;
    spec.max_ticks = 5000;
    let (s, _) = run(spec, None);
    let c = s.controller();
    assert_eq!(c.interlock(), Some(Interlock::TargetOutsideZone));
    assert_eq!(c.ledger().census().total(), 4);
}

#[test]
fn a_blind_bin_camera_stops_safely_and_the_bin_is_finished_after() {
    // Every depth pixel missing while the empty bin is first observed: fused through the real
    // perception path, every cell is a hole; the controller refuses the frame with its own
    // reason (no panic, no plan made on it) and resumes once the camera sees again.
    fault_run(Fault::CameraBlind(600), 0, Interlock::CameraHoles);
}

#[test]
fn camera_noise_runs_through_fusion() {
    let mut spec = spec(1, 4, 2, 10);
    spec.cell.camera_noise = sim_hw::cell::CameraNoise::d435(4, None);
    let total: usize = spec.cell.manifests.iter().map(|m| m.len()).sum();
    let (s, utis) = run(spec, None);
    assert_eq!(utis.len(), 1);
    let l = &s.controller().ledger();
    assert_eq!((l.shipped + l.rejected_total + l.returned) as usize, total);
    let p = s.runner.hw.perception;
    // Fresh frames after every change of the bin and every few frames in between.
    assert!(p.frames > 10 && p.frames * 10 > p.reused, "{p:?}");
}

/// One depth pixel in five missing: the bin is packed to the end with no safe stop and no
/// item lost. (Such holes can make the conveyor camera measure an item a unit too large; the
/// model then takes the smaller item the bin camera shows, which was a repeated
/// `bin-mismatch` stop before. That path is checked deterministically by
/// `controller/tests/online_bin.rs::an_item_measured_too_large_is_shrunk_to_what_is_seen`:
/// whether a run meets it depends on the ticks at which frames are taken, and since the
/// simulated UR5 runs our program's text it reports a move done a frame or two later, and this
/// run no longer does.)
#[test]
fn heavy_depth_holes_are_packed_through_without_a_stop() {
    let mut spec = spec(1, 0, 2, 14);
    spec.cell.camera_noise = sim_hw::cell::CameraNoise::d435(0, Some(0.2));
    // ≈ 80 s of simulated time suffice; a cell stuck in stops gives up after 400 s.
    spec.max_ticks = 200_000;
    let total: usize = spec.cell.manifests.iter().map(|m| m.len()).sum();
    let (s, utis) = run(spec, None);
    let c = s.controller();
    assert!(c.trip_log().is_empty(), "no safe stop: {:?}", c.trip_log());
    assert_eq!(utis.len(), 1);
    let l = &c.ledger();
    assert_eq!((l.shipped + l.rejected_total + l.returned) as usize, total);
    assert!(l.shipped >= 6, "{} packed", l.shipped);
}

#[test]
fn a_displaced_item_is_reconciled_and_packing_continues_on_the_observed_bin() {
    use controller::io::{DecisionKind, HOLE};
    use planner::geometry::{BinDims, Item};
    use planner::{Heightmap, Rule};
    let mut spec = spec(1, 6, 2, 14);
    let total: usize = spec.cell.manifests.iter().map(|m| m.len()).sum();
    // The first item released into the bin lands one cell off along y.
    spec.faults = vec![(0, Fault::Displace(0, 1))];
    let log = tmp("displaced.log");
    let (s, utis) = run(spec, Some(&log));
    let c = s.controller();
    let w = &s.runner.hw.world;
    assert_eq!(w.displaced, 1);
    assert!(
        c.reconciles() >= 1,
        "the model was reconciled with the camera"
    );
    assert!(c.trip_log().is_empty(), "no safe stop: {:?}", c.trip_log());
    assert_eq!(utis.len(), 1);
    let l = &c.ledger();
    assert_eq!(
        (l.shipped + l.rejected_total + l.returned) as usize,
        total,
        "no item lost"
    );
    assert_eq!(w.finished[0].boxes.len() as u32, l.shipped);
    assert!(
        l.shipped >= 4,
        "packing went on after the slip ({})",
        l.shipped
    );
    // Every placement after the reconciliation lands where the rule puts it on the heightmap
    // the bin camera showed just before the decision.
    let bytes = std::fs::read(&log).unwrap();
    let mut r = LogReader::open(std::io::Cursor::new(&bytes)).unwrap();
    let (mut frame, mut reconciled, mut checked) = (None, false, 0);
    while let Some(rec) = r.next_record().unwrap() {
        match rec {
            LogRecord::Bin { obs, .. } => frame = Some(obs),
            LogRecord::Decision { d, .. } => match d.kind {
                DecisionKind::Reconciled { moved } => {
                    assert!(moved, "the slipped item was found");
                    reconciled = true;
                }
                DecisionKind::Pack if reconciled => {
                    let f = frame.unwrap();
                    let s = d.spot;
                    let cells = (s.x..s.x + s.size.l).flat_map(|x| {
                        (s.y..s.y + s.size.w).map(move |y| x as usize * 10 + y as usize)
                    });
                    if cells.clone().any(|k| f.heights[k] == HOLE) {
                        continue;
                    }
                    let rows: Vec<&[u8]> = f.heights[..100].chunks(10).collect();
                    let hm = Heightmap::from_rows(BinDims::STANDARD, &rows);
                    let size = Item::new(s.size.l, s.size.w, s.size.h);
                    assert_eq!(
                        Rule::Code.check(&hm, size, s.x as usize, s.y as usize),
                        Some(s.z),
                        "pack of item {} at {s:?} on the observed heightmap",
                        d.seq
                    );
                    checked += 1;
                }
                _ => {}
            },
            _ => {}
        }
    }
    assert!(reconciled && checked >= 3, "checked {checked} placements");
    // The reconciliation is part of the recorded run: replay re-runs it identically.
    let outcome = replay(std::io::Cursor::new(&bytes)).unwrap();
    assert!(
        matches!(outcome, ReplayOutcome::Identical { .. }),
        "{outcome:?}"
    );
}
