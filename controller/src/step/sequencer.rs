//! The sequencer's phases between moves: asking the planner, confirming the bin with its
//! camera, reconciling the model, fetching from the conveyor, clearing a full bin.

use super::*;

impl Controller {
    pub(super) fn ask(&mut self, out: &mut Outputs, make: impl FnOnce(u32) -> PlanRequest) {
        if self.plan.pending.is_none() && self.plan.decision.is_none() {
            let r = make(self.plan.next_request);
            self.plan.next_request = self.plan.next_request.wrapping_add(1);
            self.plan.pending = Some(r);
            self.seq.ticks_in_phase = 0;
            out.plan = Some(r);
        }
    }

    pub(super) fn planner_overdue(&mut self, out: &mut Outputs) -> bool {
        if self.plan.pending.is_some() && self.seq.ticks_in_phase >= self.cfg.planner_timeout_ticks
        {
            self.trip(Interlock::PlannerTimeout, out);
            return true;
        }
        false
    }

    pub(super) fn request_new_bin(&mut self, out: &mut Outputs) {
        self.set_phase(Phase::NewBin);
        self.plan.pending = None;
        self.plan.decision = None;
        let bin = self.bins.bins_started;
        self.ask(out, |id| PlanRequest::NewBin { id, bin });
    }

    pub(super) fn on_new_bin(&mut self, out: &mut Outputs) {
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

    pub(super) fn start_observe(&mut self) {
        self.seen.observe_since = self.seq.tick;
        self.set_phase(Phase::Observe);
    }

    /// The heightmap the bin should show: the ledger's items and the accepted obstacles.
    pub(super) fn expected_into(&self, out: &mut [u8; MAX_CELLS]) {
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
    pub(super) fn on_observe(&mut self, out: &mut Outputs) {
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

    pub(super) fn after_observe(&mut self, out: &mut Outputs) {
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
    pub(super) fn on_reconcile(&mut self, out: &mut Outputs) {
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

    pub(super) fn on_decide(&mut self, out: &mut Outputs) {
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
    pub(super) fn on_fetch(&mut self, inp: &Inputs, out: &mut Outputs) {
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

    pub(super) fn start_clear(&mut self) {
        self.set_phase(Phase::Clear);
    }

    /// Bin full: leftovers (the item at pick, then the buffer from the top) go to the reject
    /// lane, then the bin is exchanged.
    pub(super) fn on_clear(&mut self, out: &mut Outputs) {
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
}
