//! The control thread's loop: read the hardware, step, write the hardware, log.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::hw::Hardware;
use crate::io::Inputs;
use crate::logger::LogSender;
use crate::planner_thread::PlannerLink;
use crate::record::{CycleRecord, LogRecord};
use crate::step::Controller;

/// The control loop over some hardware.
pub struct Runner<H: Hardware> {
    pub hw: H,
    pub ctrl: Controller,
    pub planner: PlannerLink,
    pub log: Option<LogSender>,
    pub tick: u64,
    timing: Option<Arc<CycleTiming>>,
}

/// How long the control thread works each cycle, for the status page: from the robot's state
/// in hand to the outputs written and the records sent (the wait for the next RTDE packet is
/// not counted). Lock-free counters; the loop stays allocation-free. Not in the cycle log, so
/// the log and its replay stay bit-identical. In the simulated cell the planner answers in
/// lockstep (the control thread waits for its decision, so that runs are reproducible) and the
/// simulated cameras render inside the polls: there the figures include those waits.
#[derive(Debug, Default)]
pub struct CycleTiming {
    /// Cycles whose work took longer than the period.
    pub overruns: AtomicU64,
    /// The longest cycle's work, ns.
    pub max_ns: AtomicU64,
    /// Cycles timed.
    pub cycles: AtomicU64,
    /// The period, ns (0 until a runner is given it).
    pub period_ns: AtomicU64,
}

impl CycleTiming {
    fn record(&self, ns: u64) {
        self.cycles.fetch_add(1, Ordering::Relaxed);
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
        let period = self.period_ns.load(Ordering::Relaxed);
        if period > 0 && ns > period {
            self.overruns.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl<H: Hardware> Runner<H> {
    pub fn new(hw: H, ctrl: Controller, planner: PlannerLink, log: Option<LogSender>) -> Self {
        Runner {
            hw,
            ctrl,
            planner,
            log,
            tick: 0,
            timing: None,
        }
    }

    /// Times every cycle's work into `timing` against the controller's period.
    pub fn time_cycles(&mut self, timing: Arc<CycleTiming>) {
        let ns = (self.ctrl.config().period_s * 1e9).round();
        let ns = if ns.is_finite() && ns > 0.0 {
            ns as u64
        } else {
            0
        };
        timing.period_ns.store(ns, Ordering::Relaxed);
        self.timing = Some(timing);
    }

    /// One tick. Allocates nothing once the hardware and the channels are warm.
    pub fn cycle(&mut self) {
        let tick = self.tick;
        let mut inp = Inputs::idle(tick);
        self.hw.read_state(tick, &mut inp.robot);
        let started = self.timing.as_ref().map(|_| Instant::now());
        inp.bin = self.hw.poll_bin(tick);
        inp.item = self.hw.poll_item(tick);
        inp.decision = self.planner.poll(tick);
        inp.signals = self.hw.signals(tick);
        let out = self.ctrl.step(&inp);
        if let Some(r) = out.plan {
            let seen = match r {
                crate::io::PlanRequest::Reconcile { .. } => self.ctrl.plan_frame(),
                _ => None,
            };
            self.planner.request(tick, r, seen);
        }
        self.hw.set_suction(out.suction);
        self.hw.set_running(out.conveyor);
        self.hw.set_exchange_request(out.exchange_request);
        self.hw.write_command(&out);
        if let Some(log) = &self.log {
            let cells = {
                let d = self.ctrl.config().geometry.bin;
                d.l as u16 * d.w as u16
            };
            if let Some(obs) = inp.bin {
                log.send(LogRecord::Bin { tick, obs, cells });
            }
            if let Some(obs) = inp.item {
                log.send(LogRecord::Item { tick, obs });
            }
            if let Some(d) = inp.decision {
                log.send(LogRecord::Decision { tick, d });
            }
            log.send(LogRecord::Cycle(CycleRecord::of(&inp, &out, &self.ctrl)));
        }
        if let (Some(t), Some(at)) = (&self.timing, started) {
            t.record(u64::try_from(at.elapsed().as_nanos()).unwrap_or(u64::MAX));
        }
        self.tick += 1;
    }
}
