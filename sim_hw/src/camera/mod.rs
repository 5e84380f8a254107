//! Simulated depth cameras: the bin camera and the conveyor camera of the simulated cell,
//! rendering Z16 frames of the scene through calibrated intrinsics and extrinsics with a
//! D435i-like noise model (seeded, deterministic).

pub mod auto_calibration;
pub mod cell;
pub mod render;
pub mod scene;

pub use cell::{default_calibration, SimCameras};
pub use render::{DepthRenderer, NoiseModel};
pub use scene::{BinScene, ConveyorScene, SceneBox};

#[cfg(test)]
mod tests;
