//! Rigid transforms as they are written in the calibration file.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::CalibError;

/// Largest deviation of `RᵀR` from the identity accepted as orthonormal.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

/// A rigid transform `p_parent = R p_child + t`, rotation written as a row-major 3×3 matrix so
/// that a file edited by hand is easy to check (and a broken matrix is caught, not normalised).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidTransform {
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl RigidTransform {
    pub fn identity() -> Self {
        Self::from_isometry(&Isometry3::identity())
    }

    /// The file form of an isometry.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let m = iso.rotation.to_rotation_matrix().into_inner();
        let mut rotation = [[0.0; 3]; 3];
        for (r, row) in rotation.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m[(r, c)];
            }
        }
        let t = iso.translation.vector;
        RigidTransform {
            rotation,
            translation: [t.x, t.y, t.z],
        }
    }

    /// Checks finiteness and orthonormality; `field` names this transform in errors.
    pub fn validate(&self, field: &str) -> Result<(), CalibError> {
        for (r, row) in self.rotation.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                crate::error::check_finite(&format!("{field}.rotation[{r}][{c}]"), *v)?;
            }
        }
        for (i, v) in self.translation.iter().enumerate() {
            crate::error::check_finite(&format!("{field}.translation[{i}]"), *v)?;
        }
        let m = self.matrix();
        let dev = (m.transpose() * m - Matrix3::identity()).abs().max();
        if dev > ORTHONORMAL_TOLERANCE {
            return Err(CalibError::InvalidField {
                field: format!("{field}.rotation"),
                reason: format!("not orthonormal (|RᵀR − I| = {dev:.3e})"),
            });
        }
        if m.determinant() < 0.0 {
            return Err(CalibError::InvalidField {
                field: format!("{field}.rotation"),
                reason: "is a reflection (determinant −1)".into(),
            });
        }
        Ok(())
    }

    fn matrix(&self) -> Matrix3<f64> {
        let r = &self.rotation;
        Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        )
    }

    /// The isometry, after [`Self::validate`].
    pub fn to_isometry(&self, field: &str) -> Result<Isometry3<f64>, CalibError> {
        self.validate(field)?;
        let rot = Rotation3::from_matrix_unchecked(self.matrix());
        let t = Vector3::from(self.translation);
        Ok(Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&rot),
        ))
    }
}

/// Angle of the rotation between two isometries, in radians.
pub fn rotation_error_rad(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    a.rotation.angle_to(&b.rotation)
}

/// Distance between the translations of two isometries, in metres.
pub fn translation_error_m(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_file_form() {
        let iso = Isometry3::new(Vector3::new(0.1, -0.2, 1.3), Vector3::new(0.3, -1.0, 2.0));
        let back = RigidTransform::from_isometry(&iso)
            .to_isometry("x")
            .unwrap();
        assert!(translation_error_m(&iso, &back) < 1e-12);
        assert!(rotation_error_rad(&iso, &back) < 1e-7);
    }

    #[test]
    fn rejects_scaled_and_reflected_rotations() {
        let mut t = RigidTransform::identity();
        t.rotation[1][1] = 1.01;
        let e = t.validate("bin.pose").unwrap_err().to_string();
        assert!(
            e.contains("bin.pose.rotation") && e.contains("orthonormal"),
            "{e}"
        );
        let mut t = RigidTransform::identity();
        t.rotation[2][2] = -1.0;
        assert!(t
            .validate("p")
            .unwrap_err()
            .to_string()
            .contains("reflection"));
        let mut t = RigidTransform::identity();
        t.translation[2] = f64::NAN;
        assert!(t
            .validate("p")
            .unwrap_err()
            .to_string()
            .contains("p.translation[2]"));
    }
}
