//! The dashboard server (29999 style): a banner, then one reply line per command line.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::sync::Arc;

use super::robot::{robot_mode, runtime_state, safety_mode, Robot};
use super::Shared;

pub const BANNER: &str = "Connected: Universal Robots Dashboard Server";

fn robot_mode_name(m: i32) -> &'static str {
    match m {
        -1 => "NO_CONTROLLER",
        0 => "DISCONNECTED",
        1 => "CONFIRM_SAFETY",
        2 => "BOOTING",
        3 => "POWER_OFF",
        4 => "POWER_ON",
        5 => "IDLE",
        6 => "BACKDRIVE",
        7 => "RUNNING",
        _ => "UNKNOWN",
    }
}

fn safety_name(m: i32) -> &'static str {
    match m {
        1 => "NORMAL",
        2 => "REDUCED",
        3 => "PROTECTIVE_STOP",
        4 => "RECOVERY",
        5 => "SAFEGUARD_STOP",
        6 => "SYSTEM_EMERGENCY_STOP",
        7 => "ROBOT_EMERGENCY_STOP",
        8 => "VIOLATION",
        9 => "FAULT",
        _ => "UNDEFINED_SAFETY_MODE",
    }
}

fn program_state_name(s: u32) -> &'static str {
    match s {
        runtime_state::PLAYING => "PLAYING",
        runtime_state::PAUSED => "PAUSED",
        _ => "STOPPED",
    }
}

/// The reply to one command line, and whether the connection closes after it.
pub fn respond(r: &mut Robot, polyscope: &str, line: &str) -> (String, bool) {
    let cmd = line.trim();
    let program = r
        .loaded_program
        .clone()
        .unwrap_or_else(|| "<unnamed>".into());
    let reply = match cmd {
        "power on" => {
            if r.safety_mode == safety_mode::ROBOT_EMERGENCY_STOP {
                "Failed to execute: power on".to_owned()
            } else {
                if r.robot_mode < robot_mode::IDLE {
                    r.robot_mode = robot_mode::IDLE;
                }
                "Powering on".to_owned()
            }
        }
        "power off" => {
            r.stop_program();
            r.robot_mode = robot_mode::POWER_OFF;
            "Powering off".to_owned()
        }
        "brake release" => {
            if r.robot_mode == robot_mode::IDLE && r.safety_mode == safety_mode::NORMAL {
                r.robot_mode = robot_mode::RUNNING;
            }
            "Brake releasing".to_owned()
        }
        "play" | "pause" if !r.remote_control => {
            // e-Series in Local mode: the pendant has control.
            format!("Failed to execute: {cmd} (the robot is in Local mode)")
        }
        "play" => {
            let ready = r.robot_mode == robot_mode::RUNNING && r.safety_mode == safety_mode::NORMAL;
            if ready && r.loaded_program.is_some() {
                if r.runtime_state == runtime_state::PAUSED || r.program.is_some() {
                    r.runtime_state = runtime_state::PLAYING;
                }
                "Starting program".to_owned()
            } else {
                "Failed to execute: play".to_owned()
            }
        }
        "pause" => {
            if r.runtime_state == runtime_state::PLAYING {
                r.runtime_state = runtime_state::PAUSED;
                "Pausing program".to_owned()
            } else {
                "Failed to execute: pause".to_owned()
            }
        }
        "stop" => {
            r.stop_program();
            "Stopped".to_owned()
        }
        "unlock protective stop" => {
            if r.unlock_protective_stop() {
                "Protective stop releasing".to_owned()
            } else {
                "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking".to_owned()
            }
        }
        "close safety popup" => "closing safety popup".to_owned(),
        "close popup" => "closing popup".to_owned(),
        "robotmode" => format!("Robotmode: {}", robot_mode_name(r.robot_mode)),
        "safetystatus" => format!("Safetystatus: {}", safety_name(r.safety_mode)),
        "safetymode" => format!("Safetymode: {}", safety_name(r.safety_mode)),
        "programState" => format!("{} {program}", program_state_name(r.runtime_state)),
        "running" => format!(
            "Program running: {}",
            r.runtime_state == runtime_state::PLAYING
        ),
        "get loaded program" => match &r.loaded_program {
            Some(p) => format!("Loaded program: {p}"),
            None => "No program loaded".to_owned(),
        },
        "isProgramSaved" => format!("true {program}"),
        "is in remote control" => r.remote_control.to_string(),
        "get operational mode" => "NONE".to_owned(),
        "PolyscopeVersion" => polyscope.to_owned(),
        "get serial number" => "20205500000".to_owned(),
        "get robot model" => "UR5".to_owned(),
        "quit" => return ("Disconnected".to_owned(), true),
        "shutdown" => return ("Shutting down".to_owned(), true),
        _ => {
            if let Some(file) = cmd.strip_prefix("load ") {
                let file = file.trim();
                if !r.remote_control {
                    format!("Failed to execute: load {file} (the robot is in Local mode)")
                } else if file.ends_with(".urp") {
                    r.loaded_program = Some(file.to_owned());
                    format!("Loading program: {file}")
                } else {
                    format!("File not found: {file}")
                }
            } else if let Some(text) = cmd.strip_prefix("popup ") {
                format!("showing popup: {text}")
            } else if let Some(text) = cmd.strip_prefix("addToLog ") {
                log::info!("sim dashboard log: {text}");
                "Added log message".to_owned()
            } else {
                format!("could not understand: '{cmd}'")
            }
        }
    };
    (reply, false)
}

/// Serves one dashboard connection.
pub(crate) fn serve(shared: Arc<Shared>, stream: TcpStream) {
    let Ok(read_half) = stream.try_clone() else {
        return;
    };
    let mut writer = stream;
    if writeln!(writer, "{BANNER}").is_err() {
        return;
    }
    let polyscope = shared.model.polyscope_version();
    let mut reader = BufReader::new(read_half);
    let mut line = String::new();
    loop {
        line.clear();
        match reader.read_line(&mut line) {
            Ok(0) | Err(_) => break,
            Ok(_) => {}
        }
        if line.trim().is_empty() {
            continue;
        }
        let (reply, close) = respond(&mut shared.lock().robot, &polyscope, &line);
        log::debug!("sim dashboard: {:?} -> {reply:?}", line.trim());
        if writeln!(writer, "{reply}").is_err() || close {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn power_up_sequence_and_queries() {
        let mut r = Robot::new([0.0; 6], Default::default(), false);
        let v = "URSoftware 5.11.1.108318 (Mar 22 2021)";
        assert_eq!(respond(&mut r, v, "robotmode\n").0, "Robotmode: POWER_OFF");
        assert_eq!(respond(&mut r, v, "power on").0, "Powering on");
        assert_eq!(respond(&mut r, v, "robotmode").0, "Robotmode: IDLE");
        assert_eq!(respond(&mut r, v, "brake release").0, "Brake releasing");
        assert_eq!(respond(&mut r, v, "robotmode").0, "Robotmode: RUNNING");
        assert_eq!(respond(&mut r, v, "safetystatus").0, "Safetystatus: NORMAL");
        assert_eq!(
            respond(&mut r, v, "load cell.urp").0,
            "Loading program: cell.urp"
        );
        assert_eq!(respond(&mut r, v, "programState").0, "STOPPED cell.urp");
        assert_eq!(respond(&mut r, v, "PolyscopeVersion").0, v);
        assert_eq!(
            respond(&mut r, v, "frobnicate").0,
            "could not understand: 'frobnicate'"
        );
        assert_eq!(
            respond(&mut r, v, "quit"),
            ("Disconnected".to_owned(), true)
        );
    }
}
