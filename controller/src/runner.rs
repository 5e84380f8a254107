//! The control thread's loop: read the hardware, step, write the hardware, log.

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
}

impl<H: Hardware> Runner<H> {
    pub fn new(hw: H, ctrl: Controller, planner: PlannerLink, log: Option<LogSender>) -> Self {
        Runner {
            hw,
            ctrl,
            planner,
            log,
            tick: 0,
        }
    }

    /// One tick. Allocates nothing once the hardware and the channels are warm.
    pub fn cycle(&mut self) {
        let tick = self.tick;
        let mut inp = Inputs::idle(tick);
        self.hw.read_state(tick, &mut inp.robot);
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
        self.tick += 1;
    }
}
