//! Fusion round trip: random packed bins rendered by the simulated bin camera with the default
//! D435i-like noise (camera 0.8 m above the rim, 1.3 m above the floor), fused, and compared
//! with the ground-truth heightmap.

use calibration::{DepthFrame, FusionParams, HeightmapFusion};
use rayon::prelude::*;
use sim_hw::camera::{default_calibration, BinScene, NoiseModel, SimCameras};

struct Tally {
    cells: usize,
    wrong: usize,
    invalid: usize,
    /// Invalid cells whose top face the camera sees whole ([`BinScene::cells_in_plain_view`]).
    invalid_in_view: usize,
}

fn round_trip(width: u32, height: u32, states: u64, seed0: u64) -> Tally {
    let cal = default_calibration(width, height);
    let eye = cal.bin_camera_to_bin().unwrap().translation.vector;
    let eye = [eye.x, eye.y, eye.z];
    (0..states)
        .into_par_iter()
        .map_init(
            || {
                (
                    SimCameras::new(&cal, NoiseModel::default()).unwrap(),
                    HeightmapFusion::from_calibration(&cal, FusionParams::default()).unwrap(),
                    Vec::new(),
                )
            },
            |(cams, fusion, px), k| {
                let seed = seed0 + k;
                let scene = BinScene::random([10, 10, 10], 0.05, 30, seed);
                cams.render_bin(&scene, seed, px);
                let hm = fusion
                    .fuse(&DepthFrame {
                        width,
                        height,
                        depth_units_m: 0.001,
                        pixels: px,
                    })
                    .unwrap();
                let truth = scene.heightmap();
                let seen = scene.cells_in_plain_view(eye);
                let mut t = Tally {
                    cells: truth.len(),
                    wrong: 0,
                    invalid: 0,
                    invalid_in_view: 0,
                };
                for (i, want) in truth.iter().enumerate() {
                    if hm.invalid[i] {
                        t.invalid += 1;
                        t.invalid_in_view += usize::from(seen[i]);
                    } else if hm.heights[i] != *want {
                        t.wrong += 1;
                        eprintln!(
                            "{width}x{height} state {seed}: cell ({}, {}) fused {} truth {want}",
                            i / 10,
                            i % 10,
                            hm.heights[i]
                        );
                    }
                }
                t
            },
        )
        .reduce(
            || Tally {
                cells: 0,
                wrong: 0,
                invalid: 0,
                invalid_in_view: 0,
            },
            |a, b| Tally {
                cells: a.cells + b.cells,
                wrong: a.wrong + b.wrong,
                invalid: a.invalid + b.invalid,
                invalid_in_view: a.invalid_in_view + b.invalid_in_view,
            },
        )
}

#[test]
fn thousand_random_bins_fuse_to_their_heightmaps() {
    // 500 states at each of the two stream resolutions: 1000 bins, 100 000 cells.
    for (w, h) in [(1280, 720), (848, 480)] {
        let t = round_trip(w, h, 500, 10_000);
        let wrong = t.wrong as f64 / t.cells as f64;
        let invalid = t.invalid as f64 / t.cells as f64;
        println!(
            "{w}x{h}: {} cells, wrong {} ({:.4} %), invalid (occluded, flagged) {} ({:.3} %)",
            t.cells,
            t.wrong,
            wrong * 100.0,
            t.invalid,
            invalid * 100.0
        );
        assert!(wrong <= 1e-4, "{w}x{h}: share of wrong cells {wrong}");
        // Invalid cells are pits hidden behind taller stacks: flagged, never guessed.
        assert!(invalid <= 0.15, "{w}x{h}: share of invalid cells {invalid}");
        // And only cells the camera cannot see whole: none in plain view is flagged.
        assert_eq!(
            t.invalid_in_view, 0,
            "{w}x{h}: cells in plain view flagged unseen"
        );
    }
}
