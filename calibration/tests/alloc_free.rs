//! Fusing a frame and measuring an item allocate nothing: a counting global allocator watches
//! this test binary's only thread after set-up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use calibration::{
    DepthFrame, FusionParams, HeightmapFusion, Intrinsics, ItemMeasurer, ItemParams,
};
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call to the system allocator unchanged; only counts allocations.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn down_camera(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

/// Depth of horizontal surfaces seen by `cam`: `surface(x, y)` is one of `levels`.
fn render(
    k: &Intrinsics,
    cam: &Isometry3<f64>,
    levels: &[f64],
    surface: impl Fn(f64, f64) -> f64,
) -> Vec<u16> {
    let mut px = vec![0u16; k.pixel_count()];
    let o = cam.translation.vector;
    for v in 0..k.height {
        for u in 0..k.width {
            let ray = cam.rotation * k.ray(Point2::new(u as f64, v as f64));
            for &level in levels {
                let z = (level - o.z) / ray.z;
                let p = o + ray * z;
                if surface(p.x, p.y) >= level - 1e-9 {
                    px[(v * k.width + u) as usize] = (z * 1000.0).round() as u16;
                    break;
                }
            }
        }
    }
    px
}

#[test]
fn fusion_and_item_measurement_do_not_allocate() {
    let k = Intrinsics::d435_like(848, 480);
    let bin_cam = down_camera(0.25, 0.25, 1.3);
    let bin_px = render(&k, &bin_cam, &[0.15, 0.0], |x, y| {
        if (0.1..0.2).contains(&x) && (0.3..0.4).contains(&y) {
            0.15
        } else {
            0.0
        }
    });
    let belt_cam = down_camera(0.0, 0.0, 0.9);
    let belt_px = render(&k, &belt_cam, &[0.1, 0.0], |x, y| {
        if x.abs() < 0.1 && y.abs() < 0.05 {
            0.1
        } else {
            0.0
        }
    });
    let mut fusion =
        HeightmapFusion::new(&k, &bin_cam, [10, 10, 10], 0.05, FusionParams::default()).unwrap();
    let mut items = ItemMeasurer::new(
        &k,
        &belt_cam,
        [0.8, 0.5],
        &Isometry3::identity(),
        0.05,
        [10, 10, 10],
        ItemParams::default(),
    );
    let bin_frame = DepthFrame {
        width: 848,
        height: 480,
        depth_units_m: 0.001,
        pixels: &bin_px,
    };
    let belt_frame = DepthFrame {
        pixels: &belt_px,
        ..bin_frame
    };
    // Warm up once, then count.
    fusion.fuse(&bin_frame).unwrap();
    items.measure(&belt_frame).unwrap();
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(before > 0, "the counting allocator is installed");
    let mut checksum = 0u64;
    for _ in 0..20 {
        let hm = fusion.fuse(&bin_frame).unwrap();
        checksum += hm.heights.iter().map(|h| u64::from(*h)).sum::<u64>();
        let m = items.measure(&belt_frame).unwrap();
        checksum += u64::from(m.size_cells[0]);
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(after - before, 0, "allocations while fusing and measuring");
    // The work was real: 2×2 cells of height 3, and a 4-unit-long item, 20 times.
    assert_eq!(checksum, 20 * (12 + 4));
    assert_eq!(fusion.heightmap().height(2, 6), 3);
}
