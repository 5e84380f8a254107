//! calibration: camera models, depth → heightmap fusion, item measurement, extrinsics solving
//! and the calibration file of the packing cell.
//!
//! - [`camera`]: pinhole + Brown-Conrady intrinsics (librealsense's model), projection and
//!   deprojection.
//! - [`transform`], [`extrinsics`], [`plane`], [`bin_frame`]: rigid transforms, Kabsch/RANSAC
//!   extrinsics from point pairs, plane fits, the bin frame from touched corners.
//! - [`file`]: the versioned TOML calibration file with validation.
//! - [`fusion`]: a Z16 depth frame → the bin heightmap in grid units, allocation-free per frame.
//! - [`item`]: an item on the conveyor → its grid size and pick pose.
//! - [`depth_dump`]: a minimal raw depth-frame file format for recordings without librealsense.

pub mod bin_frame;
pub mod camera;
pub mod check;
pub mod correspondences;
pub mod depth_dump;
pub mod error;
pub mod extrinsics;
pub mod fiducial;
pub mod file;
pub mod fusion;
pub mod hull;
pub mod item;
pub mod plane;
pub mod transform;

pub use camera::{DistortionModel, Intrinsics};
pub use error::CalibError;
pub use file::{CalibrationFile, CALIBRATION_VERSION};
pub use fusion::{BinHeightmap, DepthFrame, FusionError, FusionParams, HeightmapFusion};
pub use item::{ItemError, ItemMeasurement, ItemMeasurer, ItemParams};
