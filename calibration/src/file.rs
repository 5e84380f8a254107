//! The calibration file (TOML, versioned).
//!
//! Every field is required and unknown fields are refused; after parsing, [`CalibrationFile::
//! validate`] rejects NaN, infinities, non-orthonormal rotations and impossible sizes, naming
//! the offending field (`bin_camera.camera_to_base.rotation[0][1]`). All transforms map the
//! child frame into the robot base frame; lengths are metres.

use std::path::Path;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::error::CalibError;
use crate::transform::RigidTransform;

/// The file version this build reads and writes.
pub const CALIBRATION_VERSION: u32 = 1;

/// One depth camera: its serial number, depth intrinsics and pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    /// Serial number of the device (`"sim"` for a simulated camera).
    pub serial: String,
    pub intrinsics: Intrinsics,
    /// Camera (librealsense depth optical frame) → robot base.
    pub camera_to_base: RigidTransform,
}

/// The bin: origin at the inner floor corner, x along its length, z up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinCalibration {
    /// Bin frame → robot base.
    pub pose: RigidTransform,
    /// `[L, W, H]` in grid cells.
    pub size_cells: [u16; 3],
}

/// The buffer zone beside the bin: a row of `slots` places along its x axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BufferCalibration {
    /// Buffer frame → robot base (origin at a corner of the zone, z up).
    pub pose: RigidTransform,
    /// `[length, width]` of the zone, metres.
    pub size_m: [f64; 2],
    pub slots: u16,
}

/// The conveyor: frame on the belt surface, x along the direction of travel, z up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConveyorCalibration {
    /// Conveyor frame → robot base; the belt surface is its z = 0 plane.
    pub pose: RigidTransform,
    /// `[length, width]` of the measuring zone, centred on the frame origin, metres.
    pub size_m: [f64; 2],
}

/// The whole calibration of a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub version: u32,
    /// Edge of one grid cell, metres (the bin is `size_cells` of these).
    pub grid_unit_m: f64,
    pub bin: BinCalibration,
    pub buffer: BufferCalibration,
    pub conveyor: ConveyorCalibration,
    pub bin_camera: CameraCalibration,
    pub conveyor_camera: CameraCalibration,
}

fn check_positive(field: &str, v: f64) -> Result<(), CalibError> {
    crate::error::check_finite(field, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(CalibError::InvalidField {
            field: field.to_string(),
            reason: format!("must be positive, got {v}"),
        })
    }
}

fn validate_intrinsics(field: &str, k: &Intrinsics) -> Result<(), CalibError> {
    if k.width == 0 || k.height == 0 {
        return Err(CalibError::InvalidField {
            field: format!("{field}.width"),
            reason: "image size must be non-zero".into(),
        });
    }
    check_positive(&format!("{field}.fx"), k.fx)?;
    check_positive(&format!("{field}.fy"), k.fy)?;
    crate::error::check_finite(&format!("{field}.ppx"), k.ppx)?;
    crate::error::check_finite(&format!("{field}.ppy"), k.ppy)?;
    for (i, c) in k.coeffs.iter().enumerate() {
        crate::error::check_finite(&format!("{field}.coeffs[{i}]"), *c)?;
    }
    Ok(())
}

impl CalibrationFile {
    /// Parses and validates TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, CalibError> {
        #[derive(Deserialize)]
        struct VersionOnly {
            version: Option<u32>,
        }
        // Check the version first so an old or new file gets a version error, not a field error.
        if let Ok(VersionOnly { version: Some(v) }) = toml::from_str::<VersionOnly>(text) {
            if v != CALIBRATION_VERSION {
                return Err(CalibError::UnsupportedVersion {
                    found: v,
                    expected: CALIBRATION_VERSION,
                });
            }
        }
        let file: CalibrationFile =
            toml::from_str(text).map_err(|e| CalibError::Parse(e.message().to_string()))?;
        file.validate()?;
        Ok(file)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// Validates, then serialises to TOML.
    pub fn to_toml_string(&self) -> Result<String, CalibError> {
        self.validate()?;
        toml::to_string(self).map_err(|e| CalibError::Parse(e.to_string()))
    }

    /// Validates, then writes the file.
    pub fn save(&self, path: &Path) -> Result<(), CalibError> {
        let text = self.to_toml_string()?;
        std::fs::write(path, text).map_err(|source| CalibError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Checks every value; the error names the first bad field.
    pub fn validate(&self) -> Result<(), CalibError> {
        if self.version != CALIBRATION_VERSION {
            return Err(CalibError::UnsupportedVersion {
                found: self.version,
                expected: CALIBRATION_VERSION,
            });
        }
        check_positive("grid_unit_m", self.grid_unit_m)?;
        self.bin.pose.validate("bin.pose")?;
        for (i, s) in self.bin.size_cells.iter().enumerate() {
            if *s == 0 || *s > 1000 {
                return Err(CalibError::InvalidField {
                    field: format!("bin.size_cells[{i}]"),
                    reason: format!("must be in 1..=1000, got {s}"),
                });
            }
        }
        self.buffer.pose.validate("buffer.pose")?;
        for (i, v) in self.buffer.size_m.iter().enumerate() {
            check_positive(&format!("buffer.size_m[{i}]"), *v)?;
        }
        self.conveyor.pose.validate("conveyor.pose")?;
        for (i, v) in self.conveyor.size_m.iter().enumerate() {
            check_positive(&format!("conveyor.size_m[{i}]"), *v)?;
        }
        for (name, cam) in [
            ("bin_camera", &self.bin_camera),
            ("conveyor_camera", &self.conveyor_camera),
        ] {
            validate_intrinsics(&format!("{name}.intrinsics"), &cam.intrinsics)?;
            cam.camera_to_base
                .validate(&format!("{name}.camera_to_base"))?;
        }
        Ok(())
    }

    /// Bin frame → base.
    pub fn bin_pose(&self) -> Result<Isometry3<f64>, CalibError> {
        self.bin.pose.to_isometry("bin.pose")
    }

    /// Conveyor frame → base.
    pub fn conveyor_pose(&self) -> Result<Isometry3<f64>, CalibError> {
        self.conveyor.pose.to_isometry("conveyor.pose")
    }

    /// Bin camera → bin frame (what heightmap fusion needs).
    pub fn bin_camera_to_bin(&self) -> Result<Isometry3<f64>, CalibError> {
        let cam = self
            .bin_camera
            .camera_to_base
            .to_isometry("bin_camera.camera_to_base")?;
        Ok(self.bin_pose()?.inverse() * cam)
    }

    /// Conveyor camera → conveyor frame (what item measurement needs).
    pub fn conveyor_camera_to_conveyor(&self) -> Result<Isometry3<f64>, CalibError> {
        let cam = self
            .conveyor_camera
            .camera_to_base
            .to_isometry("conveyor_camera.camera_to_base")?;
        Ok(self.conveyor_pose()?.inverse() * cam)
    }

    /// Size of the bin in metres, `[L, W, H] * grid_unit_m`.
    pub fn bin_size_m(&self) -> [f64; 3] {
        self.bin.size_cells.map(|c| f64::from(c) * self.grid_unit_m)
    }
}
