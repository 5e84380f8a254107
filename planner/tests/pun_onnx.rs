//! ONNX export and tract inference: tract's f32 outputs equal the native forward; the int8 model
//! multiplies integers in tract (on the fused u8 × i8 ops of `planner::pun::qops`, or on tract's
//! own integer kernels) and picks the same actions as f32.

use planner::dataset::{self, DatasetKind};
use planner::mdp::{EnvConfig, PackUnpackEnv};
use planner::pun::agent::{Backend, PunAgent};
use planner::pun::infer::{describe_ops, Int8Path, TractNet};
use planner::pun::net::{Net, NetConfig, Workspace, N_TRUNK};
use planner::pun::onnx::{export_f32, export_int8, Calibration};
use planner::pun::train::{TrainConfig, Trainer};
use planner::BinDims;

fn env_cfg() -> EnvConfig {
    EnvConfig {
        buffer: 4,
        ..EnvConfig::default()
    }
}

/// A network with some structure: a few A2C updates from a fixed seed.
fn trained_net() -> Net {
    let mut cfg = TrainConfig::new(DatasetKind::Data1, env_cfg(), 3, 2_000);
    cfg.hidden = [64, 64, 64, 32, 32];
    let mut t = Trainer::new(cfg);
    for _ in 0..40 {
        t.update();
    }
    t.net
}

/// Observations of the states the arg-max policy of `net` visits on DATA-1 sequences.
fn recorded_states(net: &Net, n_seq: usize) -> Vec<f32> {
    let cfg = env_cfg();
    let mut agent = PunAgent::native(net.clone(), cfg.dims, cfg.rotation).expect("agent");
    let mut env = PackUnpackEnv::new(cfg);
    let mut states = Vec::new();
    for seq in dataset::generate_many(DatasetKind::Data1, cfg.dims, 77_000, n_seq) {
        env.reset(seq);
        while !env.is_done() {
            let mut o = vec![0.0; env.obs_len()];
            env.observe(&mut o);
            states.extend_from_slice(&o);
            let Some(d) = agent.decide(&env).expect("native decide") else {
                break;
            };
            env.step(d.action).expect("masked action");
        }
    }
    states
}

#[test]
fn tract_f32_matches_native_forward() {
    let net = trained_net();
    let states = recorded_states(&net, 8);
    let ol = net.cfg.obs_len;
    let mut tract = TractNet::from_bytes(&export_f32(&net)).expect("tract loads f32 export");
    assert!(!tract.is_quantized());
    let head = net.cfg.head();
    let mut ws = Workspace::new();
    let mut worst = 0.0f32;
    for obs in states.chunks(ol) {
        let native = net.forward(obs, 1, &mut ws).to_vec();
        let t = tract.run(obs).expect("tract runs");
        let pairs = t
            .pack_logits
            .iter()
            .zip(&native[head.pack.clone()])
            .chain(t.unpack_logits.iter().zip(&native[head.unpack.clone()]))
            .chain([
                (&t.pack_value, &native[head.pack_value]),
                (&t.unpack_value, &native[head.unpack_value]),
            ]);
        for (a, b) in pairs {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(states.len() / ol > 50, "too few states recorded");
    assert!(worst < 1e-4, "largest |tract − native| = {worst}");
}

#[test]
fn int8_runs_integer_products_and_agrees_with_f32() {
    let net = trained_net();
    let calib_states = recorded_states(&net, 6);
    let calib = Calibration::from_states(&net, &calib_states);
    let bytes = export_int8(&net, &calib);
    let q = TractNet::from_bytes(&bytes).expect("tract loads int8 export");
    assert!(q.is_quantized());
    // The default plan: every int8 dense layer (five trunk layers, the two actor heads) on one
    // fused int8 op, nothing left of the chains; the two critic heads are f32 products.
    let ops = describe_ops(q.model());
    let fused = ops.iter().filter(|(op, _)| op == "PunQDense").count();
    assert_eq!(fused, N_TRUNK + 2, "fused layers in {ops:?}");
    assert!(
        !ops.iter()
            .any(|(op, t)| op.contains("Quantize") || t.contains("I32")),
        "a chain was left unfused: {ops:?}"
    );
    let f32_products = ops.iter().filter(|(op, _)| op == "OptMatMul").count();
    assert_eq!(f32_products, 2, "the critics' f32 products in {ops:?}");
    // tract's own integer kernels, for comparison: integer products in the plan.
    let qt = TractNet::from_bytes_with(&bytes, Int8Path::Tract).expect("tract's int8 path");
    assert!(qt.is_quantized());
    let ops = describe_ops(qt.model());
    let int_products = ops.iter().filter(|(_, t)| t.contains("I32")).count();
    assert!(
        int_products > N_TRUNK,
        "expected integer matrix products in the optimized int8 graph, got {ops:?}"
    );
    // Same decisions on states of evaluation episodes (other sequences than the calibration).
    let cfg = env_cfg();
    let mut f = PunAgent::native(net.clone(), cfg.dims, false).expect("agent");
    let mut i8a = PunAgent::new(Backend::Tract(Box::new(q)), cfg.dims, false).expect("agent");
    let mut env = PackUnpackEnv::new(cfg);
    let (mut same, mut total) = (0usize, 0usize);
    for seq in dataset::generate_many(DatasetKind::Data1, cfg.dims, 88_000, 20) {
        env.reset(seq);
        while !env.is_done() {
            let a = f.decide(&env).expect("f32").map(|d| d.action);
            let b = i8a.decide(&env).expect("int8").map(|d| d.action);
            total += 1;
            same += (a == b) as usize;
            let Some(a) = a else { break };
            env.step(a).expect("masked action");
        }
    }
    let share = same as f64 / total as f64;
    assert!(total > 200, "{total} states");
    assert!(
        share >= 0.99,
        "int8 agrees with f32 on {same}/{total} states"
    );
}

#[test]
fn models_of_another_bin_are_refused() {
    let cfg = NetConfig {
        obs_len: 4 * 100 + 1,
        hidden: [8; N_TRUNK],
        pack_actions: 100,
        unpack_actions: 100,
        conv: None,
        derived: 0,
    };
    let net = Net::new(cfg, 1);
    let small = BinDims::new(5, 5, 5).expect("dims");
    assert!(PunAgent::native(net.clone(), small, false).is_err());
    assert!(PunAgent::native(net, BinDims::STANDARD, false).is_ok());
}

#[test]
fn tract_runs_the_cell_conv_export_like_the_native_forward() {
    let cfg = env_cfg();
    let mut ncfg = TrainConfig::new(DatasetKind::Data2, cfg, 0, 1).net_config();
    ncfg.conv = Some(planner::pun::net::CellConv {
        channels: 4,
        l: cfg.dims.l as usize,
        w: cfg.dims.w as usize,
    });
    let mut net = Net::new(ncfg.clone(), 3);
    let last = ncfg.conv_layers().expect("conv")[planner::pun::net::CONV_LAYERS];
    for (i, v) in net.params[last.w..last.b + last.outputs]
        .iter_mut()
        .enumerate()
    {
        *v = ((i as f32) * 0.29).sin();
    }
    let states = recorded_states(&net, 2);
    let ol = ncfg.obs_len;
    let mut ws = Workspace::new();
    let int8 = export_int8(&net, &Calibration::from_states(&net, &states));
    for (bytes, tol, path) in [
        (export_f32(&net), 1e-4f32, Int8Path::Fused),
        (int8.clone(), 0.5, Int8Path::Fused),
        (int8.clone(), 0.5, Int8Path::Tract),
    ] {
        let mut tract =
            TractNet::from_bytes_with(&bytes, path).expect("tract loads the conv export");
        let head = ncfg.head();
        let mut worst = 0.0f32;
        for obs in states.chunks(ol).take(20) {
            let want = net.forward(obs, 1, &mut ws).to_vec();
            let t = tract.run(obs).expect("tract runs");
            for (k, &v) in t.pack_logits.iter().enumerate() {
                worst = worst.max((v - want[head.pack.start + k]).abs());
            }
            for (k, &v) in t.unpack_logits.iter().enumerate() {
                worst = worst.max((v - want[head.unpack.start + k]).abs());
            }
        }
        assert!(worst < tol, "largest |tract − native| = {worst}");
    }
}

/// The int8 convolution: the four layers of the cell convolution on the fused op, and the fused
/// plan gives what tract's own integer kernels give (tract quantizes by multiplying with the
/// reciprocal of the scale where ONNX divides, so a value on a rounding tie may land one step
/// apart: the tolerance is a few steps of the last layer, not float noise).
#[test]
fn the_int8_conv_runs_on_the_fused_op_and_matches_tracts_kernels() {
    let cfg = env_cfg();
    let mut ncfg = TrainConfig::new(DatasetKind::Data2, cfg, 0, 1).net_config();
    ncfg.conv = Some(planner::pun::net::CellConv {
        channels: 8,
        l: cfg.dims.l as usize,
        w: cfg.dims.w as usize,
    });
    let mut net = Net::new(ncfg.clone(), 5);
    let last = ncfg.conv_layers().expect("conv")[planner::pun::net::CONV_LAYERS];
    for (i, v) in net.params[last.w..last.b + last.outputs]
        .iter_mut()
        .enumerate()
    {
        *v = ((i as f32) * 0.37).cos();
    }
    let states = recorded_states(&net, 3);
    let bytes = export_int8(&net, &Calibration::from_states(&net, &states));
    let mut fused = TractNet::from_bytes(&bytes).expect("fused");
    let ops = describe_ops(fused.model());
    assert_eq!(
        ops.iter().filter(|(op, _)| op == "PunQConv").count(),
        planner::pun::net::CONV_LAYERS + 1,
        "{ops:?}"
    );
    assert!(!ops
        .iter()
        .any(|(op, _)| op.contains("Conv") && !op.starts_with("PunQ")));
    let mut theirs = TractNet::from_bytes_with(&bytes, Int8Path::Tract).expect("tract's");
    let (mut worst, mut same, mut n) = (0.0f32, 0usize, 0usize);
    for obs in states.chunks(ncfg.obs_len) {
        let a = fused.run(obs).expect("fused run").clone();
        let b = theirs.run(obs).expect("tract run");
        for (x, y) in a.pack_logits.iter().zip(&b.pack_logits) {
            worst = worst.max((x - y).abs());
        }
        let am = |v: &[f32]| {
            v.iter()
                .enumerate()
                .max_by(|p, q| p.1.total_cmp(q.1))
                .map(|p| p.0)
        };
        same += (am(&a.pack_logits) == am(&b.pack_logits)) as usize;
        n += 1;
    }
    assert!(n > 20, "{n} states");
    assert!(worst < 0.1, "largest |fused − tract's int8| = {worst}");
    assert!(same * 100 >= n * 95, "arg-max agrees on {same}/{n}");
}

/// A chain the fused op would not compute exactly is left to tract: a weight beyond ±63 (the
/// kernel's i16 pairs could saturate) or a nonzero zero point.
#[test]
fn a_chain_the_fused_op_cannot_compute_is_left_to_tract() {
    use planner::pun::qops::fuse_int8;
    use prost::Message;
    use tract_onnx::pb::ModelProto;
    let net = trained_net();
    let states = recorded_states(&net, 2);
    let bytes = export_int8(&net, &Calibration::from_states(&net, &states));
    let proto = ModelProto::decode(bytes.as_slice()).expect("decode");
    let mut g = proto.graph.clone().expect("graph");
    assert_eq!(fuse_int8(&mut g), N_TRUNK + 2);
    // trunk1's weights with one entry of 64.
    let mut wide = proto.clone();
    let g = wide.graph.as_mut().expect("graph");
    let w = g
        .initializer
        .iter_mut()
        .find(|t| t.name == "trunk1.wq")
        .expect("trunk1 weights");
    w.raw_data[3] = 64;
    assert_eq!(fuse_int8(&mut g.clone()), N_TRUNK + 1);
    let wide = wide.encode_to_vec();
    let mut a = TractNet::from_bytes(&wide).expect("partly fused");
    let ops = describe_ops(a.model());
    assert_eq!(
        ops.iter().filter(|(op, _)| op == "PunQDense").count(),
        N_TRUNK + 1
    );
    let mut b = TractNet::from_bytes_with(&wide, Int8Path::Tract).expect("tract's");
    for obs in states.chunks(net.cfg.obs_len).take(10) {
        let x = a.run(obs).expect("run").clone();
        let y = b.run(obs).expect("run");
        for (p, q) in x.pack_logits.iter().zip(&y.pack_logits) {
            assert!((p - q).abs() < 0.1, "{p} against {q}");
        }
    }
    // A nonzero activation zero point: nothing reads zp_u8 as zero any more.
    let mut zp = proto.clone();
    let g = zp.graph.as_mut().expect("graph");
    let z = g
        .initializer
        .iter_mut()
        .find(|t| t.name == "zp_u8")
        .expect("zero point");
    z.raw_data[0] = 3;
    assert_eq!(fuse_int8(g), 0);
}

/// A file that carries a fused node of its own with sizes out of range is refused with an error,
/// not a panic or a huge allocation.
#[test]
fn a_fused_node_with_bad_sizes_is_refused() {
    use prost::Message;
    use tract_onnx::pb::ModelProto;
    let net = trained_net();
    let states = recorded_states(&net, 1);
    let bytes = export_int8(&net, &Calibration::from_states(&net, &states));
    let mut proto = ModelProto::decode(bytes.as_slice()).expect("decode");
    let g = proto.graph.as_mut().expect("graph");
    assert!(planner::pun::qops::fuse_int8(g) > 0);
    let dense = g
        .node
        .iter_mut()
        .find(|n| n.op_type == "PunQDense")
        .expect("a fused node");
    for a in dense.attribute.iter_mut() {
        if a.name == "k" {
            a.i = -1;
        }
    }
    let e = TractNet::from_bytes(&proto.encode_to_vec()).expect_err("refused");
    assert!(format!("{e}").contains("outside"), "{e}");
}
