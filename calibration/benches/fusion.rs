//! Heightmap fusion of one 1280×720 and one 848×480 frame, and item measurement of one
//! conveyor frame. Frames are rendered analytically here (calibration cannot depend on
//! sim_hw): a bin with random stacks seen from 1.3 m above its floor.

use calibration::{
    DepthFrame, FusionParams, HeightmapFusion, Intrinsics, ItemMeasurer, ItemParams,
};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

fn down(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

/// Depth of a heightfield of `heights` (grid units, 10×10 of 5 cm), top faces only.
fn render(k: &Intrinsics, cam: &Isometry3<f64>, heights: &[u16]) -> Vec<u16> {
    let mut px = vec![0u16; k.pixel_count()];
    let o = cam.translation.vector;
    for v in 0..k.height {
        for u in 0..k.width {
            let ray = cam.rotation * k.ray(Point2::new(f64::from(u), f64::from(v)));
            for level in (0..=10u16).rev() {
                let zl = f64::from(level) * 0.05;
                let t = (zl - o.z) / ray.z;
                let p = o + ray * t;
                let inside = (0.0..0.5).contains(&p.x) && (0.0..0.5).contains(&p.y);
                let h = if inside {
                    heights[(p.x / 0.05) as usize * 10 + (p.y / 0.05) as usize]
                } else {
                    0
                };
                if h >= level {
                    px[(v * k.width + u) as usize] = (t * 1000.0).round() as u16;
                    break;
                }
            }
        }
    }
    px
}

fn fusion(c: &mut Criterion) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let heights: Vec<u16> = (0..100).map(|_| rng.random_range(0..=8)).collect();
    let cam = down(0.25, 0.25, 1.3);
    for (w, h) in [(1280, 720), (848, 480)] {
        let k = Intrinsics::d435_like(w, h);
        let px = render(&k, &cam, &heights);
        let mut f =
            HeightmapFusion::new(&k, &cam, [10, 10, 10], 0.05, FusionParams::default()).unwrap();
        let frame = DepthFrame {
            width: w,
            height: h,
            depth_units_m: 0.001,
            pixels: &px,
        };
        c.bench_function(&format!("fuse {w}x{h}"), |b| {
            b.iter(|| {
                let hm = f.fuse(std::hint::black_box(&frame)).unwrap();
                std::hint::black_box(hm.heights[0]);
            })
        });
    }
}

fn item(c: &mut Criterion) {
    let k = Intrinsics::d435_like(848, 480);
    let cam = down(0.0, 0.0, 0.9);
    let mut px = vec![0u16; k.pixel_count()];
    let o = cam.translation.vector;
    let (s, co) = 0.5f64.sin_cos();
    for v in 0..k.height {
        for u in 0..k.width {
            let ray = cam.rotation * k.ray(Point2::new(f64::from(u), f64::from(v)));
            let t_top = (0.15 - o.z) / ray.z;
            let p = o + ray * t_top;
            let (lx, ly) = (co * p.x + s * p.y, -s * p.x + co * p.y);
            let t = if lx.abs() < 0.1 && ly.abs() < 0.05 {
                t_top
            } else {
                -o.z / ray.z
            };
            px[(v * k.width + u) as usize] = (t * 1000.0).round() as u16;
        }
    }
    let mut m = ItemMeasurer::new(
        &k,
        &cam,
        [0.8, 0.5],
        &Isometry3::identity(),
        0.05,
        [10, 10, 10],
        ItemParams::default(),
    );
    let frame = DepthFrame {
        width: 848,
        height: 480,
        depth_units_m: 0.001,
        pixels: &px,
    };
    assert_eq!(m.measure(&frame).unwrap().size_cells, [4, 2, 3]);
    c.bench_function("measure item 848x480", |b| {
        b.iter(|| std::hint::black_box(m.measure(std::hint::black_box(&frame)).unwrap()))
    });
}

criterion_group!(benches, fusion, item);
criterion_main!(benches);
