//! `cell run --sim --bins 1 --json --status 127.0.0.1:0`: the running child (killed when
//! dropped), its remaining stdout lines, and the address its status page was bound to.
//! Shared by the status tests through `#[path]`.

use std::io::{BufRead, BufReader, Lines};
use std::net::SocketAddr;
use std::process::{Child, ChildStdout, Command, Stdio};

pub struct Killer(pub Child);

impl Drop for Killer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts the run, serving `linger_s` seconds after it ends; returns once the page is bound.
pub fn start(linger_s: u32) -> (Killer, Lines<BufReader<ChildStdout>>, SocketAddr) {
    let mut child = Killer(
        Command::new(env!("CARGO_BIN_EXE_cell"))
            .args(["run", "--sim", "--bins", "1", "--json"])
            .args(["--status", "127.0.0.1:0", "--status-linger"])
            .arg(linger_s.to_string())
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .spawn()
            .expect("cell starts"),
    );
    let mut lines = BufReader::new(child.0.stdout.take().expect("stdout")).lines();
    let first = lines.next().expect("a first line").expect("utf-8");
    let addr: SocketAddr = first
        .strip_prefix("status: http://")
        .and_then(|a| a.strip_suffix('/'))
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("{first}"));
    (child, lines, addr)
}
