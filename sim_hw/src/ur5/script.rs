//! The script port: accepts a URScript program, which the controller compiles and runs
//! ([`super::urscript`]).
//!
//! Like a real controller's primary/secondary port it speaks first: a version message and a
//! robot-state package (UR's primary client interface: message type 20 "robot message" of
//! kind 3 "version", then type 16 "robot state" with its robot-mode sub-package). UR asks a
//! client that sends a script to read at least 79 bytes of that before it closes; a client
//! that closes with them unread resets the connection, and the controller may drop what it
//! sent. The simulated controller takes a moment before it reads a script and discards one
//! whose connection was reset, so a sender that does not read fails every time rather than
//! now and then.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

use super::Shared;

/// Largest program accepted.
const MAX_SCRIPT: u64 = 1 << 20;

/// How long the controller takes before it reads a script it is sent.
const READ_DELAY: Duration = Duration::from_millis(50);

/// What the port sends on connect.
pub(crate) fn greeting(shared: &Shared) -> Vec<u8> {
    let v = shared.model.version();
    let (time_us, robot) = {
        let core = shared.lock();
        ((core.robot.time * 1e6) as u64, core.robot.clone())
    };
    let mut version = vec![20u8];
    version.extend_from_slice(&time_us.to_be_bytes());
    version.push(0xfe); // source: the controller
    version.push(3); // robot message: version
    let project = b"URControl";
    version.push(project.len() as u8);
    version.extend_from_slice(project);
    version.push(v.major as u8);
    version.push(v.minor as u8);
    version.extend_from_slice(&(v.bugfix as i32).to_be_bytes());
    version.extend_from_slice(&(v.build as i32).to_be_bytes());
    version.extend_from_slice(b"01-01-2021, 00:00:00");
    let mut mode = Vec::with_capacity(47);
    mode.extend_from_slice(&47i32.to_be_bytes());
    mode.push(0); // robot mode data
    mode.extend_from_slice(&time_us.to_be_bytes());
    let running = robot.runtime_state == super::robot::runtime_state::PLAYING;
    let paused = robot.runtime_state == super::robot::runtime_state::PAUSED;
    for flag in [
        true,
        true,
        robot.robot_mode >= super::robot::robot_mode::POWER_ON,
        robot.safety_mode == super::robot::safety_mode::ROBOT_EMERGENCY_STOP,
        robot.safety_mode == super::robot::safety_mode::PROTECTIVE_STOP,
        running,
        paused,
    ] {
        mode.push(u8::from(flag));
    }
    mode.push(robot.robot_mode as u8);
    mode.push(0); // control mode: position
    for x in [robot.speed_slider, robot.speed_slider, 1.0f64] {
        mode.extend_from_slice(&x.to_be_bytes());
    }
    mode.push(0);
    let mut out = Vec::new();
    for (kind, body) in [(None, version), (Some(16u8), mode)] {
        let len = body.len() + 4 + usize::from(kind.is_some());
        out.extend_from_slice(&(len as i32).to_be_bytes());
        if let Some(k) = kind {
            out.push(k);
        }
        out.extend_from_slice(&body);
    }
    out
}

/// Greets, reads one program (until the sender closes, or a pause of 1 s) and starts it.
pub(crate) fn serve(shared: Arc<Shared>, mut stream: TcpStream) {
    if let Err(e) = stream.write_all(&greeting(&shared)) {
        log::warn!("sim script port: {e}");
        return;
    }
    std::thread::sleep(READ_DELAY);
    let _ = stream.set_read_timeout(Some(Duration::from_secs(1)));
    let mut text = Vec::new();
    let mut limited = (&stream).take(MAX_SCRIPT);
    if let Err(e) = limited.read_to_end(&mut text) {
        if !matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        ) {
            log::warn!("sim script port: {e}");
            return;
        }
    }
    // A reset (the sender closed with our greeting unread) leaves an error on the socket.
    if let Ok(Some(e)) = stream.take_error() {
        log::warn!(
            "sim script port: the sender reset the connection without reading the \
             controller's reply ({e}); {} bytes discarded",
            text.len()
        );
        shared.lock().robot.program_error =
            Some("script discarded: connection reset by the sender".into());
        return;
    }
    let text = String::from_utf8_lossy(&text);
    if text.trim().is_empty() {
        return;
    }
    let mut core = shared.lock();
    if shared.model == super::ControllerModel::ESeries && !core.robot.remote_control {
        // e-Series: scripts from the network run only in Remote Control mode.
        log::warn!("sim script port: in Local mode, the script is refused");
        core.robot.program_error = Some("script refused: the robot is in Local mode".into());
        return;
    }
    match core.robot.start_script(&text) {
        Ok(()) => log::info!(
            "sim script port: running {} ({} bytes)",
            core.robot.loaded_program.as_deref().unwrap_or(""),
            text.len()
        ),
        Err(why) => log::warn!("sim script port: program not started: {why}"),
    }
}
