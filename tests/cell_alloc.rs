//! Allocation-free: a counting global allocator, per thread. After warm-up the control thread
//! allocates nothing over 10⁵ steps of a simulated run that packs, unpacks and repacks.

#[path = "cell_support/mod.rs"]
mod cell_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the thread-local cells
// use const initialisers, so touching them never allocates or recurses into the allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` came from `System.alloc` with layout `l`.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        // SAFETY: `p` came from this allocator with layout `l`.
        unsafe { System.realloc(p, l, n) }
    }
}

fn note() {
    let _ = COUNTING.try_with(|c| {
        if c.get() {
            let n = COUNT.try_with(|n| {
                n.set(n.get() + 1);
                n.get()
            });
            // Where the first few come from (counting is off meanwhile: the capture allocates).
            if n.is_ok_and(|n| n <= 3) {
                c.set(false);
                eprintln!(
                    "allocation on the control thread:\n{}",
                    std::backtrace::Backtrace::force_capture()
                );
                c.set(true);
            }
        }
    });
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Requests a client throws at the status page while the cell runs: garbage bytes, a header
/// of 200 kB, a request sent a byte at a time, connections held open and never used, and
/// floods of the real endpoints (the picture is the most work). Returns the answers' status
/// codes (0: the server closed the connection without one).
fn hammer(
    addr: std::net::SocketAddr,
    stop: &std::sync::atomic::AtomicBool,
    answered: &std::sync::atomic::AtomicUsize,
    seed: u64,
) -> Vec<u16> {
    use rand::{Rng, SeedableRng};
    use std::io::{Read, Write};
    use std::net::TcpStream;
    use std::time::Duration;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut codes = Vec::new();
    let mut held = Vec::new();
    let exchange = |req: &[u8], trickle: bool| -> Option<u16> {
        let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(3))).ok()?;
        s.set_write_timeout(Some(Duration::from_secs(3))).ok()?;
        if trickle {
            for b in req {
                s.write_all(&[*b]).ok()?;
                std::thread::sleep(Duration::from_millis(2));
            }
        } else {
            // The server may answer and close before a long request is all written.
            let _ = s.write_all(req);
        }
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out);
        let text = String::from_utf8_lossy(&out);
        Some(
            text.split_whitespace()
                .nth(1)
                .and_then(|c| c.parse().ok())
                .unwrap_or(0),
        )
    };
    let mut k = 0u32;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let req: Vec<u8> = match k % 6 {
            // Garbage, ended as a request head ends (so it is answered, not left to time out;
            // the held connections below are the clients that never finish).
            0 => (0..rng.random_range(1..600))
                .map(|_| rng.random())
                .chain(*b"\r\n\r\n")
                .collect(),
            1 => format!(
                "GET / HTTP/1.1\r\nHost: x\r\nX-Long: {}\r\nConnection: close\r\n\r\n",
                "a".repeat(200_000)
            )
            .into_bytes(),
            2 => b"GET /metrics HTTP/1.0\r\nHost: x\r\n\r\n".to_vec(),
            3 => b"GET /bin.png HTTP/1.0\r\n\r\n".to_vec(),
            4 => b"DELETE /healthz HTTP/1.1\r\nConnection: close\r\n\r\n".to_vec(),
            _ => {
                if held.len() < 8 {
                    if let Ok(s) = TcpStream::connect(addr) {
                        held.push(s);
                    }
                }
                b"GET /x?a=%%%00 HTTP/1.0\r\n\r\n".to_vec()
            }
        };
        // A byte every 2 ms: only the short requests (a 200 kB head would take 400 s).
        let trickle = k % 25 == 2 && req.len() < 1024;
        if let Some(c) = exchange(&req, trickle) {
            codes.push(c);
            answered.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        k += 1;
    }
    codes
}

#[test]
fn the_control_thread_allocates_nothing_after_warm_up() {
    use sim_hw::cell::session::SimSession;
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let spec = cell_support::spec(3, 2, 2, 60);
    // With the status server on (the real one of `--status`, on the logger thread's tap) and
    // clients throwing bad requests at it all the while: the records cross to the logger
    // without an allocation on this thread, and nothing the web side does reaches it.
    let (server, tap) = cell::status::start(
        "127.0.0.1:0".parse().unwrap(),
        planner::geometry::BinDims::STANDARD,
        spec.controller.period_s,
        "allocation test".into(),
    )
    .unwrap();
    let addr = server.addr;
    let mut s = SimSession::start_tapped(spec, None, Some(tap)).unwrap();
    s.runner.time_cycles(server.timing.clone());
    let warm_up = 3_000;
    let steps = 100_000;
    for _ in 0..warm_up {
        s.cycle();
    }
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let answered = std::sync::Arc::new(AtomicUsize::new(0));
    let clients: Vec<_> = (0..2)
        .map(|k| {
            let (stop, answered) = (stop.clone(), answered.clone());
            std::thread::spawn(move || hammer(addr, &stop, &answered, k))
        })
        .collect();
    COUNTING.with(|c| c.set(true));
    let mut unpack_ticks = 0u32;
    let mut repack_ticks = 0u32;
    // At least `steps` cycles, and on until the clients have had 40 requests answered (the
    // cycles are fast and a trickled or 200 kB request slow, so how many land in `steps`
    // cycles depends on the machine), at most ten times as many cycles.
    let mut cycles = 0usize;
    while cycles < steps || (answered.load(Ordering::Relaxed) < 40 && cycles < 10 * steps) {
        cycles += 1;
        s.cycle();
        let c = s.controller();
        if let Some(t) = c.task() {
            match t.kind {
                controller::step::TaskKind::Unpack => unpack_ticks += 1,
                // Picked from a buffer slot (the buffer lies at y < −0.2 in the simulated cell).
                controller::step::TaskKind::Pack if t.from[1] < -0.2 => repack_ticks += 1,
                _ => {}
            }
        }
    }
    COUNTING.with(|c| c.set(false));
    stop.store(true, Ordering::Relaxed);
    let codes: Vec<u16> = clients
        .into_iter()
        .flat_map(|c| c.join().expect("a client thread"))
        .collect();
    let n = COUNT.with(|n| n.get());
    let t = &server.timing;
    println!(
        "{cycles} steps: {n} allocations, {unpack_ticks} unpacking ticks, {repack_ticks} repacking ticks; \
         {} requests thrown at the status page; cycle work max {:.3} ms, {} of {} over the period",
        codes.len(),
        t.max_ns.load(Ordering::Relaxed) as f64 * 1e-6,
        t.overruns.load(Ordering::Relaxed),
        t.cycles.load(Ordering::Relaxed),
    );
    assert!(unpack_ticks > 0, "the window unpacks");
    assert!(repack_ticks > 0, "the window repacks from the buffer");
    assert_eq!(n, 0, "allocations on the control thread");
    assert_eq!(
        t.cycles.load(Ordering::Relaxed),
        (warm_up + cycles) as u64,
        "every cycle timed"
    );
    // The clients were answered all along: 200s for the real pages, 4xx for the rest.
    assert!(codes.len() >= 40, "only {} requests", codes.len());
    assert!(
        codes
            .iter()
            .all(|&c| c == 0 || c == 200 || (400..500).contains(&c)),
        "{codes:?}"
    );
    assert!(codes.contains(&200) && codes.iter().any(|c| (400..500).contains(c)));
    s.finish_log().unwrap();
    // And the page saw the run: its cycle count is the records the tap was given.
    let mut m = String::new();
    {
        use std::io::{Read, Write};
        let mut c = std::net::TcpStream::connect(addr).unwrap();
        c.write_all(b"GET /metrics HTTP/1.0\r\n\r\n").unwrap();
        c.read_to_string(&mut m).unwrap();
    }
    let cycles: f64 = m
        .lines()
        .find_map(|l| l.strip_prefix("cell_cycles_total "))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("cycles in {m}"));
    assert!(cycles > steps as f64, "the tap saw {cycles} cycles");
}
