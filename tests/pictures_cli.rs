//! The operator's pictures: `cell run --sim --out DIR` writes a 3-D picture of each finished
//! bin, and `cell replay LOG --animate FILE` an animated GIF of a recorded run with one frame
//! per pack, unpack and model correction and one per safe stop and recovery, read from the log
//! alone.

use std::process::Command;

use controller::io::DecisionKind;
use controller::record::{LogReader, LogRecord};

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cell-pictures-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn cell(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "cell {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn a_run_draws_its_bins_and_its_log_animates() {
    let out = scratch("bins");
    let log = scratch("run.log");
    let (o, l) = (out.to_str().unwrap(), log.to_str().unwrap());
    cell(&["run", "--sim", "--bins", "1", "--out", o, "--record", l]);

    // The picture: a PNG whose bin area shows the boxes' colours (not only background).
    let png = tiny_skia::Pixmap::load_png(out.join("bin-000.png")).expect("a PNG");
    assert!(png.width() >= 420 && png.height() >= 400);
    let coloured = png
        .pixels()
        .iter()
        .filter(|p| {
            let (r, g, b) = (p.red(), p.green(), p.blue());
            r.max(g).max(b) - r.min(g).min(b) > 60
        })
        .count();
    assert!(
        coloured > (png.width() * png.height() / 10) as usize,
        "{coloured} coloured pixels"
    );

    // What the animation should show, counted from the log independently.
    let bytes = std::fs::read(&log).unwrap();
    let mut r = LogReader::open(std::io::Cursor::new(&bytes)).unwrap();
    let (mut moves, mut transitions, mut last) = (0, 0, 0u8);
    while let Some(rec) = r.next_record().unwrap() {
        match rec {
            LogRecord::Decision { d, .. } => {
                moves += matches!(
                    d.kind,
                    DecisionKind::Pack
                        | DecisionKind::Unpack
                        | DecisionKind::Reconciled { moved: true }
                ) as usize;
            }
            LogRecord::Cycle(c) => {
                transitions += (c.interlock != last) as usize;
                last = c.interlock;
            }
            _ => {}
        }
    }
    assert!(moves > 10, "{moves} packs and unpacks");
    let gif_path = scratch("run.gif");
    let frames = scratch("frames");
    let said = cell(&[
        "replay",
        l,
        "--animate",
        gif_path.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    let want = moves + transitions;
    assert!(said.contains(&format!("{want} frames")), "{said}");
    // The GIF decodes to that many frames within its screen (after the first, each stores
    // only the rectangle that changed).
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts
        .read_info(std::fs::File::open(&gif_path).unwrap())
        .unwrap();
    let (w, h) = (dec.width(), dec.height());
    let mut n = 0;
    while let Some(f) = dec.read_next_frame().unwrap() {
        assert!(f.left + f.width <= w && f.top + f.height <= h);
        if n == 0 {
            assert_eq!((f.width, f.height), (w, h));
        }
        n += 1;
    }
    assert_eq!(n, want);
    assert_eq!(std::fs::read_dir(&frames).unwrap().count(), want);
}

#[test]
fn a_log_that_is_not_one_is_refused() {
    let bad = scratch("bad.log");
    std::fs::write(&bad, b"not a cycle log at all").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["replay", bad.to_str().unwrap(), "--animate"])
        .arg(scratch("bad.gif"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.log"));
    assert!(!scratch("bad.gif").exists());
}
