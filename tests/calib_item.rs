//! Item measurement: random boxes at random yaw on the simulated belt are measured to their
//! grid sizes; items that cannot be measured or do not fit the bin are refused.

use calibration::{DepthFrame, ItemError, ItemMeasurer, ItemParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_hw::camera::{default_calibration, ConveyorScene, NoiseModel, SimCameras};

fn frame(px: &[u16]) -> DepthFrame<'_> {
    DepthFrame {
        width: 848,
        height: 480,
        depth_units_m: 0.001,
        pixels: px,
    }
}

#[test]
fn random_boxes_at_random_yaw_are_measured_to_grid_sizes() {
    let cal = default_calibration(1280, 720);
    let mut cams = SimCameras::new(&cal, NoiseModel::default()).unwrap();
    let mut m = ItemMeasurer::from_calibration(&cal, ItemParams::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut px = Vec::new();
    let trials = 200;
    let (mut worst_yaw, mut worst_pos) = (0.0f64, 0.0f64);
    for k in 0..trials {
        let cells: [u16; 3] = [
            rng.random_range(1..=6),
            rng.random_range(1..=6),
            rng.random_range(1..=6),
        ];
        let size_m = cells.map(|c| f64::from(c) * 0.05);
        let yaw = rng.random_range(-3.1..3.1);
        let centre = [rng.random_range(-0.1..0.1), rng.random_range(-0.02..0.02)];
        let scene = ConveyorScene {
            centre,
            size_m,
            yaw,
        };
        cams.render_conveyor(&scene, k, &mut px);
        let r = m
            .measure(&frame(&px))
            .unwrap_or_else(|e| panic!("{scene:?}: {e}"));
        let mut want = cells;
        if want[1] > want[0] {
            want.swap(0, 1);
        }
        assert_eq!(r.size_cells, want, "{scene:?} measured {r:?}");
        // Yaw of the long side, modulo a half turn (meaningless for square footprints).
        if want[0] != want[1] {
            let long_yaw = if cells[0] >= cells[1] {
                yaw
            } else {
                yaw + std::f64::consts::FRAC_PI_2
            };
            let d = calibration::item::normalise_half_turn(r.yaw_rad - long_yaw);
            worst_yaw = worst_yaw.max(d.abs());
            assert!(d.abs() < 0.03, "{scene:?}: yaw off by {d}");
        }
        // The pick point is the top centre, in the base frame.
        let conveyor = cal.conveyor_pose().unwrap();
        let top = conveyor * nalgebra::Point3::new(centre[0], centre[1], size_m[2]);
        let err = (r.pick_pose.translation.vector - top.coords).norm();
        worst_pos = worst_pos.max(err);
        assert!(err < 0.004, "{scene:?}: pick point off by {err} m");
    }
    println!(
        "{trials} items measured right; worst yaw error {:.2}°, worst pick point error {:.2} mm",
        worst_yaw.to_degrees(),
        worst_pos * 1e3
    );
}

#[test]
fn unmeasurable_and_oversized_items_are_refused() {
    let cal = default_calibration(1280, 720);
    let mut cams = SimCameras::new(&cal, NoiseModel::default()).unwrap();
    let mut m = ItemMeasurer::from_calibration(&cal, ItemParams::default()).unwrap();
    let mut px = Vec::new();
    // Empty belt.
    cams.render_conveyor(
        &ConveyorScene {
            centre: [5.0, 5.0],
            size_m: [0.05, 0.05, 0.05],
            yaw: 0.0,
        },
        1,
        &mut px,
    );
    assert_eq!(m.measure(&frame(&px)), Err(ItemError::NoItem));
    // Longer than the bin (11 units > 10).
    cams.render_conveyor(
        &ConveyorScene {
            centre: [0.0, 0.0],
            size_m: [0.55, 0.1, 0.1],
            yaw: 0.0,
        },
        2,
        &mut px,
    );
    assert!(matches!(
        m.measure(&frame(&px)),
        Err(ItemError::TooLarge {
            size_cells: [11, 2, 2],
            ..
        })
    ));
    // Reaching out of the measuring zone: may be cut off, so not measured.
    cams.render_conveyor(
        &ConveyorScene {
            centre: [0.38, 0.0],
            size_m: [0.1, 0.1, 0.1],
            yaw: 0.0,
        },
        3,
        &mut px,
    );
    assert_eq!(m.measure(&frame(&px)), Err(ItemError::OutOfView));
    // Wrong frame size.
    assert!(matches!(
        m.measure(&DepthFrame {
            width: 10,
            height: 10,
            depth_units_m: 0.001,
            pixels: &[0; 100],
        }),
        Err(ItemError::FrameSize { .. })
    ));
}
