//! Depth rendering through calibrated intrinsics and extrinsics, with a D435i-like noise model.

use calibration::Intrinsics;
use nalgebra::{Isometry3, Point2, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scene::SceneBox;

/// D435i-like depth noise. Depth error of an active stereo camera grows with the square of the
/// distance: `σ(z) = z² · subpixel_rms / (fx · baseline_m)` (0.08 px subpixel RMS, 50 mm
/// baseline: about 1.5 mm at 0.8 m and 4 mm at 1.3 m for a 1280-wide stream). Pixels go missing
/// at random (`hole_probability`) and more so at depth edges (`edge_hole_probability`), and at
/// depth edges a pixel becomes a *flying pixel* (`flying_probability`): a depth somewhere
/// between the foreground and the background.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    pub subpixel_rms: f64,
    pub baseline_m: f64,
    pub hole_probability: f64,
    pub edge_hole_probability: f64,
    pub flying_probability: f64,
    /// A jump larger than this between neighbours is a depth edge, metres.
    pub edge_threshold_m: f64,
    /// Beyond this range no depth is reported, metres.
    pub max_range_m: f64,
    /// Metres per Z16 count.
    pub depth_units_m: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        NoiseModel {
            subpixel_rms: 0.08,
            baseline_m: 0.050,
            hole_probability: 0.005,
            edge_hole_probability: 0.2,
            flying_probability: 0.3,
            edge_threshold_m: 0.01,
            max_range_m: 6.0,
            depth_units_m: 0.001,
        }
    }
}

impl NoiseModel {
    /// Exact depth, only quantised to `depth_units_m`.
    pub fn none() -> Self {
        NoiseModel {
            subpixel_rms: 0.0,
            hole_probability: 0.0,
            edge_hole_probability: 0.0,
            flying_probability: 0.0,
            ..Self::default()
        }
    }

    /// Standard deviation of depth at `z` for a camera of focal length `fx` pixels.
    pub fn sigma(&self, z: f64, fx: f64) -> f64 {
        z * z * self.subpixel_rms / (fx * self.baseline_m)
    }
}

/// A simulated depth camera looking at a world frame whose z = 0 plane is the ground.
#[derive(Debug, Clone)]
pub struct DepthRenderer {
    intrinsics: Intrinsics,
    world_to_camera: Isometry3<f64>,
    origin: [f64; 3],
    /// Per pixel: the world-frame ray with unit camera-z component (ray parameter = depth).
    rays: Vec<[f64; 3]>,
    depth: Vec<f64>,
    ground: bool,
}

impl DepthRenderer {
    /// `camera_to_world`: the camera pose in the world frame. `ground`: whether the z = 0 plane
    /// is rendered (the bin floor, the belt).
    pub fn new(intrinsics: &Intrinsics, camera_to_world: &Isometry3<f64>, ground: bool) -> Self {
        let mut rays = Vec::with_capacity(intrinsics.pixel_count());
        for v in 0..intrinsics.height {
            for u in 0..intrinsics.width {
                let r = camera_to_world.rotation
                    * intrinsics.ray(Point2::new(f64::from(u), f64::from(v)));
                rays.push([r.x, r.y, r.z]);
            }
        }
        let t = camera_to_world.translation.vector;
        DepthRenderer {
            intrinsics: *intrinsics,
            world_to_camera: camera_to_world.inverse(),
            origin: [t.x, t.y, t.z],
            rays,
            depth: vec![0.0; intrinsics.pixel_count()],
            ground,
        }
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// Exact depth (metres, `f64::INFINITY` where nothing is hit) of the scene.
    pub fn render_exact(&mut self, boxes: &[SceneBox]) -> &[f64] {
        let o = self.origin;
        for (d, r) in self.depth.iter_mut().zip(&self.rays) {
            *d = if self.ground && r[2] < 0.0 && o[2] > 0.0 {
                -o[2] / r[2]
            } else {
                f64::INFINITY
            };
        }
        let (w, h) = (self.intrinsics.width as i64, self.intrinsics.height as i64);
        for b in boxes {
            let (u0, u1, v0, v1) = self.pixel_bounds(b, w, h);
            for v in v0..v1 {
                for u in u0..u1 {
                    let i = (v * w + u) as usize;
                    if let Some(t) = b.intersect(&o, &self.rays[i]) {
                        if t < self.depth[i] {
                            self.depth[i] = t;
                        }
                    }
                }
            }
        }
        &self.depth
    }

    /// Pixel rectangle `[u0, u1) × [v0, v1)` covering a box (whole image if it reaches behind
    /// the camera).
    fn pixel_bounds(&self, b: &SceneBox, w: i64, h: i64) -> (i64, i64, i64, i64) {
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for c in b.corners() {
            let p = self.world_to_camera * Point3::from(c);
            let Some(px) = self.intrinsics.project(&p) else {
                return (0, w, 0, h);
            };
            u0 = u0.min(px.x);
            u1 = u1.max(px.x);
            v0 = v0.min(px.y);
            v1 = v1.max(px.y);
        }
        // Two pixels of slack for lens distortion bending straight edges.
        let clamp = |x: f64, hi: i64| (x as i64).clamp(0, hi);
        (
            clamp(u0.floor() - 2.0, w),
            clamp(u1.ceil() + 3.0, w),
            clamp(v0.floor() - 2.0, h),
            clamp(v1.ceil() + 3.0, h),
        )
    }

    /// Renders a Z16 frame with `noise`, deterministic for a given `seed`, into `out` (resized to
    /// the image).
    pub fn render(
        &mut self,
        boxes: &[SceneBox],
        noise: &NoiseModel,
        seed: u64,
        out: &mut Vec<u16>,
    ) {
        self.render_exact(boxes);
        let (w, h) = (
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        let fx = self.intrinsics.fx;
        out.clear();
        out.resize(w * h, 0);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let mut z = self.depth[i];
                if !z.is_finite() || z > noise.max_range_m {
                    continue;
                }
                // The neighbour across the largest depth jump, if it is an edge (4-neighbourhood,
                // so both sides of an edge are affected alike).
                let mut other = None;
                let mut jump = noise.edge_threshold_m;
                let neighbours = [
                    (u > 0).then(|| i - 1),
                    (u + 1 < w).then_some(i + 1),
                    (v > 0).then(|| i - w),
                    (v + 1 < h).then_some(i + w),
                ];
                for j in neighbours.into_iter().flatten() {
                    let zn = self.depth[j];
                    let zn = if zn.is_finite() { zn } else { z + 1.0 };
                    if (zn - z).abs() > jump {
                        jump = (zn - z).abs();
                        other = Some(zn);
                    }
                }
                if rng.random::<f64>() < noise.hole_probability {
                    continue;
                }
                if let Some(zn) = other {
                    if rng.random::<f64>() < noise.edge_hole_probability {
                        continue;
                    }
                    if rng.random::<f64>() < noise.flying_probability {
                        z += rng.random::<f64>() * (zn - z);
                    }
                }
                let sigma = noise.sigma(z, fx);
                if sigma > 0.0 {
                    z += sigma * standard_normal(&mut rng);
                }
                let counts = (z / noise.depth_units_m).round();
                if counts >= 1.0 && counts <= f64::from(u16::MAX) {
                    out[i] = counts as u16;
                }
            }
        }
    }
}

/// A standard normal sample (Box–Muller).
fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
