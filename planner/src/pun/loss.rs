//! The two-branch actor-critic loss and its gradient with respect to the head outputs.
//!
//! Each sample belongs to one branch (the behaviour that was taken). Its loss is
//!
//! ```text
//! L = −A·log π_b(a | s) + c_v·(R − V_b(s))² − c_e·H(π_b(· | s))
//! ```
//!
//! with `π_b` the masked softmax of branch `b`'s logits (invalid logits replaced by −10⁸, which
//! in f32 gives them probability exactly 0), `A = R − V_b(s)` the advantage computed before the
//! update and held constant, and `H` the entropy of the masked distribution. The batch loss is the
//! mean over samples. A sample only reaches its own branch's head columns (and the shared trunk):
//! the other branch's gradient is zero, as in the paper (§4.1).

use crate::world::geometry::MAX_CELLS;
use crate::world::heightmap::CellMask;

use super::net::HeadLayout;

/// The logit the paper substitutes for invalid actions.
pub const MASKED_LOGIT: f32 = -1.0e8;

/// Which branch acted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Branch {
    Pack,
    Unpack,
}

/// Maps logit indices of a branch to bits of the environment's masks.
///
/// Pack logits are orientation-major (`o·L·W + x·W + y`) while the pack mask bit is
/// `o·MAX_CELLS + x·W + y`; unpack logits and bits are both `x·W + y`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActionSpace {
    /// Cells of the bin, `L·W`.
    pub cells: usize,
    /// Orientations the pack branch distinguishes (1 or 2).
    pub orientations: usize,
}

impl ActionSpace {
    pub fn pack_actions(&self) -> usize {
        self.cells * self.orientations
    }

    pub fn unpack_actions(&self) -> usize {
        self.cells
    }

    /// Mask bit of logit `i` of `branch`.
    #[inline]
    pub fn bit(&self, branch: Branch, i: usize) -> usize {
        match branch {
            Branch::Pack => (i / self.cells) * MAX_CELLS + i % self.cells,
            Branch::Unpack => i,
        }
    }

    /// Logit index of mask bit `bit` of `branch`.
    #[inline]
    pub fn logit(&self, branch: Branch, bit: usize) -> usize {
        match branch {
            Branch::Pack => (bit / MAX_CELLS) * self.cells + bit % MAX_CELLS,
            Branch::Unpack => bit,
        }
    }

    pub fn actions(&self, branch: Branch) -> usize {
        match branch {
            Branch::Pack => self.pack_actions(),
            Branch::Unpack => self.unpack_actions(),
        }
    }
}

/// Masked softmax: writes the probabilities of `logits` into `probs` (0 where `mask` is clear)
/// and returns `log Σ exp` over the valid logits, or `None` if no logit is valid.
pub fn masked_softmax(
    logits: &[f32],
    space: &ActionSpace,
    branch: Branch,
    mask: &CellMask,
    probs: &mut [f32],
) -> Option<f32> {
    let mut max = f32::NEG_INFINITY;
    for (i, &l) in logits.iter().enumerate() {
        if mask.get(space.bit(branch, i)) {
            max = max.max(l);
        }
    }
    if max == f32::NEG_INFINITY {
        probs.fill(0.0);
        return None;
    }
    let mut sum = 0.0f32;
    for (i, (&l, p)) in logits.iter().zip(probs.iter_mut()).enumerate() {
        *p = if mask.get(space.bit(branch, i)) {
            (l - max).exp()
        } else {
            0.0
        };
        sum += *p;
    }
    for p in probs.iter_mut() {
        *p /= sum;
    }
    Some(max + sum.ln())
}

/// The index of the largest valid logit (ties: the smallest index), or `None` if none is valid.
pub fn masked_argmax(
    logits: &[f32],
    space: &ActionSpace,
    branch: Branch,
    mask: &CellMask,
) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for bit in mask.iter() {
        let i = space.logit(branch, bit);
        if i >= logits.len() {
            break;
        }
        if best.is_none_or(|(_, v)| logits[i] > v) {
            best = Some((i, logits[i]));
        }
    }
    best.map(|(i, _)| i)
}

/// One training sample: the state's mask of the branch taken, the action (logit index), the
/// n-step return and the advantage (held constant in the gradient).
#[derive(Clone, Debug)]
pub struct Sample {
    pub branch: Branch,
    pub action: usize,
    pub ret: f32,
    pub adv: f32,
    pub mask: CellMask,
}

/// Loss weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossCoefs {
    pub value: f32,
    pub entropy: f32,
}

impl Default for LossCoefs {
    fn default() -> Self {
        LossCoefs {
            value: 0.5,
            entropy: 0.01,
        }
    }
}

/// Parts of the mean batch loss.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossStats {
    pub policy: f32,
    pub value: f32,
    pub entropy: f32,
    pub total: f32,
}

/// Mean loss of `samples` given the head outputs `out` (`[n][head.width]`, row `i` for sample
/// `i`); writes `∂L/∂out` into `g_out` (same shape). `probs` is scratch of at least the larger
/// branch's action count.
pub fn a2c_loss(
    head: &HeadLayout,
    space: &ActionSpace,
    coefs: LossCoefs,
    out: &[f32],
    samples: &[Sample],
    g_out: &mut [f32],
    probs: &mut Vec<f32>,
) -> LossStats {
    let w = head.width;
    assert_eq!(out.len(), samples.len() * w, "a2c_loss: output shape");
    assert_eq!(g_out.len(), out.len(), "a2c_loss: gradient shape");
    g_out.fill(0.0);
    let n = samples.len().max(1) as f32;
    let mut st = LossStats::default();
    for (i, s) in samples.iter().enumerate() {
        let row = &out[i * w..(i + 1) * w];
        let grow = &mut g_out[i * w..(i + 1) * w];
        let (range, vcol) = match s.branch {
            Branch::Pack => (head.pack.clone(), head.pack_value),
            Branch::Unpack => (head.unpack.clone(), head.unpack_value),
        };
        let logits = &row[range.clone()];
        probs.resize(logits.len(), 0.0);
        let probs = &mut probs[..logits.len()];
        let Some(lse) = masked_softmax(logits, space, s.branch, &s.mask, probs) else {
            continue;
        };
        // Policy term: −A·(l_a − lse); ∂/∂l_j = −A·(δ_ja − p_j) over valid j.
        let logp = logits[s.action] - lse;
        st.policy += -s.adv * logp;
        // Entropy H = −Σ p log p; ∂H/∂l_j = −p_j (log p_j + H).
        let mut h = 0.0f32;
        for (j, &p) in probs.iter().enumerate() {
            if p > 0.0 {
                h -= p * (logits[j] - lse);
            }
        }
        st.entropy += h;
        let g = &mut grow[range];
        for (j, &p) in probs.iter().enumerate() {
            if p > 0.0 {
                let logp_j = logits[j] - lse;
                let mut d = s.adv * p;
                d += coefs.entropy * p * (logp_j + h);
                g[j] = d / n;
            }
        }
        g[s.action] -= s.adv / n;
        // Value term: c_v·(V − R)².
        let v = row[vcol];
        st.value += (v - s.ret) * (v - s.ret);
        grow[vcol] = 2.0 * coefs.value * (v - s.ret) / n;
    }
    st.policy /= n;
    st.value /= n;
    st.entropy /= n;
    st.total = st.policy + coefs.value * st.value - coefs.entropy * st.entropy;
    st
}
