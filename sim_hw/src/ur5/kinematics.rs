//! UR5 kinematics with the standard DH parameters: forward, and the analytic inverse (up to
//! eight solutions, the one nearest the current joints chosen).

use nalgebra::{Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3, Vector4};
use std::f64::consts::{FRAC_PI_2, PI};

/// Standard UR5 DH parameters (metres).
pub const D1: f64 = 0.089159;
pub const A2: f64 = -0.425;
pub const A3: f64 = -0.39225;
pub const D4: f64 = 0.10915;
pub const D5: f64 = 0.09465;
pub const D6: f64 = 0.0823;

const D: [f64; 6] = [D1, 0.0, 0.0, D4, D5, D6];
const A: [f64; 6] = [0.0, A2, A3, 0.0, 0.0, 0.0];
const ALPHA: [f64; 6] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];

/// One DH link transform: Rz(theta) Tz(d) Tx(a) Rx(alpha).
fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(
        ct,
        -st * ca,
        st * sa,
        a * ct, //
        st,
        ct * ca,
        -ct * sa,
        a * st, //
        0.0,
        sa,
        ca,
        d, //
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

fn link(i: usize, theta: f64) -> Matrix4<f64> {
    dh(theta, D[i], A[i], ALPHA[i])
}

/// Flange pose in the base frame for joint angles `q`.
pub fn forward(q: &[f64; 6]) -> Matrix4<f64> {
    (0..6).fold(Matrix4::identity(), |t, i| t * link(i, q[i]))
}

/// A pose as RTDE reports it: x, y, z, then a rotation vector.
pub fn to_pose_vector(t: &Matrix4<f64>) -> [f64; 6] {
    let r = Rotation3::from_matrix_unchecked(t.fixed_view::<3, 3>(0, 0).into_owned());
    let rv = r.scaled_axis();
    [t[(0, 3)], t[(1, 3)], t[(2, 3)], rv.x, rv.y, rv.z]
}

/// The homogeneous transform of an RTDE pose vector.
pub fn from_pose_vector(p: &[f64; 6]) -> Matrix4<f64> {
    isometry(p).to_homogeneous()
}

/// The isometry of an RTDE pose vector.
pub fn isometry(p: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
    )
}

/// Wraps an angle to (-pi, pi].
fn wrap(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Every analytic solution for flange pose `t` (angles wrapped to (-pi, pi]), each verified by
/// the forward kinematics.
pub fn inverse_all(t: &Matrix4<f64>) -> Vec<[f64; 6]> {
    let mut out = Vec::with_capacity(8);
    let p06 = Vector3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)]);
    let z6 = Vector3::new(t[(0, 2)], t[(1, 2)], t[(2, 2)]);
    let p05 = p06 - D6 * z6;
    let r = p05.x.hypot(p05.y);
    if r < D4 {
        return out;
    }
    let phi = p05.y.atan2(p05.x);
    let psi = (D4 / r).clamp(-1.0, 1.0).acos();
    for s1 in [1.0, -1.0] {
        let th1 = phi + s1 * psi + FRAC_PI_2;
        let (sn1, c1) = th1.sin_cos();
        let c5 = ((p06.x * sn1 - p06.y * c1 - D4) / D6).clamp(-1.0, 1.0);
        for s5 in [1.0, -1.0] {
            let th5 = s5 * c5.acos();
            let sn5 = th5.sin();
            // theta6 from the base axes seen from the flange (rows of R06).
            let th6 = if sn5.abs() < 1e-9 {
                0.0
            } else {
                let (x60x, x60y) = (t[(0, 0)], t[(0, 1)]);
                let (y60x, y60y) = (t[(1, 0)], t[(1, 1)]);
                ((-x60y * sn1 + y60y * c1) / sn5).atan2((x60x * sn1 - y60x * c1) / sn5)
            };
            let Some(t01_inv) = link(0, th1).try_inverse() else {
                continue;
            };
            let Some(t45_inv) = link(4, th5).try_inverse() else {
                continue;
            };
            let Some(t56_inv) = link(5, th6).try_inverse() else {
                continue;
            };
            let t14 = t01_inv * t * t56_inv * t45_inv;
            let p13 = t14 * Vector4::new(0.0, -D4, 0.0, 1.0);
            let (px, py) = (p13.x, p13.y);
            let n2 = px * px + py * py + p13.z * p13.z;
            let c3 = (n2 - A2 * A2 - A3 * A3) / (2.0 * A2 * A3);
            if c3.abs() > 1.0 + 1e-9 {
                continue;
            }
            let c3 = c3.clamp(-1.0, 1.0);
            for s3 in [1.0, -1.0] {
                let th3 = s3 * c3.acos();
                let th2 = -py.atan2(-px) + (A3 * th3.sin() / n2.sqrt()).clamp(-1.0, 1.0).asin();
                let Some(t12_inv) = link(1, th2).try_inverse() else {
                    continue;
                };
                let Some(t23_inv) = link(2, th3).try_inverse() else {
                    continue;
                };
                let t34 = t23_inv * t12_inv * t14;
                let th4 = t34[(1, 0)].atan2(t34[(0, 0)]);
                let q = [th1, th2, th3, th4, th5, th6].map(wrap);
                if (forward(&q) - t).abs().max() < 1e-6 {
                    out.push(q);
                }
            }
        }
    }
    out
}

/// The analytic solution for `t` nearest to `near`, each joint shifted by whole turns to be
/// closest to its current value. `None` when the pose is unreachable.
pub fn inverse_nearest(t: &Matrix4<f64>, near: &[f64; 6]) -> Option<[f64; 6]> {
    inverse_all(t)
        .into_iter()
        .map(|mut q| {
            for (qi, ni) in q.iter_mut().zip(near) {
                *qi = ni + wrap(*qi - ni);
            }
            q
        })
        .min_by(|a, b| distance(a, near).total_cmp(&distance(b, near)))
}

fn distance(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn zero_pose_matches_the_dh_geometry() {
        let t = forward(&[0.0; 6]);
        // Arm stretched along -x: x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
        assert!((t[(0, 3)] - (A2 + A3)).abs() < 1e-12);
        assert!((t[(1, 3)] + D4 + D6).abs() < 1e-12);
        assert!((t[(2, 3)] - (D1 - D5)).abs() < 1e-12);
    }

    #[test]
    fn inverse_recovers_random_configurations() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..500 {
            let q: [f64; 6] = std::array::from_fn(|_| rng.random_range(-PI..PI));
            if q[4].sin().abs() < 1e-3 {
                continue;
            }
            let t = forward(&q);
            let sols = inverse_all(&t);
            assert!(!sols.is_empty(), "no solution for {q:?}");
            let best = inverse_nearest(&t, &q).unwrap();
            assert!(distance(&best, &q) < 1e-6, "{best:?} vs {q:?}");
        }
    }

    #[test]
    fn pose_vector_round_trips() {
        let q = [0.3, -1.2, 1.4, -1.7, -1.57, 0.2];
        let t = forward(&q);
        let back = from_pose_vector(&to_pose_vector(&t));
        assert!((back - t).abs().max() < 1e-9);
    }

    #[test]
    fn unreachable_pose_has_no_solution() {
        let t = from_pose_vector(&[2.0, 0.0, 0.3, 0.0, PI, 0.0]);
        assert!(inverse_all(&t).is_empty());
    }
}
