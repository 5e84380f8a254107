//! The real cell's configuration file (`cell.toml`): robot address, camera serials, the
//! calibration file and the controller settings. Loading refuses an invalid file with an error
//! that names the field.

use crate::config::{ConfigError, ControllerConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub host: String,
    #[serde(default = "default_rtde_port")]
    pub rtde_port: u16,
    /// Where our URScript program is sent (the secondary interface).
    #[serde(default = "default_script_port")]
    pub script_port: u16,
    /// The dashboard server (used to stop the program at shutdown).
    #[serde(default = "default_dashboard_port")]
    pub dashboard_port: u16,
    /// `true`: the control period is the fastest the controller serves, read from its version
    /// at start (CB3 8 ms, e-Series 2 ms), and `[controller]`'s tick counts, written for its
    /// `period_s`, are rescaled to keep their durations. `false` (default): `period_s` as
    /// written, refused at connect if the controller cannot serve it.
    #[serde(default)]
    pub period_from_controller: bool,
}

fn default_rtde_port() -> u16 {
    30004
}

fn default_script_port() -> u16 {
    30002
}

fn default_dashboard_port() -> u16 {
    29999
}

/// Where depth frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraSource {
    /// The two D435i (needs the binary built with the cargo feature `realsense`).
    #[default]
    Realsense,
    /// Hardware-in-the-loop: a simulated conveyor, photo-eye, vacuum sensor and cameras
    /// (rendered and fused through the real perception path) around the real robot link.
    Sim,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    #[serde(default)]
    pub source: CameraSource,
    pub bin_serial: String,
    pub conveyor_serial: String,
}

/// What the planner plays.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerSection {
    #[serde(default = "default_policy")]
    pub policy: String,
    #[serde(default = "default_unpack")]
    pub unpack: String,
    #[serde(default)]
    pub seed: u64,
    /// For a PUN policy: the exported model (ONNX, f32 or int8); default the embedded one.
    #[serde(default)]
    pub model: Option<std::path::PathBuf>,
    /// For a PUN policy: the model is the int8 export.
    #[serde(default)]
    pub quantized: bool,
    /// For `pun-search`: proactive swaps (one or two items of the bin set aside for an arriving
    /// item when that packs better); `false` unpacks only for an item that fits nowhere.
    #[serde(default = "default_swaps")]
    pub swaps: bool,
    /// For `pun-search` with swaps: how much better a swap must score than packing the item
    /// directly (default: the dataset's). Larger: fewer unpacks, so fewer arm moves per item, at
    /// some utilization (the curve in `models/MODEL_CARD.md`, "Robot time").
    #[serde(default)]
    pub swap_margin: Option<f32>,
    /// For `pun-search`: what every unpack costs a plan (default 0): larger, fewer arm moves per
    /// item at some utilization (`models/MODEL_CARD.md`, "Robot time").
    #[serde(default)]
    pub unpack_cost: Option<f32>,
    /// For `pun` (the network alone): how many views of each state the network decides over
    /// (1, 2, 4 or 8; the bin's mirrors and, for a square bin, its transposes). Default 1.
    #[serde(default)]
    pub views: Option<usize>,
    /// For `pun` (the network alone): how much its unpack critic must beat its pack critic for
    /// it to unpack an item it could pack around (default 0, the paper's rule). Larger: fewer
    /// arm moves per item at some utilization (`models/MODEL_CARD.md`, "An unpack margin for the
    /// network alone").
    #[serde(default)]
    pub unpack_margin: Option<f32>,
}

fn default_swaps() -> bool {
    true
}

fn default_policy() -> String {
    "pun".into()
}

fn default_unpack() -> String {
    "greedy".into()
}

impl Default for PlannerSection {
    fn default() -> Self {
        PlannerSection {
            policy: default_policy(),
            unpack: default_unpack(),
            seed: 0,
            model: None,
            quantized: false,
            swaps: default_swaps(),
            swap_margin: None,
            unpack_cost: None,
            views: None,
            unpack_margin: None,
        }
    }
}

/// The orders the cell packs: how many bins, and how many items each bin's order has (the
/// items themselves are known only when the conveyor camera measures them).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrdersSection {
    pub bins: u32,
    pub items_per_bin: u16,
}

impl Default for OrdersSection {
    fn default() -> Self {
        OrdersSection {
            bins: 1,
            items_per_bin: 40,
        }
    }
}

/// The simulated peripherals of `cameras.source = "sim"`: which generated items the simulated
/// conveyor brings (one sequence per bin of `orders`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    #[serde(default = "default_dataset")]
    pub dataset: String,
    #[serde(default)]
    pub seed: u64,
}

fn default_dataset() -> String {
    "data1".into()
}

impl Default for SimSection {
    fn default() -> Self {
        SimSection {
            dataset: default_dataset(),
            seed: 0,
        }
    }
}

/// `cell.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    pub calibration: PathBuf,
    /// The binary cycle log of the run (none if absent).
    #[serde(default)]
    pub log: Option<PathBuf>,
    pub robot: RobotSection,
    pub cameras: CameraSection,
    #[serde(default)]
    pub planner: PlannerSection,
    #[serde(default)]
    pub orders: OrdersSection,
    #[serde(default)]
    pub sim: SimSection,
    #[serde(default)]
    pub realtime: RealtimeSection,
    #[serde(default)]
    pub status: StatusSection,
    pub controller: ControllerConfig,
}

/// `[status]`: the read-only status page and metrics (`cell run`'s `--status`). Absent or
/// without `listen`: nothing listens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct StatusSection {
    /// Address to serve on, e.g. "127.0.0.1:8080" (another interface only when named here).
    #[serde(default)]
    pub listen: Option<std::net::SocketAddr>,
}

/// `[realtime]`: how the control thread is scheduled on the cell PC (applied by
/// `drivers::realtime`). Absent: nothing is changed. A setting the process is not allowed is
/// reported once and the cell runs on without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// SCHED_FIFO priority of the control thread, 1-99 (none: the normal policy).
    #[serde(default)]
    pub priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page of the process is paged out.
    #[serde(default)]
    pub lock_memory: bool,
    /// Pin the control thread to this CPU.
    #[serde(default)]
    pub cpu: Option<usize>,
}

impl RealtimeSection {
    /// The field that is wrong and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if let Some(p) = self.priority {
            if !(1..=99).contains(&p) {
                return Err((
                    "realtime.priority",
                    format!("{p}: SCHED_FIFO priorities are 1 to 99"),
                ));
            }
        }
        if let Some(cpu) = self.cpu {
            let n = std::thread::available_parallelism().map_or(1, |n| n.get());
            if cpu >= n {
                return Err((
                    "realtime.cpu",
                    format!("{cpu}: this machine has CPUs 0 to {}", n - 1),
                ));
            }
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.priority.is_none() && !self.lock_memory && self.cpu.is_none()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CellConfigError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: [controller] {source}")]
    Controller { path: String, source: ConfigError },
    #[error("{path}: config field `{field}`: {why}")]
    Field {
        path: String,
        field: &'static str,
        why: String,
    },
    #[error("{path}: calibration {calibration}: {message}")]
    Calibration {
        path: String,
        calibration: String,
        message: String,
    },
}

impl CellConfig {
    /// Parses and validates (everything but the calibration file).
    pub fn from_toml_str(text: &str, path: &str) -> Result<CellConfig, CellConfigError> {
        let cfg: CellConfig = toml::from_str(text).map_err(|e| CellConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        let field = |field: &'static str, why: &str| CellConfigError::Field {
            path: path.to_string(),
            field,
            why: why.to_string(),
        };
        cfg.controller
            .validate()
            .map_err(|source| CellConfigError::Controller {
                path: path.to_string(),
                source,
            })?;
        if let Err((name, why)) = cfg.realtime.validate() {
            return Err(CellConfigError::Field {
                path: path.to_string(),
                field: name,
                why,
            });
        }
        if cfg.robot.host.parse::<std::net::IpAddr>().is_err() {
            return Err(field("robot.host", "must be an IP address"));
        }
        for (name, port) in [
            ("robot.rtde_port", cfg.robot.rtde_port),
            ("robot.script_port", cfg.robot.script_port),
            ("robot.dashboard_port", cfg.robot.dashboard_port),
        ] {
            if port == 0 {
                return Err(field(name, "must not be 0"));
            }
        }
        if cfg
            .planner
            .unpack
            .parse::<planner::mdp::UnpackRule>()
            .is_err()
        {
            return Err(field("planner.unpack", "none, random or greedy"));
        }
        let pun = planner::pun::is_policy(&cfg.planner.policy);
        if !pun && planner::heuristics::by_name(&cfg.planner.policy, 0, 1).is_none() {
            return Err(field(
                "planner.policy",
                "not a known heuristic nor pun | pun-search | pun-random-unpack | pun-pack-only",
            ));
        }
        if !pun && (cfg.planner.model.is_some() || cfg.planner.quantized) {
            return Err(field(
                "planner.model",
                "a model (and quantized) is for a PUN policy only",
            ));
        }
        if let Some(m) = cfg.planner.swap_margin {
            if !(m.is_finite() && m >= 0.0) {
                return Err(field("planner.swap_margin", "a finite number ≥ 0"));
            }
            if cfg.planner.policy != planner::pun::SEARCH_POLICY || !cfg.planner.swaps {
                return Err(field(
                    "planner.swap_margin",
                    "is for policy \"pun-search\" with swaps",
                ));
            }
        }
        if let Some(c) = cfg.planner.unpack_cost {
            if !(c.is_finite() && c >= 0.0) {
                return Err(field("planner.unpack_cost", "a finite number ≥ 0"));
            }
            if cfg.planner.policy != planner::pun::SEARCH_POLICY {
                return Err(field("planner.unpack_cost", "is for policy \"pun-search\""));
            }
        }
        if let Some(v) = cfg.planner.views {
            if ![1, 2, 4, 8].contains(&v) {
                return Err(field("planner.views", "1, 2, 4 or 8"));
            }
            if planner::pun::UnpackMode::of_policy(&cfg.planner.policy).is_none() {
                return Err(field(
                    "planner.views",
                    "is for the network alone (pun, pun-random-unpack, pun-pack-only)",
                ));
            }
        }
        if let Some(m) = cfg.planner.unpack_margin {
            if !(m.is_finite() && m >= 0.0) {
                return Err(field("planner.unpack_margin", "a finite number ≥ 0"));
            }
            if planner::pun::UnpackMode::of_policy(&cfg.planner.policy)
                != Some(planner::pun::UnpackMode::Learned)
            {
                return Err(field(
                    "planner.unpack_margin",
                    "is for the network alone with its unpack branch (pun)",
                ));
            }
        }
        if cfg.orders.bins == 0 {
            return Err(field("orders.bins", "must be ≥ 1"));
        }
        if cfg.orders.items_per_bin == 0
            || cfg.orders.items_per_bin as usize > crate::ledger::MAX_ITEMS
        {
            return Err(field("orders.items_per_bin", "must be in 1..=256"));
        }
        if cfg.cameras.bin_serial.is_empty() {
            return Err(field("cameras.bin_serial", "must not be empty"));
        }
        if cfg.cameras.conveyor_serial.is_empty()
            || cfg.cameras.conveyor_serial == cfg.cameras.bin_serial
        {
            return Err(field(
                "cameras.conveyor_serial",
                "must be set and differ from the bin camera's",
            ));
        }
        Ok(cfg)
    }

    /// Loads the file and checks that its calibration loads and fits the bin.
    pub fn load(path: &Path) -> Result<CellConfig, CellConfigError> {
        Self::load_with_calibration(path).map(|(c, _)| c)
    }

    /// [`CellConfig::load`], also returning the calibration it names.
    pub fn load_with_calibration(
        path: &Path,
    ) -> Result<(CellConfig, calibration::CalibrationFile), CellConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CellConfigError::Io {
            path: p.clone(),
            source,
        })?;
        let cfg = CellConfig::from_toml_str(&text, &p)?;
        let cal_path = if cfg.calibration.is_relative() {
            path.parent()
                .unwrap_or(Path::new("."))
                .join(&cfg.calibration)
        } else {
            cfg.calibration.clone()
        };
        let cal_err = |message: String| CellConfigError::Calibration {
            path: p.clone(),
            calibration: cal_path.display().to_string(),
            message,
        };
        let cal =
            calibration::CalibrationFile::load(&cal_path).map_err(|e| cal_err(e.to_string()))?;
        let b = cfg.controller.geometry.bin;
        let cells = cal.bin.size_cells;
        if [b.l as u32, b.w as u32, b.h as u32]
            != [cells[0] as u32, cells[1] as u32, cells[2] as u32]
        {
            return Err(cal_err(format!(
                "bin is {cells:?} cells but controller.geometry.bin is {}×{}×{}",
                b.l, b.w, b.h
            )));
        }
        if (cal.grid_unit_m - cfg.controller.geometry.grid_m).abs() > 1e-9 {
            return Err(cal_err(format!(
                "grid unit {} m but controller.geometry.grid_m is {} m",
                cal.grid_unit_m, cfg.controller.geometry.grid_m
            )));
        }
        Ok((cfg, cal))
    }

    /// A relative `log` path is taken from the config file's folder.
    pub fn log_path(&self, config_path: &Path) -> Option<PathBuf> {
        self.log.as_ref().map(|l| relative_to(config_path, l))
    }

    /// `planner.model`, a relative path taken from the config file's directory.
    pub fn model_path(&self, config_path: &Path) -> Option<PathBuf> {
        self.planner
            .model
            .as_ref()
            .map(|m| relative_to(config_path, m))
    }
}

fn relative_to(config_path: &Path, p: &Path) -> PathBuf {
    if p.is_relative() {
        config_path.parent().unwrap_or(Path::new(".")).join(p)
    } else {
        p.to_path_buf()
    }
}
