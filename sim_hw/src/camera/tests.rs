use calibration::{DepthFrame, FusionParams, HeightmapFusion, ItemMeasurer, ItemParams};

use super::*;

#[test]
fn exact_render_of_the_empty_bin_sees_the_floor() {
    let cal = default_calibration(848, 480);
    let mut cams = SimCameras::new(&cal, NoiseModel::none()).unwrap();
    let mut px = Vec::new();
    cams.render_bin(&BinScene::empty([10, 10, 10], 0.05), 1, &mut px);
    assert_eq!(px.len(), 848 * 480);
    // Centre pixel looks at the floor, ~1.3 m away.
    let c = px[240 * 848 + 424];
    assert!((1290..=1310).contains(&c), "{c}");
    assert!(px.iter().all(|p| *p > 0));
}

#[test]
fn rendering_is_deterministic_and_noisy() {
    let cal = default_calibration(848, 480);
    let mut cams = SimCameras::new(&cal, NoiseModel::default()).unwrap();
    let scene = BinScene::random([10, 10, 10], 0.05, 20, 3);
    let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
    cams.render_bin(&scene, 9, &mut a);
    cams.render_bin(&scene, 9, &mut b);
    cams.render_bin(&scene, 10, &mut c);
    assert_eq!(a, b);
    assert_ne!(a, c);
    let holes = a.iter().filter(|p| **p == 0).count();
    assert!(holes > 0 && holes < a.len() / 20, "{holes}");
}

#[test]
fn fused_noisy_render_matches_the_scene() {
    for (w, h) in [(848, 480), (1280, 720)] {
        let cal = default_calibration(w, h);
        let mut cams = SimCameras::new(&cal, NoiseModel::default()).unwrap();
        let mut fusion = HeightmapFusion::from_calibration(&cal, FusionParams::default()).unwrap();
        let mut px = Vec::new();
        for seed in 0..3 {
            let scene = BinScene::random([10, 10, 10], 0.05, 25, seed);
            cams.render_bin(&scene, seed, &mut px);
            let hm = fusion
                .fuse(&DepthFrame {
                    width: w,
                    height: h,
                    depth_units_m: 0.001,
                    pixels: &px,
                })
                .unwrap();
            let truth = scene.heightmap();
            let eye = cal.bin_camera_to_bin().unwrap().translation.vector;
            let seen = scene.cells_in_plain_view([eye.x, eye.y, eye.z]);
            for (i, want) in truth.iter().enumerate().take(100) {
                if !hm.invalid[i] {
                    assert_eq!(hm.heights[i], *want, "{w}x{h} seed {seed} cell {i}");
                } else {
                    // Only a cell the camera cannot see whole may be flagged unseen.
                    assert!(
                        !seen[i],
                        "{w}x{h} seed {seed} cell {i}: in plain view, flagged"
                    );
                }
            }
        }
    }
}

#[test]
fn item_on_the_belt_is_measured() {
    let cal = default_calibration(848, 480);
    let mut cams = SimCameras::new(&cal, NoiseModel::default()).unwrap();
    let mut m = ItemMeasurer::from_calibration(&cal, ItemParams::default()).unwrap();
    let scene = ConveyorScene {
        centre: [0.05, -0.02],
        size_m: [0.20, 0.10, 0.15],
        yaw: 0.4,
    };
    let mut px = Vec::new();
    cams.render_conveyor(&scene, 5, &mut px);
    let r = m
        .measure(&DepthFrame {
            width: 848,
            height: 480,
            depth_units_m: 0.001,
            pixels: &px,
        })
        .unwrap();
    assert_eq!(r.size_cells, [4, 2, 3], "{r:?}");
    assert!((r.yaw_rad - 0.4).abs() < 0.02, "{r:?}");
}

#[test]
fn automatic_calibration_recovers_the_camera() {
    let cal = default_calibration(1280, 720);
    let run =
        auto_calibration::auto_calibrate_bin_camera(&cal, 30, NoiseModel::default(), 1).unwrap();
    let truth = auto_calibration::true_bin_camera(&cal).unwrap();
    let got = run.solution.fit.transform;
    let dt = (got.translation.vector - truth.translation.vector).norm();
    let da = got.rotation.angle_to(&truth.rotation).to_degrees();
    assert!(dt < 0.001 && da < 0.1, "{dt} m {da} deg");
}
