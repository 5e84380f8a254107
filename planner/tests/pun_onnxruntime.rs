//! The exported ONNX file gives the same outputs in onnxruntime (PyPI `onnxruntime`, through the
//! Python named by `CELL_PYTHON`) as in tract. Without `CELL_PYTHON` the test is skipped, unless
//! `CI` is set, where that is a failure.

use planner::dataset::{self, DatasetKind};
use planner::geometry::BinDims;
use planner::mdp::{EnvConfig, PackUnpackEnv};
use planner::pun::agent::{adapt_observation, PunAgent};
use planner::pun::infer::TractNet;
use planner::pun::net::{Net, NetConfig};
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
    let (mut big, mut agree, mut rows) = (0.0f32, 0usize, 0usize);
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
        let n = t.pack_logits.len();
        if ort.len() >= k + n {
            agree += (arg_max(&row[..n]) == arg_max(&ort[k..k + n])) as usize;
        }
        rows += 1;
        for v in row {
            big = big.max(v.abs());
            worst = worst.max((v - ort.get(k).copied().unwrap_or(f32::NAN)).abs());
            k += 1;
        }
    }
    eprintln!("largest |output| {big:.3}; the pack arg-max agrees on {agree}/{rows} states");
    assert_eq!(k, ort.len(), "output count");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(worst < tol, "largest |tract − onnxruntime| = {worst}");
    assert_eq!(agree, rows, "the pack arg-max differs");
    worst
}

/// The env observations (`ol` each, B = 12) in the layout of a model of `cfg` (placement
/// planes rebuilt as the agent does).
fn model_obs(cfg: &NetConfig, obs: &[f32], ol: usize, dims: BinDims) -> Vec<f32> {
    let mut out = vec![0.0; obs.len() / ol * cfg.obs_len];
    for (o, m) in obs.chunks(ol).zip(out.chunks_mut(cfg.obs_len)) {
        adapt_observation(o, dims, 12, 12, cfg.derived, m);
    }
    out
}

fn arg_max(v: &[f32]) -> Option<usize> {
    v.iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|x| x.0)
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
    // The weights are 7-bit (planner::pun::onnx::WEIGHT_MAX), so onnxruntime's u8 x s8 kernels
    // cannot saturate on any x86 (with full-range weights they differed by 0.17 on an AVX2 CPU
    // without VNNI).
    let calib = Calibration::from_states(&net, &obs);
    let w = compare(&py, &export_int8(&net, &calib), &obs, ol, 0.05);
    eprintln!("int8: largest difference {w:.2e}");
    // The same with the cell convolution (an integer ConvInteger per layer in the int8 file).
    let mut ccfg = tc.net_config();
    ccfg.conv = Some(planner::pun::net::CellConv {
        channels: 8,
        l: env_cfg.dims.l as usize,
        w: env_cfg.dims.w as usize,
    });
    let mut cnet = Net::new(ccfg, 23);
    for v in cnet.params.iter_mut() {
        *v *= 1.5;
    }
    let w = compare(&py, &export_f32(&cnet), &obs, ol, 1e-4);
    eprintln!("conv f32: largest difference {w:.2e}");
    let ccalib = Calibration::from_states(&cnet, &obs);
    let w = compare(&py, &export_int8(&cnet, &ccalib), &obs, ol, 0.05);
    eprintln!("conv int8: largest difference {w:.2e}");
    // And with the placement planes (the conv's input grows from 4 planes to 9).
    let mut pcfg = cnet.cfg.clone();
    pcfg.derived = planner::pun::features::PER_ORIENT;
    pcfg.obs_len += pcfg.derived * env_cfg.dims.cells();
    let mut pnet = Net::new(pcfg.clone(), 25);
    for v in pnet.params.iter_mut() {
        *v *= 1.5;
    }
    let pobs = model_obs(&pcfg, &obs, ol, env_cfg.dims);
    assert!(
        pobs.chunks(pcfg.obs_len)
            .any(|o| o[4 * 100..9 * 100].iter().any(|&v| v > 0.0)),
        "the placement planes are not all zero"
    );
    let w = compare(&py, &export_f32(&pnet), &pobs, pcfg.obs_len, 1e-4);
    eprintln!("placement planes f32: largest difference {w:.2e}");
    let pcalib = Calibration::from_states(&pnet, &pobs);
    let w = compare(&py, &export_int8(&pnet, &pcalib), &pobs, pcfg.obs_len, 0.05);
    eprintln!("placement planes int8: largest difference {w:.2e}");
    // The shipped models, on the same states (every shipped model takes B = 12 observations).
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/../models");
    let mut shipped = 0;
    for entry in std::fs::read_dir(models).expect("models/") {
        let path = entry.expect("entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("onnx") {
            continue;
        }
        let bytes = std::fs::read(&path).expect("read model");
        let t = TractNet::from_bytes(&bytes).expect("tract");
        let int8 = t.is_quantized();
        let mo = model_obs(t.config(), &obs, ol, env_cfg.dims);
        // Their logits reach ±60, so f32 rounding differs by up to ~3·10⁻⁵ there.
        let w = compare(
            &py,
            &bytes,
            &mo,
            t.config().obs_len,
            if int8 { 0.05 } else { 1e-4 },
        );
        eprintln!("{}: largest difference {w:.2e}", path.display());
        shipped += 1;
    }
    assert!(shipped >= 2, "no shipped models found in {models}");
}
