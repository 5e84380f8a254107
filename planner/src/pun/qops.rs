//! int8 layers that pay at batch 1: fused quantized dense and convolution ops for tract.
//!
//! tract 0.23 runs `MatMulInteger` on its 8 × 8 integer tiles (`avx2_mmm_i32_8x8` on AVX2), and
//! at batch 1 seven of a tile's eight columns multiply padding; on AMD EPYC the int8 network was
//! ~55× slower than f32 (`models/MODEL_CARD.md`, "Where int8 time goes"). This module gives tract
//! two ops of its own, registered in its ONNX op table, and a pass over the ONNX graph that puts
//! them in place of the chains our int8 export writes ([`super::onnx::export_int8`]):
//!
//! ```text
//! QuantizeLinear(x) → MatMulInteger | ConvInteger → Cast(f32) → Mul(dequant) → Add(bias) [→ Relu]
//! ```
//!
//! becomes one `PunQDense` / `PunQConv` node with the same inputs and output. The file on disk is
//! unchanged (standard ONNX: onnxruntime runs it as before); only tract's plan differs. Each
//! fused op computes exactly the chain's arithmetic: `QuantizeLinear` as the ONNX spec writes it
//! (`round_ties_even(x / scale)`, saturated to `0..=255`), the integer product in `i32` (exact), the
//! same f32 multiply, add and ReLU in the same order.
//!
//! The product is a u8 × i8 matrix kernel laid out for one row (or two) at a time: weights in
//! blocks of 8 outputs × 4 inputs, the input broadcast 4 bytes at a time, `vpmaddubsw` (u8 × i8
//! pairs into i16) then `vpmaddwd` by ones into i32. The pairs cannot saturate: inputs are at most
//! 255 and weights at most 63 in magnitude ([`super::onnx::WEIGHT_MAX`]), so a pair is at most
//! 32 130 < 32 767; a weight outside ±63 makes the pass leave the chain to tract. The AVX2 path is
//! taken through `pulp`'s runtime-checked `V3` token (no `unsafe` here); every other CPU runs the
//! portable loop, which gives the same integers.
//!
//! Why one long file (888 lines): the fused ops, their kernels and the graph rewrite that places
//! them; 75 lines are tests.

use std::collections::HashMap;
use std::sync::Arc;

use tract_onnx::pb::{attribute_proto::AttributeType, tensor_proto::DataType};
use tract_onnx::pb::{AttributeProto, GraphProto, NodeProto, TensorProto};
use tract_onnx::tract_hir::internal::*;

/// The largest weight magnitude the kernel accepts (pairs of u8 × i8 products stay in i16).
pub const MAX_WEIGHT: i8 = 63;

/// A u8 × i8 weight matrix packed for the kernel: `n` outputs in blocks of 8, `k` inputs in
/// groups of 4; block `b`, group `g` holds `[o0k0 o0k1 o0k2 o0k3 o1k0 …]` for outputs `8b..8b+8`
/// and inputs `4g..4g+4` (zero past `n` or `k`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QMatrix {
    k: usize,
    n: usize,
    groups: usize,
    blocks: Arc<Vec<[i8; 32]>>,
}

impl QMatrix {
    /// Packs `w(o, i)` for `o < n`, `i < k`. `None` when a weight is outside ±[`MAX_WEIGHT`].
    pub fn new(k: usize, n: usize, w: impl Fn(usize, usize) -> i8) -> Option<QMatrix> {
        let groups = k.div_ceil(4);
        let nb = n.div_ceil(8);
        let mut blocks = vec![[0i8; 32]; nb * groups];
        for b in 0..nb {
            for g in 0..groups {
                for o in 0..8 {
                    for j in 0..4 {
                        let (oo, ii) = (b * 8 + o, g * 4 + j);
                        if oo < n && ii < k {
                            let v = w(oo, ii);
                            if !(-MAX_WEIGHT..=MAX_WEIGHT).contains(&v) {
                                return None;
                            }
                            blocks[b * groups + g][o * 4 + j] = v;
                        }
                    }
                }
            }
        }
        Some(QMatrix {
            k,
            n,
            groups,
            blocks: Arc::new(blocks),
        })
    }

    /// Bytes of one input row as the kernel reads it (`k` rounded up to a multiple of 4).
    pub fn row_len(&self) -> usize {
        self.groups * 4
    }

    pub fn inputs(&self) -> usize {
        self.k
    }

    pub fn outputs(&self) -> usize {
        self.n
    }

    /// `out[r·n + o] = Σ_i x[r·row_len + i] · w(o, i)` for every row of `x` (rows of
    /// [`QMatrix::row_len`] bytes, zero past `k`).
    pub fn product(&self, x: &[u8], out: &mut [i32]) {
        let rows = x.len() / self.row_len();
        debug_assert!(out.len() >= rows * self.n);
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = pulp::x86::V3::try_new() {
            simd.vectorize(|| self.product_avx2(simd, x, rows, out));
            return;
        }
        self.product_portable(x, rows, out);
    }

    /// The portable loop (any CPU; also the reference the AVX2 path is tested against).
    pub fn product_portable(&self, x: &[u8], rows: usize, out: &mut [i32]) {
        let (rl, nb) = (self.row_len(), self.n.div_ceil(8));
        for r in 0..rows {
            let row = &x[r * rl..(r + 1) * rl];
            for b in 0..nb {
                let mut acc = [0i32; 8];
                for (g, q) in row.chunks_exact(4).enumerate() {
                    let w = &self.blocks[b * self.groups + g];
                    for (o, a) in acc.iter_mut().enumerate() {
                        for j in 0..4 {
                            *a += q[j] as i32 * w[o * 4 + j] as i32;
                        }
                    }
                }
                for (o, a) in acc.iter().enumerate() {
                    if b * 8 + o < self.n {
                        out[r * self.n + b * 8 + o] = *a;
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn product_avx2(&self, simd: pulp::x86::V3, x: &[u8], rows: usize, out: &mut [i32]) {
        use core::arch::x86_64::__m256i;
        let (rl, n, groups) = (self.row_len(), self.n, self.groups);
        let nb = n.div_ceil(8);
        let ones = simd.avx._mm256_set1_epi16(1);
        let zero = simd.avx._mm256_setzero_si256();
        let mut r = 0;
        while r < rows {
            // Two rows at a time share every weight load; a last odd row is paired with itself.
            let two = r + 1 < rows;
            let r0 = &x[r * rl..(r + 1) * rl];
            let r1 = if two {
                &x[(r + 1) * rl..(r + 2) * rl]
            } else {
                r0
            };
            let mut b = 0;
            while b < nb {
                let m = (nb - b).min(4);
                let mut acc0 = [zero; 4];
                let mut acc1 = [zero; 4];
                let w = &self.blocks[b * groups..];
                for (g, (q0, q1)) in r0.chunks_exact(4).zip(r1.chunks_exact(4)).enumerate() {
                    let x0 = simd
                        .avx
                        ._mm256_set1_epi32(i32::from_le_bytes([q0[0], q0[1], q0[2], q0[3]]));
                    let x1 = simd
                        .avx
                        ._mm256_set1_epi32(i32::from_le_bytes([q1[0], q1[1], q1[2], q1[3]]));
                    for j in 0..m {
                        let wv: __m256i = pulp::cast(w[j * groups + g]);
                        let p0 = simd.avx2._mm256_maddubs_epi16(x0, wv);
                        let p1 = simd.avx2._mm256_maddubs_epi16(x1, wv);
                        acc0[j] = simd
                            .avx2
                            ._mm256_add_epi32(acc0[j], simd.avx2._mm256_madd_epi16(p0, ones));
                        acc1[j] = simd
                            .avx2
                            ._mm256_add_epi32(acc1[j], simd.avx2._mm256_madd_epi16(p1, ones));
                    }
                }
                for j in 0..m {
                    let v0: [i32; 8] = pulp::cast(acc0[j]);
                    let v1: [i32; 8] = pulp::cast(acc1[j]);
                    for o in 0..8 {
                        let oo = (b + j) * 8 + o;
                        if oo < n {
                            out[r * n + oo] = v0[o];
                            if two {
                                out[(r + 1) * n + oo] = v1[o];
                            }
                        }
                    }
                }
                b += m;
            }
            r += 2;
        }
    }
}

/// ONNX `QuantizeLinear` to u8 with zero point 0: `round_ties_even(x / scale)` saturated.
#[inline(always)]
pub fn quantize_u8(x: f32, scale: f32) -> u8 {
    // Saturate first (`max` takes the number when the other side is NaN, so NaN gives 0, as
    // onnxruntime's conversion does), then round: for 0 ≤ v ≤ 255, v + 2²³ is rounded to an
    // integer, ties to even (f32 addition rounds to nearest even), and that integer is the low
    // byte of its bits. No call to libm's `roundevenf` (x86-64 has no rounding instruction
    // before SSE4.1) and no saturating float-to-int cast, so the loop vectorizes.
    const MAGIC: f32 = 8_388_608.0;
    #[allow(clippy::manual_clamp)] // clamp would keep NaN
    let v = (x / scale).max(0.0).min(255.0);
    ((v + MAGIC).to_bits() & 0xff) as u8
}

/// [`quantize_u8`] of every value of `src` into `dst` (vectorized where the CPU allows).
pub fn quantize_into(src: &[f32], scale: f32, dst: &mut [u8]) {
    pulp::Arch::new().dispatch(
        #[inline(always)]
        || {
            for (d, &v) in dst.iter_mut().zip(src) {
                *d = quantize_u8(v, scale);
            }
        },
    );
}

/// The f32 end of a fused layer: per output `relu?(acc as f32 · dequant[o] + bias[o])`.
#[derive(Clone, Debug, PartialEq)]
pub struct Requant {
    pub dequant: Arc<Vec<f32>>,
    pub bias: Arc<Vec<f32>>,
    pub relu: bool,
}

impl Requant {
    #[inline]
    fn apply(&self, o: usize, acc: i32) -> f32 {
        let v = acc as f32 * self.dequant[o] + self.bias[o];
        if self.relu {
            v.max(0.0)
        } else {
            v
        }
    }
}

/// `QuantizeLinear → MatMulInteger → Cast → Mul → Add [→ Relu]` over `[rows, k]`.
#[derive(Clone, Debug, PartialEq)]
pub struct PunQDense {
    pub scale: f32,
    pub w: QMatrix,
    pub out: Requant,
}
impl Eq for PunQDense {}

impl Op for PunQDense {
    fn name(&self) -> StaticName {
        "PunQDense".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "u8×i8 {}×{}, input scale {}, relu {}",
            self.w.k, self.w.n, self.scale, self.out.relu
        )])
    }

    op_as_typed_op!();
}

fn plain_f32(t: &TValue) -> TractResult<&[f32]> {
    t.try_as_plain_ram()?.as_slice::<f32>()
}

impl EvalOp for PunQDense {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = args_1!(inputs);
        let shape: TVec<usize> = x.shape().into();
        let xs = plain_f32(&x)?;
        let (k, n, rl) = (self.w.k, self.w.n, self.w.row_len());
        ensure!(
            shape.len() == 2 && shape[1] == k,
            "PunQDense wants [rows, {k}], got {shape:?}"
        );
        let rows = shape[0];
        let mut q = vec![0u8; rows * rl];
        for r in 0..rows {
            quantize_into(
                &xs[r * k..(r + 1) * k],
                self.scale,
                &mut q[r * rl..r * rl + k],
            );
        }
        let mut acc = vec![0i32; rows * n];
        self.w.product(&q, &mut acc);
        let out: Vec<f32> = acc
            .iter()
            .enumerate()
            .map(|(i, &a)| self.out.apply(i % n, a))
            .collect();
        Ok(tvec!(Tensor::from_shape(&[rows, n], &out)?.into_tvalue()))
    }
}

impl TypedOp for PunQDense {
    as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(inputs[0].rank() == 2, "PunQDense wants a rank-2 input");
        Ok(tvec!(f32::fact([
            inputs[0].shape[0].clone(),
            self.w.n.to_dim()
        ])))
    }
}

/// `QuantizeLinear → ConvInteger → Cast → Mul → Add [→ Relu]` over `[1, c_in, l, w]`, stride 1,
/// square kernel `ksize` (1 or 3) with `pad` zeros on every side (`pad = ksize / 2`: the output
/// has the input's size).
#[derive(Clone, Debug, PartialEq)]
pub struct PunQConv {
    pub scale: f32,
    pub c_in: usize,
    pub ksize: usize,
    /// Rows of im2col `(ky·ksize + kx)·c_in + ci`, one output channel per column.
    pub w: QMatrix,
    pub out: Requant,
}
impl Eq for PunQConv {}

impl Op for PunQConv {
    fn name(&self) -> StaticName {
        "PunQConv".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "u8×i8 {}×{} conv {} → {}, input scale {}, relu {}",
            self.ksize, self.ksize, self.c_in, self.w.n, self.scale, self.out.relu
        )])
    }

    op_as_typed_op!();
}

impl EvalOp for PunQConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = args_1!(inputs);
        let shape: TVec<usize> = x.shape().into();
        let xs = plain_f32(&x)?;
        ensure!(
            shape.len() == 4 && shape[0] == 1 && shape[1] == self.c_in,
            "PunQConv wants [1, {}, l, w], got {shape:?}",
            self.c_in
        );
        let (c_in, l, wd, ks) = (self.c_in, shape[2], shape[3], self.ksize);
        let cells = l * wd;
        let pad = (ks / 2) as isize;
        // The input quantized cell-major ([cell][ci]), so each kernel tap is one run of c_in bytes.
        let mut planes = vec![0u8; cells * c_in];
        quantize_into(&xs[..cells * c_in], self.scale, &mut planes);
        let mut q = vec![0u8; cells * c_in];
        for (cell, dst) in q.chunks_exact_mut(c_in).enumerate() {
            for (ci, d) in dst.iter_mut().enumerate() {
                *d = planes[ci * cells + cell];
            }
        }
        let rl = self.w.row_len();
        let mut cols = vec![0u8; cells * rl];
        for x0 in 0..l {
            for y0 in 0..wd {
                let row = &mut cols[(x0 * wd + y0) * rl..(x0 * wd + y0 + 1) * rl];
                // The taps of one kernel row are neighbours in the cell-major input: one run of
                // (taps inside the map) · c_in bytes per kernel row.
                let y_lo = (y0 as isize - pad).max(0) as usize;
                let y_hi = ((y0 as isize - pad + ks as isize) as usize).min(wd);
                if y_lo >= y_hi {
                    continue;
                }
                let kx0 = (y_lo as isize - (y0 as isize - pad)) as usize;
                for ky in 0..ks {
                    let xx = x0 as isize + ky as isize - pad;
                    if xx < 0 || xx >= l as isize {
                        continue; // zero padding (the zero point is 0)
                    }
                    let src = (xx as usize * wd + y_lo) * c_in;
                    let len = (y_hi - y_lo) * c_in;
                    let dst = (ky * ks + kx0) * c_in;
                    row[dst..dst + len].copy_from_slice(&q[src..src + len]);
                }
            }
        }
        let n = self.w.n;
        let mut acc = vec![0i32; cells * n];
        self.w.product(&cols, &mut acc);
        let mut t = Tensor::zero::<f32>(&[1, n, l, wd])?;
        let mut view = t.try_as_plain_ram_mut()?;
        let out = view.as_slice_mut::<f32>()?;
        for (co, plane) in out.chunks_exact_mut(cells).enumerate() {
            let (dq, b) = (self.out.dequant[co], self.out.bias[co]);
            for (cell, o) in plane.iter_mut().enumerate() {
                let v = acc[cell * n + co] as f32 * dq + b;
                *o = if self.out.relu { v.max(0.0) } else { v };
            }
        }
        Ok(tvec!(t.into_tvalue()))
    }
}

impl TypedOp for PunQConv {
    as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let s = &inputs[0].shape;
        ensure!(s.rank() == 4, "PunQConv wants a rank-4 input");
        Ok(tvec!(f32::fact([
            s[0].clone(),
            self.w.n.to_dim(),
            s[2].clone(),
            s[3].clone()
        ])))
    }
}

// ---- The ONNX side: the op builders tract's parser calls, and the fusing pass. ----

const DENSE: &str = "PunQDense";
const CONV: &str = "PunQConv";

fn attr<'a>(node: &'a NodeProto, name: &str) -> TractResult<&'a AttributeProto> {
    node.attribute
        .iter()
        .find(|a| a.name == name)
        .with_context(|| format!("{} has no attribute {name}", node.name))
}

/// The largest size a fused op takes (inputs, outputs, channels).
const MAX_SIZE: i64 = 1 << 16;

/// A size attribute in `1..=MAX_SIZE` (a file could carry a fused node of its own).
fn size(node: &NodeProto, name: &str) -> TractResult<usize> {
    let v = attr(node, name)?.i;
    ensure!(
        (1..=MAX_SIZE).contains(&v),
        "{} attribute {name} = {v}: outside 1..={MAX_SIZE}",
        node.name
    );
    Ok(v as usize)
}

fn attr_f32s(node: &NodeProto, name: &str) -> TractResult<Vec<f32>> {
    let t = attr(node, name)?
        .t
        .as_ref()
        .with_context(|| format!("{name} is not a tensor"))?;
    f32s(t).with_context(|| format!("{name} is not raw f32"))
}

fn attr_i8s(node: &NodeProto, name: &str) -> TractResult<Vec<i8>> {
    let t = attr(node, name)?
        .t
        .as_ref()
        .with_context(|| format!("{name} is not a tensor"))?;
    i8s(t).with_context(|| format!("{name} is not raw i8"))
}

fn requant(node: &NodeProto, n: usize) -> TractResult<Requant> {
    let dequant = attr_f32s(node, "dequant")?;
    let bias = attr_f32s(node, "bias")?;
    ensure!(dequant.len() == n && bias.len() == n, "requant length");
    Ok(Requant {
        dequant: Arc::new(dequant),
        bias: Arc::new(bias),
        relu: attr(node, "relu")?.i != 0,
    })
}

type Built = TractResult<(Box<dyn InferenceOp>, Vec<String>)>;

fn build_dense(_ctx: &tract_onnx::model::ParsingContext, node: &NodeProto) -> Built {
    let (k, n) = (size(node, "k")?, size(node, "n")?);
    let w = attr_i8s(node, "w")?;
    ensure!(
        k.checked_mul(n) == Some(w.len()),
        "PunQDense weights: {} for {k}×{n}",
        w.len()
    );
    // ONNX MatMul weights are [k][n].
    let m = QMatrix::new(k, n, |o, i| w[i * n + o]).context("weight beyond ±63")?;
    let op = PunQDense {
        scale: attr(node, "scale")?.f,
        w: m,
        out: requant(node, n)?,
    };
    Ok((inference_wrap(op, 1, fused_rules), vec![]))
}

fn build_conv(_ctx: &tract_onnx::model::ParsingContext, node: &NodeProto) -> Built {
    let (c_in, n, ks) = (size(node, "c_in")?, size(node, "n")?, size(node, "ksize")?);
    ensure!(ks == 1 || ks == 3, "PunQConv kernel {ks}: 1 or 3 only");
    let w = attr_i8s(node, "w")?;
    ensure!(
        n.checked_mul(c_in * ks * ks) == Some(w.len()),
        "PunQConv weights: {} for {n}×{c_in}×{ks}×{ks}",
        w.len()
    );
    // ONNX Conv weights are [c_out][c_in][ky][kx]; our rows are (ky·ks + kx)·c_in + ci.
    let k = ks * ks * c_in;
    let m = QMatrix::new(k, n, |o, i| {
        let (tap, ci) = (i / c_in, i % c_in);
        w[((o * c_in + ci) * ks + tap / ks) * ks + tap % ks]
    })
    .context("weight beyond ±63")?;
    let op = PunQConv {
        scale: attr(node, "scale")?.f,
        c_in,
        ksize: ks,
        w: m,
        out: requant(node, n)?,
    };
    Ok((inference_wrap(op, 1, fused_rules), vec![]))
}

/// Shape rules of both fused ops: f32 out, the input's rank (2 for dense, 4 for the conv), the
/// op's outputs on axis 1, every other axis as the input's.
fn fused_rules<'p>(
    op: &dyn Op,
    s: &mut Solver,
    inputs: &'p [TensorProxy],
    outputs: &'p [TensorProxy],
) -> InferenceResult {
    check_input_arity(inputs, 1)?;
    check_output_arity(outputs, 1)?;
    let (n, rank) = if let Some(d) = op.downcast_ref::<PunQDense>() {
        (d.w.n, 2)
    } else {
        let c = op.downcast_ref::<PunQConv>().context("not a fused op")?;
        (c.w.n, 4)
    };
    s.equals(&outputs[0].datum_type, f32::datum_type())?;
    s.equals(&inputs[0].rank, rank as i64)?;
    s.equals(&outputs[0].rank, rank as i64)?;
    s.equals(&outputs[0].shape[1], n.to_dim())?;
    for axis in (0..rank).filter(|&a| a != 1) {
        s.equals(&outputs[0].shape[axis], &inputs[0].shape[axis])?;
    }
    Ok(())
}

/// tract's ONNX parser with the two fused ops registered.
pub fn onnx_with_qops() -> tract_onnx::Onnx {
    let mut onnx = tract_onnx::onnx();
    onnx.op_register.insert(DENSE, build_dense);
    onnx.op_register.insert(CONV, build_conv);
    onnx
}

fn f32s(t: &TensorProto) -> Option<Vec<f32>> {
    if t.data_type == DataType::Float as i32 && !t.raw_data.is_empty() {
        let v: Vec<f32> = t
            .raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Some(v)
    } else if t.data_type == DataType::Float as i32 {
        Some(t.float_data.clone())
    } else {
        None
    }
}

fn i8s(t: &TensorProto) -> Option<Vec<i8>> {
    (t.data_type == DataType::Int8 as i32 && !t.raw_data.is_empty())
        .then(|| t.raw_data.iter().map(|&b| b as i8).collect())
}

/// Whether `t` is a zero scalar (a zero point of 0), raw u8 or i8.
fn is_zero_point(t: Option<&&TensorProto>) -> bool {
    t.is_some_and(|t| {
        (t.data_type == DataType::Uint8 as i32 || t.data_type == DataType::Int8 as i32)
            && t.raw_data.iter().all(|&b| b == 0)
            && t.dims.iter().product::<i64>() <= 1
    })
}

fn tensor_attr(name: &str, t: TensorProto) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Tensor as i32,
        t: Some(t),
        ..Default::default()
    }
}

fn int_attr(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

fn float_attr(name: &str, f: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Float as i32,
        f,
        ..Default::default()
    }
}

fn ints_of(n: &NodeProto, name: &str) -> Option<Vec<i64>> {
    n.attribute
        .iter()
        .find(|a| a.name == name)
        .map(|a| a.ints.clone())
}

/// One chain found in the graph: the node indices it replaces and the fused node.
struct Chain {
    remove: Vec<usize>,
    at: usize,
    node: NodeProto,
}

fn find_chain(
    g: &GraphProto,
    i: usize,
    init: &HashMap<&str, &TensorProto>,
    producer: &HashMap<&str, usize>,
    consumers: &HashMap<&str, Vec<usize>>,
) -> Option<Chain> {
    let mm = &g.node[i];
    let conv = match mm.op_type.as_str() {
        "MatMulInteger" => false,
        "ConvInteger" => true,
        _ => return None,
    };
    let only = |name: &str, op: &str| -> Option<usize> {
        match consumers.get(name).map(|v| v.as_slice()) {
            Some([c]) if g.node[*c].op_type == op => Some(*c),
            _ => None,
        }
    };
    let q = &g.node[*producer.get(mm.input.first()?.as_str())?];
    if q.op_type != "QuantizeLinear" || q.input.len() < 2 {
        return None;
    }
    let scale = f32s(init.get(q.input[1].as_str())?)?;
    if scale.len() != 1 || !(scale[0].is_finite() && scale[0] > 0.0) {
        return None;
    }
    if !is_zero_point(q.input.get(2).and_then(|z| init.get(z.as_str()))) {
        return None;
    }
    if mm.input.len() != 4
        || !is_zero_point(init.get(mm.input[2].as_str()))
        || !is_zero_point(init.get(mm.input[3].as_str()))
    {
        return None;
    }
    let wt = init.get(mm.input[1].as_str())?;
    let w = i8s(wt)?;
    let cast = only(&mm.output[0], "Cast")?;
    let to = g.node[cast].attribute.iter().find(|a| a.name == "to")?.i;
    if to != DataType::Float as i64 {
        return None;
    }
    let mul = only(&g.node[cast].output[0], "Mul")?;
    let add = only(&g.node[mul].output[0], "Add")?;
    let operand = |n: usize, from: &str| -> Option<Vec<f32>> {
        let nd = &g.node[n];
        let other = nd.input.iter().find(|s| s.as_str() != from)?;
        f32s(init.get(other.as_str())?)
    };
    let dequant = operand(mul, &g.node[cast].output[0])?;
    let bias = operand(add, &g.node[mul].output[0])?;
    let relu = only(&g.node[add].output[0], "Relu");
    let output = match relu {
        Some(r) => g.node[r].output[0].clone(),
        None => g.node[add].output[0].clone(),
    };
    let mut attrs = vec![
        float_attr("scale", scale[0]),
        int_attr("relu", relu.is_some() as i64),
    ];
    let n;
    if conv {
        let d = &wt.dims;
        if d.len() != 4 || d[2] != d[3] || !(d[2] == 1 || d[2] == 3) {
            return None;
        }
        let (c_out, c_in, ks) = (d[0] as usize, d[1] as usize, d[2] as usize);
        let pad = (ks / 2) as i64;
        let ok_ints =
            |name: &str, want: i64| ints_of(mm, name).is_none_or(|v| v.iter().all(|&x| x == want));
        let pads_ok =
            ints_of(mm, "pads").map_or(pad == 0, |v| v.len() == 4 && v.iter().all(|&p| p == pad));
        let group_ok = mm
            .attribute
            .iter()
            .find(|a| a.name == "group")
            .is_none_or(|a| a.i == 1);
        let auto_ok = mm
            .attribute
            .iter()
            .find(|a| a.name == "auto_pad")
            .is_none_or(|a| a.s.is_empty() || a.s == b"NOTSET");
        if !(pads_ok && ok_ints("strides", 1) && ok_ints("dilations", 1) && group_ok && auto_ok)
            || c_out.checked_mul(c_in).and_then(|v| v.checked_mul(ks * ks)) != Some(w.len())
        {
            return None;
        }
        n = c_out;
        attrs.push(int_attr("c_in", c_in as i64));
        attrs.push(int_attr("ksize", ks as i64));
    } else {
        let d = &wt.dims;
        if d.len() != 2 {
            return None;
        }
        n = d[1] as usize;
        attrs.push(int_attr("k", d[0]));
    }
    if dequant.len() != n || bias.len() != n || w.iter().any(|v| v.abs() > MAX_WEIGHT) {
        return None;
    }
    attrs.push(int_attr("n", n as i64));
    attrs.push(tensor_attr("w", (*wt).clone()));
    let raw = |v: &[f32]| TensorProto {
        dims: vec![v.len() as i64],
        data_type: DataType::Float as i32,
        raw_data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ..Default::default()
    };
    attrs.push(tensor_attr("dequant", raw(&dequant)));
    attrs.push(tensor_attr("bias", raw(&bias)));
    let mut remove = vec![i, cast, mul, add];
    remove.extend(relu);
    Some(Chain {
        remove,
        at: i,
        node: NodeProto {
            op_type: if conv { CONV } else { DENSE }.into(),
            name: format!("{}.fused", mm.name),
            input: vec![q.input[0].clone()],
            output: vec![output],
            attribute: attrs,
            ..Default::default()
        },
    })
}

/// Replaces every int8 chain of `g` by its fused op; `QuantizeLinear` nodes left without a
/// consumer go too. Returns how many chains were fused. A chain that differs in any way from what
/// the fused ops compute (a nonzero zero point, a weight beyond ±63, a strided or grouped
/// convolution, a value used twice) is left to tract.
pub fn fuse_int8(g: &mut GraphProto) -> usize {
    let chains: Vec<Chain> = {
        let init: HashMap<&str, &TensorProto> =
            g.initializer.iter().map(|t| (t.name.as_str(), t)).collect();
        let mut producer = HashMap::new();
        let mut consumers: HashMap<&str, Vec<usize>> = HashMap::new();
        for (k, n) in g.node.iter().enumerate() {
            for o in &n.output {
                producer.insert(o.as_str(), k);
            }
            for i in &n.input {
                consumers.entry(i.as_str()).or_default().push(k);
            }
        }
        // A graph output read by a node of the chain must stay visible: leave such chains.
        let outputs: Vec<&str> = g.output.iter().map(|o| o.name.as_str()).collect();
        (0..g.node.len())
            .filter_map(|i| find_chain(g, i, &init, &producer, &consumers))
            .filter(|c| {
                c.remove.iter().all(|&k| {
                    g.node[k]
                        .output
                        .iter()
                        .all(|o| !outputs.contains(&o.as_str()) || *o == c.node.output[0])
                })
            })
            .collect()
    };
    if chains.is_empty() {
        return 0;
    }
    let mut gone = vec![false; g.node.len()];
    let mut put: HashMap<usize, NodeProto> = HashMap::new();
    for c in &chains {
        for &k in &c.remove {
            gone[k] = true;
        }
        put.insert(c.at, c.node.clone());
    }
    let old = std::mem::take(&mut g.node);
    for (k, n) in old.into_iter().enumerate() {
        if let Some(f) = put.remove(&k) {
            g.node.push(f);
        } else if !gone[k] {
            g.node.push(n);
        }
    }
    // QuantizeLinear nodes whose outputs nobody reads any more.
    let read: std::collections::HashSet<String> = g
        .node
        .iter()
        .flat_map(|n| n.input.iter().cloned())
        .chain(g.output.iter().map(|o| o.name.clone()))
        .collect();
    g.node
        .retain(|n| n.op_type != "QuantizeLinear" || n.output.iter().any(|o| read.contains(o)));
    chains.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn the_kernel_gives_the_exact_integer_product() {
        let mut s = 7u64;
        for (rows, k, n) in [
            (1, 437, 128),
            (3, 128, 100),
            (100, 288, 32),
            (2, 5, 1),
            (1, 32, 2),
        ] {
            let w: Vec<i8> = (0..k * n).map(|_| (lcg(&mut s) % 127) as i8 - 63).collect();
            let m = QMatrix::new(k, n, |o, i| w[o * k + i]).expect("7-bit");
            let rl = m.row_len();
            let mut x = vec![0u8; rows * rl];
            for r in 0..rows {
                for i in 0..k {
                    // Extremes too: 255 against ±63 is where pairs would saturate at 8 bits.
                    x[r * rl + i] = if i % 5 == 0 { 255 } else { lcg(&mut s) as u8 };
                }
            }
            let mut fast = vec![0i32; rows * n];
            m.product(&x, &mut fast);
            let mut portable = vec![0i32; rows * n];
            m.product_portable(&x, rows, &mut portable);
            for r in 0..rows {
                for o in 0..n {
                    let want: i32 = (0..k)
                        .map(|i| x[r * rl + i] as i32 * w[o * k + i] as i32)
                        .sum();
                    assert_eq!(fast[r * n + o], want, "rows {rows} k {k} n {n}");
                    assert_eq!(portable[r * n + o], want);
                }
            }
        }
    }

    #[test]
    fn a_weight_beyond_63_is_refused() {
        assert!(QMatrix::new(4, 1, |_, i| if i == 2 { 64 } else { 1 }).is_none());
        assert!(QMatrix::new(4, 1, |_, i| if i == 2 { -64 } else { 1 }).is_none());
        assert!(QMatrix::new(4, 1, |_, _| -63).is_some());
    }

    #[test]
    fn quantize_follows_the_onnx_rule() {
        assert_eq!(quantize_u8(2.5, 1.0), 2); // ties to even
        assert_eq!(quantize_u8(3.5, 1.0), 4);
        assert_eq!(quantize_u8(-1.0, 1.0), 0);
        assert_eq!(quantize_u8(1e9, 1.0), 255);
        assert_eq!(quantize_u8(f32::NAN, 1.0), 0);
        assert_eq!(quantize_u8(f32::from_bits(0x7fc0_00ff), 1.0), 0); // a NaN with a payload
        assert_eq!(quantize_u8(254.5, 1.0), 254);
        assert_eq!(quantize_u8(255.49, 1.0), 255);
        assert_eq!(quantize_u8(0.5, 1.0), 0);
        assert_eq!(quantize_u8(1.5, 1.0), 2);
        // Every value a layer can meet, against the plain rule.
        let mut x = -3.0f32;
        while x < 300.0 {
            let want = (x / 1.0).round_ties_even().clamp(0.0, 255.0) as u8;
            assert_eq!(quantize_u8(x, 1.0), want, "{x}");
            x += 0.125;
        }
        assert_eq!(quantize_u8(0.3, 0.1), 3);
    }
}
