//! A short soak: simulated bins under a dense random fault schedule, every invariant checked
//! after each bin (`sim_hw::cell::soak`), and the stop sequences the soak found that used to
//! leave the cell stopping forever.

#[path = "cell_support/mod.rs"]
mod cell_support;

use std::sync::atomic::AtomicU64;
use std::time::Duration;

use cell_support::*;
use controller::step::Phase;
use controller::Interlock;
use sim_hw::cell::session::SimSession;
use sim_hw::cell::soak::{run_bin, BinPlan, SoakSummary, CELL_KINDS};
use sim_hw::cell::Fault;

#[test]
fn a_short_soak_under_dense_faults_keeps_every_invariant() {
    // 10 faults a simulated minute on 12-item bins: several faults per bin, some during the
    // recoveries of others.
    let mut template = spec(1, 3, 2, 12);
    template.max_ticks = 400_000;
    let mut summary = SoakSummary::default();
    for (k, m) in manifests(4, 3, 12).into_iter().enumerate() {
        let plan = BinPlan::new(&template, m, 3, k as u64, 10.0, Duration::from_secs(600));
        let o = run_bin(&plan, None, &AtomicU64::new(0));
        assert!(o.failures.is_empty(), "bin {k}: {:?}", o.failures);
        assert_eq!(o.lost(), 0, "bin {k}");
        summary.add(&o);
    }
    assert_eq!(summary.failed_bins.len(), 0);
    assert!(
        summary.total_faults() >= 12,
        "{} faults",
        summary.total_faults()
    );
    let kinds = summary.faults.iter().filter(|&&n| n > 0).count();
    assert!(
        kinds >= CELL_KINDS / 2,
        "{kinds} kinds of fault: {:?}",
        summary.faults
    );
    assert!(summary.total_stops() > 0 && summary.recoveries > 0);
    assert_eq!(
        summary.items,
        summary.shipped + summary.rejected + summary.returned
    );
}

#[test]
fn a_short_soak_with_faults_on_the_wire_stops_within_the_watchdog_and_recovers() {
    // The RTDE link through the fault proxy, faults of the wire drawn beside the cell's.
    let mut template = spec(1, 3, 2, 12);
    template.max_ticks = 400_000;
    template.cell.net_faults = true;
    let mut summary = SoakSummary::default();
    for (k, m) in manifests(3, 5, 12).into_iter().enumerate() {
        let plan = BinPlan::new(&template, m, 5, k as u64, 16.0, Duration::from_secs(600));
        let o = run_bin(&plan, None, &AtomicU64::new(0));
        // A fault that broke the link without a safe stop in time is one of these.
        assert!(o.failures.is_empty(), "bin {k}: {:?}", o.failures);
        assert_eq!(o.lost(), 0, "bin {k}");
        summary.add(&o);
    }
    let wire: u64 = summary.faults[CELL_KINDS..].iter().sum();
    let wire_kinds = summary.faults[CELL_KINDS..]
        .iter()
        .filter(|&&n| n > 0)
        .count();
    assert!(
        wire >= 8 && wire_kinds >= 4,
        "{wire} faults of {wire_kinds} kinds on the wire: {:?}",
        summary.faults
    );
    assert!(
        summary.link_breaks > 0,
        "some broke the link while the cell worked"
    );
    let watchdog = template.controller.watchdog_packets as u64;
    assert!(
        summary.max_link_stop_ticks <= watchdog + sim_hw::cell::soak::NET_STOP_SLACK_TICKS,
        "{} ticks to the stop",
        summary.max_link_stop_ticks
    );
    assert_eq!(summary.failed_bins.len(), 0);
    assert_eq!(
        summary.items,
        summary.shipped + summary.rejected + summary.returned
    );
}

#[test]
fn a_soak_bin_plays_the_same_twice() {
    let mut template = spec(1, 8, 2, 8);
    template.max_ticks = 300_000;
    let m = manifests(1, 8, 8).remove(0);
    let plan = BinPlan::new(&template, m, 8, 0, 8.0, Duration::from_secs(600));
    let a = run_bin(&plan, None, &AtomicU64::new(0));
    let b = run_bin(&plan, None, &AtomicU64::new(0));
    assert!(a.failures.is_empty(), "{:?}", a.failures);
    assert!(a.faults.iter().sum::<u32>() > 0, "the plan injects faults");
    assert_eq!(
        (a.ticks, a.shipped, a.rejected, a.stops, a.faults, a.uti),
        (b.ticks, b.shipped, b.rejected, b.stops, b.faults, b.uti)
    );
}

/// Found by the soak: a camera fault while an item waited at the pick position tripped a
/// stale camera stop in the fetch; the recovery's look at the bin was stopped again (the camera
/// still blind), and the cell then resumed at a decision, not the fetch. The planner, never
/// told of the waiting item, asked for another; the ledger refused, stop after stop, forever.
#[test]
fn a_fetch_stopped_twice_resumes_as_a_fetch() {
    let mut probe = SimSession::start(spec(1, 5, 2, 8), None).unwrap();
    // The second fetch (the first has the empty bin's observation around it).
    let mut fetches = 0;
    let mut at = 0;
    let mut last = Phase::Startup;
    while fetches < 2 {
        probe.cycle();
        let p = probe.controller().phase();
        if p == Phase::Fetch && last != Phase::Fetch {
            fetches += 1;
            at = probe.runner.tick;
        }
        last = p;
        assert!(probe.runner.tick < 40_000, "no second fetch");
    }
    drop(probe);
    let mut s = spec(1, 5, 2, 8);
    let total = s.cell.manifests[0].len();
    // Blind cameras from the start of the fetch for longer than its measurement timeout and
    // several recovery attempts.
    s.faults = vec![(at + 5, Fault::CameraBlind(1500))];
    let mut session = SimSession::start(s, None).unwrap();
    session.run(|_| {});
    let c = session.controller();
    assert_eq!(c.phase(), Phase::Finished, "trips: {:?}", c.trip_log());
    assert!(
        c.trip_log()
            .iter()
            .any(|&(_, r)| r == Interlock::StaleCamera || r == Interlock::CameraHoles),
        "the blind cameras stopped the cell: {:?}",
        c.trip_log()
    );
    assert!(
        c.trip_log()
            .iter()
            .all(|&(_, r)| r != Interlock::LedgerInconsistent),
        "{:?}",
        c.trip_log()
    );
    let l = &c.ledger();
    assert_eq!((l.shipped + l.rejected_total + l.returned) as usize, total);
}

/// Found by the soak (`cell soak --seed 5 --fault-rate 2 --only-bin 378`): an item landed
/// overhanging empty floor, the reconciliation accepted obstacle columns under the overhang,
/// and after the item was unpacked the controller kept expecting them (its accepted obstacles
/// only ever rose), so the closed bin's model stood above what the camera saw. The bins that
/// failed the model check before the above-rim fix (139, 259) are played too.
#[test]
fn soak_bins_that_once_closed_with_the_model_above_the_camera_pass() {
    for bin in ["378", "139", "259"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_cell"))
            .args([
                "soak",
                "--seed",
                "5",
                "--fault-rate",
                "2",
                "--only-bin",
                bin,
            ])
            .args([
                "--out",
                std::env::temp_dir()
                    .join("cell-soak-regress")
                    .to_str()
                    .unwrap_or("."),
            ])
            .output()
            .expect("cell soak runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let line: serde_json::Value = serde_json::from_str(stdout.lines().next().unwrap_or(""))
            .unwrap_or_else(|e| panic!("bin {bin}: no outcome line ({e}): {stdout}"));
        assert_eq!(
            line["failures"],
            serde_json::json!([]),
            "bin {bin}: {}",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
        assert!(out.status.success(), "bin {bin}");
        assert!(
            line["shipped"].as_u64().unwrap_or(0) > 0,
            "bin {bin}: {line}"
        );
    }
}
