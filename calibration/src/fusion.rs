//! Heightmap fusion: a Z16 depth frame of the bin camera → the bin heightmap in grid units.
//!
//! # Method
//!
//! At construction every pixel's ray is moved into the bin frame (scaled to grid units), and
//! only the pixels whose ray can meet the bin volume (heights −0.5 … H + 1.5 units over the
//! footprint) are kept in a lookup table. Per frame, each kept pixel with a valid depth `z`
//! gives the point `z · a + t` directly in grid units — no trigonometry, no allocation.
//!
//! A point counts for a cell only when it lies in the cell's *core*, the cell shrunk by
//! `cell_margin` (a fraction of the cell edge) on every side: points near cell borders are the
//! ones corrupted by box side walls, flying pixels and calibration error. The core's points are
//! binned into a height histogram of `bins_per_unit` bins per grid unit. The cell's height is
//! its *highest dense layer*: scanning down from the top, the first window of `window_units`
//! that holds at least `support_fraction` of the core's points (and `min_points`) is the top
//! surface, and the median of the fullest window just below that crossing is its height. Flying
//! pixels are spread over many heights and never make a dense layer, so they do not raise a
//! cell; a surface covering a quarter of the core does, so a partly covered cell reads the
//! higher surface (the safe side). The median makes the estimate unbiased under depth noise.
//!
//! A cell with fewer than `min_points` core points (occluded pits, holes) is flagged `invalid`
//! with height 0, never guessed.
//!
//! # Rounding
//!
//! The measured height `h` (grid units) is rounded up: `ceil(h − height_tolerance)`. With the
//! default tolerance of 0.15 units (7.5 mm at 5 cm cells) a box top measured up to 0.15 units
//! above a grid level (sensor noise, a slightly bulging lid) stays at that level; anything
//! higher becomes the next unit, so the planner never sees less than is there by more than the
//! tolerance. Heights saturate at `H + 1` (anything sticking out of the bin reads `H + 1`).
//!
//! # Layout
//!
//! [`BinHeightmap::heights`] and [`BinHeightmap::invalid`] are row-major with x (the bin's
//! length, `L`) major: cell `(x, y)` is at index `x * W + y`.
//!
//! Why one long file (640 lines): the method and its edge cases belong together; 150 lines are its
//! tests.

use nalgebra::{Isometry3, Point2};
use thiserror::Error;

use crate::camera::Intrinsics;
use crate::file::CalibrationFile;
use crate::CalibError;

/// A borrowed Z16 depth frame.
#[derive(Debug, Clone, Copy)]
pub struct DepthFrame<'a> {
    pub width: u32,
    pub height: u32,
    /// Metres per depth count (`RS2_OPTION_DEPTH_UNITS`, 0.001 on a D435i by default).
    pub depth_units_m: f32,
    /// Row-major depth counts; 0 means no data.
    pub pixels: &'a [u16],
}

/// Errors of fusion set-up and of frames that do not match it.
#[derive(Debug, Error)]
pub enum FusionError {
    #[error(
        "frame is {got_w}×{got_h} ({got_len} pixels), fusion was set up for {want_w}×{want_h}"
    )]
    FrameSize {
        got_w: u32,
        got_h: u32,
        got_len: usize,
        want_w: u32,
        want_h: u32,
    },
    #[error("depth units must be positive and finite, got {0}")]
    DepthUnits(f32),
    #[error("invalid fusion parameter {name}: {reason}")]
    Param { name: &'static str, reason: String },
    #[error("no pixel of the camera sees the bin")]
    BinNotInView,
    #[error(transparent)]
    Calibration(#[from] CalibError),
}

/// Tuning of the fusion (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionParams {
    /// Share of a cell's core points a layer needs to count as a surface, in (0, 1].
    pub support_fraction: f32,
    /// Height of the window that gathers one surface's points, grid units, in (0, 1].
    pub window_units: f32,
    /// Fewest core points for a valid cell.
    pub min_points: u32,
    /// Border of a cell excluded from its core, as a fraction of the cell edge, in [0, 0.45].
    pub cell_margin: f32,
    /// Rounding tolerance in grid units, in [0, 1).
    pub height_tolerance: f32,
    /// Histogram bins per grid unit.
    pub bins_per_unit: u16,
}

impl Default for FusionParams {
    fn default() -> Self {
        FusionParams {
            support_fraction: 0.25,
            window_units: 0.5,
            min_points: 12,
            cell_margin: 0.2,
            height_tolerance: 0.15,
            bins_per_unit: 40,
        }
    }
}

/// The bin heightmap in grid units (see the module docs for layout and rounding).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BinHeightmap {
    /// Cells along the bin's x axis (L).
    pub length: usize,
    /// Cells along the bin's y axis (W).
    pub width: usize,
    /// Height of each cell in grid units, index `x * width + y`; 0 where invalid.
    pub heights: Vec<u16>,
    /// Cells without enough valid depth to be measured.
    pub invalid: Vec<bool>,
}

impl BinHeightmap {
    pub fn new(length: usize, width: usize) -> Self {
        BinHeightmap {
            length,
            width,
            heights: vec![0; length * width],
            invalid: vec![false; length * width],
        }
    }

    pub fn height(&self, x: usize, y: usize) -> u16 {
        self.heights[x * self.width + y]
    }

    pub fn is_invalid(&self, x: usize, y: usize) -> bool {
        self.invalid[x * self.width + y]
    }

    /// Rows (one per x) of heights, for JSON output.
    pub fn height_rows(&self) -> Vec<Vec<u16>> {
        self.heights
            .chunks(self.width)
            .map(<[u16]>::to_vec)
            .collect()
    }

    /// Rows (one per x) of invalid flags.
    pub fn invalid_rows(&self) -> Vec<Vec<bool>> {
        self.invalid
            .chunks(self.width)
            .map(<[bool]>::to_vec)
            .collect()
    }

    pub fn invalid_count(&self) -> usize {
        self.invalid.iter().filter(|b| **b).count()
    }
}

/// One pixel of the lookup table: its index and its ray in the bin frame, in grid units.
#[derive(Debug, Clone, Copy)]
struct PixelRay {
    index: u32,
    a: [f32; 3],
}

/// Fuses depth frames of a calibrated camera into bin heightmaps; all memory is allocated by
/// [`HeightmapFusion::new`].
#[derive(Debug, Clone)]
pub struct HeightmapFusion {
    width: u32,
    height: u32,
    length_cells: usize,
    width_cells: usize,
    height_cells: usize,
    params: FusionParams,
    /// Camera origin in the bin frame, grid units.
    t: [f32; 3],
    rays: Vec<PixelRay>,
    bins_per_cell: usize,
    histogram: Vec<u32>,
    counts: Vec<u32>,
    measured: Vec<f32>,
    heightmap: BinHeightmap,
}

/// Lowest height binned, in grid units (points further below the floor are dropped).
const FLOOR_SLACK: f32 = 0.5;
/// Heights binned above the rim, grid units (higher points saturate).
const TOP_SLACK: f32 = 1.5;

impl HeightmapFusion {
    /// Sets up fusion for a camera with `intrinsics` at `camera_to_bin`, a bin of `size_cells`
    /// (`[L, W, H]`) cells of `grid_unit_m`.
    pub fn new(
        intrinsics: &Intrinsics,
        camera_to_bin: &Isometry3<f64>,
        size_cells: [u16; 3],
        grid_unit_m: f64,
        params: FusionParams,
    ) -> Result<Self, FusionError> {
        check_params(&params)?;
        if !(grid_unit_m.is_finite() && grid_unit_m > 0.0) {
            return Err(FusionError::Param {
                name: "grid_unit_m",
                reason: format!("must be positive, got {grid_unit_m}"),
            });
        }
        let [l, w, h] = size_cells.map(usize::from);
        let lo = -f64::from(FLOOR_SLACK);
        let hi = h as f64 + f64::from(TOP_SLACK);
        let origin = camera_to_bin.translation.vector / grid_unit_m;
        let mut rays = Vec::new();
        for v in 0..intrinsics.height {
            for u in 0..intrinsics.width {
                let ray = intrinsics.ray(Point2::new(f64::from(u), f64::from(v)));
                let a = camera_to_bin.rotation * ray / grid_unit_m;
                if segment_meets_footprint(&origin, &a, lo, hi, l as f64, w as f64) {
                    rays.push(PixelRay {
                        index: v * intrinsics.width + u,
                        a: [a.x as f32, a.y as f32, a.z as f32],
                    });
                }
            }
        }
        if rays.is_empty() {
            return Err(FusionError::BinNotInView);
        }
        let bins_per_cell = ((hi - lo) * f64::from(params.bins_per_unit)).ceil() as usize;
        log::info!(
            "heightmap fusion: {} of {} pixels see the {l}×{w}×{h} bin",
            rays.len(),
            intrinsics.pixel_count()
        );
        Ok(HeightmapFusion {
            width: intrinsics.width,
            height: intrinsics.height,
            length_cells: l,
            width_cells: w,
            height_cells: h,
            params,
            t: [origin.x as f32, origin.y as f32, origin.z as f32],
            rays,
            bins_per_cell,
            histogram: vec![0; l * w * bins_per_cell],
            counts: vec![0; l * w],
            measured: vec![f32::NAN; l * w],
            heightmap: BinHeightmap::new(l, w),
        })
    }

    /// Sets up fusion for the bin camera of a calibration file.
    pub fn from_calibration(
        cal: &CalibrationFile,
        params: FusionParams,
    ) -> Result<Self, FusionError> {
        Self::new(
            &cal.bin_camera.intrinsics,
            &cal.bin_camera_to_bin()?,
            cal.bin.size_cells,
            cal.grid_unit_m,
            params,
        )
    }

    pub fn params(&self) -> &FusionParams {
        &self.params
    }

    /// Number of pixels in the lookup table.
    pub fn pixels_in_view(&self) -> usize {
        self.rays.len()
    }

    /// The last fused heightmap.
    pub fn heightmap(&self) -> &BinHeightmap {
        &self.heightmap
    }

    /// Number of core points of cell `(x, y)` in the last frame.
    pub fn point_count(&self, x: usize, y: usize) -> u32 {
        self.counts[x * self.width_cells + y]
    }

    /// The unrounded statistic of each cell in the last frame, grid units (NaN where invalid).
    pub fn measured_heights(&self) -> &[f32] {
        &self.measured
    }

    /// Fuses one frame; allocates nothing. The result stays valid until the next call.
    pub fn fuse(&mut self, frame: &DepthFrame<'_>) -> Result<&BinHeightmap, FusionError> {
        if frame.width != self.width
            || frame.height != self.height
            || frame.pixels.len() != self.width as usize * self.height as usize
        {
            return Err(FusionError::FrameSize {
                got_w: frame.width,
                got_h: frame.height,
                got_len: frame.pixels.len(),
                want_w: self.width,
                want_h: self.height,
            });
        }
        if !(frame.depth_units_m.is_finite() && frame.depth_units_m > 0.0) {
            return Err(FusionError::DepthUnits(frame.depth_units_m));
        }
        self.histogram.fill(0);
        self.counts.fill(0);
        self.accumulate(frame);
        self.reduce();
        Ok(&self.heightmap)
    }

    fn accumulate(&mut self, frame: &DepthFrame<'_>) {
        let units = frame.depth_units_m;
        let [tx, ty, tz] = self.t;
        let lf = self.length_cells as f32;
        let wf = self.width_cells as f32;
        let m = self.params.cell_margin;
        let bpu = f32::from(self.params.bins_per_unit);
        let nb = self.bins_per_cell;
        let top_bin = (nb - 1) as f32;
        let wc = self.width_cells;
        let pixels = frame.pixels;
        for ray in &self.rays {
            let raw = pixels[ray.index as usize];
            if raw == 0 {
                continue;
            }
            let z = f32::from(raw) * units;
            let gx = z * ray.a[0] + tx;
            let gy = z * ray.a[1] + ty;
            if !(gx >= 0.0 && gx < lf && gy >= 0.0 && gy < wf) {
                continue;
            }
            let (ix, iy) = (gx as usize, gy as usize);
            let (fx, fy) = (gx - ix as f32, gy - iy as f32);
            if fx < m || fx > 1.0 - m || fy < m || fy > 1.0 - m {
                continue;
            }
            let b = (z * ray.a[2] + tz + FLOOR_SLACK) * bpu;
            if b.is_nan() || b < 0.0 {
                continue;
            }
            let cell = ix * wc + iy;
            let bin = b.min(top_bin) as usize;
            self.histogram[cell * nb + bin] += 1;
            self.counts[cell] += 1;
        }
    }

    fn reduce(&mut self) {
        let nb = self.bins_per_cell;
        let bpu = f32::from(self.params.bins_per_unit);
        let max_height = (self.height_cells + 1) as f32;
        let win = ((self.params.window_units * bpu).round() as usize).clamp(1, nb);
        let frac = self.params.support_fraction;
        let min_points = self.params.min_points;
        let support = |n: u32| ((frac * n as f32).ceil() as u32).max(min_points);
        for cell in 0..self.counts.len() {
            let n = self.counts[cell];
            if n < self.params.min_points {
                self.heightmap.heights[cell] = 0;
                self.heightmap.invalid[cell] = true;
                self.measured[cell] = f32::NAN;
                continue;
            }
            let hist = &self.histogram[cell * nb..(cell + 1) * nb];
            let bin = densest_top_layer(hist, win, support(n));
            let Some(bin) = bin else {
                self.heightmap.heights[cell] = 0;
                self.heightmap.invalid[cell] = true;
                self.measured[cell] = f32::NAN;
                continue;
            };
            let h = (bin as f32 + 0.5) / bpu - FLOOR_SLACK;
            self.measured[cell] = h;
            let rounded = (h - self.params.height_tolerance)
                .ceil()
                .clamp(0.0, max_height);
            self.heightmap.heights[cell] = rounded as u16;
            self.heightmap.invalid[cell] = false;
        }
    }
}

/// The highest dense layer of a height histogram: scanning windows of `win` bins from the top,
/// the first holding at least `need` points marks the top surface; the fullest window within
/// one window width below it is the surface's cluster, and its median bin is returned.
fn densest_top_layer(hist: &[u32], win: usize, need: u32) -> Option<usize> {
    let nb = hist.len();
    let mut sum: u32 = hist[nb - win..].iter().sum();
    let mut start = nb - win;
    let first = loop {
        if sum >= need {
            break start;
        }
        if start == 0 {
            return None;
        }
        start -= 1;
        sum = sum + hist[start] - hist[start + win];
    };
    let (mut best, mut best_sum) = (first, sum);
    let lowest = first.saturating_sub(win);
    while start > lowest {
        start -= 1;
        sum = sum + hist[start] - hist[start + win];
        if sum > best_sum {
            best = start;
            best_sum = sum;
        }
    }
    let half = best_sum.div_ceil(2);
    let mut acc = 0;
    for (i, c) in hist[best..best + win].iter().enumerate() {
        acc += c;
        if acc >= half {
            return Some(best + i);
        }
    }
    Some(best + win - 1)
}

fn check_params(p: &FusionParams) -> Result<(), FusionError> {
    let bad = |name, reason: &str| {
        Err(FusionError::Param {
            name,
            reason: reason.to_string(),
        })
    };
    if !(p.support_fraction > 0.0 && p.support_fraction <= 1.0) {
        return bad("support_fraction", "must be in (0, 1]");
    }
    if !(p.window_units > 0.0 && p.window_units <= 1.0) {
        return bad("window_units", "must be in (0, 1]");
    }
    if !(0.0..=0.45).contains(&p.cell_margin) {
        return bad("cell_margin", "must be in [0, 0.45]");
    }
    if !(0.0..1.0).contains(&p.height_tolerance) {
        return bad("height_tolerance", "must be in [0, 1)");
    }
    if p.bins_per_unit == 0 {
        return bad("bins_per_unit", "must be positive");
    }
    if p.min_points == 0 {
        return bad("min_points", "must be positive");
    }
    Ok(())
}

/// Whether the ray `o + z a` (z > 0), between heights `lo` and `hi`, passes over the rectangle
/// `[0, l] × [0, w]` (Liang–Barsky clipping of the segment).
fn segment_meets_footprint(
    o: &nalgebra::Vector3<f64>,
    a: &nalgebra::Vector3<f64>,
    lo: f64,
    hi: f64,
    l: f64,
    w: f64,
) -> bool {
    // Parameter range of z where the height lies in [lo, hi].
    let (mut z0, mut z1) = (0.0f64, f64::INFINITY);
    if a.z.abs() < 1e-12 {
        if o.z < lo || o.z > hi {
            return false;
        }
    } else {
        let (za, zb) = ((lo - o.z) / a.z, (hi - o.z) / a.z);
        z0 = z0.max(za.min(zb));
        z1 = z1.min(za.max(zb));
    }
    for (oc, ac, max) in [(o.x, a.x, l), (o.y, a.y, w)] {
        if ac.abs() < 1e-12 {
            if oc < 0.0 || oc > max {
                return false;
            }
        } else {
            let (za, zb) = ((0.0 - oc) / ac, (max - oc) / ac);
            z0 = z0.max(za.min(zb));
            z1 = z1.min(za.max(zb));
        }
    }
    z0 < z1
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    /// A camera 1.3 m above the floor centre of a 10×10×10 bin of 5 cm cells, looking down.
    fn setup() -> (Intrinsics, Isometry3<f64>) {
        let k = Intrinsics::d435_like(848, 480);
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        (
            k,
            Isometry3::from_parts(Translation3::new(0.25, 0.25, 1.3), rot),
        )
    }

    /// Depth of a scene of horizontal surfaces: `surface(x, y)` is the height at a point, and
    /// every height it returns is among `levels` (side walls are not rendered).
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
    fn flat_floor_and_one_block() {
        let (k, cam) = setup();
        let px = render(&k, &cam, &[0.15, 0.0], |x, y| {
            if (0.1..0.2).contains(&x) && (0.3..0.35).contains(&y) {
                0.15
            } else {
                0.0
            }
        });
        let mut f =
            HeightmapFusion::new(&k, &cam, [10, 10, 10], 0.05, FusionParams::default()).unwrap();
        let frame = DepthFrame {
            width: 848,
            height: 480,
            depth_units_m: 0.001,
            pixels: &px,
        };
        let hm = f.fuse(&frame).unwrap().clone();
        assert_eq!(hm.invalid_count(), 0);
        for x in 0..10 {
            for y in 0..10 {
                let want = if (2..4).contains(&x) && y == 6 { 3 } else { 0 };
                assert_eq!(hm.height(x, y), want, "cell {x},{y}");
            }
        }
        // Holes everywhere: all cells invalid, none guessed.
        let zeros = vec![0u16; px.len()];
        let hm = f
            .fuse(&DepthFrame {
                pixels: &zeros,
                ..frame
            })
            .unwrap();
        assert_eq!(hm.invalid_count(), 100);
        assert!(hm.heights.iter().all(|h| *h == 0));
    }

    #[test]
    fn rounding_tolerance() {
        let (k, cam) = setup();
        let mut f =
            HeightmapFusion::new(&k, &cam, [10, 10, 10], 0.05, FusionParams::default()).unwrap();
        for (surface, want) in [(0.1003, 2), (0.1050, 2), (0.1110, 3), (0.0, 0)] {
            let px = render(&k, &cam, &[surface], |_, _| surface);
            let hm = f
                .fuse(&DepthFrame {
                    width: 848,
                    height: 480,
                    depth_units_m: 0.001,
                    pixels: &px,
                })
                .unwrap();
            assert!(
                hm.heights.iter().all(|h| *h == want),
                "{surface}: {:?}",
                hm.heights
            );
        }
    }

    #[test]
    fn flying_pixels_do_not_raise_a_cell() {
        let (k, cam) = setup();
        let mut px = render(&k, &cam, &[0.0], |_, _| 0.0);
        // One pixel in 50 jumps half-way to the camera.
        for (i, p) in px.iter_mut().enumerate() {
            if i % 50 == 0 {
                *p /= 2;
            }
        }
        let mut f =
            HeightmapFusion::new(&k, &cam, [10, 10, 10], 0.05, FusionParams::default()).unwrap();
        let hm = f
            .fuse(&DepthFrame {
                width: 848,
                height: 480,
                depth_units_m: 0.001,
                pixels: &px,
            })
            .unwrap();
        assert!(hm.heights.iter().all(|h| *h == 0), "{:?}", hm.heights);
        let _ = Point3::<f64>::origin();
    }

    #[test]
    fn wrong_frames_are_refused() {
        let (k, cam) = setup();
        let mut f =
            HeightmapFusion::new(&k, &cam, [10, 10, 10], 0.05, FusionParams::default()).unwrap();
        let px = vec![0u16; 10];
        let frame = DepthFrame {
            width: 848,
            height: 480,
            depth_units_m: 0.001,
            pixels: &px,
        };
        assert!(matches!(f.fuse(&frame), Err(FusionError::FrameSize { .. })));
        let px = vec![0u16; 848 * 480];
        let frame = DepthFrame {
            depth_units_m: f32::NAN,
            pixels: &px,
            ..frame
        };
        assert!(matches!(f.fuse(&frame), Err(FusionError::DepthUnits(_))));
        let bad = FusionParams {
            support_fraction: 0.0,
            ..FusionParams::default()
        };
        assert!(HeightmapFusion::new(&k, &cam, [10, 10, 10], 0.05, bad).is_err());
    }
}
