//! `cell eval` end to end: JSON lines, determinism whatever the thread count, clear errors.

use std::process::Command;

fn eval(args: &[&str], threads: &str) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cell"))
        .arg("eval")
        .args(args)
        .env("RAYON_NUM_THREADS", threads)
        .env("RUST_LOG", "warn")
        .output()
        .expect("cell runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn json_lines_have_the_documented_fields_and_ignore_thread_count() {
    let args = [
        "--policy",
        "random,first-fit,ems",
        "--dataset",
        "data1",
        "--limit",
        "60",
        "--seed",
        "5",
        "--buffer",
        "4",
        "--unpack",
        "random",
        "--json",
    ];
    let (ok1, one, err) = eval(&args, "1");
    assert!(ok1, "{err}");
    let (ok2, two, _) = eval(&args, "2");
    assert!(ok2);
    assert_eq!(one, two, "results depend on the thread count");
    let lines: Vec<serde_json::Value> = one
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON object per line"))
        .collect();
    assert_eq!(lines.len(), 3);
    for (v, name) in lines.iter().zip(["random", "first-fit", "ems"]) {
        assert_eq!(v["policy"], name);
        assert_eq!(v["dataset"], "data1");
        assert_eq!(v["n"], 60);
        let uti = v["uti"].as_f64().expect("uti");
        assert!((0.1..=1.0).contains(&uti), "{v}");
        assert!(v["num"].as_f64().expect("num") > 1.0);
        assert!(v["sta"].as_f64().expect("sta") > 0.0);
    }
}

#[test]
fn table_names_the_paper_figure() {
    let (ok, out, err) = eval(
        &["--policy", "floor", "--dataset", "data2", "--limit", "20"],
        "2",
    );
    assert!(ok, "{err}");
    assert!(out.contains("floor"), "{out}");
    assert!(
        out.contains("0.557"),
        "paper Table 1 DATA-2 floor figure missing: {out}"
    );
}

#[test]
fn bad_arguments_are_clear_errors() {
    let (ok, _, err) = eval(
        &["--policy", "best-fit", "--dataset", "data1", "--limit", "2"],
        "1",
    );
    assert!(!ok);
    assert!(err.contains("unknown policy \"best-fit\""), "{err}");
    let (ok, _, err) = eval(&["--dataset", "/nonexistent/file.txt"], "1");
    assert!(!ok);
    assert!(err.contains("no such file"), "{err}");
    let (ok, _, err) = eval(&["--rule", "loose", "--limit", "2"], "1");
    assert!(!ok);
    assert!(err.contains("unknown feasibility rule"), "{err}");
    let dir = std::env::temp_dir().join(format!("cell-eval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let f = dir.join("big.txt");
    std::fs::write(&f, "2,2,2\n3,3,3 12,1,1\n").expect("write");
    let (ok, _, err) = eval(&["--dataset", f.to_str().expect("utf8")], "1");
    assert!(!ok);
    assert!(err.contains("big.txt:2: item 2"), "{err}");
}

/// `cell value` collects states from pun-search's episodes, fits a value and writes a file
/// that `cell eval --value` plays with; the same file is refused for another dataset, whose
/// item prior its features do not follow.
#[test]
fn a_value_made_by_cell_value_plays_in_eval() {
    let dir = std::env::temp_dir().join(format!("cell-value-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("v.pval");
    let run = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args([
            "value",
            "--dataset",
            "data2",
            "--no-value",
            "--episodes",
            "3",
        ])
        .args(["--epochs", "1", "--buffer", "4", "--out"])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .output()
        .expect("cell runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("states "), "{stdout}");
    let v = out.to_str().expect("utf8");
    let common = ["--policy", "pun-search", "--limit", "2", "--buffer", "4"];
    let (ok, table, err) = eval(
        &[
            &common[..],
            &["--dataset", "data2", "--generated", "--value", v],
        ]
        .concat(),
        "1",
    );
    assert!(ok, "{err}");
    assert!(table.contains("pun-search"), "{table}");
    // The file changes play: the same sequences with and without it (and with it weighted
    // higher) pack differently.
    let figures = |extra: &[&str]| {
        let (ok, out, err) = eval(
            &[
                &common[..],
                &["--dataset", "data2", "--generated", "--json"],
                extra,
            ]
            .concat(),
            "1",
        );
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON line");
        (
            v["uti"].as_f64().expect("uti"),
            v["unpacks"].clone(),
            v["num"].clone(),
        )
    };
    let with = figures(&["--value", v]);
    let without = figures(&["--no-value"]);
    let heavier = figures(&["--value", v, "--value-weight", "30"]);
    assert!(
        with != without || heavier != without,
        "the value file changes nothing: {with:?} / {without:?} / {heavier:?}"
    );
    let (ok, _, err) = eval(
        &[&common[..], &["--dataset", "data3", "--value", v]].concat(),
        "1",
    );
    assert!(!ok);
    assert!(err.contains("made for data2"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `cell value --branch-p` plays alternatives out beside the chosen placements and saves the
/// states with their groups; a refit on two copies of that file sees twice the states and can
/// start from the first fit; paired rollouts with exploration are refused.
#[test]
fn paired_rollouts_are_collected_saved_and_refit() {
    let dir = std::env::temp_dir().join(format!("cell-value-pairs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let value = |args: &[&str]| {
        let run = Command::new(env!("CARGO_BIN_EXE_cell"))
            .args(["value", "--dataset", "data2", "--no-value", "--buffer", "4"])
            .args(["--epochs", "1"])
            .args(args)
            .env("RUST_LOG", "warn")
            .output()
            .expect("cell runs");
        let out = String::from_utf8_lossy(&run.stdout).to_string();
        let err = String::from_utf8_lossy(&run.stderr).to_string();
        (run.status.success(), out, err)
    };
    let states = |out: &str| -> usize {
        out.split("states ")
            .nth(1)
            .and_then(|s| s.split(',').next())
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(0)
    };
    let p = |name: &str| dir.join(name).to_str().expect("utf8").to_string();
    let (ok, out, err) = value(&[
        "--episodes",
        "2",
        "--explore",
        "0",
        "--branch-p",
        "1",
        "--save-data",
        &p("d.bin"),
        "--out",
        &p("a.pval"),
    ]);
    assert!(ok, "{err}");
    let n = states(&out);
    assert!(n > 0, "{out}");
    let (ok, out, err) = value(&[
        "--data",
        &p("d.bin"),
        "--data",
        &p("d.bin"),
        "--init",
        &p("a.pval"),
        "--out",
        &p("b.pval"),
    ]);
    assert!(ok, "{err}");
    assert_eq!(states(&out), 2 * n, "{out}");
    let (ok, _, err) = value(&["--episodes", "1", "--branch-p", "1", "--out", &p("c.pval")]);
    assert!(!ok);
    assert!(err.contains("--explore 0"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn quantize_makes_the_shipped_int8_model_again_and_refuses_an_int8_input() {
    let dir = std::env::temp_dir().join(format!("cell-quantize-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let out = dir.join("q.onnx");
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/models");
    let run_on = |dataset: &str, model: &str, out: &std::path::Path| {
        Command::new(env!("CARGO_BIN_EXE_cell"))
            .args(["quantize", "--model", model, "--dataset", dataset, "--out"])
            .arg(out)
            .env("RUST_LOG", "warn")
            .output()
            .expect("cell runs")
    };
    let run = |model: &str, out: &std::path::Path| run_on("data3", model, out);
    // Provenance, not correctness: the shipped int8 files are exactly what the command writes
    // from the shipped f32 ones (the three code-rule networks and the three trained under
    // `support:0.3`, each calibrated in the MDP its `pun.env` records: a depth-2 network at
    // depth 2, a support network under its rule). That the int8 arithmetic is right is checked
    // against an independent runtime, onnxruntime, on these files
    // (`planner/tests/pun_onnxruntime.rs`: largest difference 0).
    for d in ["data1", "data2", "data3"] {
        for stem in [format!("pun-{d}"), format!("pun-{d}-support-0.3")] {
            let r = run_on(d, &format!("{models}/{stem}.onnx"), &out);
            assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
            let made = std::fs::read(&out).expect("written");
            let shipped = std::fs::read(format!("{models}/{stem}-int8.onnx")).expect("shipped");
            assert!(
                made == shipped,
                "models/{stem}-int8.onnx is not cell quantize's output"
            );
        }
    }
    // An int8 file is not an f32 export: a clear error, nothing written.
    let again = dir.join("again.onnx");
    let r = run(&format!("{models}/pun-data3-int8.onnx"), &again);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("only f32 exports"), "{err}");
    assert!(!again.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_draws_the_final_bins_of_the_first_sequences() {
    let dir = std::env::temp_dir().join(format!("cell-eval-pictures-{}", std::process::id()));
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args([
            "eval",
            "--policy",
            "floor,pun",
            "--dataset",
            "data2",
            "--generated",
        ])
        .args([
            "--limit",
            "3",
            "--buffer",
            "12",
            "--unpack",
            "greedy",
            "--pictures",
        ])
        .arg(&dir)
        .args(["--pictures-n", "2"])
        .env("RUST_LOG", "warn")
        .output()
        .expect("cell runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("pictures written")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "floor-000.png",
            "floor-001.png",
            "pun-000.png",
            "pun-001.png"
        ]
    );
    let a = std::fs::read(dir.join("floor-000.png")).unwrap();
    let b = std::fs::read(dir.join("pun-000.png")).unwrap();
    assert_eq!(&a[..8], b"\x89PNG\r\n\x1a\n");
    assert_ne!(a, b, "two policies pack the same sequence differently");
    // Items unpacked and packed again are outlined in white (nothing else in the picture is
    // pure white): PUN unpacks a dozen times a bin here; packing alone repacks nothing.
    let white = |png: &std::path::Path| {
        tiny_skia::Pixmap::load_png(png)
            .unwrap()
            .pixels()
            .iter()
            .filter(|p| (p.red(), p.green(), p.blue(), p.alpha()) == (255, 255, 255, 255))
            .count()
    };
    assert!(
        white(&dir.join("pun-000.png")) > 50,
        "repacked items outlined"
    );
    let pack_only = dir.join("pack-only");
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args([
            "eval",
            "--policy",
            "floor",
            "--dataset",
            "data2",
            "--generated",
        ])
        .args([
            "--limit",
            "1",
            "--buffer",
            "0",
            "--unpack",
            "none",
            "--pictures",
        ])
        .arg(&pack_only)
        .args(["--pictures-n", "1"])
        .env("RUST_LOG", "warn")
        .output()
        .expect("cell runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        white(&pack_only.join("floor-000.png")),
        0,
        "nothing repacked"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_init_fine_tunes_the_shipped_network_and_keeps_its_layout_and_masks() {
    let dir = std::env::temp_dir().join(format!("cell-train-init-{}", std::process::id()));
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/models");
    // A short fine-tuning run of the DATA-2 network from `init` into `out`, with `more` flags.
    let train = |init: &str, out: &std::path::Path, more: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_cell"))
            .args([
                "train",
                "--dataset",
                "data2",
                "--buffer",
                "12",
                "--init",
                init,
            ])
            .args(["--reward", "final-volume", "--gamma", "1", "--envs", "2"])
            .args(["--n-steps", "5"])
            .args(more)
            .arg("--out")
            .arg(out)
            .env("RUST_LOG", "warn")
            .output()
            .expect("cell runs")
    };
    let short = ["--steps", "300", "--eval-every", "300", "--eval-seqs", "2"];
    let out = dir.join("tuned");
    let r = train("shipped", &out, &short);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let shipped = std::fs::read(format!("{models}/pun-data2.onnx")).expect("shipped");
    let tuned = std::fs::read(out.join("pun.onnx")).expect("written");
    let cfg = |b: &[u8]| planner::pun::onnx::config_of(b).expect("a PUN config");
    // The same network (cell convolution, placement planes) under the same masks, trained on.
    assert_eq!(cfg(&tuned), cfg(&shipped));
    assert_eq!(
        planner::pun::onnx::env_of(&tuned),
        planner::pun::onnx::env_of(&shipped)
    );
    let params = |b: &[u8]| planner::pun::onnx::import_f32(b).expect("f32").params;
    assert_ne!(params(&tuned), params(&shipped), "no update was taken");
    // Averaged from the second evaluation on: the export is the mean of the parameters at the
    // evaluations at 200, 400 and 600 steps, not the last ones.
    let avg = dir.join("averaged");
    let more = ["--steps", "1000", "--stop-at", "600", "--eval-every", "200"];
    let r = train(
        "shipped",
        &avg,
        &[
            &more[..],
            &[
                "--average-from",
                "200",
                "--eval-seqs",
                "1",
                "--unpack-depth",
                "2",
            ],
        ]
        .concat(),
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    // Trained at another unpack depth than the shipped network's: the export records it.
    let depth = |b: &[u8]| planner::pun::onnx::env_of(b).expect("pun.env").unpack_depth;
    assert_eq!(depth(&shipped), 1);
    assert_eq!(
        depth(&std::fs::read(avg.join("pun.onnx")).expect("exported")),
        2
    );
    let sums = std::fs::read(avg.join("average.bin")).expect("average kept");
    assert_eq!(&sums[..8], b"PUNAVG01");
    assert_eq!(
        u64::from_le_bytes(sums[8..16].try_into().expect("8 bytes")),
        3
    );
    let last = planner::pun::checkpoint::Checkpoint::load(&avg.join("checkpoint.bin"))
        .expect("checkpoint");
    assert!(last.header.progress.env_steps >= 600 && last.header.progress.env_steps < 1000);
    let mean = params(&std::fs::read(avg.join("pun.onnx")).expect("exported"));
    assert_ne!(
        mean, last.net.params,
        "the export is the mean, not the last parameters"
    );
    let sum0 = f64::from_le_bytes(sums[16..24].try_into().expect("8 bytes"));
    assert_eq!(mean[0], (sum0 / 3.0) as f32);
    // An int8 file cannot be trained on: a clear error.
    let r = train(
        &format!("{models}/pun-data2-int8.onnx"),
        &dir.join("int8"),
        &short,
    );
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("--init"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--unpack-margin`: the network alone (DATA-2's network, offered swaps by its `pun.env`)
/// unpacks less with a margin, and a bad margin is refused.
#[test]
fn an_unpack_margin_makes_the_network_alone_unpack_less() {
    let run = |policy: &str, margin: &str| {
        let (ok, out, err) = eval(
            &[
                "--policy",
                policy,
                "--dataset",
                "data2",
                "--generated",
                "--limit",
                "40",
                "--buffer",
                "12",
                "--json",
                "--unpack-margin",
                margin,
            ],
            "2",
        );
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON line");
        (
            v["unpacks"].as_f64().expect("unpacks"),
            v["uti"].as_f64().expect("uti"),
        )
    };
    let (u0, _) = run("pun", "0");
    let (u1, uti1) = run("pun", "0.05");
    assert!(u1 < u0, "unpacks a bin {u1} with the margin against {u0}");
    assert!(uti1 > 0.5, "{uti1}");
    for bad in ["-0.1", "nan"] {
        let (ok, _, err) = eval(
            &[
                "--policy",
                "pun",
                "--dataset",
                "data2",
                "--generated",
                "--limit",
                "2",
                &format!("--unpack-margin={bad}"),
            ],
            "1",
        );
        assert!(!ok, "{bad} accepted");
        assert!(err.contains("--unpack-margin"), "{bad}: {err}");
    }
}
