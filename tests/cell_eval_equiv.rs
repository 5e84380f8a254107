//! With no noise and no faults, `cell run --sim` packs each bin exactly as `cell eval` plays
//! the same policy on the same sequences.

fn json_lines(out: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(out)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn cell_run_sim_matches_cell_eval() {
    let bin = env!("CARGO_BIN_EXE_cell");
    let common = [
        "--dataset",
        "data1",
        "--policy",
        "first-fit",
        "--buffer",
        "2",
    ];
    let eval = std::process::Command::new(bin)
        .args(["eval", "--limit", "3", "--unpack", "greedy", "--json"])
        .args(common)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let run = std::process::Command::new(bin)
        .args([
            "run", "--sim", "--bins", "3", "--unpack", "greedy", "--json",
        ])
        .args(common)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let e = json_lines(&eval.stdout);
    let r = json_lines(&run.stdout);
    let e = e
        .iter()
        .find(|v| v["policy"] == "first-fit")
        .expect("eval line");
    let bins: Vec<_> = r.iter().filter(|v| v.get("bin").is_some()).collect();
    let summary = &r.iter().find(|v| v.get("summary").is_some()).unwrap()["summary"];
    assert_eq!(bins.len(), 3);
    let mean = summary["mean_uti"].as_f64().unwrap();
    assert!(
        (mean - e["uti"].as_f64().unwrap()).abs() < 1e-12,
        "{mean} vs {e}"
    );
    let items = summary["items_packed"].as_f64().unwrap();
    assert!((items - 3.0 * e["num"].as_f64().unwrap()).abs() < 1e-9);
    let unpacks: f64 = bins.iter().map(|b| b["unpacks"].as_f64().unwrap()).sum();
    assert!((unpacks - 3.0 * e["unpacks"].as_f64().unwrap()).abs() < 1e-9);
    assert_eq!(summary["safe_stops"], 0);
}
