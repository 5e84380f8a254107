//! The geometry of a pick-and-place (where the tool goes at the conveyor, a buffer slot and a
//! bin cell; the transit height over everything in the way) and the task's steps, move by
//! move.

use super::*;

impl Controller {
    pub(super) fn conveyor_top(&self, h: u8) -> [f64; 3] {
        let p = self.cfg.geometry.conveyor_pick;
        [p[0], p[1], p[2] + h as f64 * self.cfg.geometry.grid_m]
    }

    pub(super) fn slot_top(&self, k: u8, h: u8) -> [f64; 3] {
        let g = &self.cfg.geometry;
        let p = g
            .buffer_slots
            .get(k as usize)
            .copied()
            .unwrap_or([f64::NAN; 3]);
        [p[0], p[1], p[2] + h as f64 * g.grid_m]
    }

    pub(super) fn bin_top(&self, s: &BinSpot) -> [f64; 3] {
        self.cfg.geometry.bin_point(
            s.x as f64 + s.size.l as f64 / 2.0,
            s.y as f64 + s.size.w as f64 / 2.0,
            s.z as f64 + s.size.h as f64,
        )
    }

    pub(super) fn pack_task(&self, d: &Decision, from: [f64; 3], from_swapped: bool) -> Task {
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
    pub(super) fn transit_z(&self, carried_h: u8) -> f64 {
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

    pub(super) fn start_task(&mut self, mut t: Task) {
        t.transit_z = self.transit_z(t.item_h);
        self.motion.task = Some(t);
        self.motion.step = TaskStep::AboveFrom;
        self.motion.awaiting = false;
        self.set_phase(Phase::Move);
    }

    pub(super) fn pose(&self, p: [f64; 3], swapped: bool) -> [f64; 6] {
        let g = &self.cfg.geometry;
        let r = if swapped {
            g.tool_down_swapped
        } else {
            g.tool_down
        };
        [p[0], p[1], p[2], r[0], r[1], r[2]]
    }

    /// Checks a target against the zones and limits; trips if it fails.
    pub(super) fn issue_move(&mut self, pose: [f64; 6], out: &mut Outputs) {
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

    pub(super) fn on_move(&mut self, inp: &Inputs, out: &mut Outputs) {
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
}
