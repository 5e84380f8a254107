//! The script port: accepts a URScript program, which the controller compiles and runs
//! ([`super::urscript`]).

use std::io::Read;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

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
    let mut core = shared.lock();
    match core.robot.start_script(&text) {
        Ok(()) => log::info!(
            "sim script port: running {} ({} bytes)",
            core.robot.loaded_program.as_deref().unwrap_or(""),
            text.len()
        ),
        Err(why) => log::warn!("sim script port: program not started: {why}"),
    }
}
