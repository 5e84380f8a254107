//! Item measurement from the conveyor camera.
//!
//! Points more than `min_height_m` above the belt plane (the conveyor frame's z = 0) inside the
//! measuring zone are the item. Its top is found robustly (the `top_percentile` of the item's
//! heights, then the median of the points within `top_band_m` of it: the top face), and the
//! footprint is the minimum-area rectangle around the top face's points (convex hull + rotating
//! calipers) for the orientation, with extents measured as trimmed quantiles along its axes
//! (`trim_fraction` of the points at each end ignored, so stray rim points do not widen it),
//! widened by one pixel pitch at the top's distance because pixel samples lie inside the true
//! outline by half a pitch on each side. Sizes are rounded up to grid units with a
//! tolerance: `ceil(size / unit − size_tolerance)` (default 0.1 units, 5 mm at 5 cm cells).
//!
//! An item that reaches the image border or the edge of the measuring zone (at least
//! `edge_points` points there), has too few points, or does not fit the bin in either horizontal orientation is an error, never a guess.
//! Per-frame work allocates nothing: every buffer is sized at construction.

use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

use crate::camera::Intrinsics;
use crate::fusion::DepthFrame;
use crate::hull::{convex_hull, min_area_rect};
use crate::{CalibError, CalibrationFile};

/// Tuning of item measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ItemParams {
    /// Points lower than this above the belt are belt.
    pub min_height_m: f32,
    /// Rank of the first estimate of the top height among the item's points.
    pub top_percentile: f32,
    /// Points within this of the first estimate are the top face.
    pub top_band_m: f32,
    /// Fewest top-face points for a measurement.
    pub min_points: usize,
    /// Share of the top points ignored at each end when measuring the extents.
    pub trim_fraction: f32,
    /// Rounding tolerance in grid units.
    pub size_tolerance: f32,
    /// Item points closer than this to the edge of the measuring zone mean it may be cut off.
    pub edge_margin_m: f32,
    /// That many such points (or on the image border) make the item cut off; fewer are noise.
    pub edge_points: usize,
}

impl Default for ItemParams {
    fn default() -> Self {
        ItemParams {
            min_height_m: 0.02,
            top_percentile: 0.9,
            top_band_m: 0.0075,
            min_points: 50,
            trim_fraction: 0.003,
            size_tolerance: 0.1,
            edge_margin_m: 0.01,
            edge_points: 8,
        }
    }
}

/// A measured item.
#[derive(Debug, Clone, PartialEq)]
pub struct ItemMeasurement {
    /// `[l, w, h]` in grid units, `l ≥ w` (l along the pick frame's x axis).
    pub size_cells: [u16; 3],
    /// Measured `[l, w, h]` in metres before rounding.
    pub size_m: [f64; 3],
    /// Top centre of the item in the robot base frame, z up, x along the long side.
    pub pick_pose: Isometry3<f64>,
    /// Yaw of the long side in the conveyor frame, radians in (−π/2, π/2].
    pub yaw_rad: f64,
    /// Top-face points used.
    pub points: usize,
}

/// Why an item could not be measured.
#[derive(Debug, Error, PartialEq)]
pub enum ItemError {
    #[error("no item on the belt")]
    NoItem,
    #[error("item has only {0} usable top points")]
    TooFewPoints(usize),
    #[error("item reaches the edge of the view or of the measuring zone; it may be cut off")]
    OutOfView,
    #[error("item of {size_cells:?} cells does not fit the {bin_cells:?} bin")]
    TooLarge {
        size_cells: [u16; 3],
        bin_cells: [u16; 3],
    },
    #[error("frame is {got_w}×{got_h}, measurement was set up for {want_w}×{want_h}")]
    FrameSize {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("depth units must be positive and finite")]
    DepthUnits,
    #[error("calibration: {0}")]
    Calibration(String),
}

impl From<CalibError> for ItemError {
    fn from(e: CalibError) -> Self {
        ItemError::Calibration(e.to_string())
    }
}

#[derive(Debug, Clone, Copy)]
struct Ray {
    border: bool,
    index: u32,
    a: [f32; 3],
}

/// Measures items on the conveyor; set up once, then [`ItemMeasurer::measure`] per frame.
#[derive(Debug, Clone)]
pub struct ItemMeasurer {
    width: u32,
    height: u32,
    fx: f32,
    t: [f32; 3],
    half_zone: [f32; 2],
    conveyor_pose: Isometry3<f64>,
    grid_unit_m: f64,
    bin_cells: [u16; 3],
    params: ItemParams,
    rays: Vec<Ray>,
    xy: Vec<[f32; 2]>,
    z: Vec<f32>,
    at_edge: Vec<bool>,
    scratch: Vec<f32>,
    hull: Vec<[f32; 2]>,
}

impl ItemMeasurer {
    /// `camera_to_conveyor`: camera → conveyor frame; `zone_m`: measuring zone `[length,
    /// width]` centred on the conveyor frame origin; `conveyor_pose`: conveyor → robot base.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        intrinsics: &Intrinsics,
        camera_to_conveyor: &Isometry3<f64>,
        zone_m: [f64; 2],
        conveyor_pose: &Isometry3<f64>,
        grid_unit_m: f64,
        bin_cells: [u16; 3],
        params: ItemParams,
    ) -> Self {
        let o = camera_to_conveyor.translation.vector;
        let half = [zone_m[0] / 2.0, zone_m[1] / 2.0];
        let mut rays = Vec::new();
        for v in 0..intrinsics.height {
            for u in 0..intrinsics.width {
                let ray = camera_to_conveyor.rotation
                    * intrinsics.ray(Point2::new(f64::from(u), f64::from(v)));
                // Keep pixels whose ray meets the zone somewhere between the belt and the
                // camera (coarse test on the belt plane and at the camera's height).
                let hits = [0.0, o.z * 0.95].iter().any(|&h| {
                    if ray.z.abs() < 1e-12 {
                        return false;
                    }
                    let z = (h - o.z) / ray.z;
                    let p = o + ray * z;
                    z > 0.0 && p.x.abs() <= half[0] && p.y.abs() <= half[1]
                });
                if hits {
                    rays.push(Ray {
                        border: u == 0
                            || v == 0
                            || u + 1 == intrinsics.width
                            || v + 1 == intrinsics.height,
                        index: v * intrinsics.width + u,
                        a: [ray.x as f32, ray.y as f32, ray.z as f32],
                    });
                }
            }
        }
        let n = rays.len();
        ItemMeasurer {
            width: intrinsics.width,
            height: intrinsics.height,
            fx: intrinsics.fx as f32,
            t: [o.x as f32, o.y as f32, o.z as f32],
            half_zone: [half[0] as f32, half[1] as f32],
            conveyor_pose: *conveyor_pose,
            grid_unit_m,
            bin_cells,
            params,
            rays,
            xy: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
            at_edge: Vec::with_capacity(n),
            scratch: Vec::with_capacity(n),
            hull: Vec::with_capacity(n + 1),
        }
    }

    /// Sets up measurement for the conveyor camera of a calibration file.
    pub fn from_calibration(cal: &CalibrationFile, params: ItemParams) -> Result<Self, ItemError> {
        Ok(Self::new(
            &cal.conveyor_camera.intrinsics,
            &cal.conveyor_camera_to_conveyor()?,
            cal.conveyor.size_m,
            &cal.conveyor_pose()?,
            cal.grid_unit_m,
            cal.bin.size_cells,
            params,
        ))
    }

    /// Measures the item in one frame.
    pub fn measure(&mut self, frame: &DepthFrame<'_>) -> Result<ItemMeasurement, ItemError> {
        if frame.width != self.width
            || frame.height != self.height
            || frame.pixels.len() != self.width as usize * self.height as usize
        {
            return Err(ItemError::FrameSize {
                got_w: frame.width,
                got_h: frame.height,
                want_w: self.width,
                want_h: self.height,
            });
        }
        if !(frame.depth_units_m.is_finite() && frame.depth_units_m > 0.0) {
            return Err(ItemError::DepthUnits);
        }
        let p = self.params;
        self.xy.clear();
        self.z.clear();
        self.at_edge.clear();
        let [tx, ty, tz] = self.t;
        let [hx, hy] = self.half_zone;
        let (ex, ey) = (hx - p.edge_margin_m, hy - p.edge_margin_m);
        for ray in &self.rays {
            let raw = frame.pixels[ray.index as usize];
            if raw == 0 {
                continue;
            }
            let d = f32::from(raw) * frame.depth_units_m;
            let (x, y, h) = (d * ray.a[0] + tx, d * ray.a[1] + ty, d * ray.a[2] + tz);
            if h < p.min_height_m || x.abs() > hx || y.abs() > hy {
                continue;
            }
            self.at_edge
                .push(ray.border || x.abs() > ex || y.abs() > ey);
            self.xy.push([x, y]);
            self.z.push(h);
        }
        // A few specks above the belt (noise, flying pixels) are not an item.
        if self.z.len() < p.min_points {
            return Err(ItemError::NoItem);
        }
        // First estimate of the top, then the top face as the points near it.
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.z);
        let k =
            ((self.scratch.len() as f32 * p.top_percentile) as usize).min(self.scratch.len() - 1);
        let (_, first, _) = self.scratch.select_nth_unstable_by(k, f32::total_cmp);
        let first = *first;
        let mut w = 0;
        let mut edge = 0;
        self.scratch.clear();
        for i in 0..self.z.len() {
            if (self.z[i] - first).abs() <= p.top_band_m {
                edge += usize::from(self.at_edge[i]);
                self.xy[w] = self.xy[i];
                self.scratch.push(self.z[i]);
                w += 1;
            }
        }
        self.xy.truncate(w);
        // The top face reaching the border of the view or of the zone: the item may be cut
        // off (flying pixels below the top may reach there without meaning anything).
        if edge >= p.edge_points {
            return Err(ItemError::OutOfView);
        }
        if w < p.min_points {
            return Err(ItemError::TooFewPoints(w));
        }
        let mid = w / 2;
        let (_, top, _) = self.scratch.select_nth_unstable_by(mid, f32::total_cmp);
        let top = *top;
        convex_hull(&mut self.xy, &mut self.hull);
        let Some(rect) = min_area_rect(&self.hull) else {
            return Err(ItemError::TooFewPoints(w));
        };
        // The hull fixes the orientation; the extents along its axes are trimmed quantiles of
        // the top points (a few stray points at the rim must not widen the item), widened by
        // one pixel pitch for the half pitch that pixel samples lie inside the outline.
        let pitch = (tz - top).max(0.0) / self.fx;
        let (s, c) = rect.angle.sin_cos();
        let axes = [[c, s], [-s, c]];
        let mut lo_hi = [[0.0f32; 2]; 2];
        for (k, a) in axes.iter().enumerate() {
            self.scratch.clear();
            self.scratch
                .extend(self.xy.iter().map(|q| q[0] * a[0] + q[1] * a[1]));
            let n = self.scratch.len();
            let cut = ((n as f32 * p.trim_fraction) as usize).min(n / 4);
            let lo = *self.scratch.select_nth_unstable_by(cut, f32::total_cmp).1;
            let hi = *self
                .scratch
                .select_nth_unstable_by(n - 1 - cut, f32::total_cmp)
                .1;
            lo_hi[k] = [lo, hi];
        }
        let mid = [
            (lo_hi[0][0] + lo_hi[0][1]) / 2.0,
            (lo_hi[1][0] + lo_hi[1][1]) / 2.0,
        ];
        let centre = [
            axes[0][0] * mid[0] + axes[1][0] * mid[1],
            axes[0][1] * mid[0] + axes[1][1] * mid[1],
        ];
        let (mut l, mut wd, mut yaw) = (
            lo_hi[0][1] - lo_hi[0][0],
            lo_hi[1][1] - lo_hi[1][0],
            rect.angle,
        );
        if wd > l {
            std::mem::swap(&mut l, &mut wd);
            yaw += std::f32::consts::FRAC_PI_2;
        }
        let yaw = normalise_half_turn(f64::from(yaw));
        let size_m = [f64::from(l + pitch), f64::from(wd + pitch), f64::from(top)];
        let tol = f64::from(p.size_tolerance);
        let size_cells = size_m.map(|s| {
            ((s / self.grid_unit_m - tol).ceil().max(1.0)).min(f64::from(u16::MAX)) as u16
        });
        let [bl, bw, bh] = self.bin_cells;
        let fits = size_cells[2] <= bh
            && ((size_cells[0] <= bl && size_cells[1] <= bw)
                || (size_cells[0] <= bw && size_cells[1] <= bl));
        if !fits {
            return Err(ItemError::TooLarge {
                size_cells,
                bin_cells: self.bin_cells,
            });
        }
        let local = Isometry3::from_parts(
            Translation3::new(f64::from(centre[0]), f64::from(centre[1]), f64::from(top)),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        Ok(ItemMeasurement {
            size_cells,
            size_m,
            pick_pose: self.conveyor_pose * local,
            yaw_rad: yaw,
            points: w,
        })
    }
}

/// Maps an angle to (−π/2, π/2] (a rectangle's yaw is defined modulo a half turn).
pub fn normalise_half_turn(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let mut a = a.rem_euclid(pi);
    if a > pi / 2.0 {
        a -= pi;
    }
    a
}
