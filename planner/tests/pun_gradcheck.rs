//! The gradient oracle: the hand-written backward pass of the PUN network and loss against
//! central finite differences of an independent f64 implementation.

use planner::pun::loss::{a2c_loss, ActionSpace, Branch, LossCoefs, Sample};
use planner::pun::net::{backward, forward, Net, NetConfig, Workspace, N_TRUNK};
use planner::CellMask;

const MAX_CELLS: usize = planner::geometry::MAX_CELLS;

fn cfg() -> NetConfig {
    NetConfig {
        obs_len: 7,
        hidden: [6, 5, 6, 4, 5],
        pack_actions: 4,
        unpack_actions: 2,
        conv: None,
        derived: 0,
    }
}

fn space() -> ActionSpace {
    ActionSpace {
        cells: 2,
        orientations: 2,
    }
}

/// Naive f64 forward of one observation: the fused head row.
fn forward64(cfg: &NetConfig, p: &[f64], x: &[f64]) -> Vec<f64> {
    let mut a = x.to_vec();
    for (k, d) in cfg.layers().iter().enumerate() {
        let mut z = vec![0.0; d.outputs];
        for (j, zj) in z.iter_mut().enumerate() {
            let mut s = p[d.b + j];
            for (i, ai) in a.iter().enumerate() {
                s += ai * p[d.w + i * d.outputs + j];
            }
            *zj = if k < N_TRUNK { s.max(0.0) } else { s };
        }
        a = z;
    }
    a
}

/// Naive f64 loss: the formula of `planner::pun::loss`, written out directly.
fn loss64(cfg: &NetConfig, p: &[f64], xs: &[Vec<f64>], samples: &[Sample], c: LossCoefs) -> f64 {
    let head = cfg.head();
    let sp = space();
    let mut total = 0.0;
    for (x, s) in xs.iter().zip(samples) {
        let row = forward64(cfg, p, x);
        let (range, vcol) = match s.branch {
            Branch::Pack => (head.pack.clone(), head.pack_value),
            Branch::Unpack => (head.unpack.clone(), head.unpack_value),
        };
        let logits: Vec<f64> = row[range]
            .iter()
            .enumerate()
            .map(|(i, &l)| {
                if s.mask.get(sp.bit(s.branch, i)) {
                    l
                } else {
                    -1e8
                }
            })
            .collect();
        let m = logits.iter().cloned().fold(f64::MIN, f64::max);
        let z: f64 = logits.iter().map(|l| (l - m).exp()).sum();
        let logp: Vec<f64> = logits.iter().map(|l| l - m - z.ln()).collect();
        let ent: f64 = -logp.iter().map(|lp| lp.exp() * lp).sum::<f64>();
        let v = row[vcol];
        total += -(s.adv as f64) * logp[s.action] + c.value as f64 * (v - s.ret as f64).powi(2)
            - c.entropy as f64 * ent;
    }
    total / samples.len() as f64
}

fn mask(bits: &[usize]) -> CellMask {
    let mut m = CellMask::new();
    for &b in bits {
        m.set(b);
    }
    m
}

#[test]
fn backward_matches_finite_differences() {
    let cfg = cfg();
    let mut net = Net::new(cfg.clone(), 11);
    // Larger head weights than the initialisation so the policy term is not negligible.
    let hl = cfg.layers()[N_TRUNK];
    for v in &mut net.params[hl.w..] {
        *v *= 30.0;
    }
    let xs: Vec<Vec<f64>> = (0..4)
        .map(|r| {
            (0..7)
                .map(|i| ((r * 7 + i) as f64 * 0.71).sin().abs())
                .collect()
        })
        .collect();
    let samples = vec![
        Sample {
            branch: Branch::Pack,
            action: 1,
            ret: 0.7,
            adv: 0.4,
            mask: mask(&[0, 1, MAX_CELLS + 1]),
        },
        Sample {
            branch: Branch::Unpack,
            action: 0,
            ret: -0.2,
            adv: -0.9,
            mask: mask(&[0, 1]),
        },
        Sample {
            branch: Branch::Pack,
            action: 3,
            ret: 1.5,
            adv: 1.1,
            mask: mask(&[MAX_CELLS, MAX_CELLS + 1, 0, 1]),
        },
        Sample {
            branch: Branch::Unpack,
            action: 1,
            ret: 0.3,
            adv: 0.2,
            mask: mask(&[1]),
        },
    ];
    let coefs = LossCoefs {
        value: 0.5,
        entropy: 0.05,
    };
    // Analytic gradient.
    let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
    let mut ws = Workspace::new();
    let out = forward(&cfg, &net.params, &flat, 4, &mut ws).to_vec();
    let mut g_out = vec![0.0f32; out.len()];
    let mut probs = Vec::new();
    let st = a2c_loss(
        &cfg.head(),
        &space(),
        coefs,
        &out,
        &samples,
        &mut g_out,
        &mut probs,
    );
    let mut grad = vec![0.0f32; net.params.len()];
    backward(&cfg, &net.params, &mut ws, &g_out, &mut grad);
    // Reference loss and finite differences.
    let p64: Vec<f64> = net.params.iter().map(|&v| v as f64).collect();
    let l0 = loss64(&cfg, &p64, &xs, &samples, coefs);
    assert!(
        (l0 - st.total as f64).abs() < 1e-4,
        "loss {l0} vs {}",
        st.total
    );
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for k in 0..p64.len() {
        let mut pp = p64.clone();
        pp[k] += eps;
        let lp = loss64(&cfg, &pp, &xs, &samples, coefs);
        pp[k] -= 2.0 * eps;
        let lm = loss64(&cfg, &pp, &xs, &samples, coefs);
        let fd = (lp - lm) / (2.0 * eps);
        let an = grad[k] as f64;
        let err = (fd - an).abs() / (1e-3 + fd.abs().max(an.abs()));
        worst = worst.max(err);
        assert!(err < 1e-2, "param {k}: analytic {an} vs numeric {fd}");
    }
    assert!(grad.iter().any(|&g| g != 0.0));
    eprintln!("worst relative gradient error {worst:.2e}");
}

#[test]
fn a_sample_never_moves_the_other_branch_head() {
    let cfg = cfg();
    let net = Net::new(cfg.clone(), 5);
    let x = vec![0.5f32; 7];
    let mut ws = Workspace::new();
    let out = forward(&cfg, &net.params, &x, 1, &mut ws).to_vec();
    let mut g_out = vec![0.0f32; out.len()];
    let s = Sample {
        branch: Branch::Pack,
        action: 0,
        ret: 1.0,
        adv: 1.0,
        mask: mask(&[0, 1]),
    };
    a2c_loss(
        &cfg.head(),
        &space(),
        LossCoefs::default(),
        &out,
        &[s],
        &mut g_out,
        &mut Vec::new(),
    );
    let h = cfg.head();
    assert!(g_out[h.unpack.clone()].iter().all(|&g| g == 0.0));
    assert_eq!(g_out[h.unpack_value], 0.0);
    // Masked-out pack logits get no gradient either.
    assert_eq!(g_out[2], 0.0);
    assert_eq!(g_out[3], 0.0);
    assert!(g_out[0] != 0.0 && g_out[h.pack_value] != 0.0);
}

/// Direct (not im2col) f64 convolution of the cell path, added to the dense row as the network
/// does: three zero-padded 3×3 layers with ReLU, then a 1×1 to one value per orientation and
/// cell (pack) and one per cell (unpack).
fn forward64_conv(cfg: &NetConfig, p: &[f64], x: &[f64]) -> Vec<f64> {
    use planner::pun::net::CONV_LAYERS;
    let mut row = forward64(cfg, p, x);
    let conv = cfg.conv.expect("a conv config");
    let layers = cfg.conv_layers().expect("conv layers");
    let (l, w) = (conv.l as isize, conv.w as isize);
    let cells = conv.cells();
    // planes[c][cell]
    let mut planes: Vec<Vec<f64>> = (0..cfg.planes())
        .map(|c| x[c * cells..(c + 1) * cells].to_vec())
        .collect();
    for (k, d) in layers.iter().enumerate() {
        let c_out = d.outputs;
        let mut next = vec![vec![0.0; cells]; c_out];
        for (co, plane) in next.iter_mut().enumerate() {
            for xx in 0..l {
                for yy in 0..w {
                    let mut s = p[d.b + co];
                    if k < CONV_LAYERS {
                        for (ci, src) in planes.iter().enumerate() {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let (a, b) = (xx + ky - 1, yy + kx - 1);
                                    if a < 0 || b < 0 || a >= l || b >= w {
                                        continue;
                                    }
                                    let r = ci * 9 + (ky * 3 + kx) as usize;
                                    s += p[d.w + r * c_out + co] * src[(a * w + b) as usize];
                                }
                            }
                        }
                        s = s.max(0.0);
                    } else {
                        for (ci, src) in planes.iter().enumerate() {
                            s += p[d.w + ci * c_out + co] * src[(xx * w + yy) as usize];
                        }
                    }
                    plane[(xx * w + yy) as usize] = s;
                }
            }
        }
        planes = next;
    }
    let head = cfg.head();
    let no = cfg.n_orient();
    for c in 0..cells {
        for (o, plane) in planes.iter().enumerate().take(no) {
            row[head.pack.start + o * cells + c] += plane[c];
        }
        row[head.unpack.start + c] += planes[no][c];
    }
    row
}

#[test]
fn cell_conv_forward_and_backward_match_a_direct_f64_convolution() {
    check_cell_conv(0);
}

#[test]
fn cell_conv_over_placement_planes_matches_too() {
    check_cell_conv(2 * planner::pun::features::PER_ORIENT);
}

fn check_cell_conv(derived: usize) {
    let cells = 6;
    let cfg = NetConfig {
        obs_len: (4 + derived) * cells + 1,
        hidden: [5, 4, 5, 4, 3],
        pack_actions: 2 * cells,
        unpack_actions: cells,
        conv: Some(planner::pun::net::CellConv {
            channels: 3,
            l: 3,
            w: 2,
        }),
        derived,
    };
    let mut net = Net::new(cfg.clone(), 5);
    // The 1×1 layer starts at zero; give it weights so every path carries gradient.
    let cl = cfg.conv_layers().expect("conv");
    let last = cl[planner::pun::net::CONV_LAYERS];
    for (i, v) in net.params[last.w..last.b + last.outputs]
        .iter_mut()
        .enumerate()
    {
        *v = ((i as f32) * 0.37).sin();
    }
    let xs: Vec<Vec<f64>> = (0..3)
        .map(|r| {
            (0..cfg.obs_len)
                .map(|i| ((r * 31 + i) as f64 * 0.53).sin().abs())
                .collect()
        })
        .collect();
    let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
    let mut ws = Workspace::new();
    let out = forward(&cfg, &net.params, &flat, xs.len(), &mut ws).to_vec();
    let p64: Vec<f64> = net.params.iter().map(|&v| v as f64).collect();
    let width = cfg.head().width;
    for (r, x) in xs.iter().enumerate() {
        let want = forward64_conv(&cfg, &p64, x);
        for (j, &w) in want.iter().enumerate() {
            let got = out[r * width + j] as f64;
            assert!((got - w).abs() < 1e-4, "row {r} output {j}: {got} vs {w}");
        }
    }
    // A linear functional of the outputs: its gradient is the weights r.
    let rv: Vec<f32> = (0..out.len()).map(|i| ((i as f32) * 0.91).cos()).collect();
    let mut grad = vec![0.0f32; net.params.len()];
    backward(&cfg, &net.params, &mut ws, &rv, &mut grad);
    let f = |p: &[f64]| -> f64 {
        xs.iter()
            .enumerate()
            .map(|(r, x)| {
                forward64_conv(&cfg, p, x)
                    .iter()
                    .enumerate()
                    .map(|(j, v)| v * rv[r * width + j] as f64)
                    .sum::<f64>()
            })
            .sum()
    };
    let eps = 1e-6;
    let mut checked = 0;
    for k in cfg.dense_params()..net.params.len() {
        let mut pp = p64.clone();
        pp[k] += eps;
        let up = f(&pp);
        pp[k] -= 2.0 * eps;
        let down = f(&pp);
        let num = (up - down) / (2.0 * eps);
        let ana = grad[k] as f64;
        assert!(
            (num - ana).abs() <= 1e-3 * (1.0 + num.abs()),
            "conv parameter {k}: analytic {ana} vs numeric {num}"
        );
        checked += 1;
    }
    assert_eq!(checked, net.params.len() - cfg.dense_params());
}
