//! ONNX export of the PUN network, written from Rust with tract's protobuf types and `prost`.
//!
//! One file holds both branches. Its interface, in f32 and int8 alike:
//!
//! | name | kind | shape | meaning |
//! |---|---|---|---|
//! | `obs` | input, f32 | `[1, obs_len]` | the MDP observation (`PackUnpackEnv::observe`) |
//! | `pack_logits` | output, f32 | `[1, n_orient·L·W]` | pack logits, index `o·L·W + x·W + y` |
//! | `pack_value` | output, f32 | `[1, 1]` | critic of the pack branch |
//! | `unpack_logits` | output, f32 | `[1, L·W]` | unpack logits, index `x·W + y` |
//! | `unpack_value` | output, f32 | `[1, 1]` | critic of the unpack branch |
//!
//! Masks are applied outside the graph (the caller holds them as bitsets): invalid logits are
//! replaced by −10⁸ before the softmax or the arg-max; see [`super::agent`].
//!
//! The int8 graph quantizes every dense layer but the two critic heads (each `inputs → 1`, kept
//! f32 because the branch is chosen by comparing them; with them in int8 the DATA-3 network
//! unpacked 9.5 times a bin against f32's 7.3): the layer input goes through `QuantizeLinear` to
//! uint8 (scale calibrated as the largest value seen on recorded states / 255, zero point 0; every
//! layer input is non-negative: the observation is normalised to [0, 1] and the rest are ReLU
//! outputs), the weights are stored as int8, symmetric per output column (zero point 0) in the
//! reduced range [−63, 63] ([`WEIGHT_MAX`]), the product is an integer `MatMulInteger` (int32
//! accumulator), then `Cast` to f32, a `Mul` by `s_x·s_w[j]` and the f32 bias `Add`. tract maps
//! `MatMulInteger` onto its integer matrix kernels, so the products really run in int8 (a QDQ
//! graph would be folded back to f32).
//!
//! The reduced weight range makes the file exact on every runtime: onnxruntime's u8 × s8
//! kernels for x86 without VNNI add pairs of products into 16 bits, which overflows when
//! `255 · |w| · 2 > 32767`, i.e. for weights outside [−64, 63] (onnxruntime's own quantizer
//! offers the same 7-bit weights as `reduce_range`). With full-range weights onnxruntime 1.31.1
//! on an AVX2 EPYC differed from tract by up to 2.16 in the shipped models' outputs; with these,
//! by 0.
//!
//! [`import_f32`] reads an f32 export back into a [`Net`], so an int8 model can be made again
//! from a shipped f32 file (`cell quantize`).
//!
//! Why one long file (924 lines): export and read-back of the same graph kept side by side; 170
//! lines are tests.

use prost::Message;
use tract_onnx::pb::{
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto, type_proto,
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

use super::net::{Dense, Net, NetConfig, Workspace, CONV_LAYERS, N_TRUNK};
use crate::world::feasibility::Rule;

/// Names of the graph's tensors (see the module documentation).
pub const INPUT: &str = "obs";
pub const OUTPUTS: [&str; 4] = ["pack_logits", "pack_value", "unpack_logits", "unpack_value"];

const OPSET: i64 = 13;
const IR_VERSION: i64 = 7;

/// Per-layer activation scales for the int8 graph: the largest input value of each dense layer
/// (five trunk layers, then the head) over the calibration states, and of each layer of the cell
/// convolution where there is one (its first layer reads the observation's first planes).
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub max_input: [f32; N_TRUNK + 1],
    pub conv_max_input: [f32; CONV_LAYERS + 1],
}

impl Calibration {
    /// Runs the f32 network over `states` (row-major `[n][obs_len]`) and records each layer's
    /// largest input.
    pub fn from_states(net: &Net, states: &[f32]) -> Calibration {
        let n = states.len() / net.cfg.obs_len.max(1);
        let mut ws = Workspace::new();
        let mut max_input = [0.0f32; N_TRUNK + 1];
        let mut conv_max_input = [0.0f32; CONV_LAYERS + 1];
        let planes = net.cfg.conv.map_or(0, |c| net.cfg.planes() * c.cells());
        for chunk in states.chunks(256 * net.cfg.obs_len) {
            let rows = chunk.len() / net.cfg.obs_len;
            net.forward(chunk, rows, &mut ws);
            for (k, m) in max_input.iter_mut().enumerate() {
                for &v in ws.activations(k) {
                    *m = m.max(v);
                }
            }
            for row in chunk.chunks_exact(net.cfg.obs_len) {
                for &v in &row[..planes] {
                    conv_max_input[0] = conv_max_input[0].max(v);
                }
            }
            for (k, m) in conv_max_input.iter_mut().enumerate().skip(1) {
                for &v in ws.conv_activations(k) {
                    *m = m.max(v);
                }
            }
        }
        if n == 0 {
            max_input = [1.0; N_TRUNK + 1];
            conv_max_input = [1.0; CONV_LAYERS + 1];
        }
        for m in max_input.iter_mut().chain(conv_max_input.iter_mut()) {
            // A layer whose input never left zero, or a NaN in the states: scale 1/255.
            if !(*m > 0.0 && m.is_finite()) {
                *m = 1.0;
            }
        }
        Calibration {
            max_input,
            conv_max_input,
        }
    }
}

fn tensor_f32(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Float as i32,
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn tensor_i8(name: &str, dims: &[usize], data: &[i8]) -> TensorProto {
    TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Int8 as i32,
        raw_data: data.iter().map(|&v| v as u8).collect(),
        ..Default::default()
    }
}

fn tensor_u8(name: &str, dims: &[usize], data: &[u8]) -> TensorProto {
    TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Uint8 as i32,
        raw_data: data.to_vec(),
        ..Default::default()
    }
}

fn tensor_i64(name: &str, data: &[i64]) -> TensorProto {
    TensorProto {
        name: name.into(),
        dims: vec![data.len() as i64],
        data_type: DataType::Int64 as i32,
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

/// `Cast` of `input` to f32, named and written as `name`.
fn cast_to_f32(name: &str, input: &str) -> NodeProto {
    let mut c = node("Cast", name, &[input], name);
    c.attribute.push(AttributeProto {
        name: "to".into(),
        r#type: AttributeType::Int as i32,
        i: DataType::Float as i64,
        ..Default::default()
    });
    c
}

/// `Slice` of `input` along axis 1 from `start` to `end`.
fn slice_1(g: &mut GraphProto, name: &str, input: &str, start: usize, end: usize) {
    let (s, e, a) = (
        format!("{name}.starts"),
        format!("{name}.ends"),
        format!("{name}.axes"),
    );
    g.initializer.push(tensor_i64(&s, &[start as i64]));
    g.initializer.push(tensor_i64(&e, &[end as i64]));
    g.initializer.push(tensor_i64(&a, &[1]));
    g.node.push(node("Slice", name, &[input, &s, &e, &a], name));
}

fn reshape(g: &mut GraphProto, name: &str, input: &str, shape: &[i64]) {
    let sn = format!("{name}.shape");
    g.initializer.push(tensor_i64(&sn, shape));
    g.node.push(node("Reshape", name, &[input, &sn], name));
}

/// The cell convolution ([`crate::pun::net::CellConv`]) in f32: nodes from `obs` to two
/// tensors, the pack term `[1, pack_actions]` and the unpack term `[1, unpack_actions]`, which
/// are added to the dense heads' logits. A network without the conv is left as it is.
fn add_cell_conv(net: &Net, g: &mut GraphProto, calib: Option<&Calibration>) {
    let (Some(conv), Some(layers)) = (net.cfg.conv, net.cfg.conv_layers()) else {
        return;
    };
    let cells = conv.cells();
    let no = net.cfg.n_orient();
    let planes = net.cfg.planes();
    slice_1(g, "conv.planes", INPUT, 0, planes * cells);
    reshape(
        g,
        "conv.x0",
        "conv.planes",
        &[1, planes as i64, conv.l as i64, conv.w as i64],
    );
    let mut input = "conv.x0".to_string();
    for (k, d) in layers.iter().enumerate() {
        let last = k == crate::pun::net::CONV_LAYERS;
        let (c_in, c_out, ksize) = if last {
            (d.inputs, d.outputs, 1)
        } else {
            (d.inputs / 9, d.outputs, 3)
        };
        let per = d.inputs;
        let pad = if last { 0 } else { 1 };
        let (wn, bn, out) = (
            format!("conv{k}.w"),
            format!("conv{k}.b"),
            format!("conv{k}.y"),
        );
        let bias = &net.params[d.b..d.b + d.outputs];
        let dims = [c_out, c_in, ksize, ksize];
        let c = if let Some(calib) = calib {
            // int8: u8 input (scale from the calibration), 7-bit weights per output channel,
            // an integer convolution, then the same dequantize, bias and ReLU as a dense layer.
            let sx = calib.conv_max_input[k] / 255.0;
            let (wq, sw) = quantize_columns(&net.params[d.w..], per, c_out);
            let mut wo = vec![0i8; c_out * per];
            for co in 0..c_out {
                for r in 0..per {
                    wo[co * per + r] = wq[r * c_out + co];
                }
            }
            let (sn, xq) = (format!("conv{k}.x.scale"), format!("conv{k}.x.q"));
            g.initializer.push(tensor_f32(&sn, &[], &[sx]));
            g.node.push(node(
                "QuantizeLinear",
                &xq,
                &[input.as_str(), sn.as_str(), "zp_u8"],
                &xq,
            ));
            g.initializer.push(tensor_i8(&wn, &dims, &wo));
            let deq: Vec<f32> = sw.iter().map(|s| s * sx).collect();
            let dn = format!("conv{k}.dq");
            g.initializer.push(tensor_f32(&dn, &[c_out, 1, 1], &deq));
            g.initializer.push(tensor_f32(&bn, &[c_out, 1, 1], bias));
            let (ci, cast, scaled) = (
                format!("conv{k}.ci"),
                format!("conv{k}.f"),
                format!("conv{k}.s"),
            );
            let mut cv = node("ConvInteger", &ci, &[&xq, &wn, "zp_u8", "zp_i8"], &ci);
            let cn = cast_to_f32(&cast, &ci);
            cv.attribute
                .push(ints("kernel_shape", &[ksize as i64, ksize as i64]));
            cv.attribute.push(ints("pads", &[pad, pad, pad, pad]));
            g.node.push(cv);
            g.node.push(cn);
            g.node.push(node("Mul", &scaled, &[&cast, &dn], &scaled));
            node("Add", &out, &[&scaled, &bn], &out)
        } else {
            // Our rows are im2col columns `ci·9 + ky·3 + kx` (or `ci` for the 1×1); ONNX wants
            // `[c_out][c_in][ky][kx]`.
            let mut w = vec![0.0f32; c_out * per];
            for co in 0..c_out {
                for r in 0..per {
                    w[co * per + r] = net.params[d.w + r * c_out + co];
                }
            }
            g.initializer.push(tensor_f32(&wn, &dims, &w));
            g.initializer.push(tensor_f32(&bn, &[c_out], bias));
            let mut c = node(
                "Conv",
                &out,
                &[input.as_str(), wn.as_str(), bn.as_str()],
                &out,
            );
            c.attribute
                .push(ints("kernel_shape", &[ksize as i64, ksize as i64]));
            c.attribute.push(ints("pads", &[pad, pad, pad, pad]));
            c
        };
        g.node.push(c);
        input = out;
        if !last {
            let r = format!("conv{k}.relu");
            g.node.push(node("Relu", &r, &[input.as_str()], &r));
            input = r;
        }
    }
    reshape(g, "conv.flat", &input, &[1, ((no + 1) * cells) as i64]);
    slice_1(g, "conv.pack", "conv.flat", 0, no * cells);
    slice_1(g, "conv.unpack", "conv.flat", no * cells, (no + 1) * cells);
    for (out, term) in [(OUTPUTS[0], "conv.pack"), (OUTPUTS[2], "conv.unpack")] {
        let dense = format!("{out}.dense");
        for n in g.node.iter_mut() {
            for o in n.output.iter_mut() {
                if o == out {
                    *o = dense.clone();
                }
            }
        }
        g.node
            .push(node("Add", &format!("{out}.sum"), &[&dense, term], out));
    }
}

fn value_info(name: &str, dims: &[usize]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|&d| tensor_shape_proto::Dimension {
            value: Some(tensor_shape_proto::dimension::Value::DimValue(d as i64)),
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn node(op: &str, name: &str, inputs: &[&str], output: &str) -> NodeProto {
    NodeProto {
        op_type: op.into(),
        name: name.into(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.to_string()],
        ..Default::default()
    }
}

/// Columns `cols` of the `[inputs][outputs]` weight matrix of `d` and the matching bias.
fn columns(params: &[f32], d: &Dense, cols: std::ops::Range<usize>) -> (Vec<f32>, Vec<f32>) {
    let mut w = Vec::with_capacity(d.inputs * cols.len());
    for i in 0..d.inputs {
        w.extend_from_slice(&params[d.w + i * d.outputs + cols.start..][..cols.len()]);
    }
    (w, params[d.b + cols.start..d.b + cols.end].to_vec())
}

/// The dense layers of the exported graph: name, input tensor name, weight, bias, shape, relu.
struct Layer {
    name: String,
    input: String,
    output: String,
    w: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
    outputs: usize,
    relu: bool,
    /// Index of the calibration entry of this layer's input.
    calib: usize,
}

/// The four graph outputs and their columns of the fused head layer.
fn head_outputs(cfg: &NetConfig) -> [(&'static str, std::ops::Range<usize>); 4] {
    let head = cfg.head();
    [
        (OUTPUTS[0], head.pack.clone()),
        (OUTPUTS[1], head.pack_value..head.pack_value + 1),
        (OUTPUTS[2], head.unpack.clone()),
        (OUTPUTS[3], head.unpack_value..head.unpack_value + 1),
    ]
}

fn layers(net: &Net) -> Vec<Layer> {
    let dense = net.cfg.layers();
    let mut out = Vec::new();
    let mut input = INPUT.to_string();
    for (k, d) in dense.iter().take(N_TRUNK).enumerate() {
        let (w, b) = columns(&net.params, d, 0..d.outputs);
        let output = format!("h{}", k + 1);
        out.push(Layer {
            name: format!("trunk{k}"),
            input: input.clone(),
            output: output.clone(),
            w,
            b,
            inputs: d.inputs,
            outputs: d.outputs,
            relu: true,
            calib: k,
        });
        input = output;
    }
    let d = &dense[N_TRUNK];
    for (name, cols) in head_outputs(&net.cfg) {
        let outputs = cols.len();
        let (w, b) = columns(&net.params, d, cols);
        out.push(Layer {
            name: name.to_string(),
            input: input.clone(),
            output: name.to_string(),
            w,
            b,
            inputs: d.inputs,
            outputs,
            relu: false,
            calib: N_TRUNK,
        });
    }
    out
}

fn model(cfg: &NetConfig, graph: GraphProto, kind: &str) -> ModelProto {
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "cell planner::pun".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: format!(
            "PUN two-branch network ({kind}); inputs obs[1,{}]; outputs pack_logits, pack_value, \
             unpack_logits, unpack_value; masks applied outside",
            cfg.obs_len
        ),
        metadata_props: vec![
            StringStringEntryProto {
                key: "pun.config".into(),
                value: serde_json::to_string(cfg).unwrap_or_default(),
            },
            StringStringEntryProto {
                key: "pun.precision".into(),
                value: kind.into(),
            },
        ],
        graph: Some(graph),
        ..Default::default()
    }
}

fn io(cfg: &NetConfig) -> (Vec<ValueInfoProto>, Vec<ValueInfoProto>) {
    let inputs = vec![value_info(INPUT, &[1, cfg.obs_len])];
    let outputs = vec![
        value_info(OUTPUTS[0], &[1, cfg.pack_actions]),
        value_info(OUTPUTS[1], &[1, 1]),
        value_info(OUTPUTS[2], &[1, cfg.unpack_actions]),
        value_info(OUTPUTS[3], &[1, 1]),
    ];
    (inputs, outputs)
}

/// Whether `l` is one of the two critic heads (one output each).
fn is_critic(l: &Layer) -> bool {
    l.name == OUTPUTS[1] || l.name == OUTPUTS[3]
}

/// One dense layer in f32: `MatMul → Add [→ Relu]`.
fn push_f32_layer(g: &mut GraphProto, l: &Layer) {
    let (wn, bn) = (format!("{}.w", l.name), format!("{}.b", l.name));
    g.initializer
        .push(tensor_f32(&wn, &[l.inputs, l.outputs], &l.w));
    g.initializer.push(tensor_f32(&bn, &[l.outputs], &l.b));
    let mm = format!("{}.mm", l.name);
    g.node
        .push(node("MatMul", &mm, &[l.input.as_str(), wn.as_str()], &mm));
    push_bias_relu(g, l, &mm, &bn);
}

/// The end of dense layer `l`: `x + bias` into its output, through a `Relu` where it has one.
fn push_bias_relu(g: &mut GraphProto, l: &Layer, x: &str, bias: &str) {
    if l.relu {
        let z = format!("{}.z", l.name);
        g.node.push(node("Add", &z, &[x, bias], &z));
        g.node
            .push(node("Relu", &format!("{}.relu", l.name), &[&z], &l.output));
    } else {
        g.node.push(node(
            "Add",
            &format!("{}.add", l.name),
            &[x, bias],
            &l.output,
        ));
    }
}

/// The f32 model as ONNX bytes.
pub fn export_f32(net: &Net) -> Vec<u8> {
    let mut g = GraphProto {
        name: "pun_f32".into(),
        ..Default::default()
    };
    for l in layers(net) {
        push_f32_layer(&mut g, &l);
    }
    add_cell_conv(net, &mut g, None);
    (g.input, g.output) = io(&net.cfg);
    model(&net.cfg, g, "f32").encode_to_vec()
}

/// Largest magnitude of a quantized weight: 7 bits, so that no pair of u8 × s8 products
/// overflows 16 bits (see the module documentation).
pub const WEIGHT_MAX: f32 = 63.0;

/// Symmetric per-column quantization of a `[inputs][outputs]` matrix to integers in
/// [−[`WEIGHT_MAX`], [`WEIGHT_MAX`]]: values and scales.
pub fn quantize_columns(w: &[f32], inputs: usize, outputs: usize) -> (Vec<i8>, Vec<f32>) {
    let mut scale = vec![0.0f32; outputs];
    for i in 0..inputs {
        for (j, s) in scale.iter_mut().enumerate() {
            *s = s.max(w[i * outputs + j].abs());
        }
    }
    for s in &mut scale {
        *s = if *s > 0.0 { *s / WEIGHT_MAX } else { 1.0 };
    }
    let q = w
        .iter()
        .enumerate()
        .map(|(k, &v)| {
            (v / scale[k % outputs])
                .round()
                .clamp(-WEIGHT_MAX, WEIGHT_MAX) as i8
        })
        .collect();
    (q, scale)
}

/// The int8 model as ONNX bytes, with activation scales from `calib`.
pub fn export_int8(net: &Net, calib: &Calibration) -> Vec<u8> {
    let mut g = GraphProto {
        name: "pun_int8".into(),
        ..Default::default()
    };
    g.initializer.push(tensor_u8("zp_u8", &[], &[0]));
    g.initializer.push(tensor_i8("zp_i8", &[], &[0]));
    let mut quantized: Vec<String> = Vec::new();
    for l in layers(net) {
        // The two critics stay f32: PUN picks its branch by comparing them, the decision most
        // sensitive to rounding, and they are 2 · (inputs + 1) of the weights.
        if is_critic(&l) {
            push_f32_layer(&mut g, &l);
            continue;
        }
        let sx = calib.max_input[l.calib] / 255.0;
        // One QuantizeLinear per distinct layer input (the two actor heads share theirs).
        let xq = format!("{}.q", l.input);
        if !quantized.contains(&xq) {
            let sn = format!("{}.scale", l.input);
            g.initializer.push(tensor_f32(&sn, &[], &[sx]));
            g.node.push(node(
                "QuantizeLinear",
                &xq,
                &[l.input.as_str(), sn.as_str(), "zp_u8"],
                &xq,
            ));
            quantized.push(xq.clone());
        }
        let (wq, sw) = quantize_columns(&l.w, l.inputs, l.outputs);
        let (wn, bn, dn) = (
            format!("{}.wq", l.name),
            format!("{}.b", l.name),
            format!("{}.dq", l.name),
        );
        g.initializer
            .push(tensor_i8(&wn, &[l.inputs, l.outputs], &wq));
        g.initializer.push(tensor_f32(&bn, &[l.outputs], &l.b));
        let deq: Vec<f32> = sw.iter().map(|s| s * sx).collect();
        g.initializer.push(tensor_f32(&dn, &[l.outputs], &deq));
        let mm = format!("{}.mmi", l.name);
        g.node.push(node(
            "MatMulInteger",
            &mm,
            &[xq.as_str(), wn.as_str(), "zp_u8", "zp_i8"],
            &mm,
        ));
        let cast = format!("{}.f", l.name);
        g.node.push(cast_to_f32(&cast, &mm));
        let scaled = format!("{}.s", l.name);
        g.node
            .push(node("Mul", &scaled, &[cast.as_str(), dn.as_str()], &scaled));
        push_bias_relu(&mut g, &l, &scaled, &bn);
    }
    // The cell convolution, where there is one, in int8 too.
    add_cell_conv(net, &mut g, Some(calib));
    (g.input, g.output) = io(&net.cfg);
    model(&net.cfg, g, "int8").encode_to_vec()
}

/// The largest layer width or input length [`import_f32`] accepts.
pub const MAX_WIDTH: usize = 1 << 16;

/// Why an ONNX file could not be read back into a [`Net`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ImportError {
    #[error("not an ONNX model: {0}")]
    Decode(String),
    #[error("the model carries no pun.config metadata (not a PUN export)")]
    NoConfig,
    #[error("the model's pun.config has a size of 0 or above {MAX_WIDTH}: {0}")]
    Config(String),
    #[error("the model is a {0} export; only f32 exports can be read back")]
    Precision(String),
    #[error("initializer {0} is missing")]
    Missing(String),
    #[error("initializer {name} has {got} values, expected {want} (f32, raw data)")]
    Shape {
        name: String,
        got: usize,
        want: usize,
    },
    #[error("initializer {0} holds a non-finite value")]
    NonFinite(String),
}

/// Reads an f32 export ([`export_f32`]) back into the [`Net`] it was made from: its
/// configuration from the metadata, every weight and bias from the initializers.
pub fn import_f32(bytes: &[u8]) -> Result<Net, ImportError> {
    let m = ModelProto::decode(bytes).map_err(|e| ImportError::Decode(e.to_string()))?;
    let cfg = config_of(bytes).ok_or(ImportError::NoConfig)?;
    // Sizes beyond any PUN network are refused before they are multiplied.
    let sizes = [cfg.obs_len, cfg.pack_actions, cfg.unpack_actions];
    if sizes
        .iter()
        .chain(&cfg.hidden)
        .any(|&n| n == 0 || n > MAX_WIDTH)
    {
        return Err(ImportError::Config(format!("{cfg:?}")));
    }
    if let Some(c) = cfg.conv {
        let sides = c.l >= 1
            && c.w >= 1
            && c.l <= crate::world::geometry::MAX_SIDE
            && c.w <= crate::world::geometry::MAX_SIDE;
        if !sides
            || c.channels == 0
            || c.channels > 1024
            || c.cells() != cfg.unpack_actions
            || cfg.obs_len < cfg.planes() * c.cells()
        {
            return Err(ImportError::Config(format!("{cfg:?}")));
        }
    }
    if let Some(p) = m.metadata_props.iter().find(|p| p.key == "pun.precision") {
        if p.value != "f32" {
            return Err(ImportError::Precision(p.value.clone()));
        }
    }
    let graph = m.graph.unwrap_or_default();
    let read = |name: &str, want: usize| -> Result<Vec<f32>, ImportError> {
        let t = graph
            .initializer
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| ImportError::Missing(name.into()))?;
        if t.data_type != DataType::Float as i32 || t.raw_data.len() != want * 4 {
            return Err(ImportError::Shape {
                name: name.into(),
                got: t.raw_data.len() / 4,
                want,
            });
        }
        let v: Vec<f32> = t
            .raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if v.iter().any(|x| !x.is_finite()) {
            return Err(ImportError::NonFinite(name.into()));
        }
        Ok(v)
    };
    // A configuration larger than the initializers is refused before anything is allocated.
    let held: usize = graph.initializer.iter().map(|t| t.raw_data.len() / 4).sum();
    if cfg.n_params() > held {
        return Err(ImportError::Shape {
            name: "pun.config".into(),
            got: held,
            want: cfg.n_params(),
        });
    }
    let mut net = Net {
        params: vec![0.0; cfg.n_params()],
        cfg,
    };
    let dense = net.cfg.layers();
    // The same layers, names and column ranges as `layers`, in reverse.
    let mut parts: Vec<(String, Dense, std::ops::Range<usize>)> = dense
        .iter()
        .take(N_TRUNK)
        .enumerate()
        .map(|(k, d)| (format!("trunk{k}"), *d, 0..d.outputs))
        .collect();
    for (name, cols) in head_outputs(&net.cfg) {
        parts.push((name.to_string(), dense[N_TRUNK], cols));
    }
    for (name, d, cols) in parts {
        let n = cols.len();
        let w = read(&format!("{name}.w"), d.inputs * n)?;
        let b = read(&format!("{name}.b"), n)?;
        for i in 0..d.inputs {
            net.params[d.w + i * d.outputs + cols.start..][..n].copy_from_slice(&w[i * n..][..n]);
        }
        net.params[d.b + cols.start..d.b + cols.end].copy_from_slice(&b);
    }
    // The cell convolution: `[c_out][c_in][ky][kx]` back into im2col rows.
    if let Some(layers) = net.cfg.conv_layers() {
        for (k, d) in layers.iter().enumerate() {
            let (per, c_out) = (d.inputs, d.outputs);
            let w = read(&format!("conv{k}.w"), c_out * per)?;
            let b = read(&format!("conv{k}.b"), c_out)?;
            for co in 0..c_out {
                for r in 0..per {
                    net.params[d.w + r * c_out + co] = w[co * per + r];
                }
            }
            net.params[d.b..d.b + c_out].copy_from_slice(&b);
        }
    }
    Ok(net)
}

/// The MDP settings a model was trained under, recorded in its metadata as `pun.env`, so that
/// evaluation and the cell act under the same masks.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelEnv {
    pub heuristic_masks: bool,
    pub unpack_when_stuck: bool,
    /// Proactive swaps the network learned to judge ([`crate::mdp::EnvConfig::swap_unpacks`];
    /// a distilled network plays with those its teacher had, 0 for older models). Not written
    /// when 0, so the files made before it existed are made again byte for byte.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub swap_unpacks: u8,
    /// The unpack depth ([`crate::mdp::EnvConfig::unpack_depth`]) the network alone was trained
    /// and selected at; 0 (not written): none recorded, the player's default.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub unpack_depth: u8,
    /// The feasibility rule the network was trained under, when it is not the headline `code`
    /// rule (`None`, not written: so the files made before it existed are made again byte for
    /// byte). Written as `cell eval --rule` reads it, e.g. `"support:0.3"`.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "rule_text")]
    pub rule: Option<Rule>,
}

impl ModelEnv {
    /// The field [`ModelEnv::rule`] for a network trained under `rule`.
    pub fn rule_field(rule: Rule) -> Option<Rule> {
        (rule != Rule::Code).then_some(rule)
    }

    /// The rule the network was trained under (`code` when none is recorded).
    pub fn trained_rule(&self) -> Rule {
        self.rule.unwrap_or(Rule::Code)
    }
}

fn is_zero(v: &u8) -> bool {
    *v == 0
}

/// A rule in `pun.env` as its text (`support:0.3`), read back through [`Rule`]'s parser so a
/// file naming an unknown rule is refused like a bad `--rule`.
mod rule_text {
    use crate::world::feasibility::Rule;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(r: &Option<Rule>, s: S) -> Result<S::Ok, S::Error> {
        match r {
            Some(r) => s.serialize_str(&r.to_string()),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Rule>, D::Error> {
        match Option::<String>::deserialize(d)? {
            Some(t) => t.parse().map(Some).map_err(serde::de::Error::custom),
            None => Ok(None),
        }
    }
}

/// `bytes` (an exported model) with `env` recorded in its metadata; `None` if `bytes` is not a
/// model.
pub fn with_env(bytes: &[u8], env: ModelEnv) -> Option<Vec<u8>> {
    let mut m = ModelProto::decode(bytes).ok()?;
    m.metadata_props.retain(|p| p.key != "pun.env");
    m.metadata_props.push(StringStringEntryProto {
        key: "pun.env".into(),
        value: serde_json::to_string(&env).ok()?,
    });
    Some(m.encode_to_vec())
}

/// The MDP settings recorded by [`with_env`], if any (older models carry none). A record that
/// is present but unreadable (a rule this build does not know, say) counts as none and is
/// logged, so the model is not played under its recorded masks silently.
pub fn env_of(bytes: &[u8]) -> Option<ModelEnv> {
    let m = ModelProto::decode(bytes).ok()?;
    let v = m.metadata_props.iter().find(|p| p.key == "pun.env")?;
    match serde_json::from_str(&v.value) {
        Ok(e) => Some(e),
        Err(e) => {
            log::warn!(
                "the model's pun.env record {:?} is unreadable ({e}): treated as a model without one",
                v.value
            );
            None
        }
    }
}

/// The network configuration recorded in an exported model's metadata, if present.
pub fn config_of(bytes: &[u8]) -> Option<NetConfig> {
    let m = ModelProto::decode(bytes).ok()?;
    let v = m.metadata_props.iter().find(|p| p.key == "pun.config")?;
    let cfg: NetConfig = serde_json::from_str(&v.value).ok()?;
    // Derived planes: placement planes per orientation (at most two), then unpack planes.
    super::features::DerivedSets::of(cfg.derived).map(|_| cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_net() -> Net {
        let cfg = NetConfig {
            obs_len: 7,
            hidden: [5, 4, 6, 3, 4],
            pack_actions: 6,
            unpack_actions: 3,
            conv: None,
            derived: 0,
        };
        Net::new(cfg, 9)
    }

    #[test]
    fn a_conv_export_reads_back_into_the_same_net() {
        let mut cfg = small_net().cfg;
        cfg.obs_len = 4 * 6 + 1;
        cfg.pack_actions = 6;
        cfg.unpack_actions = 6;
        cfg.conv = Some(crate::pun::net::CellConv {
            channels: 3,
            l: 2,
            w: 3,
        });
        let mut net = Net::new(cfg, 4);
        for (i, v) in net.params.iter_mut().enumerate() {
            *v = (i as f32 * 0.13).sin();
        }
        assert_eq!(import_f32(&export_f32(&net)).expect("imports"), net);
    }

    #[test]
    fn an_f32_export_reads_back_into_the_same_net() {
        let net = small_net();
        let back = import_f32(&export_f32(&net)).expect("import");
        assert_eq!(back, net);
        // An int8 export is not an f32 one; garbage is no model.
        let calib = Calibration::from_states(&net, &[0.5; 7]);
        assert_eq!(
            import_f32(&export_int8(&net, &calib)),
            Err(ImportError::Precision("int8".into()))
        );
        assert!(matches!(
            import_f32(b"not a model"),
            Err(ImportError::Decode(_)) | Err(ImportError::NoConfig)
        ));
    }

    /// The f32 export of `net` with `edit` applied to its initializer `name`.
    fn tampered(net: &Net, name: &str, edit: impl FnOnce(&mut TensorProto)) -> ModelProto {
        let mut m = ModelProto::decode(export_f32(net).as_slice()).expect("decode");
        let g = m.graph.as_mut().expect("graph");
        let t = g.initializer.iter_mut().find(|t| t.name == name);
        edit(t.expect("initializer"));
        m
    }

    /// The f32 export of [`small_net`] with its metadata claiming `net.cfg` instead.
    fn export_config_only(net: &Net) -> Vec<u8> {
        let mut m = ModelProto::decode(export_f32(&small_net()).as_slice()).expect("decode");
        for p in &mut m.metadata_props {
            if p.key == "pun.config" {
                p.value = serde_json::to_string(&net.cfg).expect("json");
            }
        }
        m.encode_to_vec()
    }

    #[test]
    fn a_non_finite_or_missing_weight_is_refused() {
        let net = small_net();
        let m = tampered(&net, "trunk2.w", |t| {
            t.raw_data[0..4].copy_from_slice(&f32::NAN.to_le_bytes())
        });
        assert_eq!(
            import_f32(&m.encode_to_vec()),
            Err(ImportError::NonFinite("trunk2.w".into()))
        );
        let mut m = tampered(&net, "pack_value.b", |t| t.name = "renamed".into());
        assert_eq!(
            import_f32(&m.encode_to_vec()),
            Err(ImportError::Missing("pack_value.b".into()))
        );
        // A configuration of absurd size is refused before it is multiplied out.
        let mut huge = net.clone();
        huge.cfg.obs_len = usize::MAX;
        let bytes = export_config_only(&huge);
        assert!(matches!(import_f32(&bytes), Err(ImportError::Config(_))));
        // Fewer values than the configuration needs: refused before anything is allocated.
        let g = m.graph.as_mut().expect("graph");
        g.initializer.retain(|t| t.name != "renamed");
        assert!(matches!(
            import_f32(&m.encode_to_vec()),
            Err(ImportError::Shape { .. })
        ));
    }

    #[test]
    fn quantized_weights_stay_within_seven_bits() {
        let net = small_net();
        let d = net.cfg.layers()[1];
        let w = &net.params[d.w..d.w + d.inputs * d.outputs];
        let (q, s) = quantize_columns(w, d.inputs, d.outputs);
        assert!(q.iter().all(|&v| (-63..=63).contains(&v)));
        // Each column's largest weight maps onto the end of the range.
        for j in 0..d.outputs {
            let top = (0..d.inputs)
                .map(|i| q[i * d.outputs + j].unsigned_abs())
                .max();
            assert_eq!(top, Some(63));
            assert!(s[j] > 0.0);
        }
    }

    #[test]
    fn per_column_quantization_round_trips() {
        let w = [0.5f32, -2.0, 0.25, 1.0, -0.5, 0.0];
        let (q, s) = quantize_columns(&w, 2, 3);
        assert_eq!(s.len(), 3);
        for (k, &v) in w.iter().enumerate() {
            let back = q[k] as f32 * s[k % 3];
            assert!((back - v).abs() <= s[k % 3] * 0.5 + 1e-7);
        }
        assert_eq!(q[1], -63);
    }

    #[test]
    fn metadata_carries_the_training_env() {
        let net = crate::pun::net::Net::new(
            NetConfig {
                obs_len: 8,
                hidden: [4; crate::pun::net::N_TRUNK],
                pack_actions: 3,
                unpack_actions: 3,
                conv: None,
                derived: 0,
            },
            1,
        );
        let plain = export_f32(&net);
        assert_eq!(env_of(&plain), None);
        let env = ModelEnv {
            heuristic_masks: false,
            unpack_when_stuck: true,
            swap_unpacks: 2,
            unpack_depth: 1,
            rule: None,
        };
        let tagged = with_env(&plain, env).expect("a model");
        assert_eq!(env_of(&tagged), Some(env));
        // A rule other than `code` is written as `--rule` reads it and read back; `code` is
        // not written at all.
        let support = ModelEnv {
            rule: ModelEnv::rule_field(Rule::Support(0.3)),
            ..env
        };
        assert_eq!(ModelEnv::rule_field(Rule::Code), None);
        let json = serde_json::to_string(&support).expect("json");
        assert!(json.contains(r#""rule":"support:0.3""#), "{json}");
        assert!(!serde_json::to_string(&env).expect("json").contains("rule"));
        let tagged = with_env(&plain, support).expect("a model");
        assert_eq!(env_of(&tagged), Some(support));
        assert_eq!(support.trained_rule(), Rule::Support(0.3));
        assert_eq!(env.trained_rule(), Rule::Code);
        // An unknown rule makes the record unreadable, not a silent `code`.
        let bad: Result<ModelEnv, _> = serde_json::from_str(
            r#"{"heuristic_masks":false,"unpack_when_stuck":true,"rule":"support:7"}"#,
        );
        assert!(bad.is_err());
        assert_eq!(config_of(&tagged), Some(net.cfg.clone()));
        assert_eq!(with_env(b"not a model", env), None);
    }

    #[test]
    fn metadata_carries_the_config() {
        let cfg = NetConfig {
            obs_len: 5,
            hidden: [4, 4, 4, 4, 4],
            pack_actions: 3,
            unpack_actions: 3,
            conv: None,
            derived: 0,
        };
        let bytes = export_f32(&Net::new(cfg.clone(), 1));
        assert_eq!(config_of(&bytes), Some(cfg));
    }
}
