//! Checking a calibration against a depth frame of the bin: the floor seen through the
//! calibration must lie on the bin frame's z = 0 plane.

use nalgebra::{Point2, Point3, Vector3};

use crate::fusion::DepthFrame;
use crate::plane::fit_plane;
use crate::{CalibError, CalibrationFile};

/// How the floor seen in a frame sits against the calibrated bin floor.
#[derive(Debug, Clone, Copy)]
pub struct FloorCheck {
    pub points: usize,
    /// Height of the seen floor above the calibrated one at the bin centre, metres.
    pub offset_m: f64,
    /// Angle between the seen floor's normal and the bin's z axis, radians.
    pub tilt_rad: f64,
    /// RMS distance of the floor points from their plane, metres.
    pub rms_m: f64,
}

/// Fits the floor seen by the bin camera: points inside the bin's inner 80 % and within half a
/// grid unit of the calibrated floor.
pub fn check_floor(
    cal: &CalibrationFile,
    frame: &DepthFrame<'_>,
) -> Result<FloorCheck, CalibError> {
    let k = cal.bin_camera.intrinsics;
    if frame.width != k.width || frame.height != k.height || frame.pixels.len() != k.pixel_count() {
        return Err(CalibError::LengthMismatch(
            frame.pixels.len(),
            k.pixel_count(),
        ));
    }
    let cam_to_bin = cal.bin_camera_to_bin()?;
    let [l, w, _] = cal.bin_size_m();
    let unit = cal.grid_unit_m;
    let mut floor = Vec::new();
    for v in 0..k.height {
        for u in 0..k.width {
            let d = frame.pixels[(v * k.width + u) as usize];
            if d == 0 {
                continue;
            }
            let z = f64::from(d) * f64::from(frame.depth_units_m);
            let p = cam_to_bin * k.deproject(Point2::new(f64::from(u), f64::from(v)), z);
            let inside = p.x > 0.1 * l && p.x < 0.9 * l && p.y > 0.1 * w && p.y < 0.9 * w;
            if inside && p.z.abs() < unit / 2.0 {
                floor.push(p);
            }
        }
    }
    let fit = fit_plane(&floor, &Vector3::z())?;
    let centre = Point3::new(l / 2.0, w / 2.0, 0.0);
    // Height of the fitted plane above the bin centre along z.
    let n = fit.plane.normal;
    let offset_m = (fit.plane.offset - n.dot(&centre.coords)) / n.z;
    Ok(FloorCheck {
        points: fit.points,
        offset_m,
        tilt_rad: n.angle(&Vector3::z()),
        rms_m: fit.rms_m,
    })
}
