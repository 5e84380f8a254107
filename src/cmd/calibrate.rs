//! `cell calibrate`: extrinsics from point pairs, the bin frame from touched corners, a check of
//! a calibration against a depth recording, and a fully automatic run against the simulated
//! cell. Every solver prints its residuals and refuses to write a calibration whose residual is
//! over the threshold.

use std::path::{Path, PathBuf};

use anyhow::bail;
use calibration::bin_frame::bin_frame_from_corners;
use calibration::check::check_floor;
use calibration::correspondences::{load_corners, load_pairs};
use calibration::extrinsics::{solve_rigid_ransac, RansacParams};
use calibration::transform::{rotation_error_rad, translation_error_m, RigidTransform};
use calibration::{CalibrationFile, DepthFrame, FusionParams, HeightmapFusion};
use clap::{Args, Subcommand, ValueEnum};

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CalibrateArgs {
    /// Calibrate the bin camera of the simulated cell automatically: the simulated robot
    /// presents a fiducial plate at N poses and the camera → base transform is solved.
    #[arg(long, value_name = "N")]
    pub sim_auto: Option<usize>,
    /// Where to write the calibration solved by --sim-auto.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Largest RMS residual (mm) accepted by --sim-auto.
    #[arg(long, default_value_t = 1.0)]
    pub max_rms_mm: f64,
    /// Seed of the simulated run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(subcommand)]
    pub action: Option<CalibrateAction>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Camera {
    Bin,
    Conveyor,
}

#[derive(Subcommand, Debug)]
pub enum CalibrateAction {
    /// Solve a camera's camera → base transform from a correspondences file (TOML: `[[pair]]`
    /// tables with `camera = [x, y, z]` and `robot = [x, y, z]`, metres), rejecting outliers.
    Extrinsics {
        #[arg(long)]
        pairs: PathBuf,
        /// Calibration to update.
        #[arg(long)]
        calibration: PathBuf,
        #[arg(long, value_enum, default_value = "bin")]
        camera: Camera,
        /// Where to write the updated calibration.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2.0)]
        max_rms_mm: f64,
        /// A pair farther than this from the fit is an outlier (mm).
        #[arg(long, default_value_t = 5.0)]
        inlier_mm: f64,
    },
    /// Solve the bin frame from its four touched inner floor corners (TOML: `corners = [[x, y,
    /// z], ...]` in the base frame: origin, +x end, opposite, +y end).
    BinFrame {
        #[arg(long)]
        corners: PathBuf,
        #[arg(long)]
        calibration: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2.0)]
        max_rms_mm: f64,
    },
    /// Check a calibration against a depth recording of the bin camera: the bin floor seen in
    /// it must lie on the calibrated floor plane.
    Check {
        #[arg(long)]
        calibration: PathBuf,
        /// Depth recording (CELLZ16 dump, or .bag with the `realsense` feature).
        #[arg(long)]
        recording: PathBuf,
        /// Largest accepted floor offset (mm).
        #[arg(long, default_value_t = 5.0)]
        max_offset_mm: f64,
        /// Largest accepted floor tilt (degrees).
        #[arg(long, default_value_t = 0.5)]
        max_tilt_deg: f64,
    },
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    match (args.sim_auto, args.action) {
        (Some(n), None) => sim_auto(n, args.out.as_deref(), args.max_rms_mm, args.seed),
        (
            None,
            Some(CalibrateAction::Extrinsics {
                pairs,
                calibration,
                camera,
                out,
                max_rms_mm,
                inlier_mm,
            }),
        ) => extrinsics(&pairs, &calibration, camera, &out, max_rms_mm, inlier_mm),
        (
            None,
            Some(CalibrateAction::BinFrame {
                corners,
                calibration,
                out,
                max_rms_mm,
            }),
        ) => bin_frame(&corners, &calibration, &out, max_rms_mm),
        (
            None,
            Some(CalibrateAction::Check {
                calibration,
                recording,
                max_offset_mm,
                max_tilt_deg,
            }),
        ) => check(&calibration, &recording, max_offset_mm, max_tilt_deg),
        _ => bail!("give --sim-auto N or one of the subcommands (see --help)"),
    }
}

fn extrinsics(
    pairs: &Path,
    calibration: &Path,
    camera: Camera,
    out: &Path,
    max_rms_mm: f64,
    inlier_mm: f64,
) -> anyhow::Result<()> {
    let mut cal = CalibrationFile::load(calibration)?;
    let (cam_pts, robot_pts) = load_pairs(pairs)?;
    let params = RansacParams {
        inlier_threshold_m: inlier_mm / 1000.0,
        ..RansacParams::default()
    };
    let sol = solve_rigid_ransac(&cam_pts, &robot_pts, &params)?;
    println!(
        "pairs: {}, inliers: {}, outliers: {:?}",
        cam_pts.len(),
        sol.fit.pairs,
        sol.outlier_indices()
    );
    println!(
        "residual: rms {:.3} mm, max {:.3} mm",
        sol.fit.rms_m * 1e3,
        sol.fit.max_residual_m * 1e3
    );
    if sol.fit.rms_m * 1e3 > max_rms_mm {
        bail!(
            "RMS residual {:.3} mm is over {max_rms_mm} mm: calibration not written",
            sol.fit.rms_m * 1e3
        );
    }
    let t = RigidTransform::from_isometry(&sol.fit.transform);
    match camera {
        Camera::Bin => cal.bin_camera.camera_to_base = t,
        Camera::Conveyor => cal.conveyor_camera.camera_to_base = t,
    }
    cal.save(out)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn bin_frame(
    corners: &Path,
    calibration: &Path,
    out: &Path,
    max_rms_mm: f64,
) -> anyhow::Result<()> {
    let mut cal = CalibrationFile::load(calibration)?;
    let pts = load_corners(corners)?;
    let fit = bin_frame_from_corners(&pts)?;
    let [l, w, _] = cal.bin_size_m();
    println!(
        "bin: {:.1} × {:.1} mm measured, {:.1} × {:.1} mm expected",
        fit.length_m * 1e3,
        fit.width_m * 1e3,
        l * 1e3,
        w * 1e3
    );
    println!(
        "residual: rms {:.3} mm, max {:.3} mm",
        fit.rms_m * 1e3,
        fit.max_residual_m * 1e3
    );
    if fit.rms_m * 1e3 > max_rms_mm {
        bail!(
            "RMS residual {:.3} mm is over {max_rms_mm} mm: calibration not written",
            fit.rms_m * 1e3
        );
    }
    if fit.length_m + 1e-3 < l || fit.width_m + 1e-3 < w {
        log::warn!("the measured bin is smaller than size_cells × grid_unit_m");
    }
    cal.bin.pose = RigidTransform::from_isometry(&fit.pose);
    cal.save(out)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn check(
    calibration: &Path,
    recording: &Path,
    max_offset_mm: f64,
    max_tilt_deg: f64,
) -> anyhow::Result<()> {
    let cal = CalibrationFile::load(calibration)?;
    let rec = super::heightmap::read_recording(recording)?;
    let Some(first) = rec.frames.first() else {
        bail!("{} holds no frame", recording.display());
    };
    let k = cal.bin_camera.intrinsics;
    if rec.width != k.width || rec.height != k.height {
        bail!(
            "recording is {}×{}, the bin camera is calibrated at {}×{}",
            rec.width,
            rec.height,
            k.width,
            k.height
        );
    }
    let frame = DepthFrame {
        width: rec.width,
        height: rec.height,
        depth_units_m: rec.depth_units_m,
        pixels: first,
    };
    let floor = check_floor(&cal, &frame)?;
    let offset_mm = floor.offset_m * 1e3;
    let tilt_deg = floor.tilt_rad.to_degrees();
    println!(
        "floor: {} points, offset {offset_mm:+.2} mm at the bin centre, tilt {tilt_deg:.3}°, plane rms {:.2} mm",
        floor.points,
        floor.rms_m * 1e3
    );
    let mut fusion = HeightmapFusion::from_calibration(&cal, FusionParams::default())?;
    let hm = fusion.fuse(&frame)?;
    println!(
        "heightmap: {} invalid cells of {}",
        hm.invalid_count(),
        hm.heights.len()
    );
    if offset_mm.abs() > max_offset_mm || tilt_deg > max_tilt_deg {
        bail!(
            "calibration does not match the recording (limits {max_offset_mm} mm, {max_tilt_deg}°)"
        );
    }
    println!("calibration agrees with the recording");
    Ok(())
}

fn sim_auto(n: usize, out: Option<&Path>, max_rms_mm: f64, seed: u64) -> anyhow::Result<()> {
    use sim_hw::camera::auto_calibration::{auto_calibrate_bin_camera, true_bin_camera};
    let mut cal = sim_hw::camera::default_calibration(1280, 720);
    let truth = true_bin_camera(&cal)?;
    let run = auto_calibrate_bin_camera(&cal, n, sim_hw::camera::NoiseModel::default(), seed)?;
    let fit = &run.solution.fit;
    println!(
        "poses: {n}, detected: {}, inliers: {}, outliers: {:?}",
        n - run.missed,
        fit.pairs,
        run.solution.outlier_indices()
    );
    println!(
        "residual: rms {:.3} mm, max {:.3} mm",
        fit.rms_m * 1e3,
        fit.max_residual_m * 1e3
    );
    println!(
        "error against the simulated truth: {:.3} mm, {:.4}°",
        translation_error_m(&fit.transform, &truth) * 1e3,
        rotation_error_rad(&fit.transform, &truth).to_degrees()
    );
    if fit.rms_m * 1e3 > max_rms_mm {
        bail!(
            "RMS residual {:.3} mm is over {max_rms_mm} mm: calibration not written",
            fit.rms_m * 1e3
        );
    }
    if let Some(out) = out {
        cal.bin_camera.camera_to_base = RigidTransform::from_isometry(&fit.transform);
        cal.save(out)?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
