//! The dashboard server client (TCP 29999): one command line, one reply line.
//!
//! Replies are parsed into enums; a reply the client does not recognise is an error that
//! quotes it.

use controller::ur::{robot_mode as rm, safety_mode as sm};
use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use socket2::{Domain, Protocol, Socket, Type};

/// The banner the server greets with.
pub const BANNER: &str = "Connected: Universal Robots Dashboard Server";

/// Dashboard failures.
#[derive(Debug, thiserror::Error)]
pub enum DashboardError {
    #[error("dashboard connection closed")]
    Disconnected,
    #[error("dashboard did not answer in time")]
    Timeout,
    #[error("dashboard: {0}")]
    Io(std::io::Error),
    #[error("unexpected banner: {0:?}")]
    Banner(String),
    #[error("`{command}` refused: {reply:?}")]
    Refused {
        command: &'static str,
        reply: String,
    },
    #[error("unrecognised reply to `{command}`: {reply:?}")]
    UnexpectedReply {
        command: &'static str,
        reply: String,
    },
    #[error("command must be one line: {0:?}")]
    BadArgument(String),
}

fn io(e: std::io::Error) -> DashboardError {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => DashboardError::Timeout,
        ErrorKind::UnexpectedEof | ErrorKind::ConnectionReset | ErrorKind::BrokenPipe => {
            DashboardError::Disconnected
        }
        _ => DashboardError::Io(e),
    }
}

/// `robotmode` reply (also the RTDE `robot_mode` values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotMode {
    NoController,
    Disconnected,
    ConfirmSafety,
    Booting,
    PowerOff,
    PowerOn,
    Idle,
    Backdrive,
    Running,
}

impl RobotMode {
    const NAMES: [(&'static str, RobotMode, i32); 9] = [
        ("NO_CONTROLLER", RobotMode::NoController, rm::NO_CONTROLLER),
        ("DISCONNECTED", RobotMode::Disconnected, rm::DISCONNECTED),
        (
            "CONFIRM_SAFETY",
            RobotMode::ConfirmSafety,
            rm::CONFIRM_SAFETY,
        ),
        ("BOOTING", RobotMode::Booting, rm::BOOTING),
        ("POWER_OFF", RobotMode::PowerOff, rm::POWER_OFF),
        ("POWER_ON", RobotMode::PowerOn, rm::POWER_ON),
        ("IDLE", RobotMode::Idle, rm::IDLE),
        ("BACKDRIVE", RobotMode::Backdrive, rm::BACKDRIVE),
        ("RUNNING", RobotMode::Running, rm::RUNNING),
    ];
    pub fn from_name(s: &str) -> Option<Self> {
        Self::NAMES
            .iter()
            .find(|(n, _, _)| *n == s)
            .map(|(_, m, _)| *m)
    }
    /// From RTDE `robot_mode`.
    pub fn from_rtde(v: i32) -> Option<Self> {
        Self::NAMES
            .iter()
            .find(|(_, _, c)| *c == v)
            .map(|(_, m, _)| *m)
    }
}

/// `safetystatus` reply (also the RTDE `safety_mode` values 1..=9).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafetyStatus {
    Normal,
    Reduced,
    ProtectiveStop,
    Recovery,
    SafeguardStop,
    SystemEmergencyStop,
    RobotEmergencyStop,
    Violation,
    Fault,
    AutomaticModeSafeguardStop,
    SystemThreePositionEnablingStop,
}

impl SafetyStatus {
    const NAMES: [(&'static str, SafetyStatus, i32); 11] = [
        ("NORMAL", SafetyStatus::Normal, sm::NORMAL),
        ("REDUCED", SafetyStatus::Reduced, sm::REDUCED),
        (
            "PROTECTIVE_STOP",
            SafetyStatus::ProtectiveStop,
            sm::PROTECTIVE_STOP,
        ),
        ("RECOVERY", SafetyStatus::Recovery, sm::RECOVERY),
        (
            "SAFEGUARD_STOP",
            SafetyStatus::SafeguardStop,
            sm::SAFEGUARD_STOP,
        ),
        (
            "SYSTEM_EMERGENCY_STOP",
            SafetyStatus::SystemEmergencyStop,
            sm::SYSTEM_EMERGENCY_STOP,
        ),
        (
            "ROBOT_EMERGENCY_STOP",
            SafetyStatus::RobotEmergencyStop,
            sm::ROBOT_EMERGENCY_STOP,
        ),
        ("VIOLATION", SafetyStatus::Violation, sm::VIOLATION),
        ("FAULT", SafetyStatus::Fault, sm::FAULT),
        (
            "AUTOMATIC_MODE_SAFEGUARD_STOP",
            SafetyStatus::AutomaticModeSafeguardStop,
            sm::AUTOMATIC_MODE_SAFEGUARD_STOP,
        ),
        (
            "SYSTEM_THREE_POSITION_ENABLING_STOP",
            SafetyStatus::SystemThreePositionEnablingStop,
            sm::SYSTEM_THREE_POSITION_ENABLING_STOP,
        ),
    ];
    pub fn from_name(s: &str) -> Option<Self> {
        Self::NAMES
            .iter()
            .find(|(n, _, _)| *n == s)
            .map(|(_, m, _)| *m)
    }
    /// From RTDE `safety_mode`.
    pub fn from_rtde(v: i32) -> Option<Self> {
        Self::NAMES
            .iter()
            .find(|(_, _, c)| *c == v)
            .map(|(_, m, _)| *m)
    }
}

/// `programState` reply state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgramState {
    Stopped,
    Playing,
    Paused,
}

/// `PolyscopeVersion` reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolyscopeVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

/// Parses `Robotmode: RUNNING`.
pub fn parse_robot_mode(reply: &str) -> Option<RobotMode> {
    RobotMode::from_name(reply.strip_prefix("Robotmode: ")?.trim())
}

/// Parses `Safetystatus: NORMAL` (or `Safetymode: NORMAL`).
pub fn parse_safety_status(reply: &str) -> Option<SafetyStatus> {
    let rest = reply
        .strip_prefix("Safetystatus: ")
        .or_else(|| reply.strip_prefix("Safetymode: "))?;
    SafetyStatus::from_name(rest.trim())
}

/// Parses `PLAYING name.urp` into the state and the program name.
pub fn parse_program_state(reply: &str) -> Option<(ProgramState, &str)> {
    let (state, name) = reply.split_once(' ').unwrap_or((reply, ""));
    let s = match state {
        "STOPPED" => ProgramState::Stopped,
        "PLAYING" => ProgramState::Playing,
        "PAUSED" => ProgramState::Paused,
        _ => return None,
    };
    Some((s, name.trim()))
}

/// Parses `URSoftware 5.11.1.108318 (Mar 22 2021)`.
pub fn parse_polyscope_version(reply: &str) -> Option<PolyscopeVersion> {
    let v = reply
        .strip_prefix("URSoftware ")?
        .split_whitespace()
        .next()?;
    let mut it = v.split('.').map(|p| p.parse::<u32>().ok());
    let major = it.next()??;
    let minor = it.next()??;
    let bugfix = it.next()??;
    let build = it.next().flatten().unwrap_or(0);
    Some(PolyscopeVersion {
        major,
        minor,
        bugfix,
        build,
    })
}

/// A connection to the dashboard server.
pub struct DashboardClient {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    line: String,
}

impl DashboardClient {
    /// Connects and checks the banner.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, DashboardError> {
        let socket = Socket::new(Domain::for_address(addr), Type::STREAM, Some(Protocol::TCP))
            .map_err(io)?;
        socket.connect_timeout(&addr.into(), timeout).map_err(io)?;
        socket.set_tcp_nodelay(true).map_err(io)?;
        socket.set_read_timeout(Some(timeout)).map_err(io)?;
        socket.set_write_timeout(Some(timeout)).map_err(io)?;
        let stream: TcpStream = socket.into();
        let writer = stream.try_clone().map_err(io)?;
        let mut c = DashboardClient {
            reader: BufReader::new(stream),
            writer,
            line: String::new(),
        };
        let banner = c.read_line()?;
        if !banner.starts_with(BANNER) {
            return Err(DashboardError::Banner(banner));
        }
        Ok(c)
    }

    fn read_line(&mut self) -> Result<String, DashboardError> {
        self.line.clear();
        match self.reader.read_line(&mut self.line) {
            Ok(0) => Err(DashboardError::Disconnected),
            Ok(_) => Ok(self.line.trim_end_matches(['\r', '\n']).to_owned()),
            Err(e) => Err(io(e)),
        }
    }

    /// Sends one raw command line and returns the reply line.
    pub fn send(&mut self, command: &str) -> Result<String, DashboardError> {
        if command.contains(['\n', '\r']) {
            return Err(DashboardError::BadArgument(command.to_owned()));
        }
        self.writer
            .write_all(format!("{command}\n").as_bytes())
            .map_err(io)?;
        let reply = self.read_line()?;
        log::debug!("dashboard: {command:?} -> {reply:?}");
        Ok(reply)
    }

    /// Sends `command`, expecting a reply starting with `ok`; `refused` prefixes are refusals.
    fn expect(
        &mut self,
        command: &'static str,
        ok: &str,
        refused: &[&str],
    ) -> Result<String, DashboardError> {
        let reply = self.send(command)?;
        if reply.starts_with(ok) {
            Ok(reply)
        } else if refused.iter().any(|r| reply.starts_with(r)) {
            Err(DashboardError::Refused { command, reply })
        } else {
            Err(DashboardError::UnexpectedReply { command, reply })
        }
    }

    pub fn power_on(&mut self) -> Result<(), DashboardError> {
        self.expect("power on", "Powering on", &["Failed"])
            .map(drop)
    }
    pub fn power_off(&mut self) -> Result<(), DashboardError> {
        self.expect("power off", "Powering off", &["Failed"])
            .map(drop)
    }
    pub fn brake_release(&mut self) -> Result<(), DashboardError> {
        self.expect("brake release", "Brake releasing", &["Failed"])
            .map(drop)
    }
    pub fn play(&mut self) -> Result<(), DashboardError> {
        self.expect("play", "Starting program", &["Failed"])
            .map(drop)
    }
    pub fn pause(&mut self) -> Result<(), DashboardError> {
        self.expect("pause", "Pausing program", &["Failed"])
            .map(drop)
    }
    pub fn stop(&mut self) -> Result<(), DashboardError> {
        self.expect("stop", "Stopped", &["Failed"]).map(drop)
    }
    /// Refused within 5 s of the protective stop.
    pub fn unlock_protective_stop(&mut self) -> Result<(), DashboardError> {
        self.expect(
            "unlock protective stop",
            "Protective stop releasing",
            &["Cannot unlock"],
        )
        .map(drop)
    }
    pub fn close_safety_popup(&mut self) -> Result<(), DashboardError> {
        self.expect("close safety popup", "closing safety popup", &[])
            .map(drop)
    }

    /// Loads a program file (`X.urp`).
    pub fn load(&mut self, program: &str) -> Result<(), DashboardError> {
        if program.contains(['\n', '\r']) {
            return Err(DashboardError::BadArgument(program.to_owned()));
        }
        let reply = self.send(&format!("load {program}"))?;
        if reply.starts_with("Loading program: ") {
            Ok(())
        } else if reply.starts_with("File not found") || reply.starts_with("Error while loading") {
            Err(DashboardError::Refused {
                command: "load",
                reply,
            })
        } else {
            Err(DashboardError::UnexpectedReply {
                command: "load",
                reply,
            })
        }
    }

    /// e-Series: whether the robot is in Remote Control mode (scripts from the network and
    /// `play`/`load` are refused in Local mode). CB3 has no such mode and answers otherwise;
    /// that reads as `None`.
    pub fn is_in_remote_control(&mut self) -> Result<Option<bool>, DashboardError> {
        let reply = self.send("is in remote control")?;
        Ok(match reply.trim() {
            "true" => Some(true),
            "false" => Some(false),
            _ => None,
        })
    }

    pub fn robot_mode(&mut self) -> Result<RobotMode, DashboardError> {
        let reply = self.send("robotmode")?;
        parse_robot_mode(&reply).ok_or(DashboardError::UnexpectedReply {
            command: "robotmode",
            reply,
        })
    }

    pub fn safety_status(&mut self) -> Result<SafetyStatus, DashboardError> {
        let reply = self.send("safetystatus")?;
        parse_safety_status(&reply).ok_or(DashboardError::UnexpectedReply {
            command: "safetystatus",
            reply,
        })
    }

    /// The program state and the loaded program's name.
    pub fn program_state(&mut self) -> Result<(ProgramState, String), DashboardError> {
        let reply = self.send("programState")?;
        match parse_program_state(&reply) {
            Some((s, name)) => Ok((s, name.to_owned())),
            None => Err(DashboardError::UnexpectedReply {
                command: "programState",
                reply,
            }),
        }
    }

    pub fn polyscope_version(&mut self) -> Result<PolyscopeVersion, DashboardError> {
        let reply = self.send("PolyscopeVersion")?;
        parse_polyscope_version(&reply).ok_or(DashboardError::UnexpectedReply {
            command: "PolyscopeVersion",
            reply,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_parse_into_enums() {
        assert_eq!(
            parse_robot_mode("Robotmode: RUNNING"),
            Some(RobotMode::Running)
        );
        assert_eq!(
            parse_robot_mode("Robotmode: POWER_OFF"),
            Some(RobotMode::PowerOff)
        );
        assert_eq!(parse_robot_mode("Robotmode: FLYING"), None);
        assert_eq!(
            parse_safety_status("Safetystatus: PROTECTIVE_STOP"),
            Some(SafetyStatus::ProtectiveStop)
        );
        assert_eq!(
            parse_safety_status("Safetymode: NORMAL"),
            Some(SafetyStatus::Normal)
        );
        assert_eq!(
            parse_program_state("PLAYING cell.urp"),
            Some((ProgramState::Playing, "cell.urp"))
        );
        assert_eq!(
            parse_program_state("STOPPED <unnamed>"),
            Some((ProgramState::Stopped, "<unnamed>"))
        );
        assert_eq!(parse_program_state("RUNNING x"), None);
        assert_eq!(
            parse_polyscope_version("URSoftware 5.11.1.108318 (Mar 22 2021)"),
            Some(PolyscopeVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 108318
            })
        );
        assert_eq!(parse_polyscope_version("URSoftware x.y"), None);
        assert_eq!(RobotMode::from_rtde(7), Some(RobotMode::Running));
        assert_eq!(
            SafetyStatus::from_rtde(3),
            Some(SafetyStatus::ProtectiveStop)
        );
        assert_eq!(RobotMode::from_rtde(42), None);
    }
}
