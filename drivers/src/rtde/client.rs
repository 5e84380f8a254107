//! A blocking RTDE client over `socket2`.
//!
//! Setup (version, recipes, start) may allocate; [`RtdeClient::receive`] and
//! [`RtdeClient::send_inputs`] do not. A closed connection is [`RtdeError::Disconnected`];
//! reconnecting is the caller's decision.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use socket2::{Domain, Protocol, SockRef, Socket, TcpKeepalive, Type};

use super::package::{declared_len, split_list, HEADER_LEN, PROTOCOL_VERSION};
use super::recipe::{FieldSpec, InputLayout, InputValues, OutputLayout, RobotState};
use super::{kind, ControllerVersion, Direction, FieldType, MessageLevel, Package, RtdeError};

/// Largest package the protocol can carry (the size field is a `u16`).
const MAX_PACKAGE: usize = u16::MAX as usize;

/// Socket settings of a client.
#[derive(Debug, Clone, Copy)]
pub struct ClientConfig {
    pub connect_timeout: Duration,
    /// How long [`RtdeClient::receive`] waits for a package before [`RtdeError::Timeout`].
    pub read_timeout: Duration,
    pub write_timeout: Duration,
    /// TCP keepalive idle time; `None` leaves keepalive off.
    pub keepalive: Option<Duration>,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            connect_timeout: Duration::from_secs(2),
            read_timeout: Duration::from_secs(1),
            write_timeout: Duration::from_secs(1),
            keepalive: Some(Duration::from_secs(5)),
        }
    }
}

/// An input recipe the controller accepted: its id and how to encode it.
#[derive(Debug, Clone, PartialEq)]
pub struct InputRecipe {
    layout: InputLayout,
}

impl InputRecipe {
    pub fn recipe_id(&self) -> u8 {
        self.layout.recipe_id()
    }
    pub fn layout(&self) -> &InputLayout {
        &self.layout
    }
}

/// What [`RtdeClient::receive`] delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Received {
    /// A data package was decoded into the state.
    State,
    /// A text message arrived (logged); the state is unchanged.
    Message(MessageLevel),
}

/// One RTDE connection to a controller.
pub struct RtdeClient {
    stream: TcpStream,
    rx: Box<[u8]>,
    rx_start: usize,
    stale_skipped: u64,
    rx_end: usize,
    tx: Box<[u8]>,
    output: Option<OutputLayout>,
}

impl RtdeClient {
    /// Connects with TCP_NODELAY, the configured timeouts and keepalive.
    pub fn connect(addr: SocketAddr, cfg: &ClientConfig) -> Result<Self, RtdeError> {
        let socket = Socket::new(Domain::for_address(addr), Type::STREAM, Some(Protocol::TCP))?;
        socket.connect_timeout(&addr.into(), cfg.connect_timeout)?;
        socket.set_tcp_nodelay(true)?;
        socket.set_read_timeout(Some(cfg.read_timeout))?;
        socket.set_write_timeout(Some(cfg.write_timeout))?;
        if let Some(idle) = cfg.keepalive {
            socket.set_tcp_keepalive(&TcpKeepalive::new().with_time(idle))?;
        }
        log::debug!("RTDE connected to {addr}");
        Ok(RtdeClient {
            stream: socket.into(),
            rx: vec![0; 2 * MAX_PACKAGE].into_boxed_slice(),
            rx_start: 0,
            stale_skipped: 0,
            rx_end: 0,
            tx: vec![0; MAX_PACKAGE].into_boxed_slice(),
            output: None,
        })
    }

    /// Changes how long a receive waits.
    pub fn set_read_timeout(&mut self, timeout: Duration) -> Result<(), RtdeError> {
        SockRef::from(&self.stream).set_read_timeout(Some(timeout))?;
        Ok(())
    }

    /// Asks for protocol version 2.
    pub fn negotiate_protocol_version(&mut self) -> Result<(), RtdeError> {
        self.send(&Package::RequestProtocolVersion {
            version: PROTOCOL_VERSION,
        })?;
        match self.reply(kind::REQUEST_PROTOCOL_VERSION)? {
            Package::ProtocolVersionReply { accepted: true } => Ok(()),
            _ => Err(RtdeError::VersionRefused(PROTOCOL_VERSION)),
        }
    }

    /// The controller's software version.
    pub fn controller_version(&mut self) -> Result<ControllerVersion, RtdeError> {
        self.send(&Package::GetControllerVersion)?;
        match self.reply(kind::GET_URCONTROL_VERSION)? {
            Package::ControllerVersion(v) => Ok(v),
            other => Err(unexpected(kind::GET_URCONTROL_VERSION, other.kind())),
        }
    }

    /// Sets up the output recipe at `frequency` Hz, checking every declared type against the
    /// controller's answer. Data packages then decode through [`RtdeClient::receive`].
    pub fn setup_outputs(&mut self, frequency: f64, recipe: &[FieldSpec]) -> Result<u8, RtdeError> {
        let names = join_names(recipe.iter().map(|f| f.name));
        self.send(&Package::SetupOutputs {
            frequency,
            names: &names,
        })?;
        let (id, types) = match self.reply(kind::SETUP_OUTPUTS)? {
            Package::SetupOutputsReply { recipe_id, types } => (recipe_id, types.to_owned()),
            other => return Err(unexpected(kind::SETUP_OUTPUTS, other.kind())),
        };
        check_types(recipe.iter().map(|f| (f.name, f.ty)), &types, id)?;
        self.output = Some(OutputLayout::new(id, recipe));
        Ok(id)
    }

    /// Sets up an input recipe; `IN_USE` and `NOT_FOUND` come back as typed errors.
    pub fn setup_inputs(&mut self, recipe: &[FieldSpec]) -> Result<InputRecipe, RtdeError> {
        let names = join_names(recipe.iter().map(|f| f.name));
        self.send(&Package::SetupInputs { names: &names })?;
        let (id, types) = match self.reply(kind::SETUP_INPUTS)? {
            Package::SetupInputsReply { recipe_id, types } => (recipe_id, types.to_owned()),
            other => return Err(unexpected(kind::SETUP_INPUTS, other.kind())),
        };
        check_types(recipe.iter().map(|f| (f.name, f.ty)), &types, id)?;
        Ok(InputRecipe {
            layout: InputLayout::new(id, recipe.iter().map(|f| (f.name, f.ty))),
        })
    }

    /// Starts the output stream.
    pub fn start(&mut self) -> Result<(), RtdeError> {
        self.send(&Package::Start)?;
        match self.reply(kind::START)? {
            Package::StartReply { accepted: true } => Ok(()),
            _ => Err(RtdeError::Refused("start")),
        }
    }

    /// Pauses the output stream; data packages already in flight are skipped.
    pub fn pause(&mut self) -> Result<(), RtdeError> {
        self.send(&Package::Pause)?;
        match self.reply(kind::PAUSE)? {
            Package::PauseReply { accepted: true } => Ok(()),
            _ => Err(RtdeError::Refused("pause")),
        }
    }

    /// Sends a text message to the controller's log.
    pub fn send_message(
        &mut self,
        message: &str,
        source: &str,
        level: MessageLevel,
    ) -> Result<(), RtdeError> {
        self.send(&Package::TextMessage {
            message,
            source,
            level,
        })
    }

    /// Encodes `values` through `recipe` into the reused send buffer and sends it.
    pub fn send_inputs(
        &mut self,
        recipe: &InputRecipe,
        values: &InputValues,
    ) -> Result<(), RtdeError> {
        let n = recipe.layout.encode(values, &mut self.tx)?;
        write_all(&mut self.stream, &self.tx[..n])
    }

    /// Waits for the next package: a data package is decoded into `state`; a text message is
    /// logged and reported.
    pub fn receive(&mut self, state: &mut RobotState) -> Result<Received, RtdeError> {
        let (start, len) = self.next_package()?;
        let bytes = &self.rx[start..start + len];
        match Package::decode(bytes, Direction::FromController)? {
            Package::Data { recipe_id, payload } => {
                let layout = self
                    .output
                    .as_ref()
                    .ok_or(RtdeError::UnexpectedRecipe(recipe_id))?;
                layout.decode(recipe_id, payload, state)?;
                Ok(Received::State)
            }
            Package::TextMessage {
                message,
                source,
                level,
            } => {
                log::info!("RTDE message from {source} ({level:?}): {message}");
                Ok(Received::Message(level))
            }
            other => Err(unexpected(kind::DATA_PACKAGE, other.kind())),
        }
    }

    /// Waits for the next data package, skipping text messages, and then takes the freshest
    /// of the packages already read: one that came late or twice would otherwise leave every
    /// later call a package behind, for good (a robot sends at its own rate). Skipped data
    /// packages are counted ([`RtdeClient::stale_skipped`]).
    pub fn receive_state(&mut self, state: &mut RobotState) -> Result<(), RtdeError> {
        while self.receive(state)? != Received::State {}
        while self.package_buffered() {
            if self.receive(state)? == Received::State {
                self.stale_skipped += 1;
            }
        }
        Ok(())
    }

    /// Data packages [`RtdeClient::receive_state`] passed over for a fresher one.
    pub fn stale_skipped(&self) -> u64 {
        self.stale_skipped
    }

    /// A whole package is already in the receive buffer.
    fn package_buffered(&self) -> bool {
        let avail = &self.rx[self.rx_start..self.rx_end];
        avail.len() >= HEADER_LEN && declared_len(avail).is_ok_and(|n| avail.len() >= n)
    }

    /// Closes the connection in both directions.
    pub fn shutdown(&self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }

    fn send(&mut self, p: &Package<'_>) -> Result<(), RtdeError> {
        let n = p.encode(&mut self.tx)?;
        write_all(&mut self.stream, &self.tx[..n])
    }

    /// Waits for the reply of type `want`, skipping data packages and logging messages.
    fn reply(&mut self, want: u8) -> Result<Package<'_>, RtdeError> {
        loop {
            let (start, len) = self.next_package()?;
            let k = self.rx[start + 2];
            if k == want {
                return Package::decode(&self.rx[start..start + len], Direction::FromController);
            }
            match k {
                kind::DATA_PACKAGE => {}
                kind::TEXT_MESSAGE => {
                    if let Ok(Package::TextMessage {
                        message,
                        source,
                        level,
                    }) = Package::decode(&self.rx[start..start + len], Direction::FromController)
                    {
                        log::info!("RTDE message from {source} ({level:?}): {message}");
                    }
                }
                other => return Err(unexpected(want, other)),
            }
        }
    }

    /// Reads until one whole package is buffered; returns its range and consumes it.
    fn next_package(&mut self) -> Result<(usize, usize), RtdeError> {
        loop {
            let avail = self.rx_end - self.rx_start;
            if avail >= HEADER_LEN {
                let len = declared_len(&self.rx[self.rx_start..self.rx_end])?;
                if avail >= len {
                    let start = self.rx_start;
                    self.rx_start += len;
                    return Ok((start, len));
                }
            }
            if self.rx_end + MAX_PACKAGE > self.rx.len() {
                self.rx.copy_within(self.rx_start..self.rx_end, 0);
                self.rx_end -= self.rx_start;
                self.rx_start = 0;
            }
            match self.stream.read(&mut self.rx[self.rx_end..]) {
                Ok(0) => return Err(RtdeError::Disconnected),
                Ok(n) => self.rx_end += n,
                Err(e) => return Err(map_io(e)),
            }
        }
    }
}

fn write_all(stream: &mut TcpStream, bytes: &[u8]) -> Result<(), RtdeError> {
    stream.write_all(bytes).map_err(map_io)
}

fn map_io(e: std::io::Error) -> RtdeError {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => RtdeError::Timeout,
        ErrorKind::UnexpectedEof
        | ErrorKind::ConnectionReset
        | ErrorKind::ConnectionAborted
        | ErrorKind::BrokenPipe
        | ErrorKind::NotConnected => RtdeError::Disconnected,
        _ => RtdeError::Io(e),
    }
}

fn unexpected(expected: u8, got: u8) -> RtdeError {
    RtdeError::UnexpectedReply {
        expected: char::from(expected),
        got: char::from(got),
    }
}

fn join_names<'a>(names: impl Iterator<Item = &'a str>) -> String {
    let mut s = String::new();
    for (i, n) in names.enumerate() {
        if i > 0 {
            s.push(',');
        }
        s.push_str(n);
    }
    s
}

/// Checks a setup reply's types against the declared recipe.
fn check_types<'a>(
    recipe: impl ExactSizeIterator<Item = (&'a str, FieldType)>,
    types: &str,
    recipe_id: u8,
) -> Result<(), RtdeError> {
    let expected = recipe.len();
    let mut got = 0;
    for ((name, ty), reported) in recipe.zip(split_list(types)) {
        got += 1;
        match reported {
            "NOT_FOUND" => return Err(RtdeError::NotFound(name.to_owned())),
            "IN_USE" => return Err(RtdeError::InUse(name.to_owned())),
            r if FieldType::from_name(r) == Some(ty) => {}
            r => {
                return Err(RtdeError::TypeMismatch {
                    name: name.to_owned(),
                    declared: ty.name(),
                    reported: r.to_owned(),
                })
            }
        }
    }
    let answered = split_list(types).count();
    if answered != expected || got != expected {
        return Err(RtdeError::FieldCount {
            expected,
            got: answered,
        });
    }
    if recipe_id == 0 {
        return Err(RtdeError::SetupRefused);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_check_reports_not_found_in_use_and_mismatch() {
        let r = [("a", FieldType::Double), ("b", FieldType::Int32)];
        assert!(check_types(r.into_iter(), "DOUBLE,INT32", 1).is_ok());
        assert!(matches!(
            check_types(r.into_iter(), "DOUBLE,NOT_FOUND", 0),
            Err(RtdeError::NotFound(n)) if n == "b"
        ));
        assert!(matches!(
            check_types(r.into_iter(), "IN_USE,INT32", 0),
            Err(RtdeError::InUse(n)) if n == "a"
        ));
        assert!(matches!(
            check_types(r.into_iter(), "DOUBLE,UINT32", 1),
            Err(RtdeError::TypeMismatch { .. })
        ));
        assert!(matches!(
            check_types(r.into_iter(), "DOUBLE", 1),
            Err(RtdeError::FieldCount {
                expected: 2,
                got: 1
            })
        ));
        assert!(matches!(
            check_types(r.into_iter(), "DOUBLE,INT32", 0),
            Err(RtdeError::SetupRefused)
        ));
    }
}
