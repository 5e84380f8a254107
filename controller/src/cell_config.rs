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
}

fn default_rtde_port() -> u16 {
    30004
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    pub bin_serial: String,
    pub conveyor_serial: String,
}

/// `cell.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    pub calibration: PathBuf,
    pub robot: RobotSection,
    pub cameras: CameraSection,
    pub controller: ControllerConfig,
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
        if cfg.robot.host.parse::<std::net::IpAddr>().is_err() {
            return Err(field("robot.host", "must be an IP address"));
        }
        if cfg.robot.rtde_port == 0 {
            return Err(field("robot.rtde_port", "must not be 0"));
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
        Ok(cfg)
    }
}
