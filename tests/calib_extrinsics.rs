//! Calibration evidence: the automatic simulated run recovers the camera within 1 mm and 0.1°;
//! a correspondences file with outliers is solved with them rejected; the commands refuse to
//! write a calibration whose residual is over the threshold.

use std::path::PathBuf;
use std::process::Command;

use calibration::correspondences::pairs_to_toml;
use calibration::transform::{rotation_error_rad, translation_error_m};
use calibration::CalibrationFile;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_hw::camera::auto_calibration::{auto_calibrate_bin_camera, true_bin_camera};
use sim_hw::camera::{default_calibration, NoiseModel};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cell-calib-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn cell(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn automatic_simulated_calibration_recovers_the_camera() {
    let cal = default_calibration(1280, 720);
    let truth = true_bin_camera(&cal).unwrap();
    for seed in [1, 2, 3] {
        let run = auto_calibrate_bin_camera(&cal, 30, NoiseModel::default(), seed).unwrap();
        let got = run.solution.fit.transform;
        let dt = translation_error_m(&got, &truth);
        let da = rotation_error_rad(&got, &truth).to_degrees();
        println!(
            "seed {seed}: {} pairs, rms {:.3} mm; error {:.3} mm, {:.4}°",
            run.solution.fit.pairs,
            run.solution.fit.rms_m * 1e3,
            dt * 1e3,
            da
        );
        assert!(dt < 0.001, "translation error {dt} m");
        assert!(da < 0.1, "rotation error {da}°");
    }
}

fn noisy_pairs(
    truth: &Isometry3<f64>,
    n: usize,
    noise_m: f64,
    seed: u64,
) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cam: Vec<_> = (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.2..0.2),
                rng.random_range(0.6..1.3),
            )
        })
        .collect();
    let robot = cam
        .iter()
        .map(|p| {
            truth * p
                + Vector3::new(
                    rng.random_range(-noise_m..noise_m),
                    rng.random_range(-noise_m..noise_m),
                    rng.random_range(-noise_m..noise_m),
                )
        })
        .collect();
    (cam, robot)
}

#[test]
fn correspondences_with_outliers_are_solved_with_them_rejected() {
    let cal = default_calibration(1280, 720);
    let truth = true_bin_camera(&cal).unwrap();
    let (cam, mut robot) = noisy_pairs(&truth, 25, 0.0003, 5);
    for i in [3, 11, 17] {
        robot[i].z += 0.05;
    }
    let cal_path = scratch("in.toml");
    cal.save(&cal_path).unwrap();
    let pairs = scratch("pairs.toml");
    std::fs::write(&pairs, pairs_to_toml(&cam, &robot)).unwrap();
    let out = scratch("out.toml");
    let o = cell(&[
        "calibrate",
        "extrinsics",
        "--pairs",
        pairs.to_str().unwrap(),
        "--calibration",
        cal_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success());
    assert!(stdout.contains("outliers: [3, 11, 17]"), "{stdout}");
    let solved = CalibrationFile::load(&out).unwrap();
    let got = solved
        .bin_camera
        .camera_to_base
        .to_isometry("bin_camera.camera_to_base")
        .unwrap();
    assert!(translation_error_m(&got, &truth) < 0.001);
    assert!(rotation_error_rad(&got, &truth).to_degrees() < 0.1);

    // Pairs too noisy for the threshold: refused, nothing written.
    let (cam, robot) = noisy_pairs(&truth, 25, 0.004, 6);
    std::fs::write(&pairs, pairs_to_toml(&cam, &robot)).unwrap();
    let refused = scratch("refused.toml");
    let o = cell(&[
        "calibrate",
        "extrinsics",
        "--pairs",
        pairs.to_str().unwrap(),
        "--calibration",
        cal_path.to_str().unwrap(),
        "--out",
        refused.to_str().unwrap(),
        "--max-rms-mm",
        "1.0",
        "--inlier-mm",
        "20",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not written"));
    assert!(!refused.exists());
}

#[test]
fn bin_frame_from_touched_corners_and_sim_auto_command() {
    let cal = default_calibration(1280, 720);
    let pose = Isometry3::new(
        Vector3::new(0.31, -0.26, -0.1),
        Vector3::new(0.0, 0.0, 0.02),
    );
    let c = [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]]
        .map(|[x, y]| pose * Point3::new(x, y, 0.0));
    let corners = scratch("corners.toml");
    std::fs::write(
        &corners,
        format!(
            "corners = [{}]\n",
            c.iter()
                .map(|p| format!("[{:?}, {:?}, {:?}]", p.x, p.y, p.z))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    )
    .unwrap();
    let cal_path = scratch("bf-in.toml");
    cal.save(&cal_path).unwrap();
    let out = scratch("bf-out.toml");
    let o = cell(&[
        "calibrate",
        "bin-frame",
        "--corners",
        corners.to_str().unwrap(),
        "--calibration",
        cal_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = CalibrationFile::load(&out).unwrap().bin_pose().unwrap();
    assert!(translation_error_m(&got, &pose) < 1e-9);
    assert!(rotation_error_rad(&got, &pose) < 1e-7);

    let out = scratch("auto.toml");
    let o = cell(&[
        "calibrate",
        "--sim-auto",
        "20",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("residual: rms"));
    let auto = CalibrationFile::load(&out).unwrap();
    let got = auto
        .bin_camera
        .camera_to_base
        .to_isometry("bin_camera.camera_to_base")
        .unwrap();
    let truth = true_bin_camera(&cal).unwrap();
    assert!(translation_error_m(&got, &truth) < 0.001);
    // An impossible threshold is refused.
    let o = cell(&[
        "calibrate",
        "--sim-auto",
        "8",
        "--max-rms-mm",
        "0.001",
        "--out",
        scratch("no.toml").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(!scratch("no.toml").exists());
}
