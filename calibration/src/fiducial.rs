//! Detection of the calibration fiducial in a depth frame: a flat plate held by the robot, seen
//! against a reference frame of the empty scene. The detected point is the centroid of the
//! plate's top face in the camera frame (the robot knows the same point in its base frame).

use nalgebra::{Point2, Point3, Vector3};

use crate::camera::Intrinsics;
use crate::fusion::DepthFrame;
use crate::plane::{fit_plane, fit_plane_ransac};
use crate::CalibError;

/// Settings of [`detect_plate`].
#[derive(Debug, Clone, Copy)]
pub struct PlateDetection {
    /// A pixel belongs to the plate when it is at least this much nearer than the reference.
    pub min_rise_m: f64,
    /// Distance from the top-face plane within which a point is on the face.
    pub plane_threshold_m: f64,
    /// Fewest face points accepted.
    pub min_points: usize,
    /// Points farther than this from the median of the candidates are not the plate.
    pub max_radius_m: f64,
    pub seed: u64,
}

impl Default for PlateDetection {
    fn default() -> Self {
        PlateDetection {
            min_rise_m: 0.03,
            plane_threshold_m: 0.005,
            min_points: 100,
            max_radius_m: 0.06,
            seed: 7,
        }
    }
}

/// A detected plate: face centroid (camera frame) and how many points made it.
#[derive(Debug, Clone, Copy)]
pub struct PlateSighting {
    pub centre: Point3<f64>,
    pub points: usize,
    pub plane_rms_m: f64,
}

/// Finds the plate in `frame` by comparing with `reference` (the same view without it).
pub fn detect_plate(
    intrinsics: &Intrinsics,
    frame: &DepthFrame<'_>,
    reference: &DepthFrame<'_>,
    params: &PlateDetection,
) -> Result<PlateSighting, CalibError> {
    let n = intrinsics.pixel_count();
    if frame.pixels.len() != n || reference.pixels.len() != n {
        return Err(CalibError::LengthMismatch(frame.pixels.len(), n));
    }
    let mut pts = Vec::new();
    for v in 0..intrinsics.height {
        for u in 0..intrinsics.width {
            let i = (v * intrinsics.width + u) as usize;
            let (d, r) = (frame.pixels[i], reference.pixels[i]);
            // Pixels without depth in either frame say nothing.
            if d == 0 || r == 0 {
                continue;
            }
            let z = f64::from(d) * f64::from(frame.depth_units_m);
            let zr = f64::from(r) * f64::from(reference.depth_units_m);
            if zr - z >= params.min_rise_m {
                pts.push(intrinsics.deproject(Point2::new(f64::from(u), f64::from(v)), z));
            }
        }
    }
    if pts.len() < params.min_points {
        return Err(CalibError::TooFewPoints {
            needed: params.min_points,
            got: pts.len(),
        });
    }
    // Spurious points (flying pixels at the bin walls, noise) are scattered over the image;
    // the plate is one compact blob: keep what lies near the median position.
    let median = |mut v: Vec<f64>| {
        let k = v.len() / 2;
        *v.select_nth_unstable_by(k, f64::total_cmp).1
    };
    let mx = median(pts.iter().map(|p| p.x).collect());
    let my = median(pts.iter().map(|p| p.y).collect());
    let mz = median(pts.iter().map(|p| p.z).collect());
    let centre = Point3::new(mx, my, mz);
    pts.retain(|p| (p - centre).norm() < params.max_radius_m);
    if pts.len() < params.min_points {
        return Err(CalibError::TooFewPoints {
            needed: params.min_points,
            got: pts.len(),
        });
    }
    // The face the camera sees best: its normal points back towards the camera (−z).
    let toward_camera = -Vector3::z();
    let fit = fit_plane_ransac(
        &pts,
        &toward_camera,
        params.plane_threshold_m,
        200,
        params.seed,
    )?;
    // RANSAC's plane comes from three noisy points and may be tilted, which would select the
    // face's points unevenly: refit by least squares over the inliers until the set settles.
    let mut plane = fit.plane;
    let mut rms = fit.rms_m;
    let mut face: Vec<Point3<f64>> = Vec::new();
    for _ in 0..4 {
        face = pts
            .iter()
            .filter(|p| plane.distance(p).abs() < params.plane_threshold_m)
            .copied()
            .collect();
        if face.len() < 3 {
            break;
        }
        let refit = fit_plane(&face, &toward_camera)?;
        plane = refit.plane;
        rms = refit.rms_m;
    }
    if face.len() < params.min_points {
        return Err(CalibError::TooFewPoints {
            needed: params.min_points,
            got: face.len(),
        });
    }
    let c = face.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / face.len() as f64;
    Ok(PlateSighting {
        centre: Point3::from(c),
        points: face.len(),
        plane_rms_m: rms,
    })
}
