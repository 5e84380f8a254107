//! The script port: accepts our URScript program; the register protocol itself is emulated by
//! [`super::robot::Robot`] every tick.

use std::io::Read;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

use drivers::urscript::program::parse_header;

use super::Shared;

/// Largest program accepted.
const MAX_SCRIPT: u64 = 1 << 20;

/// Reads one program (until the sender closes, or a pause of 1 s) and starts it.
pub(crate) fn serve(shared: Arc<Shared>, stream: TcpStream) {
    let _ = stream.set_read_timeout(Some(Duration::from_secs(1)));
    let mut text = Vec::new();
    let mut limited = stream.take(MAX_SCRIPT);
    if let Err(e) = limited.read_to_end(&mut text) {
        if !matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        ) {
            log::warn!("sim script port: {e}");
            return;
        }
    }
    let text = String::from_utf8_lossy(&text);
    if text.trim().is_empty() {
        return;
    }
    match parse_header(&text) {
        Some((name, watchdog_hz)) => {
            let mut core = shared.lock();
            match core.robot.start_program(&name, watchdog_hz) {
                Ok(()) => log::info!("sim script port: running {name} (watchdog {watchdog_hz} Hz)"),
                Err(why) => log::warn!("sim script port: {name} not started: {why}"),
            }
        }
        None => log::warn!(
            "sim script port: not our program, ignored ({} bytes)",
            text.len()
        ),
    }
}
