//! The bin frame from its four inner floor corners touched with the robot's tool tip.
//!
//! Corners are given in the robot base frame in the order origin, +x end, opposite corner, +y
//! end (counter-clockwise seen from above). The bin frame has its origin at the first corner,
//! x along the first edge, z up out of the floor; the fit is a rigid (Kabsch) fit of the ideal
//! `length × width` rectangle to the four touches, so touch errors spread evenly and show up in
//! the residual.

use nalgebra::{Isometry3, Point3};

use crate::error::CalibError;
use crate::extrinsics::solve_rigid;

/// A bin frame solved from touched corners.
#[derive(Debug, Clone)]
pub struct BinFrameFit {
    /// Bin frame → robot base.
    pub pose: Isometry3<f64>,
    /// Measured inner length (along x) and width (along y), metres.
    pub length_m: f64,
    pub width_m: f64,
    /// RMS distance between touched and fitted corners, metres.
    pub rms_m: f64,
    pub max_residual_m: f64,
}

/// Solves the bin frame from four touched corners (see the module docs for the order).
pub fn bin_frame_from_corners(corners: &[Point3<f64>; 4]) -> Result<BinFrameFit, CalibError> {
    let [a, b, c, d] = corners;
    let length_m = ((b - a).norm() + (c - d).norm()) / 2.0;
    let width_m = ((d - a).norm() + (c - b).norm()) / 2.0;
    if length_m < 1e-3 || width_m < 1e-3 {
        return Err(CalibError::Degenerate(
            "touched corners coincide".to_string(),
        ));
    }
    let ideal = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(length_m, 0.0, 0.0),
        Point3::new(length_m, width_m, 0.0),
        Point3::new(0.0, width_m, 0.0),
    ];
    let fit = solve_rigid(&ideal, corners)?;
    // The order must be counter-clockwise from above: the fitted z axis points up in the base
    // frame (a clockwise order gives a frame with z pointing down).
    let z = fit.transform.rotation * nalgebra::Vector3::z();
    if z.z <= 0.0 {
        return Err(CalibError::Degenerate(
            "corners are clockwise seen from above; give origin, +x, opposite, +y".to_string(),
        ));
    }
    Ok(BinFrameFit {
        pose: fit.transform,
        length_m,
        width_m,
        rms_m: fit.rms_m,
        max_residual_m: fit.max_residual_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn recovers_a_rotated_bin() {
        let pose = Isometry3::new(Vector3::new(0.3, -0.25, 0.05), Vector3::new(0.0, 0.0, 0.3));
        let corners = [
            pose * Point3::new(0.0, 0.0, 0.0),
            pose * Point3::new(0.5, 0.0, 0.0),
            pose * Point3::new(0.5, 0.4, 0.0),
            pose * Point3::new(0.0, 0.4, 0.0),
        ];
        let fit = bin_frame_from_corners(&corners).unwrap();
        assert!((fit.length_m - 0.5).abs() < 1e-12 && (fit.width_m - 0.4).abs() < 1e-12);
        assert!(fit.rms_m < 1e-9);
        assert!((fit.pose.translation.vector - pose.translation.vector).norm() < 1e-9);
        assert!(fit.pose.rotation.angle_to(&pose.rotation) < 1e-7);
        let mut cw = corners;
        cw.swap(1, 3);
        assert!(bin_frame_from_corners(&cw).is_err());
    }
}
