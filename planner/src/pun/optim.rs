//! Adam with global-norm gradient clipping, over a flat parameter vector.

use serde::{Deserialize, Serialize};

/// Adam's moments and step count.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub t: u64,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

impl Adam {
    pub fn new(n: usize) -> Adam {
        Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            t: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }

    /// One step of learning rate `lr` along `grad`, after scaling `grad` so its L2 norm is at
    /// most `max_norm` (no clipping if `max_norm <= 0`). Returns the norm before clipping.
    pub fn step(&mut self, params: &mut [f32], grad: &mut [f32], lr: f32, max_norm: f32) -> f32 {
        assert_eq!(params.len(), grad.len(), "Adam: parameter count");
        assert_eq!(params.len(), self.m.len(), "Adam: state size");
        let norm = grad
            .iter()
            .map(|&g| g as f64 * g as f64)
            .sum::<f64>()
            .sqrt() as f32;
        if max_norm > 0.0 && norm > max_norm {
            let s = max_norm / norm;
            for g in grad.iter_mut() {
                *g *= s;
            }
        }
        self.t += 1;
        let b1t = 1.0 - self.beta1.powi(self.t.min(i32::MAX as u64) as i32);
        let b2t = 1.0 - self.beta2.powi(self.t.min(i32::MAX as u64) as i32);
        let step = lr * b2t.sqrt() / b1t;
        for ((p, &g), (m, v)) in params
            .iter_mut()
            .zip(grad.iter())
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            *m = self.beta1 * *m + (1.0 - self.beta1) * g;
            *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
            *p -= step * *m / (v.sqrt() + self.eps);
        }
        norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_a_quadratic() {
        let mut p = vec![3.0f32, -2.0];
        let mut opt = Adam::new(2);
        for _ in 0..2000 {
            let mut g = vec![2.0 * (p[0] - 1.0), 2.0 * (p[1] + 0.5)];
            opt.step(&mut p, &mut g, 0.01, 0.0);
        }
        assert!(
            (p[0] - 1.0).abs() < 1e-2 && (p[1] + 0.5).abs() < 1e-2,
            "{p:?}"
        );
    }

    #[test]
    fn clipping_bounds_the_gradient() {
        let mut p = vec![0.0f32; 2];
        let mut g = vec![30.0f32, 40.0];
        let norm = Adam::new(2).step(&mut p, &mut g, 0.1, 0.5);
        assert_eq!(norm, 50.0);
        assert!((g[0] - 0.3).abs() < 1e-6 && (g[1] - 0.4).abs() < 1e-6);
    }
}
