//! Pinhole camera with Brown-Conrady distortion, as librealsense reports it.
//!
//! Coordinates follow librealsense: the camera looks along +z, x to the right, y down; a pixel
//! `(u, v)` is addressed by its centre at integer coordinates (`ppx`, `ppy` use the same
//! convention). Depth is the z coordinate of the point (Z16 frames store z, not ray length).

use nalgebra::{Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Lens distortion model; the names follow `rs2_distortion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistortionModel {
    /// Rectified image: no distortion (coefficients ignored).
    None,
    /// Forward Brown-Conrady: projection applies the distortion, deprojection inverts it
    /// iteratively.
    BrownConrady,
    /// Inverse Brown-Conrady as librealsense 2.56 computes it (`rs2_project_point_to_pixel`,
    /// `rs2_deproject_pixel_to_point`): projection applies the radial factor first and the
    /// tangential terms to the scaled point (`Intrinsics::distort`, modified), deprojection
    /// inverts that iteratively. (Until the librealsense oracle test found it, this model was
    /// taken the other way round: deprojection applying the polynomial.)
    InverseBrownConrady,
}

/// Intrinsics of one stream: `fx, fy, ppx, ppy` in pixels, `coeffs = [k1, k2, p1, p2, k3]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub ppx: f64,
    pub ppy: f64,
    pub model: DistortionModel,
    pub coeffs: [f64; 5],
}

/// Fixed-point iterations used to invert the distortion polynomial.
const UNDISTORT_ITERATIONS: usize = 20;

impl Intrinsics {
    /// D435i-like depth intrinsics at `width × height`: 87° horizontal field of view, square
    /// pixels, centred principal point, Brown-Conrady with zero coefficients (what the depth
    /// stream of a D435i reports).
    pub fn d435_like(width: u32, height: u32) -> Self {
        let fx = (f64::from(width) / 2.0) / (87.0f64.to_radians() / 2.0).tan();
        Intrinsics {
            width,
            height,
            fx,
            fy: fx,
            ppx: (f64::from(width) - 1.0) / 2.0,
            ppy: (f64::from(height) - 1.0) / 2.0,
            model: DistortionModel::BrownConrady,
            coeffs: [0.0; 5],
        }
    }

    /// The radial factor `1 + k1 r² + k2 r⁴ + k3 r⁶`.
    fn radial(&self, r2: f64) -> f64 {
        let [k1, k2, _, _, k3] = self.coeffs;
        1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    }

    /// The tangential terms at `(x, y)`, with `r²` given (the modified form evaluates them at
    /// the scaled point but with the unscaled `r²`).
    fn tangential(&self, x: f64, y: f64, r2: f64) -> (f64, f64) {
        let [_, _, p1, p2, _] = self.coeffs;
        (
            2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y),
        )
    }

    /// Applies the Brown-Conrady polynomial to normalised coordinates; `modified`: the form of
    /// librealsense's inverse (and modified) Brown-Conrady projection, where the radial factor
    /// scales the point first and the tangential terms are those of the scaled point.
    fn distort(&self, x: f64, y: f64, modified: bool) -> (f64, f64) {
        let r2 = x * x + y * y;
        let f = self.radial(r2);
        let (xm, ym) = (x * f, y * f);
        let (tx, ty) = if modified {
            self.tangential(xm, ym, r2)
        } else {
            self.tangential(x, y, r2)
        };
        (xm + tx, ym + ty)
    }

    /// Inverts [`Self::distort`] by fixed-point iteration (converges for the mild distortion
    /// of RealSense lenses).
    fn undistort(&self, xd: f64, yd: f64, modified: bool) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..UNDISTORT_ITERATIONS {
            let r2 = x * x + y * y;
            let f = self.radial(r2);
            let (tx, ty) = if modified {
                self.tangential(x * f, y * f, r2)
            } else {
                self.tangential(x, y, r2)
            };
            x = (xd - tx) / f;
            y = (yd - ty) / f;
        }
        (x, y)
    }

    fn has_distortion(&self) -> bool {
        self.model != DistortionModel::None && self.coeffs.iter().any(|c| *c != 0.0)
    }

    /// Projects a point in the camera frame to a pixel; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        let (mut x, mut y) = (p.x / p.z, p.y / p.z);
        if self.has_distortion() {
            (x, y) = match self.model {
                DistortionModel::BrownConrady => self.distort(x, y, false),
                DistortionModel::InverseBrownConrady => self.distort(x, y, true),
                DistortionModel::None => (x, y),
            };
        }
        Some(Point2::new(x * self.fx + self.ppx, y * self.fy + self.ppy))
    }

    /// The ray of a pixel as `(x, y, 1)`: the camera-frame point at depth `z` is `z * ray`.
    pub fn ray(&self, pixel: Point2<f64>) -> Vector3<f64> {
        let mut x = (pixel.x - self.ppx) / self.fx;
        let mut y = (pixel.y - self.ppy) / self.fy;
        if self.has_distortion() {
            (x, y) = match self.model {
                DistortionModel::BrownConrady => self.undistort(x, y, false),
                DistortionModel::InverseBrownConrady => self.undistort(x, y, true),
                DistortionModel::None => (x, y),
            };
        }
        Vector3::new(x, y, 1.0)
    }

    /// Deprojects a pixel with depth `depth_m` (its z) to a point in the camera frame.
    pub fn deproject(&self, pixel: Point2<f64>, depth_m: f64) -> Point3<f64> {
        Point3::from(self.ray(pixel) * depth_m)
    }

    /// Number of pixels of a frame with these intrinsics.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distorted() -> Intrinsics {
        Intrinsics {
            coeffs: [0.08, -0.05, 0.001, -0.0008, 0.01],
            ..Intrinsics::d435_like(1280, 720)
        }
    }

    #[test]
    fn deprojection_inverts_projection_for_both_models() {
        for model in [
            DistortionModel::None,
            DistortionModel::BrownConrady,
            DistortionModel::InverseBrownConrady,
        ] {
            let k = Intrinsics {
                model,
                ..distorted()
            };
            for &(u, v) in &[(0.0, 0.0), (640.0, 360.0), (1279.0, 719.0), (100.5, 600.25)] {
                let p = k.deproject(Point2::new(u, v), 1.3);
                assert!((p.z - 1.3).abs() < 1e-12);
                let q = k.project(&p).unwrap();
                assert!(
                    (q.x - u).abs() < 1e-6 && (q.y - v).abs() < 1e-6,
                    "{model:?} {u} {v} -> {q}"
                );
            }
        }
    }

    #[test]
    fn principal_point_maps_to_optical_axis() {
        let k = distorted();
        let p = k.deproject(Point2::new(k.ppx, k.ppy), 2.0);
        assert!(p.x.abs() < 1e-12 && p.y.abs() < 1e-12 && p.z == 2.0);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn distortion_moves_off_axis_pixels() {
        let plain = Intrinsics::d435_like(1280, 720);
        let p = Point3::new(0.3, 0.2, 1.0);
        let a = plain.project(&p).unwrap();
        let b = distorted().project(&p).unwrap();
        assert!((a - b).norm() > 1.0);
    }

    // The 87° field of view of `d435_like` is checked against librealsense's own `rs2_fov`
    // (`calibration/tests/librealsense_projection.rs`); the test here inverted the formula it
    // tested.
}
