//! The live status page in a real browser: headless Chromium (Debian's `chromium`, installed by
//! `scripts/setup.d/50-chromium.sh`) loads the page of `cell run --sim --status`, and the
//! rendered page shows the bin's picture and the run's utilization. The screenshot is written
//! to `status-page.png` under the test's target folder and its path printed.

#[path = "support/status_run.rs"]
mod status_run;
#[path = "support/python.rs"]
#[allow(dead_code)]
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `CELL_CHROMIUM`, or Chromium where Debian puts it; `None` (skipped, and said so) for a
/// plain `cargo test` without it, a failure naming the set-up step under CI / scripts/test.sh.
fn chromium() -> Option<PathBuf> {
    let named = std::env::var_os("CELL_CHROMIUM").map(PathBuf::from);
    let found = named
        .into_iter()
        .chain(["/usr/bin/chromium", "/usr/bin/chromium-browser"].map(PathBuf::from))
        .find(|p| p.is_file());
    if found.is_none() {
        assert!(
            std::env::var_os("CI").is_none() && std::env::var_os("CELL_REQUIRE_ORACLES").is_none(),
            "no Chromium: run scripts/setup.d/50-chromium.sh (or set CELL_CHROMIUM)"
        );
        support::skipped("no Chromium (scripts/setup.d/50-chromium.sh)");
    }
    found
}

/// Runs headless Chromium with `args`; killed after 90 s (a hang is a failure, not a wait).
fn headless(chrome: &Path, profile: &Path, args: &[&str]) -> Output {
    let child = Command::new(chrome)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting Chromium");
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(Duration::from_secs(90)) {
        Ok(out) => out.expect("Chromium's output"),
        Err(_) => {
            let _ = Command::new("kill").arg("-9").arg(pid.to_string()).status();
            panic!("Chromium did not finish within 90 s: {args:?}");
        }
    }
}

#[test]
fn headless_chromium_renders_the_bin_and_its_utilization() {
    let Some(chrome) = chromium() else { return };
    let (_child, mut lines, addr) = status_run::start(240);
    // The run's own figures, once it is over (the page then stays as it ends).
    let mut bin = None;
    for l in lines.by_ref() {
        let v: serde_json::Value = serde_json::from_str(&l.unwrap()).unwrap();
        if v.get("summary").is_some() {
            break;
        }
        bin = Some(v);
    }
    let uti = bin.expect("a bin line")["uti"].as_f64().unwrap();
    let url = format!("http://{addr}/");
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("status-browser");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let profile = dir.join("profile");

    // The DOM as Chromium built it: the picture, the figures and the bin's utilization.
    let dom = headless(&chrome, &profile, &["--dump-dom", &url]);
    let dom = String::from_utf8_lossy(&dom.stdout).into_owned();
    assert!(dom.contains("<img id=\"bin\" src=\"/bin.png\""), "{dom}");
    assert!(
        dom.contains(&format!("<td>{uti:.3}</td>")),
        "{uti:.3} in {dom}"
    );
    assert!(dom.contains("<td id=\"interlock\">none</td>"), "{dom}");

    // The screenshot: the picture was fetched and drawn (coloured boxes), not a broken image.
    let shot = dir.join("status-page.png");
    let started = Instant::now();
    headless(
        &chrome,
        &profile,
        &[
            "--window-size=1000,1100",
            &format!("--screenshot={}", shot.display()),
            &url,
        ],
    );
    let png = tiny_skia::Pixmap::load_png(&shot)
        .unwrap_or_else(|e| panic!("screenshot {}: {e}", shot.display()));
    let coloured = png
        .pixels()
        .iter()
        .filter(|p| {
            let c = p.demultiply();
            let (hi, lo) = (
                c.red().max(c.green()).max(c.blue()),
                c.red().min(c.green()).min(c.blue()),
            );
            hi - lo > 60
        })
        .count();
    println!(
        "status page screenshot: {} ({} x {}, {coloured} coloured pixels, {:.1} s)",
        shot.display(),
        png.width(),
        png.height(),
        started.elapsed().as_secs_f64()
    );
    // The bin picture is about 570 × 590 pixels, most of it boxes; text and links are a few
    // hundred coloured pixels at most.
    assert!(
        coloured > 30_000,
        "only {coloured} coloured pixels: the bin picture did not render ({})",
        shot.display()
    );
}
