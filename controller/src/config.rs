//! Settings of the control loop and the geometry of the cell, with validation that names the
//! offending field.

use planner::geometry::{BinDims, MAX_SIDE};
use serde::{Deserialize, Serialize};

/// Most buffer slots a cell can have.
pub const MAX_BUFFER_SLOTS: usize = 16;
/// Most zones the target check knows.
pub const MAX_ZONES: usize = 8;

/// An axis-aligned box of the robot base frame (metres) that targets may lie in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Zone {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Zone {
    pub fn contains(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] - 1e-9 && p[i] <= self.max[i] + 1e-9)
    }
}

/// Where things are (robot base frame, metres). The bin's axes are parallel to the base.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellGeometry {
    /// Side of one grid cell.
    pub grid_m: f64,
    /// The bin's inner floor corner (cell (0, 0) at height 0).
    pub bin_origin: [f64; 3],
    pub bin: BinDims,
    /// Centre of each buffer slot's floor; items are stacked into slots last in, first out.
    pub buffer_slots: Vec<[f64; 3]>,
    /// Where the conveyor presents an item: the centre of its bottom face.
    pub conveyor_pick: [f64; 3],
    /// Centre of the reject lane's floor.
    pub reject: [f64; 3],
    /// Rotation vector of the tool pointing down, unrotated.
    pub tool_down: [f64; 3],
    /// Rotation vector of the tool pointing down, turned 90° about z (swapped items).
    pub tool_down_swapped: [f64; 3],
    /// Clearance added above the tallest obstacle for transit moves.
    pub clearance_m: f64,
    /// Height of the bin's rim above its floor.
    pub rim_m: f64,
    /// Every target must lie in one of these.
    pub zones: Vec<Zone>,
}

impl CellGeometry {
    /// The simulated cell, on the UR5's working side (−x, where its home pose faces): a bin
    /// of 3 cm cells in front (x −0.52…−0.22 for 10 cells, y centred, floor 0.3 m below the
    /// base so that transit moves stay far from the stretched arm), the conveyor's pick
    /// position and the reject lane to its +y side, four buffer slots to its −y side; no
    /// straight move between them passes near the base axis (shoulder singularity).
    pub fn sim_default(bin: BinDims) -> CellGeometry {
        let g = 0.03;
        let size = [bin.l as f64 * g, bin.w as f64 * g, bin.h as f64 * g];
        let origin = [-0.22 - size[0], -size[1] / 2.0, -0.30];
        let rim = size[2];
        let top = origin[2] + rim + size[2] + 0.2;
        let slots = vec![
            [-0.28, -0.30, -0.30],
            [-0.44, -0.30, -0.30],
            [-0.28, -0.44, -0.30],
            [-0.44, -0.44, -0.30],
        ];
        let h = std::f64::consts::FRAC_1_SQRT_2 * std::f64::consts::PI;
        CellGeometry {
            grid_m: g,
            bin_origin: origin,
            bin,
            buffer_slots: slots,
            conveyor_pick: [-0.45, 0.36, -0.30],
            reject: [-0.22, 0.42, -0.30],
            tool_down: [std::f64::consts::PI, 0.0, 0.0],
            tool_down_swapped: [h, h, 0.0],
            clearance_m: 0.05,
            rim_m: rim,
            zones: vec![
                // The bin, down to its floor.
                Zone {
                    min: origin,
                    max: [origin[0] + size[0], origin[1] + size[1], top],
                },
                // Buffer.
                Zone {
                    min: [-0.55, -0.55, -0.30],
                    max: [-0.18, -0.20, top],
                },
                // Conveyor pick.
                Zone {
                    min: [-0.60, 0.22, -0.30],
                    max: [-0.30, 0.50, top],
                },
                // Reject lane.
                Zone {
                    min: [-0.29, 0.32, -0.30],
                    max: [-0.10, 0.52, top],
                },
                // Transit: above the rim plus a margin, within reach.
                Zone {
                    min: [-0.65, -0.60, origin[2] + rim + 0.03],
                    max: [0.10, 0.60, top],
                },
            ],
        }
    }

    /// Base-frame point of bin cell corner (x, y) at height z (grid units).
    pub fn bin_point(&self, x: f64, y: f64, z: f64) -> [f64; 3] {
        [
            self.bin_origin[0] + x * self.grid_m,
            self.bin_origin[1] + y * self.grid_m,
            self.bin_origin[2] + z * self.grid_m,
        ]
    }
}

/// Every setting of the control step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    pub geometry: CellGeometry,
    /// Control period: the robot's RTDE period (s).
    pub period_s: f64,
    /// Consecutive missed packets that trip the watchdog.
    pub watchdog_packets: u32,
    /// Heartbeat period in ticks (the robot-side watchdog is fed every this many ticks).
    pub heartbeat_ticks: u32,
    /// Ticks a move may take before it is abandoned.
    pub move_timeout_ticks: u32,
    /// Ticks after suction-on within which the vacuum must be confirmed.
    pub grip_timeout_ticks: u32,
    /// Ticks to wait after release before retreating.
    pub release_ticks: u32,
    /// Ticks a bin frame may be old when it is consulted; older trips the stale-camera
    /// interlock after `camera_timeout_ticks` of waiting.
    pub camera_max_age_ticks: u32,
    /// Ticks to wait for a fresh frame before tripping.
    pub camera_timeout_ticks: u32,
    /// Ticks to wait for the planner before tripping.
    pub planner_timeout_ticks: u32,
    /// Ticks to wait for an item at the photo-eye before reporting the conveyor empty.
    pub conveyor_timeout_ticks: u32,
    /// Tool speed (m/s) and acceleration (m/s²) of moves, and their limits.
    pub speed: f64,
    pub accel: f64,
    pub max_speed: f64,
    pub max_accel: f64,
    /// Buffer slots used (≤ the geometry's slots).
    pub buffer: usize,
    /// Height tolerance (grid units) when the bin camera confirms a place.
    pub height_tolerance: u8,
}

impl ControllerConfig {
    /// The same settings at another control period: every duration counted in ticks keeps
    /// its length in seconds (rounded up, at least one tick), so a configuration written for
    /// an e-Series at 2 ms means the same on a CB3 at 8 ms. `watchdog_packets` stays a count
    /// of packets (the missed-packet watchdog's tolerance of jitter, not a duration), and so
    /// does `heartbeat_ticks` (the heartbeat goes with the ticks).
    pub fn at_period(&self, period_s: f64) -> ControllerConfig {
        let ratio = self.period_s / period_s;
        let scale = |ticks: u32| ((f64::from(ticks) * ratio).ceil() as u32).max(1);
        ControllerConfig {
            period_s,
            move_timeout_ticks: scale(self.move_timeout_ticks),
            grip_timeout_ticks: scale(self.grip_timeout_ticks),
            release_ticks: scale(self.release_ticks),
            camera_max_age_ticks: scale(self.camera_max_age_ticks),
            camera_timeout_ticks: scale(self.camera_timeout_ticks),
            planner_timeout_ticks: scale(self.planner_timeout_ticks),
            conveyor_timeout_ticks: scale(self.conveyor_timeout_ticks),
            ..self.clone()
        }
    }

    pub fn sim_default(bin: BinDims, buffer: usize) -> ControllerConfig {
        ControllerConfig {
            geometry: CellGeometry::sim_default(bin),
            period_s: 0.002,
            watchdog_packets: 5,
            heartbeat_ticks: 1,
            move_timeout_ticks: 2500,
            grip_timeout_ticks: 100,
            release_ticks: 10,
            camera_max_age_ticks: 50,
            camera_timeout_ticks: 250,
            planner_timeout_ticks: 2500,
            conveyor_timeout_ticks: 5000,
            speed: 1.0,
            accel: 4.0,
            max_speed: 1.0,
            max_accel: 5.0,
            buffer,
            height_tolerance: 0,
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let g = &self.geometry;
        let bad = |field: &'static str, why: &str| {
            Err(ConfigError::Invalid {
                field,
                why: why.to_string(),
            })
        };
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(self.period_s.is_finite() && self.period_s > 0.0 && self.period_s <= 0.1) {
            return bad("period_s", "must be in (0, 0.1] s");
        }
        if !(g.grid_m.is_finite() && g.grid_m > 0.001 && g.grid_m < 1.0) {
            return bad("geometry.grid_m", "must be in (0.001, 1) m");
        }
        if g.bin.l == 0 || g.bin.w == 0 || g.bin.h == 0 {
            return bad("geometry.bin", "sides must be positive");
        }
        if g.bin.l as usize > MAX_SIDE || g.bin.w as usize > MAX_SIDE {
            return bad("geometry.bin", "length and width must be at most 32 cells");
        }
        if !finite(&g.bin_origin) {
            return bad("geometry.bin_origin", "must be finite");
        }
        if g.buffer_slots.len() > MAX_BUFFER_SLOTS || g.buffer_slots.iter().any(|s| !finite(s)) {
            return bad("geometry.buffer_slots", "at most 16 finite points");
        }
        if !finite(&g.conveyor_pick) {
            return bad("geometry.conveyor_pick", "must be finite");
        }
        if !finite(&g.reject) {
            return bad("geometry.reject", "must be finite");
        }
        if !finite(&g.tool_down) || !finite(&g.tool_down_swapped) {
            return bad("geometry.tool_down", "must be finite");
        }
        if !(g.clearance_m.is_finite() && g.clearance_m >= 0.0) {
            return bad("geometry.clearance_m", "must be ≥ 0");
        }
        if !(g.rim_m.is_finite() && g.rim_m >= 0.0) {
            return bad("geometry.rim_m", "must be ≥ 0");
        }
        if g.zones.is_empty() || g.zones.len() > MAX_ZONES {
            return bad("geometry.zones", "1 to 8 zones");
        }
        for z in &g.zones {
            if !finite(&z.min) || !finite(&z.max) || (0..3).any(|i| z.min[i] > z.max[i]) {
                return bad("geometry.zones", "each zone needs finite min ≤ max");
            }
        }
        if self.buffer > g.buffer_slots.len() {
            return bad("buffer", "more than the geometry's buffer slots");
        }
        if self.watchdog_packets == 0 {
            return bad("watchdog_packets", "must be ≥ 1");
        }
        if self.heartbeat_ticks == 0 {
            return bad("heartbeat_ticks", "must be ≥ 1");
        }
        for (f, v) in [
            ("move_timeout_ticks", self.move_timeout_ticks),
            ("grip_timeout_ticks", self.grip_timeout_ticks),
            ("camera_timeout_ticks", self.camera_timeout_ticks),
            ("planner_timeout_ticks", self.planner_timeout_ticks),
            ("conveyor_timeout_ticks", self.conveyor_timeout_ticks),
        ] {
            if v == 0 {
                return bad(f, "must be ≥ 1");
            }
        }
        for (f, v, lim) in [
            ("speed", self.speed, self.max_speed),
            ("accel", self.accel, self.max_accel),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= lim) {
                return bad(f, "must be positive and within its limit");
            }
        }
        if !(self.max_speed.is_finite() && self.max_speed > 0.0 && self.max_speed <= 3.0) {
            return bad("max_speed", "must be in (0, 3] m/s");
        }
        if !(self.max_accel.is_finite() && self.max_accel > 0.0 && self.max_accel <= 20.0) {
            return bad("max_accel", "must be in (0, 20] m/s²");
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    #[error("config field `{field}`: {why}")]
    Invalid { field: &'static str, why: String },
}
