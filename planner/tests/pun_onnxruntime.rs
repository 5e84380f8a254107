//! The exported ONNX file gives the same outputs in onnxruntime (PyPI `onnxruntime`, through the
//! Python named by `CELL_PYTHON`) as in tract. Without `CELL_PYTHON` the test is skipped, unless
//! `CI` is set, where that is a failure.

use planner::dataset::{self, DatasetKind};
use planner::mdp::{EnvConfig, PackUnpackEnv};
use planner::pun::agent::PunAgent;
use planner::pun::infer::TractNet;
use planner::pun::net::Net;
use planner::pun::onnx::{export_f32, export_int8, Calibration};
use planner::pun::train::TrainConfig;
use std::process::Command;

#[path = "../../tests/support/python.rs"]
mod support;

fn python() -> Option<String> {
    support::python("40-onnxruntime.sh")
}

fn compare(py: &str, model: &[u8], obs: &[f32], obs_len: usize, tol: f32) -> f32 {
    let dir = std::env::temp_dir().join(format!("pun-ort-{}-{}", std::process::id(), model.len()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let (mp, op, rp) = (dir.join("m.onnx"), dir.join("obs.f32"), dir.join("out.f32"));
    std::fs::write(&mp, model).expect("write model");
    let bytes: Vec<u8> = obs.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&op, bytes).expect("write obs");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ort_run.py");
    let out = Command::new(py)
        .args([script, &mp.display().to_string(), &op.display().to_string()])
        .arg(obs_len.to_string())
        .arg(rp.display().to_string())
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "onnxruntime script failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprint!("{}", String::from_utf8_lossy(&out.stdout));
    let ort: Vec<f32> = std::fs::read(&rp)
        .expect("read outputs")
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let mut tract = TractNet::from_bytes(model).expect("tract");
    let mut worst = 0.0f32;
    let mut k = 0;
    for o in obs.chunks(obs_len) {
        let t = tract.run(o).expect("tract run");
        let row: Vec<f32> = t
            .pack_logits
            .iter()
            .copied()
            .chain([t.pack_value])
            .chain(t.unpack_logits.iter().copied())
            .chain([t.unpack_value])
            .collect();
        for v in row {
            worst = worst.max((v - ort[k]).abs());
            k += 1;
        }
    }
    assert_eq!(k, ort.len(), "output count");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(worst < tol, "largest |tract − onnxruntime| = {worst}");
    worst
}

#[test]
fn onnxruntime_agrees_with_tract() {
    let Some(py) = python() else { return };
    let env_cfg = EnvConfig {
        buffer: 12,
        ..EnvConfig::default()
    };
    let tc = TrainConfig::new(DatasetKind::Data1, env_cfg, 0, 1);
    let mut net = Net::new(tc.net_config(), 21);
    for v in net.params.iter_mut() {
        *v *= 1.5;
    }
    // States of a few episodes.
    let mut agent = PunAgent::native(net.clone(), env_cfg.dims, false).expect("agent");
    let mut env = PackUnpackEnv::new(env_cfg);
    let mut obs = Vec::new();
    for seq in dataset::generate_many(DatasetKind::Data1, env_cfg.dims, 31_000, 3) {
        env.reset(seq);
        while !env.is_done() {
            let mut o = vec![0.0; env.obs_len()];
            env.observe(&mut o);
            obs.extend_from_slice(&o);
            let Some(d) = agent.decide(&env).expect("decide") else {
                break;
            };
            env.step(d.action).expect("step");
        }
    }
    let ol = env.obs_len();
    let w = compare(&py, &export_f32(&net), &obs, ol, 1e-4);
    eprintln!("f32: largest difference {w:.2e}");
    // The int8 graph uses only standard operators too; integer products are exact, so the only
    // differences are float rounding of the dequantization and requantization ties.
    let calib = Calibration::from_states(&net, &obs);
    if x86_without_vnni() {
        // onnxruntime's u8 x s8 kernels for x86 without VNNI add pairs of products in 16 bits,
        // which saturates for weights outside [-64, 63] (its own fix, the session option
        // `session.x64quantprecision` of onnxruntime PR #12088, fails to load this graph in
        // 1.31.1). Its int8 outputs are then not exact, so they are only reported.
        let w = compare(&py, &export_int8(&net, &calib), &obs, ol, f32::INFINITY);
        eprintln!("int8: largest difference {w:.2e} (x86 without VNNI: onnxruntime saturates; not checked)");
        return;
    }
    let w = compare(&py, &export_int8(&net, &calib), &obs, ol, 0.05);
    eprintln!("int8: largest difference {w:.2e}");
}

/// Whether this is an x86 CPU without VNNI (no `avx512_vnni` or `avx_vnni` in /proc/cpuinfo).
fn x86_without_vnni() -> bool {
    if !cfg!(any(target_arch = "x86_64", target_arch = "x86")) {
        return false;
    }
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags = info.lines().find(|l| l.starts_with("flags")).unwrap_or("");
    !flags
        .split_whitespace()
        .any(|f| f == "avx512_vnni" || f == "avx_vnni")
}
