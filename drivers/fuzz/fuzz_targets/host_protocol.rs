//! Drives the host side of the register protocol with arbitrary robot states: each 16-byte
//! chunk of the input is one tick (state register, ack, error code, safety bits, modes, and
//! whether the host asks for a command or an interrupt). Checks the invariants the program
//! relies on. Run: see `../README.md`.
#![no_main]

use drivers::rtde::{InputValues, RobotState};
use drivers::urscript::protocol::{Command, IN_COMMAND, IN_HEARTBEAT, IN_SEQUENCE};
use drivers::urscript::{HostEvent, HostProtocol, Request};
use libfuzzer_sys::fuzz_target;

fn f64_at(b: &[u8]) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[..8]);
    f64::from_be_bytes(a)
}

fuzz_target!(|data: &[u8]| {
    let Some((head, ticks)) = data.split_first_chunk::<5>() else {
        return;
    };
    let last_seq = i32::from_be_bytes([head[0], head[1], head[2], head[3]]);
    let mut host = HostProtocol::new(last_seq, u32::from(head[4]));
    let mut out = InputValues::default();
    let mut state = RobotState::default();
    let mut heartbeat = None;
    for t in ticks.chunks_exact(16) {
        state.output_int_registers[0] = i32::from(t[0] % 6);
        state.output_int_registers[1] = i32::from(i8::from_be_bytes([t[1]]));
        state.output_int_registers[2] = i32::from(t[2]);
        state.safety_status_bits = u32::from(t[3]) << (t[4] % 8);
        state.robot_mode = if t[5] & 1 == 1 { 7 } else { i32::from(t[5]) };
        state.runtime_state = if t[5] & 2 == 2 { 2 } else { u32::from(t[6]) };
        let x = f64_at(&t[8..16]);
        match t[7] % 8 {
            0 => {
                let _ = host.request(Request::MoveJ {
                    q: [x; 6],
                    v: x,
                    a: x,
                });
            }
            1 => {
                let _ = host.request(Request::MoveL {
                    pose: [x; 6],
                    v: x,
                    a: x,
                });
            }
            2 => {
                let _ = host.request(Request::MoveJ { q: [x; 6], v: 0.5, a: 1.0 });
            }
            3 => {
                let _ = host.request(Request::Stop { a: x });
            }
            4 => host.interrupt(x),
            _ => {}
        }
        let before = host.sequence();
        let ev = host.tick(&state, &mut out);
        // Heartbeat changes every tick; the sequence register is the host's sequence.
        let hb = out.int_registers[IN_HEARTBEAT];
        assert_ne!(Some(hb), heartbeat);
        heartbeat = Some(hb);
        assert_eq!(out.int_registers[IN_SEQUENCE], host.sequence());
        // Only a freshly written command changes the sequence number, and never to the ack.
        if host.sequence() != before {
            assert_ne!(host.sequence(), state.output_int_registers[1]);
            assert_ne!(out.int_registers[IN_COMMAND], Command::Idle.code());
        }
        // A written command is always one the program knows.
        assert!(Command::from_code(out.int_registers[IN_COMMAND]).is_some());
        match ev {
            HostEvent::Idle => assert!(!host.is_busy()),
            HostEvent::Aborted(_) => {
                assert!(!host.is_busy());
                assert_eq!(out.int_registers[IN_COMMAND], Command::Idle.code());
            }
            HostEvent::Done | HostEvent::Error(_) => {
                assert_eq!(out.int_registers[IN_COMMAND], Command::Idle.code());
            }
            HostEvent::Busy => {}
        }
        // Stop's deceleration on the wire is always usable.
        if out.int_registers[IN_COMMAND] == Command::Stop.code() {
            let a = out.double_registers[31];
            assert!(a.is_finite() && a > 0.0, "stop deceleration {a}");
        }
    }
});
