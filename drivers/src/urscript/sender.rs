//! Sends a program to the robot's script port (30001/30002/30003 style: raw text).

use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::Duration;

use socket2::{Domain, Protocol, Socket, Type};

use super::ProgramParams;

/// Sending a program failed.
#[derive(Debug, thiserror::Error)]
pub enum ScriptError {
    #[error("invalid program parameters: {0}")]
    InvalidParams(&'static str),
    #[error("script port: {0}")]
    Io(#[from] std::io::Error),
    #[error("script port: the controller sent {0} bytes before closing or going quiet, not the {REPLY_BYTES} a client must read")]
    NoReply(usize),
}

/// Bytes of the controller's own stream a client reads before it closes the script port:
/// UR's documentation asks for at least 79, or the program sent may be discarded before it
/// runs (a close with unread data resets the connection).
pub const REPLY_BYTES: usize = 79;

/// Renders `params` and sends the program to `addr`, reads the first [`REPLY_BYTES`] bytes the
/// controller sends, then closes the connection.
pub fn send_program(
    addr: SocketAddr,
    params: &ProgramParams,
    timeout: Duration,
) -> Result<(), ScriptError> {
    params.validate().map_err(ScriptError::InvalidParams)?;
    let text = params.render();
    let socket = Socket::new(Domain::for_address(addr), Type::STREAM, Some(Protocol::TCP))?;
    socket.connect_timeout(&addr.into(), timeout)?;
    socket.set_tcp_nodelay(true)?;
    socket.set_write_timeout(Some(timeout))?;
    let mut stream: std::net::TcpStream = socket.into();
    stream.write_all(text.as_bytes())?;
    stream.flush()?;
    stream.shutdown(std::net::Shutdown::Write)?;
    stream.set_read_timeout(Some(timeout))?;
    let mut buf = [0u8; 1024];
    let mut got = 0;
    while got < REPLY_BYTES {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                break
            }
            Err(e) => return Err(e.into()),
        }
    }
    if got < REPLY_BYTES {
        return Err(ScriptError::NoReply(got));
    }
    log::info!(
        "sent program {} ({} bytes) to {addr}",
        params.name,
        text.len()
    );
    Ok(())
}
