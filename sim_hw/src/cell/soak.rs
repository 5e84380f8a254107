//! The soak: many simulated bins with faults drawn at random, every bin checked.
//!
//! Each bin is a whole simulated run of its own ([`SimSession`]: a fresh simulated UR5, cell and
//! planner) with a fault schedule drawn from the soak's seed and the bin's index, so any bin can
//! be run again alone, exactly, and recorded for `cell replay`. Faults arrive as a Poisson
//! process at `fault_rate` per simulated minute, of every kind the simulated cell has, with one in
//! ten followed by a second fault on the same tick. Where each fault landed (carrying to the bin,
//! to the buffer, back from the buffer, to the reject lane, during a recovery, between moves) is
//! counted.
//!
//! After every bin the invariants are checked ([`check_bin`]): every item of the order is
//! shipped in the bin, rejected or still upstream, the world agrees with the ledger (the boxes in
//! the finished bin, the reject lane, an empty buffer and gripper, nothing on the floor), the
//! model's heightmap at closing is the finished bin's, and every safe stop was followed by a
//! recovery. A panic or a bin that does not finish within its simulated-time or wall-time limit is
//! a failure too.
//!
//! Why one long file (619 lines): its unit tests are the last 40.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use controller::interlock::Interlock;
use controller::ledger::ItemLocation;
use controller::step::{Phase, TaskKind};
use planner::dataset::Sequence;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::session::{SimRunSpec, SimSession};
use super::Fault;
use crate::netfault::NetFault;

/// The fault kinds, in [`kind_index`] order: the simulated cell's first, then the wire's
/// ([`CELL_KINDS`] of them; the rest only with net faults).
pub const KINDS: [&str; 15] = [
    "protective-stop",
    "emergency-stop",
    "vacuum-loss",
    "disconnect",
    "stall",
    "camera-freeze",
    "camera-blind",
    "displace",
    "net-drop-states",
    "net-drop-commands",
    "net-delay",
    "net-duplicate",
    "net-split",
    "net-truncate",
    "net-cut",
];

/// The kinds of [`KINDS`] the simulated cell has without the fault proxy.
pub const CELL_KINDS: usize = 8;

/// Ticks past the watchdog period within which a fault that breaks the link must have
/// stopped the cell (the fault strikes at the next package, and the stop is the step after).
pub const NET_STOP_SLACK_TICKS: u64 = 3;

/// Where a fault can land, in [`FaultPhase`] order.
pub const PHASES: [&str; 7] = [
    "carrying to the bin",
    "carrying to the buffer",
    "carrying from the buffer",
    "carrying to the reject lane",
    "during a recovery",
    "between moves",
    "start-up or bin exchange",
];

/// Index of `f`'s kind in [`KINDS`].
pub fn kind_index(f: &Fault) -> usize {
    match f {
        Fault::ProtectiveStop => 0,
        Fault::EmergencyStop => 1,
        Fault::VacuumLoss => 2,
        Fault::Disconnect => 3,
        Fault::Stall(_) => 4,
        Fault::CameraFreeze(_) => 5,
        Fault::CameraBlind(_) => 6,
        Fault::Displace(..) => 7,
        Fault::Net(n) => match n {
            NetFault::DropStates(_) => 8,
            NetFault::DropCommands(_) => 9,
            NetFault::Delay(_) => 10,
            NetFault::Duplicate => 11,
            NetFault::Split => 12,
            NetFault::Truncate => 13,
            NetFault::Cut { .. } => 14,
        },
    }
}

/// One fault of a kind drawn uniformly (of the cell's kinds, and the wire's with `net`), with
/// its size drawn too.
pub fn draw_fault(rng: &mut impl Rng, net: bool) -> Fault {
    let kinds = if net { KINDS.len() } else { CELL_KINDS };
    match rng.random_range(0..kinds) {
        0 => Fault::ProtectiveStop,
        1 => Fault::EmergencyStop,
        2 => Fault::VacuumLoss,
        3 => Fault::Disconnect,
        4 => Fault::Stall(rng.random_range(4..=40)),
        5 => Fault::CameraFreeze(rng.random_range(300..=3000)),
        6 => Fault::CameraBlind(rng.random_range(100..=1500)),
        8 => Fault::Net(NetFault::DropStates(rng.random_range(1..=40))),
        9 => Fault::Net(NetFault::DropCommands(rng.random_range(1..=40))),
        10 => Fault::Net(NetFault::Delay(rng.random_range(5..=180))),
        11 => Fault::Net(NetFault::Duplicate),
        12 => Fault::Net(NetFault::Split),
        13 => Fault::Net(NetFault::Truncate),
        14 => Fault::Net(NetFault::Cut {
            refuse: rng.random_range(0..=20),
        }),
        _ => {
            let (dx, dy) = loop {
                let d = (rng.random_range(-1i8..=1), rng.random_range(-1i8..=1));
                if d != (0, 0) {
                    break d;
                }
            };
            Fault::Displace(dx, dy)
        }
    }
}

/// The fault schedule of bin `bin`: arrivals at `rate` per simulated minute over `horizon`
/// ticks of `period_s`, one in ten doubled on its tick; faults on the wire too with `net`.
pub fn schedule(
    seed: u64,
    bin: u64,
    rate: f64,
    period_s: f64,
    horizon: u64,
    net: bool,
) -> Vec<(u64, Fault)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ bin.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let per_tick = rate * period_s / 60.0;
    let mut out = Vec::new();
    if !(per_tick > 0.0 && per_tick.is_finite()) {
        return out;
    }
    let mut t = 0.0f64;
    loop {
        let u: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        t += -u.ln() / per_tick;
        if t >= horizon as f64 {
            break;
        }
        let tick = t as u64;
        out.push((tick, draw_fault(&mut rng, net)));
        if rng.random_range(0..10) == 0 {
            out.push((tick, draw_fault(&mut rng, net)));
        }
    }
    out
}

/// What one soak bin plays: the run (one manifest, its faults) and its limits.
#[derive(Clone, Debug)]
pub struct BinPlan {
    pub index: u64,
    pub spec: SimRunSpec,
    /// Wall time the bin may take.
    pub wall_limit: Duration,
}

impl BinPlan {
    /// Bin `index` of a soak: `template` with `manifest`, the bin's seed and its schedule.
    pub fn new(
        template: &SimRunSpec,
        manifest: Sequence,
        soak_seed: u64,
        index: u64,
        fault_rate: f64,
        wall_limit: Duration,
    ) -> BinPlan {
        let mut spec = template.clone();
        spec.cell.manifests = vec![manifest];
        spec.seed = template.seed.wrapping_add(index);
        spec.faults = schedule(
            soak_seed,
            index,
            fault_rate,
            template.controller.period_s,
            template.max_ticks,
            template.cell.net_faults,
        );
        BinPlan {
            index,
            spec,
            wall_limit,
        }
    }
}

/// The figures of one bin.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BinOutcome {
    pub index: u64,
    pub items: usize,
    pub shipped: u32,
    pub rejected: u32,
    pub returned: u32,
    /// Faults injected, by [`KINDS`] and by [`PHASES`]; ticks with two.
    pub faults: [u32; KINDS.len()],
    pub phases: [u32; PHASES.len()],
    /// Ticks spent in each of [`PHASES`].
    pub phase_ticks: [u64; PHASES.len()],
    pub doubles: u32,
    /// Safe stops by interlock code (index = code).
    pub stops: [u32; 22],
    pub recoveries: u32,
    /// Longest safe stop, ticks from the trip to running again.
    pub max_recovery_ticks: u64,
    pub uti: f64,
    /// The controller closed the bin because it diverged from its model.
    pub diverged: bool,
    /// Cells where the closed bin's model differs from the world where the camera saw a hole
    /// (not a failure: nothing could have told the controller).
    pub unseen_mismatch: u32,
    pub ticks: u64,
    pub wall_s: f64,
    /// Faults on the wire that broke the link while the cell was working, and the longest
    /// time (ticks) from such a fault to the safe stop.
    pub link_breaks: u32,
    pub max_link_stop_ticks: u64,
    /// State packages the controller passed over for a fresher one (late or repeated).
    pub stale_skipped: u64,
    /// Why the bin failed; empty when every check held.
    pub failures: Vec<String>,
}

impl BinOutcome {
    /// Items of the order neither shipped, rejected nor returned undelivered.
    pub fn lost(&self) -> usize {
        self.items
            .saturating_sub((self.shipped + self.rejected + self.returned) as usize)
    }
}

fn phase_of(s: &SimSession, from_buffer: bool) -> usize {
    let c = s.controller();
    match c.phase() {
        Phase::Stopped => 4,
        Phase::Move => match c.task().map(|t| t.kind) {
            Some(TaskKind::Pack) if from_buffer => 2,
            Some(TaskKind::Pack) => 0,
            Some(TaskKind::Unpack) => 1,
            Some(TaskKind::Reject) => 3,
            None => 5,
        },
        Phase::Startup | Phase::NewBin | Phase::Exchange | Phase::Finished => 6,
        _ => 5,
    }
}

/// Plays one bin and checks it; `progress` is bumped every tick (for a hang watchdog outside).
/// With `record`, the cycle log goes there (`cell replay` reads it).
pub fn run_bin(plan: &BinPlan, record: Option<&Path>, progress: &AtomicU64) -> BinOutcome {
    let started = Instant::now();
    let mut out = BinOutcome {
        index: plan.index,
        items: plan.spec.cell.manifests.iter().map(|m| m.len()).sum(),
        ..BinOutcome::default()
    };
    let result = catch_unwind(AssertUnwindSafe(|| play(plan, record, progress, &mut out)));
    match result {
        Ok(Ok(())) => {}
        Ok(Err(e)) => out.failures.push(e),
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic".into());
            out.failures.push(format!("panic: {msg}"));
        }
    }
    out.wall_s = started.elapsed().as_secs_f64();
    out
}

fn play(
    plan: &BinPlan,
    record: Option<&Path>,
    progress: &AtomicU64,
    out: &mut BinOutcome,
) -> Result<(), String> {
    let mut spec = plan.spec.clone();
    let faults = std::mem::take(&mut spec.faults);
    let started = Instant::now();
    let mut s = SimSession::start(spec, record).map_err(|e| format!("start: {e}"))?;
    let mut next = 0usize;
    let mut task: Option<(u32, TaskKind)> = None;
    let mut from_buffer = false;
    let mut stopped_since: Option<u64> = None;
    let mut report = None;
    let mut last_tick = None;
    // A fault on the wire that must stop the cell: (tick, fault, ticks allowed).
    let mut link_break: Option<(u64, NetFault, u64)> = None;
    while !s.finished() {
        let tick = s.runner.tick;
        let mut on_tick = 0;
        while let Some(&(at, f)) = faults.get(next) {
            if at > tick {
                break;
            }
            out.faults[kind_index(&f)] += 1;
            out.phases[phase_of(&s, from_buffer)] += 1;
            on_tick += 1;
            if let Fault::Net(n) = f {
                let c = s.controller();
                let working =
                    !matches!(c.phase(), Phase::Startup | Phase::Stopped | Phase::Finished);
                let watchdog = c.config().watchdog_packets;
                if working && link_break.is_none() && n.breaks_link(watchdog) {
                    link_break = Some((tick, n, watchdog as u64 + NET_STOP_SLACK_TICKS));
                }
            }
            s.cell().inject(f, tick);
            next += 1;
        }
        if on_tick > 1 {
            out.doubles += 1;
        }
        s.cycle();
        progress.fetch_add(1, Ordering::Relaxed);
        out.phase_ticks[phase_of(&s, from_buffer)] += 1;
        let c = s.controller();
        let now = c.task().map(|t| (t.seq, t.kind));
        if now != task {
            from_buffer = now.is_some_and(|(seq, _)| {
                matches!(c.ledger().location(seq), Some(ItemLocation::Buffer(_)))
            });
            task = now;
        }
        match (c.phase() == Phase::Stopped, stopped_since) {
            (true, None) => {
                stopped_since = Some(tick);
                log::debug!(
                    "soak: tick {tick}: {:?}; world: at pick {:?}, holding {}, dropped {:?}, misplaced {}",
                    c.interlock(),
                    s.runner.hw.world.at_pick(),
                    s.runner.hw.world.holding(),
                    s.runner.hw.world.dropped(),
                    s.runner.hw.world.misplaced
                );
                let r = s
                    .runner
                    .hw
                    .sim
                    .with_robot(|r| (r.vacuum_lost, r.item_under_cup));
                log::debug!("soak: robot vacuum lost {}, item under cup {}", r.0, r.1);
                let code = c.interlock().map_or(0, Interlock::code) as usize;
                if let Some(n) = out.stops.get_mut(code) {
                    *n += 1;
                }
            }
            (false, Some(since)) => {
                out.recoveries += 1;
                out.max_recovery_ticks = out.max_recovery_ticks.max(tick - since);
                stopped_since = None;
            }
            _ => {}
        }
        if let Some((at, n, allowed)) = link_break {
            let c = s.controller();
            if c.phase() == Phase::Stopped {
                out.link_breaks += 1;
                out.max_link_stop_ticks = out.max_link_stop_ticks.max(tick - at);
                link_break = None;
            } else if matches!(c.phase(), Phase::Finished | Phase::Startup) {
                link_break = None;
            } else if tick >= at + allowed {
                out.failures.push(format!(
                    "{n:?} at tick {at}: no safe stop within {allowed} ticks (the watchdog's \
                     period and the step that sees it)"
                ));
                link_break = None;
            }
        }
        if let Some(r) = s.take_report() {
            let c = s.controller();
            report = Some((r, *c.last_bin_heights(), c.latest_bin_frame().copied()));
        }
        if started.elapsed() > plan.wall_limit {
            return Err(format!(
                "hang: not finished after {:.0} s of wall time (tick {tick})",
                plan.wall_limit.as_secs_f64()
            ));
        }
        last_tick = Some(tick);
    }
    out.ticks = last_tick.map_or(0, |t| t + 1);
    out.stale_skipped = s.runner.hw.link.stale_skipped();
    let _ = s.finish_log();
    if s.controller().phase() != Phase::Finished {
        out.failures.push(format!(
            "hang: the bin did not finish within {} simulated ticks (phase {:?}, interlock {:?})",
            s.runner.tick,
            s.controller().phase(),
            s.controller().interlock()
        ));
    }
    if let Some(since) = stopped_since {
        out.failures
            .push(format!("the safe stop of tick {since} was never recovered"));
    }
    check_bin(&s, report, out);
    Ok(())
}

/// What the controller held when it closed the bin: its report, its model's heightmap and the
/// camera's latest frame.
pub type BinClose = (
    controller::step::BinReport,
    [u8; planner::geometry::MAX_CELLS],
    Option<controller::io::BinObs>,
);

/// The invariants of a finished one-bin session, pushed to `out.failures` where they fail.
pub fn check_bin(s: &SimSession, report: Option<BinClose>, out: &mut BinOutcome) {
    let c = s.controller();
    let l = &c.ledger();
    let w = &s.runner.hw.world;
    out.shipped = l.shipped;
    out.rejected = l.rejected_total;
    out.returned = l.returned;
    let mut fail = |m: String| out.failures.push(m);
    let accounted = (l.shipped + l.rejected_total + l.returned) as usize;
    if accounted != out.items {
        fail(format!(
            "ledger: {} shipped + {} rejected + {} returned = {accounted} of {} items",
            l.shipped, l.rejected_total, l.returned, out.items
        ));
    }
    let boxes = w.finished.first().map_or(0, |b| b.boxes.len());
    if w.finished.len() != 1 {
        fail(format!("world: {} finished bins, not 1", w.finished.len()));
    }
    if boxes as u32 != l.shipped {
        fail(format!(
            "world: {boxes} boxes in the finished bin, the ledger shipped {}",
            l.shipped
        ));
    }
    if w.rejected != l.rejected_total {
        fail(format!(
            "world: {} items in the reject lane, the ledger rejected {}",
            w.rejected, l.rejected_total
        ));
    }
    if w.buffer().iter().any(Option::is_some) || w.holding() || w.dropped().is_some() {
        fail("world: an item was left in the buffer, the gripper or on the floor".into());
    }
    let delivered = w.arrivals() as usize;
    if delivered + l.returned as usize != out.items {
        fail(format!(
            "world: {delivered} items delivered and {} returned of {}",
            l.returned, out.items
        ));
    }
    match (report, w.finished.first()) {
        (Some((r, model, frame)), Some(bin)) => {
            out.uti = r.uti;
            if r.items as usize != boxes {
                fail(format!("report: {} items, the bin holds {boxes}", r.items));
            }
            let dims = c.config().geometry.bin;
            let n = dims.cells();
            let tol = c.config().height_tolerance;
            // The bin camera reads heights up to one cell above the rim
            // (calibration::fusion): heights are compared as far as it can see them.
            let seen = |v: u8| v.min(dims.h.saturating_add(1));
            // The model against the camera's last frame of the bin, where it saw (a bin
            // closed because it diverged from the model is known not to match).
            out.diverged = r.diverged;
            if let (false, Some(frame)) = (r.diverged, frame) {
                let off: Vec<String> = (0..n)
                    .filter(|&i| frame.heights[i] != controller::io::HOLE)
                    .filter(|&i| seen(model[i]).abs_diff(seen(frame.heights[i])) > tol)
                    .take(8)
                    .map(|i| format!("{i}: {} vs {}", model[i], frame.heights[i]))
                    .collect();
                if !off.is_empty() {
                    fail(format!(
                        "model: the closed bin's heightmap differs from the camera's last frame (cell: model vs camera) {}",
                        off.join(", ")
                    ));
                }
            } else if frame.is_none() {
                fail("no bin camera frame".into());
            }
            // Against the world itself: cells the camera could not see may differ (counted).
            out.unseen_mismatch = (0..n)
                .filter(|&i| seen(model[i]).abs_diff(seen(bin.heights[i])) > tol)
                .count() as u32;
        }
        _ => fail("no bin report".into()),
    }
}

/// The figures of a whole soak.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SoakSummary {
    pub bins: u64,
    pub items: u64,
    pub shipped: u64,
    pub rejected: u64,
    pub returned: u64,
    pub lost: u64,
    pub faults: [u64; KINDS.len()],
    pub phases: [u64; PHASES.len()],
    pub phase_ticks: [u64; PHASES.len()],
    pub doubles: u64,
    pub stops: [u64; 22],
    pub recoveries: u64,
    pub max_recovery_ticks: u64,
    pub sim_ticks: u64,
    pub unseen_mismatch_bins: u64,
    /// Bins closed early because they diverged from the model.
    pub diverged_bins: u64,
    pub failed_bins: Vec<u64>,
    pub uti_sum: f64,
    /// The control period the tick counts are in.
    pub period_s: f64,
    pub link_breaks: u64,
    pub max_link_stop_ticks: u64,
    pub stale_skipped: u64,
}

impl SoakSummary {
    pub fn add(&mut self, b: &BinOutcome) {
        self.bins += 1;
        self.items += b.items as u64;
        self.shipped += b.shipped as u64;
        self.rejected += b.rejected as u64;
        self.returned += b.returned as u64;
        self.lost += b.lost() as u64;
        for (a, v) in self.faults.iter_mut().zip(b.faults) {
            *a += v as u64;
        }
        for (a, v) in self.phases.iter_mut().zip(b.phases) {
            *a += v as u64;
        }
        for (a, v) in self.phase_ticks.iter_mut().zip(b.phase_ticks) {
            *a += v;
        }
        for (a, v) in self.stops.iter_mut().zip(b.stops) {
            *a += v as u64;
        }
        self.doubles += b.doubles as u64;
        self.recoveries += b.recoveries as u64;
        self.max_recovery_ticks = self.max_recovery_ticks.max(b.max_recovery_ticks);
        self.sim_ticks += b.ticks;
        self.unseen_mismatch_bins += u64::from(b.unseen_mismatch > 0);
        self.diverged_bins += u64::from(b.diverged);
        self.uti_sum += b.uti;
        self.link_breaks += b.link_breaks as u64;
        self.max_link_stop_ticks = self.max_link_stop_ticks.max(b.max_link_stop_ticks);
        self.stale_skipped += b.stale_skipped;
        if !b.failures.is_empty() {
            self.failed_bins.push(b.index);
        }
    }

    pub fn total_faults(&self) -> u64 {
        self.faults.iter().sum()
    }

    pub fn total_stops(&self) -> u64 {
        self.stops.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_is_a_function_of_seed_and_bin_and_follows_the_rate() {
        let a = schedule(7, 3, 2.0, 0.002, 30_000 * 60, false);
        assert_eq!(a, schedule(7, 3, 2.0, 0.002, 30_000 * 60, false));
        assert_ne!(a, schedule(7, 4, 2.0, 0.002, 30_000 * 60, false));
        // 60 simulated minutes at 2 a minute, doubles aside: about 120 arrivals.
        let ticks: std::collections::BTreeSet<u64> = a.iter().map(|f| f.0).collect();
        assert!(
            (90..=150).contains(&ticks.len()),
            "{} arrivals",
            ticks.len()
        );
        assert!(a.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
        let mut kinds = [0; KINDS.len()];
        for (_, f) in &a {
            kinds[kind_index(f)] += 1;
        }
        assert!(
            kinds[..CELL_KINDS].iter().all(|&k| k > 0),
            "every kind of the cell drawn: {kinds:?}"
        );
        assert!(
            kinds[CELL_KINDS..].iter().all(|&k| k == 0),
            "none on the wire without net faults: {kinds:?}"
        );
        assert!(a.len() > ticks.len(), "some ticks have two faults");
        assert!(schedule(1, 1, 0.0, 0.002, 1000, false).is_empty());
        assert!(schedule(1, 1, f64::NAN, 0.002, 1000, false).is_empty());
        // With net faults, the wire's kinds are drawn too, at the same rate.
        let n = schedule(7, 3, 4.0, 0.002, 30_000 * 60, true);
        let mut kinds = [0; KINDS.len()];
        for (_, f) in &n {
            kinds[kind_index(f)] += 1;
        }
        assert!(kinds.iter().all(|&k| k > 0), "every kind drawn: {kinds:?}");
    }
}
