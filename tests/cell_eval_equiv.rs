//! With no noise and no faults, `cell run --sim` packs each bin exactly as `cell eval` plays
//! the same policy on the same sequences.

fn json_lines(out: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(out)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Runs `cell eval` and `cell run --sim` on the same `bins` sequences and checks the per-bin
/// means agree exactly; returns the run's unpack count.
fn sim_matches_eval(dataset: &str, policy: &str, buffer: &str, bins: usize, extra: &[&str]) -> f64 {
    let bin = env!("CARGO_BIN_EXE_cell");
    let n = bins.to_string();
    let common = ["--dataset", dataset, "--policy", policy, "--buffer", buffer];
    let eval = std::process::Command::new(bin)
        .args(["eval", "--limit", &n, "--json"])
        .args(common)
        .args(extra)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let run = std::process::Command::new(bin)
        .args(["run", "--sim", "--bins", &n, "--json"])
        .args(common)
        .args(extra)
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
    let e = e.iter().find(|v| v["policy"] == policy).expect("eval line");
    let runs: Vec<_> = r.iter().filter(|v| v.get("bin").is_some()).collect();
    let summary = &r.iter().find(|v| v.get("summary").is_some()).unwrap()["summary"];
    assert_eq!(runs.len(), bins);
    let mean = summary["mean_uti"].as_f64().unwrap();
    assert!(
        (mean - e["uti"].as_f64().unwrap()).abs() < 1e-12,
        "{policy}: run {mean} vs eval {e}"
    );
    let items = summary["items_packed"].as_f64().unwrap();
    assert!((items - bins as f64 * e["num"].as_f64().unwrap()).abs() < 1e-9);
    let unpacks: f64 = runs.iter().map(|b| b["unpacks"].as_f64().unwrap()).sum();
    assert!((unpacks - bins as f64 * e["unpacks"].as_f64().unwrap()).abs() < 1e-9);
    assert_eq!(summary["safe_stops"], 0);
    unpacks
}

#[test]
fn cell_run_sim_matches_cell_eval() {
    sim_matches_eval("data1", "first-fit", "2", 3, &["--unpack", "greedy"]);
}

/// PUN is the cell's policy: the planner thread runs the embedded model through tract on the
/// online bin model, under the masks the model was trained with, and packs, unpacks and repacks
/// each bin exactly as `cell eval --policy pun` does.
#[test]
fn cell_run_sim_with_pun_matches_cell_eval() {
    let unpacks = sim_matches_eval("data2", "pun", "2", 2, &[]);
    assert!(unpacks > 0.0, "the PUN run unpacks");
}

/// PUN with the lookahead (`pun-search`) plays the cell as it plays `cell eval`, with swaps (the
/// default) and without.
#[test]
fn cell_run_sim_with_pun_search_matches_cell_eval() {
    let unpacks = sim_matches_eval("data3", "pun-search", "2", 2, &[]);
    // The same with stuck-only unpacking. Both unpack, and differently: the swap setting reaches
    // the cell's planner. (With the cut sets' chain budget the stuck-only run rescues more
    // stuck items by unpacking, so it may unpack more than the run that swaps.)
    let stuck_only = sim_matches_eval("data3", "pun-search", "2", 2, &["--no-swaps"]);
    assert!(
        unpacks > 0.0 && stuck_only > 0.0 && unpacks != stuck_only,
        "the run swaps: {unpacks} unpacks, {stuck_only} without swaps"
    );
}
