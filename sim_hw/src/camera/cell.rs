//! The default simulated cell geometry and its two simulated depth cameras.
//!
//! Geometry (robot base frame, metres): grid unit 0.05 m, so the default 10×10×10 bin is a
//! 0.5 m cube — the size of the paper's bins at a resolution a D435i resolves comfortably
//! (a cell is ~40 pixels wide at 1280×720 from 0.8 m). The bin's inner floor corner is at
//! (0.30, −0.25, −0.10), axes parallel to the base. The bin camera hangs 1.3 m above the bin
//! floor (0.8 m above its rim) over the bin centre, looking down, tilted by 2° and 1° as a
//! tripod camera would be; its 87° × 56° view covers the whole bin floor without the walls
//! hiding any of it. The conveyor frame is at (−0.10, 0.55, −0.05) with x along the belt;
//! its measuring zone is 0.8 × 0.5 m and its camera (848×480) looks down from 0.9 m. The
//! buffer zone (4 slots, 0.6 × 0.3 m) is at (0.30, 0.35, −0.10).

use calibration::file::{
    BinCalibration, BufferCalibration, CameraCalibration, ConveyorCalibration,
};
use calibration::transform::RigidTransform;
use calibration::{CalibError, CalibrationFile, Intrinsics, CALIBRATION_VERSION};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::render::{DepthRenderer, NoiseModel};
use super::scene::{BinScene, ConveyorScene};

/// A camera looking straight down (−z of the parent), x along the parent's x, then tilted.
pub fn looking_down(at: [f64; 3], tilt_x_deg: f64, tilt_y_deg: f64) -> Isometry3<f64> {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt_x_deg.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_y_deg.to_radians());
    Isometry3::from_parts(Translation3::new(at[0], at[1], at[2]), tilt * down)
}

/// The default cell's calibration with a bin camera of `bin_width × bin_height` pixels
/// (1280×720 or 848×480).
pub fn default_calibration(bin_width: u32, bin_height: u32) -> CalibrationFile {
    let grid = 0.05;
    let bin_pose = Isometry3::translation(0.30, -0.25, -0.10);
    let bin_cam = bin_pose * looking_down([0.25, 0.25, 1.30], 2.0, 1.0);
    let conveyor_pose = Isometry3::translation(-0.10, 0.55, -0.05);
    let conveyor_cam = conveyor_pose * looking_down([0.0, 0.0, 0.90], 0.0, 0.0);
    CalibrationFile {
        version: CALIBRATION_VERSION,
        grid_unit_m: grid,
        bin: BinCalibration {
            pose: RigidTransform::from_isometry(&bin_pose),
            size_cells: [10, 10, 10],
        },
        buffer: BufferCalibration {
            pose: RigidTransform::from_isometry(&Isometry3::translation(0.30, 0.35, -0.10)),
            size_m: [0.6, 0.3],
            slots: 4,
        },
        conveyor: ConveyorCalibration {
            pose: RigidTransform::from_isometry(&conveyor_pose),
            size_m: [0.8, 0.5],
        },
        bin_camera: CameraCalibration {
            serial: "sim-bin".into(),
            intrinsics: Intrinsics::d435_like(bin_width, bin_height),
            camera_to_base: RigidTransform::from_isometry(&bin_cam),
        },
        conveyor_camera: CameraCalibration {
            serial: "sim-conveyor".into(),
            intrinsics: Intrinsics::d435_like(848, 480),
            camera_to_base: RigidTransform::from_isometry(&conveyor_cam),
        },
    }
}

/// The two simulated depth cameras of a cell, placed by a (true) calibration.
#[derive(Debug, Clone)]
pub struct SimCameras {
    pub noise: NoiseModel,
    bin: DepthRenderer,
    conveyor: DepthRenderer,
}

impl SimCameras {
    pub fn new(truth: &CalibrationFile, noise: NoiseModel) -> Result<Self, CalibError> {
        Ok(SimCameras {
            noise,
            bin: DepthRenderer::new(
                &truth.bin_camera.intrinsics,
                &truth.bin_camera_to_bin()?,
                true,
            ),
            conveyor: DepthRenderer::new(
                &truth.conveyor_camera.intrinsics,
                &truth.conveyor_camera_to_conveyor()?,
                true,
            ),
        })
    }

    /// A Z16 frame of the bin camera (depth units `noise.depth_units_m`).
    pub fn render_bin(&mut self, scene: &BinScene, seed: u64, out: &mut Vec<u16>) {
        let noise = self.noise;
        self.bin.render(&scene.primitives(), &noise, seed, out);
    }

    /// A Z16 frame of the conveyor camera.
    pub fn render_conveyor(&mut self, scene: &ConveyorScene, seed: u64, out: &mut Vec<u16>) {
        let noise = self.noise;
        self.conveyor.render(&scene.primitives(), &noise, seed, out);
    }

    /// The bin camera's renderer, for scenes of other primitives (fiducials).
    pub fn bin_renderer(&mut self) -> &mut DepthRenderer {
        &mut self.bin
    }

    pub fn conveyor_renderer(&mut self) -> &mut DepthRenderer {
        &mut self.conveyor
    }
}
