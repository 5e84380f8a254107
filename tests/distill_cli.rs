//! `cell distill` end to end on a tiny run: every round checkpoints, `--resume` continues where
//! the run stopped and only adds, a run is the same whatever the thread count, and a resume of
//! another run is refused.

use std::path::Path;
use std::process::Command;

fn distill(out: &Path, extra: &[&str], threads: &str) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .arg("distill")
        .args([
            "--dataset",
            "data2",
            "--buffer",
            "4",
            "--episodes",
            "3",
            "--held-back",
            "3",
            "--epochs",
            "2",
            "--teacher-share",
            "1.0,0.5",
            "--chain-nodes",
            "20",
            "--search-k",
            "4",
            "--init",
            "fresh",
            "--hidden",
            "16,16,16,16,16",
            "--conv",
            "2",
            "--out",
        ])
        .arg(out)
        .args(extra)
        .env("RAYON_NUM_THREADS", threads)
        .env("RUST_LOG", "warn")
        .output()
        .expect("cell runs");
    (
        o.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

fn state(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("state.json")).expect("state.json"))
        .expect("state is JSON")
}

#[test]
fn rounds_checkpoint_and_resume_continues_the_same_run() {
    let base = std::env::temp_dir().join(format!("cell-distill-{}", std::process::id()));
    let (a, b) = (base.join("a"), base.join("b"));
    let _ = std::fs::remove_dir_all(&base);
    // One round, then a resume to two.
    let (ok, log) = distill(&a, &["--rounds", "1"], "2");
    assert!(ok, "{log}");
    let s1 = state(&a);
    assert_eq!(s1["rounds_done"], 1, "{s1}");
    let labels1 = s1["history"][0]["labels"].as_u64().expect("labels");
    assert!(labels1 > 10, "{s1}");
    let bytes1 = std::fs::metadata(a.join("labels.bin"))
        .expect("labels.bin")
        .len();
    for f in [
        "net.ckpt",
        "round-1.onnx",
        "best.onnx",
        "curve.csv",
        "curve.png",
    ] {
        assert!(a.join(f).exists(), "{f} missing after a round");
    }
    let (ok, log) = distill(&a, &["--rounds", "2", "--resume"], "2");
    assert!(ok, "{log}");
    let s2 = state(&a);
    assert_eq!(s2["rounds_done"], 2);
    assert_eq!(
        s2["history"][0], s1["history"][0],
        "a resume keeps the rounds done"
    );
    let labels2 = s2["history"][1]["labels"].as_u64().expect("labels");
    assert!(labels2 > labels1, "the second round adds labels: {s2}");
    assert!(
        std::fs::metadata(a.join("labels.bin"))
            .expect("labels.bin")
            .len()
            > bytes1
    );
    // The same two rounds in one go, on one thread: the same labels, bit for bit.
    let (ok, log) = distill(&b, &["--rounds", "2"], "1");
    assert!(ok, "{log}");
    assert_eq!(
        std::fs::read(a.join("labels.bin")).expect("a"),
        std::fs::read(b.join("labels.bin")).expect("b"),
        "labels are reproducible for a seed, whatever the thread count and the interruption"
    );
    // A resume of a run with another seed is refused with a clear error.
    let (ok, log) = distill(&a, &["--rounds", "3", "--resume", "--seed", "9"], "2");
    assert!(!ok);
    assert!(log.contains("not this one"), "{log}");
    let _ = std::fs::remove_dir_all(&base);
}
