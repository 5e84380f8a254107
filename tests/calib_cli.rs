//! `cell heightmap` and `cell calibrate check` on recordings of the simulated bin.

use std::path::PathBuf;
use std::process::Command;

use calibration::depth_dump::DepthRecording;
use sim_hw::camera::{default_calibration, BinScene, NoiseModel, SimCameras};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cell-calib-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn record(scene: &BinScene, frames: u64, path: &PathBuf) {
    let cal = default_calibration(848, 480);
    let mut cams = SimCameras::new(&cal, NoiseModel::default()).unwrap();
    let mut rec = DepthRecording {
        width: 848,
        height: 480,
        depth_units_m: 0.001,
        frames: Vec::new(),
    };
    for k in 0..frames {
        let mut px = Vec::new();
        cams.render_bin(scene, k, &mut px);
        rec.frames.push(px);
    }
    rec.write_to(&mut std::fs::File::create(path).unwrap())
        .unwrap();
}

#[test]
fn heightmap_json_of_a_recording_matches_the_scene() {
    let cal_path = scratch("cal.toml");
    default_calibration(848, 480).save(&cal_path).unwrap();
    let scene = BinScene::random([10, 10, 10], 0.05, 25, 77);
    let rec = scratch("bin.z16");
    record(&scene, 3, &rec);
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["heightmap", "--bag", rec.to_str().unwrap(), "--calibration"])
        .arg(&cal_path)
        .args(["--frames", "3", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let truth = scene.heightmap();
    let rows = v["heightmap"].as_array().unwrap();
    let invalid = v["invalid"].as_array().unwrap();
    assert_eq!(rows.len(), 10);
    let eye = default_calibration(848, 480)
        .bin_camera_to_bin()
        .unwrap()
        .translation
        .vector;
    let seen = scene.cells_in_plain_view([eye.x, eye.y, eye.z]);
    for x in 0..10 {
        for y in 0..10 {
            if !invalid[x][y].as_bool().unwrap() {
                assert_eq!(
                    rows[x][y].as_u64().unwrap(),
                    u64::from(truth[x * 10 + y]),
                    "cell {x},{y}"
                );
            } else {
                assert!(
                    !seen[x * 10 + y],
                    "cell {x},{y}: in plain view, flagged unseen"
                );
            }
        }
    }

    // The empty bin checks out against its calibration.
    let empty = scratch("empty.z16");
    record(&BinScene::empty([10, 10, 10], 0.05), 1, &empty);
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["calibrate", "check", "--calibration"])
        .arg(&cal_path)
        .arg("--recording")
        .arg(&empty)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("agrees"));
    // A calibration whose bin is 2 cm off in height does not.
    let mut off = default_calibration(848, 480);
    off.bin.pose.translation[2] += 0.02;
    let off_path = scratch("off.toml");
    off.save(&off_path).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["calibrate", "check", "--calibration"])
        .arg(&off_path)
        .arg("--recording")
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!o.status.success());
}

#[cfg(not(feature = "realsense"))]
#[test]
fn bag_without_the_feature_is_a_clear_error() {
    let bag = scratch("x.bag");
    std::fs::write(&bag, b"#ROSBAG V2.0\n").unwrap();
    let cal_path = scratch("cal2.toml");
    default_calibration(848, 480).save(&cal_path).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["heightmap", "--bag", bag.to_str().unwrap(), "--calibration"])
        .arg(&cal_path)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("`realsense` feature"));
}
