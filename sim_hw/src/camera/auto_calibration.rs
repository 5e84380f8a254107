//! Fully automatic calibration of the bin camera against the simulated cell: the simulated
//! robot presents a fiducial plate at N poses inside the bin, the simulated camera renders it
//! (with noise), the plate is detected in the depth image, and the camera → base transform is
//! solved from the pairs with RANSAC.

use calibration::extrinsics::{solve_rigid_ransac, RansacFit, RansacParams};
use calibration::fiducial::{detect_plate, PlateDetection};
use calibration::{CalibError, CalibrationFile, DepthFrame};
use nalgebra::{Isometry3, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::cell::SimCameras;
use super::render::NoiseModel;
use super::scene::{BinScene, SceneBox};

/// The plate the robot holds: 6 × 6 cm, 2 cm thick; the tool point is its top-face centre.
pub const PLATE_SIZE_M: [f64; 3] = [0.06, 0.06, 0.02];

/// Camera-frame points, base-frame points, missed poses.
pub type PointPairs = (Vec<Point3<f64>>, Vec<Point3<f64>>, usize);

/// Result of an automatic run.
#[derive(Debug, Clone)]
pub struct AutoCalibration {
    /// Plate centres seen by the camera (camera frame).
    pub camera_points: Vec<Point3<f64>>,
    /// The same points reported by the robot (base frame).
    pub robot_points: Vec<Point3<f64>>,
    /// Camera → base, with residuals and inliers.
    pub solution: RansacFit,
    /// Poses where the plate was not detected.
    pub missed: usize,
}

/// Runs the automatic calibration of the bin camera of `truth` with `poses` plate poses.
pub fn auto_calibrate_bin_camera(
    truth: &CalibrationFile,
    poses: usize,
    noise: NoiseModel,
    seed: u64,
) -> Result<AutoCalibration, CalibError> {
    let (camera_points, robot_points, missed) = present_fiducial(truth, poses, noise, seed)?;
    let params = RansacParams {
        inlier_threshold_m: 0.003,
        seed,
        ..RansacParams::default()
    };
    let solution = solve_rigid_ransac(&camera_points, &robot_points, &params)?;
    Ok(AutoCalibration {
        camera_points,
        robot_points,
        solution,
        missed,
    })
}

/// Point pairs (camera frame, base frame) of the plate presented at `poses` random poses, and
/// the number of poses where it was not detected.
pub fn present_fiducial(
    truth: &CalibrationFile,
    poses: usize,
    noise: NoiseModel,
    seed: u64,
) -> Result<PointPairs, CalibError> {
    let mut cams = SimCameras::new(truth, noise)?;
    let bin_pose = truth.bin_pose()?;
    let [l, w, h] = truth.bin_size_m();
    let intr = truth.bin_camera.intrinsics;
    let empty = BinScene::empty(truth.bin.size_cells, truth.grid_unit_m);
    let mut reference = Vec::new();
    cams.render_bin(&empty, seed ^ 0xbac6, &mut reference);
    let walls = empty.primitives();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut frame = Vec::new();
    let (mut camera_points, mut robot_points, mut missed) = (Vec::new(), Vec::new(), 0);
    for k in 0..poses {
        // Tool point inside the bin volume, away from the walls.
        let p_bin = Point3::new(
            rng.random_range(0.15 * l..0.85 * l),
            rng.random_range(0.15 * w..0.85 * w),
            rng.random_range(0.15 * h..1.1 * h),
        );
        let yaw = rng.random_range(-1.5..1.5);
        let plate = SceneBox {
            centre: [p_bin.x, p_bin.y, p_bin.z - PLATE_SIZE_M[2] / 2.0],
            half: PLATE_SIZE_M.map(|s| s / 2.0),
            yaw,
        };
        let mut prims = walls.clone();
        prims.push(plate);
        let n = cams.noise;
        cams.bin_renderer()
            .render(&prims, &n, seed.wrapping_add(k as u64 + 1), &mut frame);
        let units = noise.depth_units_m as f32;
        let f = DepthFrame {
            width: intr.width,
            height: intr.height,
            depth_units_m: units,
            pixels: &frame,
        };
        let r = DepthFrame {
            pixels: &reference,
            ..f
        };
        match detect_plate(&intr, &f, &r, &PlateDetection::default()) {
            Ok(s) => {
                camera_points.push(s.centre);
                robot_points.push(bin_pose * p_bin);
            }
            Err(e) => {
                log::warn!("pose {k}: plate not detected: {e}");
                missed += 1;
            }
        }
    }
    Ok((camera_points, robot_points, missed))
}

/// The true camera → base transform of a calibration's bin camera.
pub fn true_bin_camera(truth: &CalibrationFile) -> Result<Isometry3<f64>, CalibError> {
    truth
        .bin_camera
        .camera_to_base
        .to_isometry("bin_camera.camera_to_base")
}
