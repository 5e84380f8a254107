//! Faults on the wire: a TCP proxy on loopback, put between the controller and the simulated
//! UR5, that delays, drops, duplicates, splits and truncates what passes and cuts the
//! connection on command.
//!
//! The proxy speaks two framings. On the RTDE port ([`Framing::Rtde`]) it cuts the byte
//! streams into RTDE packages (the 3-byte header: size, type) and a fault acts on whole data
//! packages; on the dashboard and script ports ([`Framing::Bytes`]) it acts on whatever one
//! read returned. A fault is armed with [`FaultProxy::arm`] and strikes at the next data package
//! the client sends (or the next read from the client, for bytes); a fault on the robot's
//! direction is handed from there to the other pump and strikes at the next package the robot
//! sends. Against the lockstep simulator, where the robot answers each input package with one
//! state package, that makes where a fault lands a function of the tick it was armed on; only
//! a delay depends on the wall clock (whether it outlasts the client's read timeout).
//!
//! Each connection has two pump threads of its own; what they do is test harness work (they
//! allocate), never the control thread's.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use drivers::rtde::kind::DATA_PACKAGE;

/// How the proxy cuts a stream into the units a fault acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Framing {
    /// RTDE packages.
    Rtde,
    /// Whatever one read returned (the dashboard's lines, a script).
    Bytes,
}

/// One fault on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetFault {
    /// The robot's next `n` data packages are lost.
    DropStates(u32),
    /// The controller's next `n` data packages are lost (the lockstep robot then sends
    /// nothing either: it answers inputs).
    DropCommands(u32),
    /// The robot's next data package is held this many milliseconds (bytes framing: the
    /// controller's next write).
    Delay(u32),
    /// The controller's next package arrives twice, and so does the robot's next one.
    Duplicate,
    /// The next package each way arrives in pieces, a millisecond apart.
    Split,
    /// Part of the robot's next package arrives, then the connection is cut (bytes framing:
    /// half of the controller's next write reaches the robot).
    Truncate,
    /// The connection is cut now, and the next `refuse` connections are closed as soon as they
    /// are accepted.
    Cut { refuse: u32 },
}

impl NetFault {
    /// A fault the controller must answer with a safe stop: the connection goes, or more
    /// packages are lost in a row than `watchdog_packets` tolerates.
    pub fn breaks_link(&self, watchdog_packets: u32) -> bool {
        match *self {
            NetFault::Truncate | NetFault::Cut { .. } => true,
            NetFault::DropStates(n) | NetFault::DropCommands(n) => n >= watchdog_packets,
            NetFault::Delay(_) | NetFault::Duplicate | NetFault::Split => false,
        }
    }
}

/// What the proxy has done, for a summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProxyStats {
    pub connections: u64,
    pub refused: u64,
    pub cuts: u64,
    pub dropped: u64,
    pub duplicated: u64,
    pub delayed: u64,
    pub split: u64,
    pub truncated: u64,
}

/// What the client-side pump handed to the robot-side pump.
#[derive(Clone, Copy, Debug, Default)]
struct ToClient {
    drop: u32,
    delay_ms: u32,
    duplicate: bool,
    split: bool,
    truncate: bool,
}

#[derive(Default)]
struct Shared {
    armed: Mutex<VecDeque<NetFault>>,
    to_client: Mutex<ToClient>,
    /// The live connection's two streams (client side, upstream side), for a cut.
    live: Mutex<Option<(TcpStream, TcpStream)>>,
    refuse: AtomicU32,
    /// Bumped by every cut: a pump of an older connection stops forwarding.
    generation: AtomicU64,
    stop: AtomicBool,
    stats: Mutex<ProxyStats>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A pump that panicked leaves the data as it was: the proxy goes on with it.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    fn stats(&self, f: impl FnOnce(&mut ProxyStats)) {
        f(&mut lock(&self.stats));
    }

    fn cut(&self) {
        // Under the connection's lock: a connection stored meanwhile gets the new generation.
        let mut live = lock(&self.live);
        self.generation.fetch_add(1, Ordering::SeqCst);
        if let Some((a, b)) = live.take() {
            let _ = a.shutdown(Shutdown::Both);
            let _ = b.shutdown(Shutdown::Both);
        }
        self.stats(|s| s.cuts += 1);
    }
}

/// A fault-injecting proxy: listens on a loopback port, forwards every connection to
/// `upstream`, one connection at a time (a new one replaces the old).
pub struct FaultProxy {
    addr: SocketAddr,
    shared: Arc<Shared>,
    accept: Option<JoinHandle<()>>,
}

impl FaultProxy {
    /// Listens on a free loopback port and forwards to `upstream`.
    pub fn spawn(upstream: SocketAddr, framing: Framing) -> io::Result<FaultProxy> {
        let listener = TcpListener::bind((std::net::Ipv4Addr::LOCALHOST, 0))?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared::default());
        let sh = Arc::clone(&shared);
        let accept = std::thread::Builder::new()
            .name("net-fault-proxy".into())
            .spawn(move || accept_loop(listener, upstream, framing, sh))?;
        Ok(FaultProxy {
            addr,
            shared,
            accept: Some(accept),
        })
    }

    /// Where the controller connects instead of the robot.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Arms `f` for the next package (see the module docs); a cut strikes at once.
    pub fn arm(&self, f: NetFault) {
        match f {
            NetFault::Cut { refuse } => {
                self.shared.refuse.fetch_add(refuse, Ordering::SeqCst);
                self.shared.cut();
            }
            _ => lock(&self.shared.armed).push_back(f),
        }
    }

    pub fn stats(&self) -> ProxyStats {
        *lock(&self.shared.stats)
    }
}

impl Drop for FaultProxy {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.cut();
        // Wake the accept loop.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_millis(200));
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

fn accept_loop(listener: TcpListener, upstream: SocketAddr, framing: Framing, sh: Arc<Shared>) {
    for conn in listener.incoming() {
        if sh.stop.load(Ordering::SeqCst) {
            return;
        }
        let Ok(client) = conn else { continue };
        let refused = sh
            .refuse
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
            .is_ok();
        if refused {
            sh.stats(|s| s.refused += 1);
            let _ = client.shutdown(Shutdown::Both);
            continue;
        }
        let Ok(up) = TcpStream::connect_timeout(&upstream, Duration::from_secs(2)) else {
            log::warn!("net-fault proxy: upstream {upstream} refused");
            let _ = client.shutdown(Shutdown::Both);
            continue;
        };
        let _ = client.set_nodelay(true);
        let _ = up.set_nodelay(true);
        let clones = (|| {
            Some((
                client.try_clone().ok()?,
                up.try_clone().ok()?,
                client.try_clone().ok()?,
                up.try_clone().ok()?,
            ))
        })();
        let Some((c_read, u_write, c_write, u_read)) = clones else {
            continue;
        };
        // One connection at a time: a new one replaces (cuts) the old. The generation is read
        // and the connection stored under one lock, so a cut cannot fall between them.
        let generation = {
            let mut live = lock(&sh.live);
            if let Some((a, b)) = live.take() {
                let _ = a.shutdown(Shutdown::Both);
                let _ = b.shutdown(Shutdown::Both);
            }
            let g = sh.generation.fetch_add(1, Ordering::SeqCst) + 1;
            *live = Some((client, up));
            g
        };
        sh.stats(|s| s.connections += 1);
        let a = Arc::clone(&sh);
        let b = Arc::clone(&sh);
        let spawned = std::thread::Builder::new()
            .name("net-fault-up".into())
            .spawn(move || pump_to_robot(c_read, u_write, framing, generation, &a))
            .and_then(|_| {
                std::thread::Builder::new()
                    .name("net-fault-down".into())
                    .spawn(move || pump_to_client(u_read, c_write, framing, generation, &b))
            });
        if spawned.is_err() {
            sh.cut();
        }
    }
}

/// Reads the next unit: one RTDE package, or one read's bytes. `None` at the end.
fn next_unit(r: &mut TcpStream, framing: Framing, buf: &mut Vec<u8>) -> Option<u8> {
    buf.clear();
    match framing {
        Framing::Bytes => {
            buf.resize(4096, 0);
            match r.read(buf) {
                Ok(0) | Err(_) => None,
                Ok(n) => {
                    buf.truncate(n);
                    Some(0)
                }
            }
        }
        Framing::Rtde => {
            let mut head = [0u8; 3];
            r.read_exact(&mut head).ok()?;
            let len = usize::from(u16::from_be_bytes([head[0], head[1]]));
            buf.extend_from_slice(&head);
            if len > 3 {
                buf.resize(len, 0);
                r.read_exact(&mut buf[3..]).ok()?;
            }
            Some(head[2])
        }
    }
}

/// Writes `unit` in pieces a millisecond apart.
fn write_split(w: &mut TcpStream, unit: &[u8]) -> io::Result<()> {
    let piece = unit.len().div_ceil(3).max(1);
    for p in unit.chunks(piece) {
        w.write_all(p)?;
        w.flush()?;
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

/// Writes `unit` `copies` times, each in pieces with `split`.
fn forward(to: &mut TcpStream, unit: &[u8], copies: u32, split: bool) -> io::Result<()> {
    for _ in 0..copies {
        if split {
            write_split(to, unit)?;
        } else {
            to.write_all(unit)?;
        }
    }
    Ok(())
}

/// Shuts a replaced connection's two streams (its pumps stop forwarding).
fn close_both(a: &TcpStream, b: &TcpStream) {
    let _ = a.shutdown(Shutdown::Both);
    let _ = b.shutdown(Shutdown::Both);
}

fn live(sh: &Shared, generation: u64) -> bool {
    sh.generation.load(Ordering::SeqCst) == generation && !sh.stop.load(Ordering::SeqCst)
}

/// Controller to robot: where armed faults strike.
fn pump_to_robot(
    mut from: TcpStream,
    mut to: TcpStream,
    framing: Framing,
    generation: u64,
    sh: &Shared,
) {
    let mut buf = Vec::new();
    let mut dropping = 0u32;
    while let Some(kind) = next_unit(&mut from, framing, &mut buf) {
        if !live(sh, generation) {
            close_both(&from, &to);
            return;
        }
        let data = framing == Framing::Bytes || kind == DATA_PACKAGE;
        let fault = if data {
            lock(&sh.armed).pop_front()
        } else {
            None
        };
        let mut copies = 1;
        let mut split = false;
        match fault {
            Some(NetFault::DropStates(n)) => lock(&sh.to_client).drop += n,
            Some(NetFault::DropCommands(n)) => dropping += n,
            Some(NetFault::Delay(ms)) => match framing {
                Framing::Rtde => lock(&sh.to_client).delay_ms = ms,
                Framing::Bytes => {
                    sh.stats(|s| s.delayed += 1);
                    std::thread::sleep(Duration::from_millis(ms.into()));
                }
            },
            Some(NetFault::Duplicate) => {
                copies = 2;
                lock(&sh.to_client).duplicate = true;
                sh.stats(|s| s.duplicated += 1);
            }
            Some(NetFault::Split) => {
                split = true;
                lock(&sh.to_client).split = true;
                sh.stats(|s| s.split += 1);
            }
            Some(NetFault::Truncate) => match framing {
                Framing::Rtde => lock(&sh.to_client).truncate = true,
                Framing::Bytes => {
                    let half = buf.len() / 2;
                    let _ = to.write_all(&buf[..half]);
                    sh.stats(|s| s.truncated += 1);
                    sh.cut();
                    return;
                }
            },
            Some(NetFault::Cut { refuse }) => {
                sh.refuse.fetch_add(refuse, Ordering::SeqCst);
                sh.cut();
                return;
            }
            None => {}
        }
        if data && dropping > 0 {
            dropping -= 1;
            sh.stats(|s| s.dropped += 1);
            continue;
        }
        if forward(&mut to, &buf, copies, split).is_err() {
            return;
        }
    }
    // The client closed: close the robot's side too.
    if live(sh, generation) {
        let _ = to.shutdown(Shutdown::Write);
    }
}

/// Robot to controller: faults handed over by the other pump.
fn pump_to_client(
    mut from: TcpStream,
    mut to: TcpStream,
    framing: Framing,
    generation: u64,
    sh: &Shared,
) {
    let mut buf = Vec::new();
    while let Some(kind) = next_unit(&mut from, framing, &mut buf) {
        if !live(sh, generation) {
            close_both(&from, &to);
            return;
        }
        let data = framing == Framing::Bytes || kind == DATA_PACKAGE;
        let f = if data {
            let mut g = lock(&sh.to_client);
            if g.drop > 0 {
                // A drop uses up its count one package at a time; what else was handed over
                // meanwhile waits for the packages after it.
                g.drop -= 1;
                drop(g);
                sh.stats(|s| s.dropped += 1);
                continue;
            }
            std::mem::take(&mut *g)
        } else {
            ToClient::default()
        };
        if f.truncate {
            let half = (buf.len() / 2).max(1);
            let _ = to.write_all(&buf[..half]);
            sh.stats(|s| s.truncated += 1);
            sh.cut();
            return;
        }
        if f.delay_ms > 0 {
            sh.stats(|s| s.delayed += 1);
            std::thread::sleep(Duration::from_millis(f.delay_ms.into()));
            if !live(sh, generation) {
                return;
            }
        }
        let copies = if f.duplicate { 2 } else { 1 };
        if forward(&mut to, &buf, copies, f.split).is_err() {
            return;
        }
    }
    if live(sh, generation) {
        let _ = to.shutdown(Shutdown::Write);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An echo server that answers every line.
    fn echo() -> SocketAddr {
        let l = TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = l.local_addr().expect("addr");
        std::thread::spawn(move || {
            for c in l.incoming().flatten() {
                std::thread::spawn(move || {
                    let mut c = c;
                    let mut b = [0u8; 256];
                    while let Ok(n) = c.read(&mut b) {
                        if n == 0 || c.write_all(&b[..n]).is_err() {
                            break;
                        }
                    }
                });
            }
        });
        addr
    }

    fn roundtrip(addr: SocketAddr, msg: &[u8]) -> io::Result<Vec<u8>> {
        let mut c = TcpStream::connect(addr)?;
        c.set_read_timeout(Some(Duration::from_secs(2)))?;
        c.write_all(msg)?;
        let mut got = vec![0u8; msg.len()];
        c.read_exact(&mut got)?;
        Ok(got)
    }

    #[test]
    fn bytes_pass_unharmed_and_refused_connections_close_at_once() {
        let p = FaultProxy::spawn(echo(), Framing::Bytes).expect("proxy");
        assert_eq!(roundtrip(p.addr(), b"hello").expect("echo"), b"hello");
        p.arm(NetFault::Cut { refuse: 2 });
        assert!(roundtrip(p.addr(), b"a").is_err());
        assert!(roundtrip(p.addr(), b"b").is_err());
        assert_eq!(roundtrip(p.addr(), b"again").expect("echo"), b"again");
        let s = p.stats();
        assert_eq!(s.refused, 2);
        assert_eq!(s.connections, 2);
    }

    #[test]
    fn a_truncated_write_reaches_the_peer_half_and_cuts() {
        let l = TcpListener::bind("127.0.0.1:0").expect("bind");
        let up = l.local_addr().expect("addr");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            if let Some(Ok(mut c)) = l.incoming().next() {
                let mut got = Vec::new();
                let _ = c.read_to_end(&mut got);
                let _ = tx.send(got);
            }
        });
        let p = FaultProxy::spawn(up, Framing::Bytes).expect("proxy");
        p.arm(NetFault::Truncate);
        let mut c = TcpStream::connect(p.addr()).expect("connect");
        c.set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        c.write_all(b"12345678").expect("write");
        let got = rx.recv_timeout(Duration::from_secs(5)).expect("upstream");
        assert_eq!(got, b"1234", "half of the write, then the end");
        let mut rest = Vec::new();
        assert_eq!(c.read_to_end(&mut rest).map(|_| rest.len()).unwrap_or(0), 0);
        assert_eq!(p.stats().truncated, 1);
    }
}
