//! Sends a program to the robot's script port (30001/30002/30003 style: raw text).

use std::io::Write;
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
}

/// Renders `params` and sends the program to `addr`, then closes the connection.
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
    log::info!(
        "sent program {} ({} bytes) to {addr}",
        params.name,
        text.len()
    );
    Ok(())
}
