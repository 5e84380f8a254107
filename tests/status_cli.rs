//! The live status page: `cell run --sim --status 127.0.0.1:0` serves `/metrics`, `/healthz`,
//! `/` and `/bin.png`; its figures agree with the run's own JSON lines; it answers bad requests
//! with 4xx and keeps serving; a slow client does not hold it up.

#[path = "support/status_run.rs"]
mod status_run;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

/// One raw HTTP exchange: the status code and the body.
fn http(addr: SocketAddr, request: &[u8]) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(request).unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out);
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = out
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(Vec::new(), |k| out[k + 4..].to_vec());
    (code, body)
}

/// A GET as HTTP/1.0, so the body comes whole (not in chunks).
fn get(addr: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    http(
        addr,
        format!("GET {path} HTTP/1.0\r\nHost: x\r\n\r\n").as_bytes(),
    )
}

/// The value of the first metrics line that starts with `name` (labels included).
fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{name} in\n{text}"))
}

#[test]
fn the_status_page_and_metrics_agree_with_the_run() {
    let (_child, mut lines, addr) = status_run::start(60);
    // Healthy while the control loop runs.
    let started = Instant::now();
    while get(addr, "/healthz").0 != 200 {
        assert!(started.elapsed() < Duration::from_secs(20), "never healthy");
        std::thread::sleep(Duration::from_millis(50));
    }
    // A client that connects and says nothing does not hold up the others.
    let _slow = TcpStream::connect(addr).unwrap();
    assert_eq!(get(addr, "/metrics").0, 200);
    // The run's own figures.
    let (mut bin, mut summary) = (None, None);
    for l in lines.by_ref() {
        let v: serde_json::Value = serde_json::from_str(&l.unwrap()).unwrap();
        if v.get("summary").is_some() {
            summary = Some(v["summary"].clone());
            break;
        }
        bin = Some(v);
    }
    let (bin, summary) = (bin.unwrap(), summary.unwrap());
    let (code, body) = get(addr, "/metrics");
    assert_eq!(code, 200);
    let m = String::from_utf8(body).unwrap();
    assert_eq!(metric(&m, "cell_bins_done_total"), 1.0);
    let uti = bin["uti"].as_f64().unwrap();
    let served = metric(&m, "cell_bin_utilization{bin=\"0\"}");
    assert!((served - uti).abs() < 1e-3, "{served} against {uti}");
    let stops: f64 = m
        .lines()
        .filter(|l| l.starts_with("cell_safe_stops_total{"))
        .map(|l| l.rsplit(' ').next().unwrap().parse::<f64>().unwrap())
        .sum();
    assert_eq!(stops, summary["safe_stops"].as_f64().unwrap());
    assert_eq!(
        metric(&m, "cell_items_unpacked_total"),
        bin["unpacks"].as_f64().unwrap()
    );
    assert!(metric(&m, "cell_items_packed_total") >= bin["items"].as_f64().unwrap());
    assert!(metric(&m, "cell_cycles_total") > 1000.0);
    // Items sent to the reject lane, as the ledger counted them.
    assert_eq!(
        metric(&m, "cell_items_rejected_total"),
        summary["rejected"].as_f64().unwrap()
    );
    // Every cycle's work was timed against the period; overruns are some of those.
    let timed = metric(&m, "cell_cycles_timed_total");
    assert!(timed >= metric(&m, "cell_cycles_total"), "{timed} timed");
    assert!(metric(&m, "cell_cycle_overruns_total") <= timed);
    let worst = metric(&m, "cell_cycle_work_max_seconds");
    assert!(worst > 0.0 && worst < 60.0, "{worst}");
    assert!(metric(&m, "cell_planner_decision_seconds_count") > 10.0);
    assert!(m.contains("# TYPE cell_planner_decision_seconds histogram"));
    // The page shows the bin and its utilization; the picture is a PNG.
    let (code, page) = get(addr, "/");
    let page = String::from_utf8(page).unwrap();
    assert_eq!(code, 200);
    assert!(page.contains("<img id=bin src=\"/bin.png\""), "{page}");
    assert!(page.contains(&format!("{uti:.3}")), "{page}");
    assert!(page.contains("http-equiv=refresh"));
    let (code, png) = get(addr, "/bin.png");
    assert_eq!(code, 200);
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // Read-only, and bad requests get 4xx answers without disturbing it.
    assert_eq!(
        http(
            addr,
            b"POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        )
        .0,
        405
    );
    assert_eq!(get(addr, "/reset").0, 404);
    let garbage = http(addr, b"\x00\x01 hello?\r\n\r\n").0;
    assert!(garbage == 0 || (400..500).contains(&garbage), "{garbage}");
    let long = format!(
        "GET / HTTP/1.1\r\nHost: x\r\nX-Long: {}\r\nConnection: close\r\n\r\n",
        "a".repeat(200_000)
    );
    let c = http(addr, long.as_bytes()).0;
    assert!(c == 0 || c == 200 || (400..500).contains(&c), "{c}");
    assert_eq!(get(addr, "/metrics").0, 200, "still serving");
    // The run is over: no cycle for 2 s makes the health check fail.
    std::thread::sleep(Duration::from_millis(2200));
    assert_eq!(get(addr, "/healthz").0, 503);
}
