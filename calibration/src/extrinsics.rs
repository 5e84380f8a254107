//! Rigid transform from point correspondences: Kabsch/Umeyama (without scale) through SVD, and a
//! seeded RANSAC around it that rejects outlier pairs.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::CalibError;

/// A solved transform with its residuals over the pairs used.
#[derive(Debug, Clone)]
pub struct RigidFit {
    /// Maps `from` points onto `to` points: `to ≈ transform * from`.
    pub transform: Isometry3<f64>,
    /// Root-mean-square residual distance in metres.
    pub rms_m: f64,
    /// Largest residual distance in metres.
    pub max_residual_m: f64,
    /// Number of pairs the fit used.
    pub pairs: usize,
}

/// Smallest ratio of the second to the first singular value of the centred cloud accepted as
/// non-collinear.
const DEGENERACY_RATIO: f64 = 1e-6;

/// Least-squares rigid transform with `to ≈ T * from` (Kabsch; Umeyama's reflection fix).
pub fn solve_rigid(from: &[Point3<f64>], to: &[Point3<f64>]) -> Result<RigidFit, CalibError> {
    if from.len() != to.len() {
        return Err(CalibError::LengthMismatch(from.len(), to.len()));
    }
    if from.len() < 3 {
        return Err(CalibError::TooFewPoints {
            needed: 3,
            got: from.len(),
        });
    }
    let n = from.len() as f64;
    let cf = from.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let ct = to.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut h = Matrix3::zeros();
    for (f, t) in from.iter().zip(to) {
        h += (f.coords - cf) * (t.coords - ct).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(CalibError::Degenerate("SVD did not converge".into()));
    };
    let mut s = svd.singular_values.as_slice().to_vec();
    s.sort_by(|a, b| b.total_cmp(a));
    if s[0].is_nan() || s[0] <= 0.0 || s[1] / s[0] < DEGENERACY_RATIO {
        return Err(CalibError::Degenerate(format!(
            "singular values {:.3e}, {:.3e}, {:.3e}",
            s[0], s[1], s[2]
        )));
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let r = v * fix * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = ct - rotation * cf;
    let transform = Isometry3::from_parts(Translation3::from(t), rotation);
    let (rms_m, max_residual_m) = residuals(&transform, from, to);
    Ok(RigidFit {
        transform,
        rms_m,
        max_residual_m,
        pairs: from.len(),
    })
}

fn residuals(tr: &Isometry3<f64>, from: &[Point3<f64>], to: &[Point3<f64>]) -> (f64, f64) {
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    for (f, t) in from.iter().zip(to) {
        let e = (tr * f - t).norm();
        sum += e * e;
        max = max.max(e);
    }
    ((sum / from.len().max(1) as f64).sqrt(), max)
}

/// RANSAC settings for [`solve_rigid_ransac`].
#[derive(Debug, Clone, Copy)]
pub struct RansacParams {
    /// Minimal-sample trials.
    pub iterations: usize,
    /// A pair is an inlier when its residual is below this (metres).
    pub inlier_threshold_m: f64,
    /// Fewest inliers accepted for a solution.
    pub min_inliers: usize,
    /// Seed of the ChaCha8 generator drawing the samples (same seed, same answer).
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        RansacParams {
            iterations: 500,
            inlier_threshold_m: 0.005,
            min_inliers: 4,
            seed: 0x5eed,
        }
    }
}

/// A RANSAC solution: the fit refined over the inliers and which pairs they are.
#[derive(Debug, Clone)]
pub struct RansacFit {
    pub fit: RigidFit,
    /// `inliers[i]` tells whether pair `i` was kept.
    pub inliers: Vec<bool>,
}

impl RansacFit {
    pub fn outlier_indices(&self) -> Vec<usize> {
        (0..self.inliers.len())
            .filter(|&i| !self.inliers[i])
            .collect()
    }
}

/// Rigid transform robust to outlier pairs: best 3-pair hypothesis by inlier count, then a
/// least-squares refit over its inliers (repeated until the inlier set is stable).
pub fn solve_rigid_ransac(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
    params: &RansacParams,
) -> Result<RansacFit, CalibError> {
    if from.len() != to.len() {
        return Err(CalibError::LengthMismatch(from.len(), to.len()));
    }
    let needed = params.min_inliers.max(3);
    if from.len() < needed {
        return Err(CalibError::TooFewPoints {
            needed,
            got: from.len(),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let mut best: Option<(usize, f64, Isometry3<f64>)> = None;
    let mut f3 = [Point3::origin(); 3];
    let mut t3 = [Point3::origin(); 3];
    for _ in 0..params.iterations {
        let idx = sample(&mut rng, from.len(), 3);
        for (k, i) in idx.iter().enumerate() {
            f3[k] = from[i];
            t3[k] = to[i];
        }
        let Ok(h) = solve_rigid(&f3, &t3) else {
            continue;
        };
        let (count, cost) = score(&h.transform, from, to, params.inlier_threshold_m);
        let better = match best {
            None => true,
            Some((c, s, _)) => count > c || (count == c && cost < s),
        };
        if better {
            best = Some((count, cost, h.transform));
        }
    }
    let Some((_, _, mut model)) = best else {
        return Err(CalibError::Degenerate("no non-degenerate sample".into()));
    };
    let mut inliers = vec![false; from.len()];
    let mut fit = None;
    for _ in 0..10 {
        let mut changed = false;
        for (i, flag) in inliers.iter_mut().enumerate() {
            let inl = (model * from[i] - to[i]).norm() < params.inlier_threshold_m;
            changed |= inl != *flag;
            *flag = inl;
        }
        let count = inliers.iter().filter(|b| **b).count();
        if count < needed {
            return Err(CalibError::TooFewInliers {
                inliers: count,
                total: from.len(),
                needed,
            });
        }
        if !changed && fit.is_some() {
            break;
        }
        let (fi, ti): (Vec<_>, Vec<_>) = from
            .iter()
            .zip(to)
            .zip(&inliers)
            .filter(|(_, k)| **k)
            .map(|((f, t), _)| (*f, *t))
            .unzip();
        let f = solve_rigid(&fi, &ti)?;
        model = f.transform;
        fit = Some(f);
    }
    let fit = fit.ok_or_else(|| CalibError::Degenerate("no refit".into()))?;
    log::debug!(
        "RANSAC kept {} of {} pairs, rms {:.3} mm",
        fit.pairs,
        from.len(),
        fit.rms_m * 1e3
    );
    Ok(RansacFit { fit, inliers })
}

fn score(tr: &Isometry3<f64>, from: &[Point3<f64>], to: &[Point3<f64>], thr: f64) -> (usize, f64) {
    let mut count = 0;
    let mut cost = 0.0;
    for (f, t) in from.iter().zip(to) {
        let e = (tr * f - t).norm();
        if e < thr {
            count += 1;
            cost += e * e;
        } else {
            cost += thr * thr;
        }
    }
    (count, cost)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::{rotation_error_rad, translation_error_m};
    use rand::Rng;

    fn cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(0.3..1.5),
                )
            })
            .collect()
    }

    fn truth() -> Isometry3<f64> {
        Isometry3::new(Vector3::new(0.4, -0.1, 1.2), Vector3::new(3.0, 0.2, -0.4))
    }

    #[test]
    fn exact_pairs_recover_the_transform() {
        let from = cloud(10, 1);
        let to: Vec<_> = from.iter().map(|p| truth() * p).collect();
        let fit = solve_rigid(&from, &to).unwrap();
        assert!(translation_error_m(&fit.transform, &truth()) < 1e-9);
        assert!(rotation_error_rad(&fit.transform, &truth()) < 1e-9);
        assert!(fit.rms_m < 1e-9);
    }

    #[test]
    fn planar_pairs_do_not_produce_a_reflection() {
        let from: Vec<_> = cloud(8, 2)
            .iter()
            .map(|p| Point3::new(p.x, p.y, 0.0))
            .collect();
        let to: Vec<_> = from.iter().map(|p| truth() * p).collect();
        let fit = solve_rigid(&from, &to).unwrap();
        assert!(rotation_error_rad(&fit.transform, &truth()) < 1e-9);
    }

    #[test]
    fn collinear_and_short_inputs_are_refused() {
        let from: Vec<_> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            solve_rigid(&from, &from),
            Err(CalibError::Degenerate(_))
        ));
        assert!(matches!(
            solve_rigid(&from[..2], &from[..2]),
            Err(CalibError::TooFewPoints { .. })
        ));
        assert!(matches!(
            solve_rigid(&from, &from[..4]),
            Err(CalibError::LengthMismatch(5, 4))
        ));
    }

    #[test]
    fn ransac_rejects_outliers() {
        let from = cloud(30, 3);
        let mut to: Vec<_> = from.iter().map(|p| truth() * p).collect();
        for i in [2, 7, 19, 25] {
            to[i].x += 0.2;
        }
        let plain = solve_rigid(&from, &to).unwrap();
        assert!(plain.rms_m > 0.01);
        let r = solve_rigid_ransac(&from, &to, &RansacParams::default()).unwrap();
        assert_eq!(r.outlier_indices(), vec![2, 7, 19, 25]);
        assert!(translation_error_m(&r.fit.transform, &truth()) < 1e-9);
        assert!(r.fit.rms_m < 1e-9);
    }
}
