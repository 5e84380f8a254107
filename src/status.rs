//! The live status page and metrics of a running cell (`--status ADDR`, `[status] listen`):
//! read-only HTTP (tiny_http) on its own thread. Its figures come from the cycle log's records,
//! seen on the logger thread ([`controller::logger::Tap`]): the control thread neither runs
//! this code nor waits for it.
//!
//! - `/`: a page that refreshes itself every second: the current bin in 3-D with the buffer,
//!   the item on the conveyor, the arm's phase, the interlock and the last safe stop, the bins'
//!   utilization so far.
//! - `/bin.png`: that picture.
//! - `/metrics`: Prometheus text format.
//! - `/healthz`: 200 while cycles keep coming (the last within 2 s), 503 otherwise.
//!
//! Any other path is 404, any other method 405; nothing changes the cell's state.

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use controller::interlock::Interlock;
use controller::io::DecisionKind;
use controller::logger::Tap;
use controller::record::LogRecord;
use controller::runner::CycleTiming;
use planner::geometry::BinDims;
use planner::geometry::Item;

use crate::pictures::BinModel;

/// Bucket bounds (s) of the planner decision-time histogram.
const DECISION_BUCKETS: [f64; 8] = [0.001, 0.005, 0.01, 0.05, 0.1, 0.5, 1.0, 5.0];

/// Everything the page and the metrics show, as the records tell it.
#[derive(Default)]
struct Status {
    cycles: u64,
    tick: u64,
    phase: u8,
    interlock: u8,
    missed_packets: u64,
    stops: [u64; Interlock::ALL.len() + 1],
    last_stop: Option<(u64, u8)>,
    recoveries: u64,
    packed: u64,
    unpacked: u64,
    bins_done: u64,
    /// Per bin: items packed when it closed, utilization then.
    bins: Vec<(u32, f64)>,
    model: BinModel,
    on_conveyor: Option<Item>,
    camera_age_ticks: Option<u64>,
    bin_frames: u64,
    /// Plan request id → tick asked.
    asked: Vec<(u32, u64)>,
    /// Decision times (ticks): counts per bucket of [`DECISION_BUCKETS`], count and sum.
    decision_buckets: [u64; DECISION_BUCKETS.len()],
    decisions: u64,
    decision_ticks: u64,
    last_cycle: Option<Instant>,
    /// Items that fell from the gripper (the controller's `Lost` reports).
    dropped: u64,
    /// Items cleared to the reject lane when a bin was full (the buffer and the item at the
    /// pick position then).
    cleared: u64,
    /// The control thread's own timing (shared atomics, not records).
    timing: Arc<CycleTiming>,
}

/// The record side: what the logger thread calls.
struct Tracker {
    status: Arc<Mutex<Status>>,
    dims: BinDims,
    period_s: f64,
}

impl Tracker {
    fn see(&mut self, r: &LogRecord) {
        let Ok(mut s) = self.status.lock() else {
            return;
        };
        match r {
            LogRecord::Cycle(c) => {
                s.cycles += 1;
                s.tick = c.tick;
                s.phase = c.phase;
                s.missed_packets = u64::from(c.missed);
                if c.interlock != s.interlock {
                    if c.interlock != 0 {
                        let k = usize::from(c.interlock).min(Interlock::ALL.len());
                        s.stops[k] += 1;
                        s.last_stop = Some((c.tick, c.interlock));
                    } else {
                        s.recoveries += 1;
                    }
                    s.interlock = c.interlock;
                }
                if u64::from(c.bins_done) > s.bins_done {
                    s.bins_done = u64::from(c.bins_done);
                }
                // A `Lost` report: the item went to the reject lane.
                if c.plan_kind == 5 {
                    s.dropped += 1;
                }
                if c.plan_kind != 0 && s.asked.len() < 64 {
                    let (id, tick) = (c.plan_args[0], c.tick);
                    s.asked.push((id, tick));
                }
                s.last_cycle = Some(Instant::now());
            }
            LogRecord::Bin { tick, obs, .. } => {
                s.bin_frames += 1;
                s.camera_age_ticks = Some(tick.saturating_sub(obs.captured));
            }
            LogRecord::Item { obs, .. } => s.on_conveyor = Some(obs.item),
            LogRecord::Decision { tick, d } => {
                if let Some(k) = s.asked.iter().position(|(id, _)| *id == d.id) {
                    let (_, at) = s.asked.swap_remove(k);
                    let t = tick.saturating_sub(at);
                    let secs = t as f64 * self.period_s;
                    for (n, b) in s.decision_buckets.iter_mut().zip(DECISION_BUCKETS) {
                        *n += u64::from(secs <= b);
                    }
                    s.decisions += 1;
                    s.decision_ticks += t;
                }
                if let DecisionKind::BinStarted { .. } = d.kind {
                    if !s.model.boxes.is_empty() {
                        let done = (s.model.boxes.len() as u32, s.model.utilization(self.dims));
                        s.bins.push(done);
                    }
                }
                match d.kind {
                    DecisionKind::Pack => {
                        s.packed += 1;
                        s.on_conveyor = None;
                    }
                    DecisionKind::BinFull => {
                        let left = s.model.buffer.len() as u64 + u64::from(s.on_conveyor.is_some());
                        s.cleared += left;
                        s.on_conveyor = None;
                    }
                    DecisionKind::Unpack => s.unpacked += 1,
                    _ => {}
                }
                s.model.apply(d);
            }
        }
    }
}

/// The running status server. Dropping it stops the server thread.
pub struct StatusServer {
    pub addr: SocketAddr,
    /// Give it to the control loop's runner (`Runner::time_cycles`) for the cycle overrun
    /// figures.
    pub timing: Arc<CycleTiming>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for StatusServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Starts serving on `addr`; returns the server and the tap that feeds it. A non-loopback
/// address is served (it was named explicitly) with a warning.
pub fn start(
    addr: SocketAddr,
    dims: BinDims,
    period_s: f64,
    title: String,
) -> anyhow::Result<(StatusServer, Tap)> {
    if !addr.ip().is_loopback() {
        log::warn!(
            "status page on {addr}, beyond this machine: it is read-only, but anyone who can \
             reach the address sees the cell's state"
        );
    }
    let server =
        tiny_http::Server::http(addr).map_err(|e| anyhow::anyhow!("status page on {addr}: {e}"))?;
    let bound = server
        .server_addr()
        .to_ip()
        .ok_or_else(|| anyhow::anyhow!("status page on {addr}: not an IP address"))?;
    let timing = Arc::new(CycleTiming::default());
    let status = Arc::new(Mutex::new(Status {
        timing: timing.clone(),
        ..Status::default()
    }));
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let (status, stop) = (status.clone(), stop.clone());
        std::thread::Builder::new()
            .name("status".into())
            .spawn(move || serve(server, status, stop, dims, period_s, title))?
    };
    let mut tracker = Tracker {
        status,
        dims,
        period_s,
    };
    let tap: Tap = Box::new(move |r| tracker.see(r));
    Ok((
        StatusServer {
            addr: bound,
            timing,
            stop,
            thread: Some(thread),
        },
        tap,
    ))
}

fn serve(
    server: tiny_http::Server,
    status: Arc<Mutex<Status>>,
    stop: Arc<AtomicBool>,
    dims: BinDims,
    period_s: f64,
    title: String,
) {
    while !stop.load(Ordering::Relaxed) {
        let req = match server.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(r)) => r,
            Ok(None) => continue,
            Err(e) => {
                log::warn!("status page: {e}");
                continue;
            }
        };
        let response = answer(&req, &status, dims, period_s, &title);
        if let Err(e) = req.respond(response) {
            log::debug!("status page: answering: {e}");
        }
    }
}

type Answer = tiny_http::Response<std::io::Cursor<Vec<u8>>>;

fn reply(code: u16, kind: &str, body: Vec<u8>) -> Answer {
    let mut r = tiny_http::Response::from_data(body).with_status_code(code);
    if let Ok(h) = tiny_http::Header::from_bytes(&b"Content-Type"[..], kind.as_bytes()) {
        r.add_header(h);
    }
    if let Ok(h) = tiny_http::Header::from_bytes(&b"Cache-Control"[..], &b"no-store"[..]) {
        r.add_header(h);
    }
    r
}

fn answer(
    req: &tiny_http::Request,
    status: &Mutex<Status>,
    dims: BinDims,
    period_s: f64,
    title: &str,
) -> Answer {
    const TEXT: &str = "text/plain; charset=utf-8";
    if *req.method() != tiny_http::Method::Get && *req.method() != tiny_http::Method::Head {
        return reply(405, TEXT, b"read-only: GET only\n".to_vec());
    }
    let Ok(s) = status.lock() else {
        return reply(500, TEXT, b"status unavailable\n".to_vec());
    };
    let path = req.url().split('?').next().unwrap_or("");
    match path {
        "/healthz" => {
            let fresh = s
                .last_cycle
                .is_some_and(|t| t.elapsed() < Duration::from_secs(2));
            if fresh {
                reply(200, TEXT, b"ok\n".to_vec())
            } else {
                reply(503, TEXT, b"no control cycle in the last 2 s\n".to_vec())
            }
        }
        "/metrics" => reply(
            200,
            "text/plain; version=0.0.4; charset=utf-8",
            metrics(&s, dims, period_s).into_bytes(),
        ),
        "/bin.png" => {
            // Drawn after the lock is let go: the logger thread waits on it for every record.
            let (model, tick) = (s.model.clone(), s.tick);
            drop(s);
            png_answer(&model, dims, tick, period_s)
        }
        "/" => reply(
            200,
            "text/html; charset=utf-8",
            page(&s, dims, period_s, title).into_bytes(),
        ),
        _ => reply(
            404,
            TEXT,
            b"not found: / /metrics /healthz /bin.png\n".to_vec(),
        ),
    }
}

fn png_answer(model: &BinModel, dims: BinDims, tick: u64, period_s: f64) -> Answer {
    const TEXT: &str = "text/plain; charset=utf-8";
    match model
        .frame(dims, None, "", None, tick, period_s)
        .and_then(|p| {
            p.encode_png()
                .map_err(|e| anyhow::anyhow!("encoding a PNG: {e}"))
        }) {
        Ok(png) => reply(200, "image/png", png),
        Err(e) => reply(500, TEXT, format!("{e}\n").into_bytes()),
    }
}

fn interlock_name(code: u8) -> &'static str {
    Interlock::from_code(code).map_or("none", Interlock::name)
}

fn phase_name(code: u8) -> &'static str {
    const NAMES: [&str; 11] = [
        "startup",
        "new-bin",
        "observe",
        "decide",
        "fetch",
        "move",
        "clear",
        "exchange",
        "stopped",
        "finished",
        "reconcile",
    ];
    NAMES.get(usize::from(code)).copied().unwrap_or("unknown")
}

fn metrics(s: &Status, dims: BinDims, period_s: f64) -> String {
    let mut m = String::new();
    let mut counter = |name: &str, help: &str, v: f64| {
        let _ = writeln!(m, "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}");
    };
    counter("cell_cycles_total", "Control cycles run.", s.cycles as f64);
    counter(
        "cell_rtde_missed_packets_total",
        "RTDE state packets that did not arrive in time.",
        s.missed_packets as f64,
    );
    counter(
        "cell_items_packed_total",
        "Pack decisions carried out (items from the buffer included).",
        s.packed as f64,
    );
    counter(
        "cell_items_unpacked_total",
        "Items moved from the bin to the buffer.",
        s.unpacked as f64,
    );
    counter("cell_bins_done_total", "Bins finished.", s.bins_done as f64);
    counter(
        "cell_items_rejected_total",
        "Items sent to the reject lane: fallen from the gripper, or left over when a bin was full.",
        (s.dropped + s.cleared) as f64,
    );
    counter(
        "cell_items_dropped_total",
        "Items that fell from the gripper (to the reject lane).",
        s.dropped as f64,
    );
    let t = &s.timing;
    counter(
        "cell_cycle_overruns_total",
        "Control cycles whose work (inputs in hand to outputs written) took longer than the period.",
        t.overruns.load(Ordering::Relaxed) as f64,
    );
    counter(
        "cell_cycles_timed_total",
        "Control cycles timed for the overrun count.",
        t.cycles.load(Ordering::Relaxed) as f64,
    );
    counter(
        "cell_recoveries_total",
        "Safe stops the cell resumed from.",
        s.recoveries as f64,
    );
    counter(
        "cell_bin_frames_total",
        "Bin camera frames seen.",
        s.bin_frames as f64,
    );
    let _ = writeln!(
        m,
        "# HELP cell_safe_stops_total Safe stops, by interlock.\n# TYPE cell_safe_stops_total counter"
    );
    for i in Interlock::ALL {
        let _ = writeln!(
            m,
            "cell_safe_stops_total{{interlock=\"{}\"}} {}",
            i.name(),
            s.stops[usize::from(i.code()).min(Interlock::ALL.len())]
        );
    }
    let _ = writeln!(
        m,
        "# HELP cell_bin_utilization Packed volume over the bin's (the current bin is the last).\n# TYPE cell_bin_utilization gauge"
    );
    for (k, (_, u)) in s.bins.iter().enumerate() {
        let _ = writeln!(m, "cell_bin_utilization{{bin=\"{k}\"}} {u:.4}");
    }
    let _ = writeln!(
        m,
        "cell_bin_utilization{{bin=\"{}\"}} {:.4}",
        s.bins.len(),
        s.model.utilization(dims)
    );
    let _ = writeln!(
        m,
        "# HELP cell_camera_frame_age_seconds Age of the last bin frame when it reached the controller.\n# TYPE cell_camera_frame_age_seconds gauge\ncell_camera_frame_age_seconds {}",
        s.camera_age_ticks.map_or(0.0, |t| t as f64 * period_s)
    );
    let _ = writeln!(
        m,
        "# HELP cell_cycle_work_max_seconds The longest control cycle's work so far.\n# TYPE cell_cycle_work_max_seconds gauge\ncell_cycle_work_max_seconds {}",
        s.timing.max_ns.load(Ordering::Relaxed) as f64 * 1e-9
    );
    let _ = writeln!(
        m,
        "# HELP cell_interlock Active interlock (0: none).\n# TYPE cell_interlock gauge\ncell_interlock {}",
        s.interlock
    );
    let _ = writeln!(
        m,
        "# HELP cell_planner_decision_seconds Time from a plan request to its decision.\n# TYPE cell_planner_decision_seconds histogram"
    );
    for (b, n) in DECISION_BUCKETS.iter().zip(s.decision_buckets) {
        let _ = writeln!(m, "cell_planner_decision_seconds_bucket{{le=\"{b}\"}} {n}");
    }
    let _ = writeln!(
        m,
        "cell_planner_decision_seconds_bucket{{le=\"+Inf\"}} {}\ncell_planner_decision_seconds_sum {}\ncell_planner_decision_seconds_count {}",
        s.decisions,
        s.decision_ticks as f64 * period_s,
        s.decisions
    );
    m
}

fn page(s: &Status, dims: BinDims, period_s: f64, title: &str) -> String {
    let stop = match s.last_stop {
        Some((tick, code)) => format!(
            "{} at {:.1} s{}",
            interlock_name(code),
            tick as f64 * period_s,
            if s.interlock == 0 { " (resumed)" } else { "" }
        ),
        None => "none".into(),
    };
    let item = s.on_conveyor.map_or("none".to_string(), |i| {
        format!("{} × {} × {} cells", i.l, i.w, i.h)
    });
    let mut bins = String::new();
    for (k, (n, u)) in s.bins.iter().enumerate() {
        let _ = write!(bins, "<tr><td>{k}</td><td>{n}</td><td>{u:.3}</td></tr>");
    }
    // Once every bin is done the last one is no longer the one being packed.
    let now = if phase_name(s.phase) == "finished" {
        ""
    } else {
        " (now)"
    };
    let _ = write!(
        bins,
        "<tr><td>{}{now}</td><td>{}</td><td>{:.3}</td></tr>",
        s.bins.len(),
        s.model.boxes.len(),
        s.model.utilization(dims)
    );
    let alarm = if s.interlock != 0 {
        format!(
            "<p class=stop>SAFE STOP: {}</p>",
            interlock_name(s.interlock)
        )
    } else {
        String::new()
    };
    format!(
        "<!doctype html><html><head><meta charset=utf-8><meta http-equiv=refresh content=1>\
         <title>cell status</title><style>body{{font-family:sans-serif;margin:1em}}\
         td,th{{padding:2px 10px;text-align:left}}.stop{{color:#c00;font-weight:bold}}</style>\
         </head><body><h1>Packing cell: {title}</h1>{alarm}\
         <p><img id=bin src=\"/bin.png\" alt=\"the current bin in 3-D\"></p>\
         <table id=figures>\
         <tr><th>time</th><td>{:.1} s ({} cycles)</td></tr>\
         <tr><th>phase</th><td id=phase>{}</td></tr>\
         <tr><th>interlock</th><td id=interlock>{}</td></tr>\
         <tr><th>last safe stop</th><td>{stop}</td></tr>\
         <tr><th>item on the conveyor</th><td>{item}</td></tr>\
         <tr><th>buffer</th><td>{} of the items</td></tr>\
         <tr><th>packed / unpacked</th><td>{} / {}</td></tr>\
         <tr><th>bins done</th><td>{}</td></tr></table>\
         <h2>Bins</h2><table id=bins><tr><th>bin</th><th>items</th><th>utilization</th></tr>{bins}</table>\
         <p><a href=\"/metrics\">metrics</a> · <a href=\"/healthz\">health</a></p></body></html>",
        s.tick as f64 * period_s,
        s.cycles,
        phase_name(s.phase),
        interlock_name(s.interlock),
        s.model.buffer.len(),
        s.packed,
        s.unpacked,
        s.bins_done,
    )
}
