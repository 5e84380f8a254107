//! The host side of the register protocol: a tick-driven state machine.
//!
//! Call [`HostProtocol::tick`] once per received RTDE package with the decoded state; it writes
//! the input-register values for the next input package. It never blocks and never allocates.
//!
//! Sequence: wait until the program reports ready, write command, sequence number and
//! arguments in one package, wait until the acknowledgement equals the sequence number and the
//! state is done, write command 0, wait until ready. Aborts on a safety stop, the runtime
//! not playing, or the robot not running.
//!
//! A Stop does not wait for ready: the program takes it while a move is running (busy), kills
//! the move and decelerates. [`HostProtocol::interrupt`] replaces a command in progress by one.
//!
//! Why one long file (642 lines): half of it (from line 320) is the state machine's tests.

use controller::ur::{robot_mode, runtime_state, safety_status_bit as bit};

use crate::rtde::{InputValues, RobotState};

use super::program::DEFAULT_STOP_DECEL;
use super::protocol::{self as p, Command, ScriptState};

/// Safety status bits that mean the robot is stopped by safety (protective, safeguard,
/// emergency, violation, fault, stopped due to safety).
pub(crate) const STOP_BITS: u32 = bit::PROTECTIVE_STOPPED
    | bit::SAFEGUARD_STOPPED
    | bit::SYSTEM_EMERGENCY_STOPPED
    | bit::ROBOT_EMERGENCY_STOPPED
    | bit::EMERGENCY_STOPPED
    | bit::VIOLATION
    | bit::FAULT
    | bit::STOPPED_DUE_TO_SAFETY;
const PROTECTIVE_BIT: u32 = bit::PROTECTIVE_STOPPED;

/// A command for the program.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Request {
    /// Joint move to `q` (rad) at speed `v` (rad/s) and acceleration `a` (rad/s²).
    MoveJ { q: [f64; 6], v: f64, a: f64 },
    /// Linear move of the tool to `pose` (x y z m, rotation vector rad) at `v` m/s, `a` m/s².
    MoveL { pose: [f64; 6], v: f64, a: f64 },
    /// Stop the current motion with deceleration `a` (rad/s² after a joint move, m/s² after a
    /// linear one). A value that is not a positive number is sent as [`DEFAULT_STOP_DECEL`]:
    /// a stop always decelerates.
    Stop { a: f64 },
}

impl Request {
    /// Arguments a controller would fault on: a target, speed or acceleration that is not a
    /// finite number, or a speed or acceleration that is not positive. The program refuses
    /// them as well ([`p::error_code::BAD_ARGUMENT`]); the host does not even send them.
    fn args_ok(&self) -> bool {
        match *self {
            Request::MoveJ { q: t, v, a } | Request::MoveL { pose: t, v, a } => {
                t.iter().all(|x| x.is_finite())
                    && v.is_finite()
                    && v > 0.0
                    && a.is_finite()
                    && a > 0.0
            }
            // Any deceleration is replaced by a valid one (see `Stop`).
            Request::Stop { .. } => true,
        }
    }

    fn command(&self) -> Command {
        match self {
            Request::MoveJ { .. } => Command::MoveJ,
            Request::MoveL { .. } => Command::MoveL,
            Request::Stop { .. } => Command::Stop,
        }
    }

    fn write_args(&self, out: &mut InputValues) {
        let r = &mut out.double_registers;
        match *self {
            Request::MoveJ { q: t, v, a } | Request::MoveL { pose: t, v, a } => {
                r[p::IN_TARGET..p::IN_TARGET + 6].copy_from_slice(&t);
                r[p::IN_SPEED] = v;
                r[p::IN_ACCEL] = a;
            }
            Request::Stop { a } => {
                r[p::IN_ACCEL] = if a > 0.0 && a.is_finite() {
                    a
                } else {
                    DEFAULT_STOP_DECEL
                }
            }
        }
    }
}

/// Why a command was abandoned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortReason {
    /// Protective stop (safety status bit 2).
    ProtectiveStop,
    /// Any other safety stop; carries the safety status bits.
    SafetyStop(u32),
    /// The program is not playing; carries the runtime state.
    RuntimeNotPlaying(u32),
    /// The robot is not running; carries the robot mode.
    RobotNotRunning(i32),
    /// The program did not answer within the configured number of ticks.
    Timeout,
}

/// What one tick reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostEvent {
    /// No command in progress.
    Idle,
    /// A command is in progress.
    Busy,
    /// The command finished (reported once).
    Done,
    /// The program reported an error code for the command (reported once).
    Error(i32),
    /// The command was abandoned (reported once).
    Aborted(AbortReason),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Idle,
    /// Waiting for the program to be ready before writing `Request`.
    WaitReady(Request),
    /// Command written; waiting for ack == seq and done/error.
    WaitDone(Request),
    /// Command 0 written; waiting for ready.
    Release,
}

/// The host side of the protocol.
#[derive(Debug, Clone)]
pub struct HostProtocol {
    phase: Phase,
    seq: i32,
    heartbeat: i32,
    ticks_in_phase: u32,
    timeout_ticks: u32,
}

/// A request was made while another command was in progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a command is already in progress")]
pub struct Busy;

impl HostProtocol {
    /// A host that gives up on a command after `timeout_ticks` ticks in one phase (0: never).
    /// `last_seq` is the sequence number last used (or the program's ack after a reconnect),
    /// so the next command gets a fresh number.
    pub fn new(last_seq: i32, timeout_ticks: u32) -> Self {
        HostProtocol {
            phase: Phase::Idle,
            seq: last_seq,
            heartbeat: 0,
            ticks_in_phase: 0,
            timeout_ticks,
        }
    }

    /// A host with no command in progress that carries on this one's sequence number and
    /// timeout (after a connection was lost, or to replace a command in progress).
    pub fn restart(&self) -> HostProtocol {
        HostProtocol::new(self.seq, self.timeout_ticks)
    }

    /// The sequence number of the current (or last) command.
    pub fn sequence(&self) -> i32 {
        self.seq
    }

    /// Whether a command is in progress.
    pub fn is_busy(&self) -> bool {
        !matches!(self.phase, Phase::Idle)
    }

    /// Starts a command; refused while another is in progress.
    pub fn request(&mut self, r: Request) -> Result<(), Busy> {
        match self.phase {
            Phase::Idle => {
                self.set_phase(Phase::WaitReady(r));
                Ok(())
            }
            _ => Err(Busy),
        }
    }

    /// Stops now: a command in progress is abandoned (a move being executed is interrupted by
    /// the program and decelerated with `a`) and a Stop takes its place. Sequence number,
    /// heartbeat and timeout carry on.
    pub fn interrupt(&mut self, a: f64) {
        self.set_phase(Phase::WaitReady(Request::Stop { a }));
    }

    /// Writes Quit into `out` with a fresh sequence number (the program ignores a command whose
    /// number it has acknowledged already). The program kills a move in progress, brakes and
    /// ends. Call after [`HostProtocol::tick`] for the ticks the program should quit on.
    pub fn write_quit(&self, state: &RobotState, out: &mut InputValues) {
        out.int_registers[p::IN_COMMAND] = Command::Quit.code();
        out.int_registers[p::IN_SEQUENCE] =
            next_seq(self.seq, state.output_int_register(p::OUT_ACK));
    }

    fn set_phase(&mut self, phase: Phase) {
        self.phase = phase;
        self.ticks_in_phase = 0;
    }

    /// Interlocks that abort a command in progress.
    fn interlock(s: &RobotState) -> Option<AbortReason> {
        if s.safety_status_bits & PROTECTIVE_BIT != 0 {
            Some(AbortReason::ProtectiveStop)
        } else if s.safety_status_bits & STOP_BITS != 0 {
            Some(AbortReason::SafetyStop(s.safety_status_bits))
        } else if s.robot_mode != robot_mode::RUNNING {
            Some(AbortReason::RobotNotRunning(s.robot_mode))
        } else if s.runtime_state != runtime_state::PLAYING {
            Some(AbortReason::RuntimeNotPlaying(s.runtime_state))
        } else {
            None
        }
    }

    /// One step: reads `state`, writes the protocol registers of `out` (command, sequence,
    /// heartbeat, arguments), reports what happened.
    pub fn tick(&mut self, state: &RobotState, out: &mut InputValues) -> HostEvent {
        self.heartbeat = self.heartbeat.wrapping_add(1);
        out.int_registers[p::IN_HEARTBEAT] = self.heartbeat;
        out.int_registers[p::IN_SEQUENCE] = self.seq;
        if matches!(self.phase, Phase::Idle) {
            out.int_registers[p::IN_COMMAND] = Command::Idle.code();
            return HostEvent::Idle;
        }
        if let Some(reason) = Self::interlock(state) {
            out.int_registers[p::IN_COMMAND] = Command::Idle.code();
            self.set_phase(Phase::Idle);
            return HostEvent::Aborted(reason);
        }
        self.ticks_in_phase = self.ticks_in_phase.saturating_add(1);
        if self.timeout_ticks > 0 && self.ticks_in_phase > self.timeout_ticks {
            out.int_registers[p::IN_COMMAND] = Command::Idle.code();
            self.set_phase(Phase::Idle);
            return HostEvent::Aborted(AbortReason::Timeout);
        }
        let script = ScriptState::from_code(state.output_int_register(p::OUT_STATE));
        let ack = state.output_int_register(p::OUT_ACK);
        match self.phase {
            Phase::Idle => HostEvent::Idle,
            Phase::WaitReady(r) if !r.args_ok() => {
                out.int_registers[p::IN_COMMAND] = Command::Idle.code();
                self.set_phase(Phase::Idle);
                HostEvent::Error(p::error_code::BAD_ARGUMENT)
            }
            Phase::WaitReady(r) => {
                // The program takes a Stop while busy with a move; anything else waits.
                let takes = script == ScriptState::Ready
                    || (script == ScriptState::Busy && matches!(r, Request::Stop { .. }));
                if takes {
                    self.seq = next_seq(self.seq, ack);
                    out.int_registers[p::IN_COMMAND] = r.command().code();
                    out.int_registers[p::IN_SEQUENCE] = self.seq;
                    r.write_args(out);
                    self.set_phase(Phase::WaitDone(r));
                } else {
                    out.int_registers[p::IN_COMMAND] = Command::Idle.code();
                }
                HostEvent::Busy
            }
            Phase::WaitDone(r) => {
                out.int_registers[p::IN_COMMAND] = r.command().code();
                r.write_args(out);
                if ack != self.seq {
                    return HostEvent::Busy;
                }
                match script {
                    // Acknowledged but ready: a program instance that started after the
                    // command was written took the number in the register as done (it does
                    // so, so as never to run a stale command twice). This command never ran:
                    // it goes again under a fresh number.
                    ScriptState::Ready => {
                        out.int_registers[p::IN_COMMAND] = Command::Idle.code();
                        self.phase = Phase::WaitReady(r);
                        HostEvent::Busy
                    }
                    ScriptState::Done => {
                        out.int_registers[p::IN_COMMAND] = Command::Idle.code();
                        self.set_phase(Phase::Release);
                        HostEvent::Done
                    }
                    ScriptState::Error => {
                        out.int_registers[p::IN_COMMAND] = Command::Idle.code();
                        self.set_phase(Phase::Release);
                        HostEvent::Error(state.output_int_register(p::OUT_ERROR))
                    }
                    _ => HostEvent::Busy,
                }
            }
            Phase::Release => {
                out.int_registers[p::IN_COMMAND] = Command::Idle.code();
                if script == ScriptState::Ready {
                    self.set_phase(Phase::Idle);
                    HostEvent::Idle
                } else {
                    HostEvent::Busy
                }
            }
        }
    }
}

/// The next sequence number: different from the last one and from the program's ack.
fn next_seq(last: i32, ack: i32) -> i32 {
    let mut s = last.wrapping_add(1);
    if s == ack {
        s = s.wrapping_add(1);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A command that is not a stop (it waits for the program's ready).
    fn quick() -> Request {
        Request::MoveJ {
            q: [0.0; 6],
            v: 0.25,
            a: 1.0,
        }
    }

    fn running(script: ScriptState, ack: i32) -> RobotState {
        let mut s = RobotState {
            robot_mode: robot_mode::RUNNING,
            runtime_state: runtime_state::PLAYING,
            safety_mode: 1,
            safety_status_bits: 1,
            ..Default::default()
        };
        s.output_int_registers[p::OUT_STATE - 24] = script.code();
        s.output_int_registers[p::OUT_ACK - 24] = ack;
        s
    }

    #[test]
    fn bad_move_arguments_are_refused_without_being_sent() {
        let bad = [
            Request::MoveL {
                pose: [0.1, f64::NAN, 0.3, 0.0, 0.0, 0.0],
                v: 0.5,
                a: 1.0,
            },
            Request::MoveJ {
                q: [0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0],
                v: 0.5,
                a: 1.0,
            },
            Request::MoveJ {
                q: [0.0; 6],
                v: 0.0,
                a: 1.0,
            },
            Request::MoveL {
                pose: [0.0; 6],
                v: 0.5,
                a: -1.0,
            },
            Request::MoveL {
                pose: [0.0; 6],
                v: f64::NAN,
                a: 1.0,
            },
        ];
        for r in bad {
            let mut h = HostProtocol::new(0, 0);
            let mut out = InputValues::default();
            h.request(r).unwrap();
            assert_eq!(
                h.tick(&running(ScriptState::Ready, 0), &mut out),
                HostEvent::Error(p::error_code::BAD_ARGUMENT),
                "{r:?}"
            );
            assert_eq!(out.int_registers[p::IN_COMMAND], Command::Idle.code());
            assert_eq!(out.int_registers[p::IN_SEQUENCE], 0, "no number spent");
            assert!(!h.is_busy(), "free for the next command");
        }
        // A good one goes out as before.
        let mut h = HostProtocol::new(0, 0);
        let mut out = InputValues::default();
        h.request(quick()).unwrap();
        h.tick(&running(ScriptState::Ready, 0), &mut out);
        assert_eq!(out.int_registers[p::IN_COMMAND], Command::MoveJ.code());
    }

    #[test]
    fn full_handshake() {
        let mut h = HostProtocol::new(0, 0);
        let mut out = InputValues::default();
        assert_eq!(
            h.tick(&running(ScriptState::Ready, 0), &mut out),
            HostEvent::Idle
        );
        let r = Request::MoveJ {
            q: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            v: 0.5,
            a: 1.0,
        };
        h.request(r).unwrap();
        assert_eq!(h.request(quick()), Err(Busy));
        // Not ready yet: nothing commanded.
        assert_eq!(
            h.tick(&running(ScriptState::Busy, 0), &mut out),
            HostEvent::Busy
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], 0);
        // Ready: command, sequence and arguments in the same package.
        assert_eq!(
            h.tick(&running(ScriptState::Ready, 0), &mut out),
            HostEvent::Busy
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], 1);
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 1);
        assert_eq!(
            &out.double_registers[24..30],
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        );
        assert_eq!(out.double_registers[30], 0.5);
        // Old "done" with a stale ack is not taken for ours.
        assert_eq!(
            h.tick(&running(ScriptState::Done, 0), &mut out),
            HostEvent::Busy
        );
        assert_eq!(
            h.tick(&running(ScriptState::Busy, 1), &mut out),
            HostEvent::Busy
        );
        assert_eq!(
            h.tick(&running(ScriptState::Done, 1), &mut out),
            HostEvent::Done
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], 0);
        assert!(h.is_busy());
        assert_eq!(
            h.tick(&running(ScriptState::Ready, 1), &mut out),
            HostEvent::Idle
        );
        assert!(!h.is_busy());
        // Heartbeat changes every tick.
        let hb = out.int_registers[p::IN_HEARTBEAT];
        h.tick(&running(ScriptState::Ready, 1), &mut out);
        assert_ne!(out.int_registers[p::IN_HEARTBEAT], hb);
    }

    #[test]
    fn program_error_is_reported_with_its_code() {
        let mut h = HostProtocol::new(5, 0);
        let mut out = InputValues::default();
        h.request(quick()).unwrap();
        h.tick(&running(ScriptState::Ready, 5), &mut out);
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 6);
        assert_eq!(out.double_registers[p::IN_SPEED], 0.25);
        let mut s = running(ScriptState::Error, 6);
        s.output_int_registers[p::OUT_ERROR - 24] = 2;
        assert_eq!(h.tick(&s, &mut out), HostEvent::Error(2));
    }

    #[test]
    fn interlocks_abort() {
        type Spoil = fn(&mut RobotState);
        let cases: [(Spoil, AbortReason); 4] = [
            (
                |s| s.safety_status_bits = (1 << 2) | (1 << 10),
                AbortReason::ProtectiveStop,
            ),
            (
                |s| s.safety_status_bits = 1 << 7,
                AbortReason::SafetyStop(1 << 7),
            ),
            (
                |s| s.runtime_state = runtime_state::PAUSED,
                AbortReason::RuntimeNotPlaying(runtime_state::PAUSED),
            ),
            (
                |s| s.robot_mode = robot_mode::IDLE,
                AbortReason::RobotNotRunning(robot_mode::IDLE),
            ),
        ];
        for (spoil, reason) in cases {
            let mut h = HostProtocol::new(0, 0);
            let mut out = InputValues::default();
            h.request(Request::MoveL {
                pose: [0.0; 6],
                v: 0.1,
                a: 0.1,
            })
            .unwrap();
            h.tick(&running(ScriptState::Ready, 0), &mut out);
            let mut s = running(ScriptState::Busy, 1);
            spoil(&mut s);
            assert_eq!(h.tick(&s, &mut out), HostEvent::Aborted(reason));
            assert_eq!(out.int_registers[p::IN_COMMAND], 0);
            assert!(!h.is_busy());
        }
    }

    #[test]
    fn interrupt_sends_stop_while_the_program_is_busy_with_a_move() {
        let mut h = HostProtocol::new(0, 0);
        let mut out = InputValues::default();
        h.request(Request::MoveJ {
            q: [0.5; 6],
            v: 1.0,
            a: 2.0,
        })
        .unwrap();
        h.tick(&running(ScriptState::Ready, 0), &mut out);
        assert_eq!(out.int_registers[p::IN_COMMAND], Command::MoveJ.code());
        assert_eq!(
            h.tick(&running(ScriptState::Busy, 1), &mut out),
            HostEvent::Busy
        );
        h.interrupt(3.0);
        // Busy with the move: the stop goes out at once, with a fresh sequence number.
        assert_eq!(
            h.tick(&running(ScriptState::Busy, 1), &mut out),
            HostEvent::Busy
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], Command::Stop.code());
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 2);
        assert_eq!(out.double_registers[p::IN_ACCEL], 3.0);
        // The move's own completion is not taken for the stop's.
        assert_eq!(
            h.tick(&running(ScriptState::Done, 1), &mut out),
            HostEvent::Busy
        );
        assert_eq!(
            h.tick(&running(ScriptState::Busy, 2), &mut out),
            HostEvent::Busy
        );
        assert_eq!(
            h.tick(&running(ScriptState::Done, 2), &mut out),
            HostEvent::Done
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], 0);
    }

    #[test]
    fn only_stop_skips_waiting_for_ready() {
        let mut h = HostProtocol::new(0, 0);
        let mut out = InputValues::default();
        h.request(quick()).unwrap();
        h.tick(&running(ScriptState::Busy, 0), &mut out);
        assert_eq!(out.int_registers[p::IN_COMMAND], 0);
        // A stop whose deceleration is not a positive number still decelerates.
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let mut h = HostProtocol::new(0, 0);
            h.request(Request::Stop { a: bad }).unwrap();
            h.tick(&running(ScriptState::Busy, 0), &mut out);
            assert_eq!(out.int_registers[p::IN_COMMAND], Command::Stop.code());
            assert_eq!(out.double_registers[p::IN_ACCEL], DEFAULT_STOP_DECEL);
        }
    }

    #[test]
    fn quit_carries_a_fresh_sequence_number() {
        let mut h = HostProtocol::new(7, 0);
        let mut out = InputValues::default();
        let s = running(ScriptState::Ready, 7);
        assert_eq!(h.tick(&s, &mut out), HostEvent::Idle);
        h.write_quit(&s, &mut out);
        assert_eq!(out.int_registers[p::IN_COMMAND], Command::Quit.code());
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 8);
        // Never the number the program has acknowledged.
        h.write_quit(&running(ScriptState::Ready, 8), &mut out);
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 9);
    }

    #[test]
    fn timeout_counts_ticks() {
        let mut h = HostProtocol::new(0, 3);
        let mut out = InputValues::default();
        h.request(quick()).unwrap();
        for _ in 0..3 {
            assert_eq!(
                h.tick(&running(ScriptState::Busy, 0), &mut out),
                HostEvent::Busy
            );
        }
        assert_eq!(
            h.tick(&running(ScriptState::Busy, 0), &mut out),
            HostEvent::Aborted(AbortReason::Timeout)
        );
    }

    #[test]
    fn a_command_swallowed_by_a_program_restart_is_sent_again() {
        let mut h = HostProtocol::new(0, 0);
        let mut out = InputValues::default();
        h.request(quick()).unwrap();
        h.tick(&running(ScriptState::Ready, 0), &mut out);
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 1);
        // The program restarted meanwhile: it read 1 as done and reports ready.
        assert_eq!(
            h.tick(&running(ScriptState::Ready, 1), &mut out),
            HostEvent::Busy
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], 0);
        // Sent again with a fresh number.
        assert_eq!(
            h.tick(&running(ScriptState::Ready, 1), &mut out),
            HostEvent::Busy
        );
        assert_eq!(out.int_registers[p::IN_COMMAND], Command::MoveJ.code());
        assert_eq!(out.int_registers[p::IN_SEQUENCE], 2);
        assert_eq!(
            h.tick(&running(ScriptState::Done, 2), &mut out),
            HostEvent::Done
        );
    }

    #[test]
    fn a_restarted_host_keeps_its_timeout() {
        let h = HostProtocol::new(7, 3);
        let mut h = h.restart();
        assert_eq!(h.sequence(), 7);
        let mut out = InputValues::default();
        h.request(quick()).unwrap();
        let busy = running(ScriptState::Busy, 0);
        let mut events = Vec::new();
        for _ in 0..5 {
            events.push(h.tick(&busy, &mut out));
        }
        assert_eq!(
            events
                .iter()
                .position(|e| *e == HostEvent::Aborted(AbortReason::Timeout)),
            Some(3),
            "{events:?}"
        );
    }
}
