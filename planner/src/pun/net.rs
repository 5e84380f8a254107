//! The PUN network (paper §3.1, Fig. 2): a shared trunk of five fully connected ReLU layers and
//! two branches, pack and unpack, each with an actor head (one logit per action) and a critic
//! head (a scalar state value).
//!
//! Parameters live in one flat `Vec<f32>`. Layer `k` of the trunk maps `in_k → out_k` with a
//! weight matrix stored row-major as `[in_k][out_k]` followed by its bias `[out_k]`, so that
//! `z = x·W + b` for a row vector `x`. The four heads share one fused matrix `[h5][P+1+U+1]`
//! whose columns are, in order: the `P` pack logits, the pack value, the `U` unpack logits and
//! the unpack value (see [`HeadLayout`]).
//!
//! Forward and backward are hand-written on top of `matrixmultiply`'s single-threaded sgemm, so
//! the reduction order is fixed and a run is bit-reproducible on one machine.
//!
//! Why one long file (863 lines): the forward and backward passes must mirror each other line by
//! line; 125 lines are tests.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Layers of the shared trunk.
pub const N_TRUNK: usize = 5;

/// Shape of the network.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetConfig {
    /// Length of the observation vector.
    pub obs_len: usize,
    /// Widths of the five trunk layers.
    pub hidden: [usize; N_TRUNK],
    /// Pack logits: `n_orient · L · W`, orientation-major.
    pub pack_actions: usize,
    /// Unpack logits: `L · W`.
    pub unpack_actions: usize,
    /// The cell convolution beside the trunk ([`CellConv`]; `None`: the paper's MLP alone).
    /// (Not written when absent, so older files are made again byte for byte.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conv: Option<CellConv>,
    /// Placement planes after the paper's four ([`super::features`]): `PER_ORIENT · n_orient`,
    /// or 0 for the paper's observation. (Not written when 0, like `conv`.)
    #[serde(default, skip_serializing_if = "is_zero")]
    pub derived: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

/// A fully convolutional path beside the dense trunk: three 3×3 convolutions (zero padding,
/// ReLU) over the observation's planes (the heightmap and the current item's l, w, h maps,
/// `L × W` each, then the placement planes if the network has them), then a 1×1 convolution to one value per orientation and cell (added
/// to the pack logits) and one per cell (added to the unpack logits). Weights are shared
/// across cells, so a placement learned at one cell holds at every other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CellConv {
    pub channels: usize,
    pub l: usize,
    pub w: usize,
}

/// The paper's planes of the observation (heightmap, item l, w, h), the cell convolution's input
/// without placement planes.
pub const CONV_IN: usize = 4;
/// 3×3 layers of the cell convolution.
pub const CONV_LAYERS: usize = 3;

impl CellConv {
    pub fn cells(&self) -> usize {
        self.l * self.w
    }

    /// The four convolutions as dense maps of im2col rows: three `[9·c_in][c]`, then the 1×1
    /// `[c][n_orient + 1]`, with their offsets after `base`.
    pub fn layers(&self, base: usize, n_orient: usize, planes: usize) -> [Dense; CONV_LAYERS + 1] {
        let mut out = [Dense {
            inputs: 0,
            outputs: 0,
            w: 0,
            b: 0,
        }; CONV_LAYERS + 1];
        let mut off = base;
        let mut c_in = planes;
        for (k, d) in out.iter_mut().enumerate() {
            let (inputs, outputs) = if k < CONV_LAYERS {
                (9 * c_in, self.channels)
            } else {
                (self.channels, n_orient + 1)
            };
            *d = Dense {
                inputs,
                outputs,
                w: off,
                b: off + inputs * outputs,
            };
            off += inputs * outputs + outputs;
            c_in = self.channels;
        }
        out
    }
}

/// Where each head's outputs sit in a row of the fused head output.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HeadLayout {
    pub pack: std::ops::Range<usize>,
    pub pack_value: usize,
    pub unpack: std::ops::Range<usize>,
    pub unpack_value: usize,
    pub width: usize,
}

impl HeadLayout {
    fn new(p: usize, u: usize) -> HeadLayout {
        HeadLayout {
            pack: 0..p,
            pack_value: p,
            unpack: p + 1..p + 1 + u,
            unpack_value: p + 1 + u,
            width: p + u + 2,
        }
    }
}

/// One dense layer's place in the flat parameter vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    /// Offset of the `[inputs][outputs]` weight matrix.
    pub w: usize,
    /// Offset of the `[outputs]` bias.
    pub b: usize,
}

impl NetConfig {
    /// The default trunk widths (small enough to train at thousands of samples per second on one shared core; the actions are few, the masks do the rest).
    pub const DEFAULT_HIDDEN: [usize; N_TRUNK] = [128, 128, 128, 128, 128];

    pub fn head(&self) -> HeadLayout {
        HeadLayout::new(self.pack_actions, self.unpack_actions)
    }

    /// The six dense layers: five trunk layers, then the fused head.
    pub fn layers(&self) -> [Dense; N_TRUNK + 1] {
        let mut out = [Dense {
            inputs: 0,
            outputs: 0,
            w: 0,
            b: 0,
        }; N_TRUNK + 1];
        let mut off = 0;
        let mut inputs = self.obs_len;
        for (k, d) in out.iter_mut().enumerate() {
            let outputs = if k < N_TRUNK {
                self.hidden[k]
            } else {
                self.head().width
            };
            *d = Dense {
                inputs,
                outputs,
                w: off,
                b: off + inputs * outputs,
            };
            off += inputs * outputs + outputs;
            inputs = outputs;
        }
        out
    }

    /// Parameters of the dense part (the conv's follow them).
    pub fn dense_params(&self) -> usize {
        let l = self.layers()[N_TRUNK];
        l.b + l.outputs
    }

    pub fn n_params(&self) -> usize {
        match self.conv_layers() {
            Some(c) => c[CONV_LAYERS].b + c[CONV_LAYERS].outputs,
            None => self.dense_params(),
        }
    }

    /// Orientations of the pack actions.
    pub fn n_orient(&self) -> usize {
        (self.pack_actions / self.unpack_actions.max(1)).max(1)
    }

    /// The cell convolution's layers, if it has one.
    pub fn conv_layers(&self) -> Option<[Dense; CONV_LAYERS + 1]> {
        self.conv
            .map(|c| c.layers(self.dense_params(), self.n_orient(), self.planes()))
    }

    /// Planes of `L × W` at the start of the observation: the paper's four and the placement
    /// planes.
    pub fn planes(&self) -> usize {
        CONV_IN + self.derived
    }

    /// Multiply-accumulates of one forward pass for one observation.
    pub fn macs(&self) -> usize {
        self.layers().iter().map(|d| d.inputs * d.outputs).sum()
    }
}

/// The network: its shape and its parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Net {
    pub cfg: NetConfig,
    pub params: Vec<f32>,
}

impl Net {
    /// Fresh parameters from `seed`: He-uniform trunk, small actor heads (a near-uniform initial
    /// policy), unit-scale critics, zero biases.
    pub fn new(cfg: NetConfig, seed: u64) -> Net {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = vec![0.0f32; cfg.n_params()];
        let layers = cfg.layers();
        let head = cfg.head();
        for (k, d) in layers.iter().enumerate() {
            let bound = (6.0 / d.inputs as f32).sqrt();
            for i in 0..d.inputs {
                for j in 0..d.outputs {
                    let mut v = rng.random_range(-bound..bound);
                    if k == N_TRUNK {
                        let critic = j == head.pack_value || j == head.unpack_value;
                        v *= if critic { 0.1 } else { 0.01 };
                    }
                    params[d.w + i * d.outputs + j] = v;
                }
            }
        }
        if let Some(conv) = cfg.conv_layers() {
            for d in &conv[..CONV_LAYERS] {
                let bound = (6.0 / d.inputs as f32).sqrt();
                for v in &mut params[d.w..d.w + d.inputs * d.outputs] {
                    *v = rng.random_range(-bound..bound);
                }
            }
            // The 1×1 layer starts at zero: a fresh conv leaves the dense network's outputs as
            // they are (so it can be added to a trained MLP).
        }
        Net { cfg, params }
    }

    /// The same network given `derived` placement planes (`PER_ORIENT · n_orient`) more, all
    /// read with zero weights, so it computes exactly what `self` computes until it is trained:
    /// the dense trunk's first layer gains zero rows for the planes' cells (they sit after the
    /// paper's four planes in the observation), the convolution's first layer zero rows for
    /// the new input channels. `None` if `self` already has planes.
    pub fn with_placement_planes(&self, derived: usize) -> Option<Net> {
        if self.cfg.derived != 0 {
            return None;
        }
        self.with_derived(derived)
    }

    /// The same network with `derived` derived planes in all instead of its own fewer
    /// ([`super::features::DerivedSets`]: placement planes, then unpack planes); the planes
    /// it lacked start with zero weights, so it computes what it did. `None` where the new
    /// sets do not extend the old ones (the new planes must come after the old).
    pub fn with_derived(&self, derived: usize) -> Option<Net> {
        use super::features::DerivedSets;
        let old = DerivedSets::of(self.cfg.derived)?;
        let new = DerivedSets::of(derived)?;
        let extends = derived > self.cfg.derived
            && (old.orientations == 0
                || (old.orientations == new.orientations && old.unpack <= new.unpack));
        if !extends {
            return None;
        }
        let cells = self.cfg.unpack_actions;
        let added = derived - self.cfg.derived;
        let mut cfg = self.cfg.clone();
        cfg.obs_len += added * cells;
        cfg.derived = derived;
        let mut params = vec![0.0f32; cfg.n_params()];
        let inserted_at = (CONV_IN + self.cfg.derived) * cells;
        let inserted = added * cells;
        for (k, (old, new)) in self.cfg.layers().iter().zip(cfg.layers()).enumerate() {
            let rows = old.inputs * old.outputs;
            if k == 0 {
                // Rows before the planes, then the rows after them shifted past the new ones.
                let head = inserted_at.min(old.inputs) * old.outputs;
                params[new.w..new.w + head].copy_from_slice(&self.params[old.w..old.w + head]);
                let tail = new.w + head + inserted * old.outputs;
                params[tail..tail + rows - head]
                    .copy_from_slice(&self.params[old.w + head..old.w + rows]);
            } else {
                params[new.w..new.w + rows].copy_from_slice(&self.params[old.w..old.w + rows]);
            }
            params[new.b..new.b + old.outputs]
                .copy_from_slice(&self.params[old.b..old.b + old.outputs]);
        }
        if let (Some(old_c), Some(new_c)) = (self.cfg.conv_layers(), cfg.conv_layers()) {
            for (old, new) in old_c.iter().zip(new_c) {
                // im2col columns are `channel · 9 + tap`: the new channels' rows come last.
                let rows = old.inputs * old.outputs;
                params[new.w..new.w + rows].copy_from_slice(&self.params[old.w..old.w + rows]);
                params[new.b..new.b + old.outputs]
                    .copy_from_slice(&self.params[old.b..old.b + old.outputs]);
            }
        }
        Some(Net { cfg, params })
    }

    /// Forward pass over `n` observations (row-major `[n][obs_len]` in `x`); returns the fused
    /// head output `[n][head().width]` kept in `ws`.
    pub fn forward<'w>(&self, x: &[f32], n: usize, ws: &'w mut Workspace) -> &'w [f32] {
        forward(&self.cfg, &self.params, x, n, ws)
    }
}

/// Buffers of a forward/backward pass, reused across calls (no allocation once warm).
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    n: usize,
    /// Layer inputs: `acts[0]` is the observation batch, `acts[k]` the output of trunk layer
    /// `k-1` after ReLU; `acts[N_TRUNK+1]` the head output.
    acts: [Vec<f32>; N_TRUNK + 2],
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
    /// The cell convolution: im2col matrices of the three 3×3 layers (`[n·cells][9·c_in]`),
    /// their outputs after ReLU (`[n·cells][c]`), and the 1×1 output.
    cols: [Vec<f32>; CONV_LAYERS],
    conv_out: [Vec<f32>; CONV_LAYERS + 1],
    conv_g: Vec<f32>,
    conv_g2: Vec<f32>,
}

impl Workspace {
    pub fn new() -> Workspace {
        Workspace::default()
    }

    /// The head output of the last forward pass.
    pub fn output(&self) -> &[f32] {
        &self.acts[N_TRUNK + 1]
    }

    /// Batch size of the last forward pass.
    pub fn batch(&self) -> usize {
        self.n
    }

    /// Activations entering layer `k` (`k = 0` is the observation) of the last forward pass.
    pub fn activations(&self, k: usize) -> &[f32] {
        &self.acts[k]
    }

    /// Activations entering layer `k ≥ 1` of the cell convolution (the output of layer `k − 1`
    /// after its ReLU, `[n·cells][c]`) in the last forward pass; empty without a convolution.
    /// (Layer 0 reads the observation's first planes.)
    pub fn conv_activations(&self, k: usize) -> &[f32] {
        k.checked_sub(1)
            .and_then(|j| self.conv_out.get(j))
            .map_or(&[], |v| v.as_slice())
    }
}

/// General matrix product `C = A·B + beta·C` with explicit strides, checked and safe.
///
/// `A` is `m × k`, `B` is `k × n`, `C` is `m × n`; element (i, j) of a matrix with row stride
/// `rs` and column stride `cs` is at `i·rs + j·cs`.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    beta: f32,
    c: &mut [f32],
    (rsc, csc): (usize, usize),
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(last(m, n, rsc, csc) < c.len(), "gemm: C too small");
    if k == 0 {
        for i in 0..m {
            for j in 0..n {
                c[i * rsc + j * csc] *= beta;
            }
        }
        return;
    }
    assert!(last(m, k, rsa, csa) < a.len(), "gemm: A too small");
    assert!(last(k, n, rsb, csb) < b.len(), "gemm: B too small");
    let s = |v: usize| v as isize;
    // SAFETY: sgemm reads A at i·rsa + p·csa (i < m, p < k), B at p·rsb + j·csb (p < k, j < n)
    // and writes C at i·rsc + j·csc (i < m, j < n); the asserts above bound every such index by
    // the slice lengths, and `c` is a unique borrow distinct from `a` and `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            s(rsa),
            s(csa),
            b.as_ptr(),
            s(rsb),
            s(csb),
            beta,
            c.as_mut_ptr(),
            s(rsc),
            s(csc),
        );
    }
}

/// Forward pass; see [`Net::forward`].
pub fn forward<'w>(
    cfg: &NetConfig,
    params: &[f32],
    x: &[f32],
    n: usize,
    ws: &'w mut Workspace,
) -> &'w [f32] {
    assert_eq!(x.len(), n * cfg.obs_len, "forward: batch shape");
    ws.n = n;
    ws.acts[0].clear();
    ws.acts[0].extend_from_slice(x);
    for (k, d) in cfg.layers().iter().enumerate() {
        let (before, after) = ws.acts.split_at_mut(k + 1);
        let input = &before[k];
        let out = &mut after[0];
        dense_rows(d, params, input, n, out);
        if k < N_TRUNK {
            for v in out.iter_mut() {
                *v = v.max(0.0);
            }
        }
    }
    if let (Some(conv), Some(layers)) = (cfg.conv, cfg.conv_layers()) {
        conv_forward(cfg, &conv, &layers, params, x, n, ws);
    }
    &ws.acts[N_TRUNK + 1]
}

/// im2col of a 3×3 zero-padded convolution: `src` is `[n][cells][c_in]` (`plane_major`:
/// `[n][c_in][cells]` inside rows of `row_len`, the observation), `dst` `[n·cells][9·c_in]`
/// with column `ci·9 + ky·3 + kx`.
fn im2col(
    conv: &CellConv,
    src: &[f32],
    n: usize,
    c_in: usize,
    plane_major: Option<usize>,
    dst: &mut Vec<f32>,
) {
    let (l, w) = (conv.l as isize, conv.w as isize);
    let cells = conv.cells();
    dst.clear();
    dst.resize(n * cells * 9 * c_in, 0.0);
    for s in 0..n {
        for x in 0..l {
            for y in 0..w {
                let row = (s * cells + (x * w + y) as usize) * 9 * c_in;
                for ky in 0..3isize {
                    for kx in 0..3isize {
                        let (xx, yy) = (x + ky - 1, y + kx - 1);
                        if xx < 0 || yy < 0 || xx >= l || yy >= w {
                            continue;
                        }
                        let cell = (xx * w + yy) as usize;
                        for ci in 0..c_in {
                            let v = match plane_major {
                                Some(row_len) => src[s * row_len + ci * cells + cell],
                                None => src[(s * cells + cell) * c_in + ci],
                            };
                            dst[row + ci * 9 + (ky * 3 + kx) as usize] = v;
                        }
                    }
                }
            }
        }
    }
}

/// The adjoint of [`im2col`] for a cell-major source: adds `cols`' gradient into `dst`
/// (`[n][cells][c_in]`).
fn col2im(conv: &CellConv, cols: &[f32], n: usize, c_in: usize, dst: &mut Vec<f32>) {
    let (l, w) = (conv.l as isize, conv.w as isize);
    let cells = conv.cells();
    dst.clear();
    dst.resize(n * cells * c_in, 0.0);
    for s in 0..n {
        for x in 0..l {
            for y in 0..w {
                let row = (s * cells + (x * w + y) as usize) * 9 * c_in;
                for ky in 0..3isize {
                    for kx in 0..3isize {
                        let (xx, yy) = (x + ky - 1, y + kx - 1);
                        if xx < 0 || yy < 0 || xx >= l || yy >= w {
                            continue;
                        }
                        let cell = (xx * w + yy) as usize;
                        for ci in 0..c_in {
                            dst[(s * cells + cell) * c_in + ci] +=
                                cols[row + ci * 9 + (ky * 3 + kx) as usize];
                        }
                    }
                }
            }
        }
    }
}

/// One dense map of rows: `out = input·W + b` (`[rows][outputs]`).
fn dense_rows(d: &Dense, params: &[f32], input: &[f32], rows: usize, out: &mut Vec<f32>) {
    out.clear();
    out.resize(rows * d.outputs, 0.0);
    let bias = &params[d.b..d.b + d.outputs];
    for row in out.chunks_exact_mut(d.outputs) {
        row.copy_from_slice(bias);
    }
    if rows <= super::rows::SMALL_ROWS {
        let w = &params[d.w..d.w + d.inputs * d.outputs];
        return super::rows::add_rows(input, w, (d.inputs, d.outputs), out);
    }
    gemm(
        (rows, d.inputs, d.outputs),
        input,
        (d.inputs, 1),
        &params[d.w..d.w + d.inputs * d.outputs],
        (d.outputs, 1),
        1.0,
        out,
        (d.outputs, 1),
    );
}

/// Backward through one dense map of rows (`out = input·W + b`, [`dense_rows`]): adds
/// `Xᵀ·dZ` and the column sums of `dZ` into `grad`, and, with `dx`, writes `dZ·Wᵀ` there.
fn dense_backward(
    d: &Dense,
    params: &[f32],
    input: &[f32],
    dz: &[f32],
    rows: usize,
    grad: &mut [f32],
    dx: Option<&mut Vec<f32>>,
) {
    gemm(
        (d.inputs, rows, d.outputs),
        input,
        (1, d.inputs),
        dz,
        (d.outputs, 1),
        1.0,
        &mut grad[d.w..d.w + d.inputs * d.outputs],
        (d.outputs, 1),
    );
    let gb = &mut grad[d.b..d.b + d.outputs];
    for row in dz.chunks_exact(d.outputs) {
        for (g, v) in gb.iter_mut().zip(row) {
            *g += v;
        }
    }
    if let Some(dx) = dx {
        dx.clear();
        dx.resize(rows * d.inputs, 0.0);
        gemm(
            (rows, d.outputs, d.inputs),
            dz,
            (d.outputs, 1),
            &params[d.w..d.w + d.inputs * d.outputs],
            (1, d.outputs),
            0.0,
            dx,
            (d.inputs, 1),
        );
    }
}

fn conv_forward(
    cfg: &NetConfig,
    conv: &CellConv,
    layers: &[Dense; CONV_LAYERS + 1],
    params: &[f32],
    x: &[f32],
    n: usize,
    ws: &mut Workspace,
) {
    let cells = conv.cells();
    let rows = n * cells;
    for k in 0..=CONV_LAYERS {
        let d = &layers[k];
        if k < CONV_LAYERS {
            let c_in = d.inputs / 9;
            if k == 0 {
                im2col(conv, x, n, c_in, Some(cfg.obs_len), &mut ws.cols[0]);
            } else {
                let (prev, _) = ws.conv_out.split_at(k);
                im2col(conv, &prev[k - 1], n, c_in, None, &mut ws.cols[k]);
            }
            dense_rows(d, params, &ws.cols[k], rows, &mut ws.conv_out[k]);
            for v in ws.conv_out[k].iter_mut() {
                *v = v.max(0.0);
            }
        } else {
            let (prev, last) = ws.conv_out.split_at_mut(k);
            dense_rows(d, params, &prev[k - 1], rows, &mut last[0]);
        }
    }
    // Add the per-cell values into the head output.
    let head = cfg.head();
    let no = cfg.n_orient();
    let out = &mut ws.acts[N_TRUNK + 1];
    let cv = &ws.conv_out[CONV_LAYERS];
    for s in 0..n {
        let row = &mut out[s * head.width..(s + 1) * head.width];
        for c in 0..cells {
            let v = &cv[(s * cells + c) * (no + 1)..(s * cells + c + 1) * (no + 1)];
            for o in 0..no {
                row[head.pack.start + o * cells + c] += v[o];
            }
            row[head.unpack.start + c] += v[no];
        }
    }
}

/// Backward through the cell convolution: adds its parameter gradient into `grad`.
fn conv_backward(
    cfg: &NetConfig,
    conv: &CellConv,
    layers: &[Dense; CONV_LAYERS + 1],
    params: &[f32],
    ws: &mut Workspace,
    g_out: &[f32],
    grad: &mut [f32],
) {
    let n = ws.n;
    let cells = conv.cells();
    let rows = n * cells;
    let head = cfg.head();
    let no = cfg.n_orient();
    // Gradient of the 1×1 output, gathered from the head gradient.
    ws.conv_g.clear();
    ws.conv_g.resize(rows * (no + 1), 0.0);
    for s in 0..n {
        let row = &g_out[s * head.width..(s + 1) * head.width];
        for c in 0..cells {
            let g = &mut ws.conv_g[(s * cells + c) * (no + 1)..(s * cells + c + 1) * (no + 1)];
            for (o, gv) in g.iter_mut().enumerate().take(no) {
                *gv = row[head.pack.start + o * cells + c];
            }
            g[no] = row[head.unpack.start + c];
        }
    }
    for k in (0..=CONV_LAYERS).rev() {
        let d = layers[k];
        let input: &[f32] = if k == CONV_LAYERS {
            &ws.conv_out[k - 1]
        } else {
            &ws.cols[k]
        };
        dense_backward(
            &d,
            params,
            input,
            &ws.conv_g,
            rows,
            grad,
            (k > 0).then_some(&mut ws.conv_g2),
        );
        if k == 0 {
            break;
        }
        let prev_out = &ws.conv_out[k - 1];
        if k == CONV_LAYERS {
            std::mem::swap(&mut ws.conv_g, &mut ws.conv_g2);
        } else {
            let c_in = d.inputs / 9;
            col2im(conv, &ws.conv_g2, n, c_in, &mut ws.conv_g);
        }
        for (g, &a) in ws.conv_g.iter_mut().zip(prev_out.iter()) {
            if a <= 0.0 {
                *g = 0.0;
            }
        }
    }
}

/// Backward pass of the last [`forward`] in `ws`: given the loss gradient with respect to the
/// head output (`[n][width]`), adds the parameter gradient into `grad`.
pub fn backward(
    cfg: &NetConfig,
    params: &[f32],
    ws: &mut Workspace,
    g_out: &[f32],
    grad: &mut [f32],
) {
    let n = ws.n;
    let layers = cfg.layers();
    assert_eq!(
        g_out.len(),
        n * layers[N_TRUNK].outputs,
        "backward: gradient shape"
    );
    assert_eq!(grad.len(), params.len(), "backward: parameter count");
    if let (Some(conv), Some(cl)) = (cfg.conv, cfg.conv_layers()) {
        conv_backward(cfg, &conv, &cl, params, ws, g_out, grad);
    }
    ws.grad_a.clear();
    ws.grad_a.extend_from_slice(g_out);
    for k in (0..=N_TRUNK).rev() {
        let d = layers[k];
        let input = &ws.acts[k];
        dense_backward(
            &d,
            params,
            input,
            &ws.grad_a,
            n,
            grad,
            (k > 0).then_some(&mut ws.grad_b),
        );
        if k == 0 {
            break;
        }
        for (g, &a) in ws.grad_b.iter_mut().zip(input.iter()) {
            if a <= 0.0 {
                *g = 0.0;
            }
        }
        std::mem::swap(&mut ws.grad_a, &mut ws.grad_b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> NetConfig {
        NetConfig {
            obs_len: 7,
            hidden: [6, 5, 6, 4, 5],
            pack_actions: 4,
            unpack_actions: 3,
            conv: None,
            derived: 0,
        }
    }

    #[test]
    fn layout_is_contiguous() {
        let cfg = tiny();
        let l = cfg.layers();
        assert_eq!(l[0].w, 0);
        for k in 1..l.len() {
            assert_eq!(l[k].w, l[k - 1].b + l[k - 1].outputs);
            assert_eq!(l[k].inputs, l[k - 1].outputs);
        }
        assert_eq!(l[N_TRUNK].outputs, 4 + 1 + 3 + 1);
        let h = cfg.head();
        assert_eq!((h.pack_value, h.unpack.start, h.unpack_value), (4, 5, 8));
    }

    #[test]
    fn forward_matches_naive_loops() {
        let cfg = tiny();
        let net = Net::new(cfg.clone(), 3);
        let n = 3;
        let x: Vec<f32> = (0..n * cfg.obs_len)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let mut ws = Workspace::new();
        let got = net.forward(&x, n, &mut ws).to_vec();
        for r in 0..n {
            let mut a: Vec<f32> = x[r * cfg.obs_len..(r + 1) * cfg.obs_len].to_vec();
            for (k, d) in cfg.layers().iter().enumerate() {
                let mut z = vec![0.0f32; d.outputs];
                for (j, zj) in z.iter_mut().enumerate() {
                    let mut s = net.params[d.b + j];
                    for (i, ai) in a.iter().enumerate() {
                        s += ai * net.params[d.w + i * d.outputs + j];
                    }
                    *zj = if k < N_TRUNK { s.max(0.0) } else { s };
                }
                a = z;
            }
            let w = cfg.head().width;
            for j in 0..w {
                assert!((a[j] - got[r * w + j]).abs() < 1e-5, "row {r} col {j}");
            }
        }
    }

    #[test]
    fn placement_planes_added_at_zero_leave_the_outputs_as_they_were() {
        // 3 × 2 cells, one orientation, three values after the planes (buffer etc.).
        let cells = 6;
        let cfg = NetConfig {
            obs_len: CONV_IN * cells + 3,
            hidden: [5, 4, 6, 4, 5],
            pack_actions: cells,
            unpack_actions: cells,
            conv: Some(CellConv {
                channels: 3,
                l: 3,
                w: 2,
            }),
            derived: 0,
        };
        let mut old = Net::new(cfg.clone(), 4);
        // Every weight nonzero (the fresh 1×1 layer is zero), so each part is read.
        for (i, p) in old.params.iter_mut().enumerate() {
            *p = ((i as f32) * 0.731).sin() * 0.5;
        }
        let derived = 5;
        let new = old.with_placement_planes(derived).expect("widened");
        assert_eq!(new.cfg.obs_len, cfg.obs_len + derived * cells);
        assert_eq!(new.cfg.planes(), CONV_IN + derived);
        assert!(new.with_placement_planes(derived).is_none());
        let n = 2;
        let x_old: Vec<f32> = (0..n * cfg.obs_len)
            .map(|i| (i as f32 * 0.37).cos())
            .collect();
        let mut x_new = Vec::new();
        for r in 0..n {
            let row = &x_old[r * cfg.obs_len..(r + 1) * cfg.obs_len];
            x_new.extend_from_slice(&row[..CONV_IN * cells]);
            x_new.extend((0..derived * cells).map(|i| 0.1 + (i + r) as f32 * 0.05));
            x_new.extend_from_slice(&row[CONV_IN * cells..]);
        }
        let mut ws = Workspace::new();
        let want = old.forward(&x_old, n, &mut ws).to_vec();
        let got = new.forward(&x_new, n, &mut ws).to_vec();
        assert_eq!(want.len(), got.len());
        for (j, (a, b)) in want.iter().zip(&got).enumerate() {
            assert!((a - b).abs() < 1e-5, "output {j}: {a} against {b}");
        }
        // The values after the planes are read by the weights they were read by before: moving
        // one of them moves the outputs of both networks alike.
        let mut x_old2 = x_old.clone();
        let mut x_new2 = x_new.clone();
        for r in 0..n {
            for k in 1..=3 {
                x_old2[(r + 1) * cfg.obs_len - k] += 3.0 * k as f32;
                x_new2[(r + 1) * new.cfg.obs_len - k] += 3.0 * k as f32;
            }
        }
        let want2 = old.forward(&x_old2, n, &mut ws).to_vec();
        let got2 = new.forward(&x_new2, n, &mut ws).to_vec();
        assert_ne!(want, want2);
        for (a, b) in want2.iter().zip(&got2) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn same_seed_same_parameters() {
        assert_eq!(Net::new(tiny(), 9), Net::new(tiny(), 9));
        assert_ne!(Net::new(tiny(), 9), Net::new(tiny(), 10));
    }
}
