//! Plane fitting (bin floor, conveyor belt): total least squares, and a seeded RANSAC around it.

use nalgebra::{Matrix3, Point3, Unit, Vector3};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::CalibError;

/// The plane `normal · p = offset`, normal of unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Unit<Vector3<f64>>,
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` (positive on the side the normal points to).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// A fitted plane and its residuals.
#[derive(Debug, Clone, Copy)]
pub struct PlaneFit {
    pub plane: Plane,
    pub rms_m: f64,
    pub max_residual_m: f64,
    pub points: usize,
}

/// Least-squares plane through `points`, its normal oriented to have a positive component along
/// `up`.
pub fn fit_plane(points: &[Point3<f64>], up: &Vector3<f64>) -> Result<PlaneFit, CalibError> {
    if points.len() < 3 {
        return Err(CalibError::TooFewPoints {
            needed: 3,
            got: points.len(),
        });
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (small, mid) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
    if mid.is_nan() || mid <= 0.0 || small / mid > 0.5 {
        return Err(CalibError::Degenerate(format!(
            "points do not span a plane (eigenvalues {small:.3e}, {mid:.3e})"
        )));
    }
    let mut normal: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    if normal.dot(up) < 0.0 {
        normal = -normal;
    }
    let normal = Unit::new_normalize(normal);
    let plane = Plane {
        normal,
        offset: normal.dot(&c),
    };
    let (mut sum, mut max) = (0.0, 0.0f64);
    for p in points {
        let e = plane.distance(p).abs();
        sum += e * e;
        max = max.max(e);
    }
    Ok(PlaneFit {
        plane,
        rms_m: (sum / n).sqrt(),
        max_residual_m: max,
        points: points.len(),
    })
}

/// Plane of the largest consensus set (points within `threshold_m`), refitted over it.
pub fn fit_plane_ransac(
    points: &[Point3<f64>],
    up: &Vector3<f64>,
    threshold_m: f64,
    iterations: usize,
    seed: u64,
) -> Result<PlaneFit, CalibError> {
    if points.len() < 3 {
        return Err(CalibError::TooFewPoints {
            needed: 3,
            got: points.len(),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..iterations {
        let idx = sample(&mut rng, points.len(), 3);
        let (a, b, c) = (
            points[idx.index(0)],
            points[idx.index(1)],
            points[idx.index(2)],
        );
        let nrm = (b - a).cross(&(c - a));
        if nrm.norm() < 1e-12 {
            continue;
        }
        let mut nrm = Unit::new_normalize(nrm);
        if nrm.dot(up) < 0.0 {
            nrm = -nrm;
        }
        let plane = Plane {
            normal: nrm,
            offset: nrm.dot(&a.coords),
        };
        let count = points
            .iter()
            .filter(|p| plane.distance(p).abs() < threshold_m)
            .count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, plane));
        }
    }
    let Some((_, plane)) = best else {
        return Err(CalibError::Degenerate("all samples collinear".into()));
    };
    let inliers: Vec<_> = points
        .iter()
        .filter(|p| plane.distance(p).abs() < threshold_m)
        .copied()
        .collect();
    fit_plane(&inliers, up)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn recovers_a_tilted_plane_and_ignores_clutter() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let normal = Unit::new_normalize(Vector3::new(0.02, -0.03, 1.0));
        let mut pts = Vec::new();
        for _ in 0..400 {
            let x: f64 = rng.random_range(-0.3..0.3);
            let y: f64 = rng.random_range(-0.3..0.3);
            let z = (0.7 - normal.x * x - normal.y * y) / normal.z;
            pts.push(Point3::new(x, y, z));
        }
        let fit = fit_plane(&pts, &Vector3::z()).unwrap();
        assert!(fit.rms_m < 1e-12);
        assert!((fit.plane.normal.into_inner() - normal.into_inner()).norm() < 1e-9);
        assert!((fit.plane.offset - 0.7).abs() < 1e-9);
        for _ in 0..150 {
            pts.push(Point3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(0.8..1.0),
            ));
        }
        let r = fit_plane_ransac(&pts, &Vector3::z(), 0.002, 200, 9).unwrap();
        assert_eq!(r.points, 400);
        assert!((r.plane.offset - 0.7).abs() < 1e-9);
    }

    #[test]
    fn collinear_points_are_refused() {
        let pts: Vec<_> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(fit_plane(&pts, &Vector3::z()).is_err());
    }
}
