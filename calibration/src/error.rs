//! Typed errors of the calibration crate.

use thiserror::Error;

/// Errors of the calibration file and of the solvers.
#[derive(Debug, Error)]
pub enum CalibError {
    #[error("calibration field `{field}` {reason}")]
    InvalidField { field: String, reason: String },
    #[error("cannot parse calibration file: {0}")]
    Parse(String),
    #[error("unsupported calibration file version {found} (this build reads version {expected})")]
    UnsupportedVersion { found: u32, expected: u32 },
    #[error("cannot read or write {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("need at least {needed} point pairs, got {got}")]
    TooFewPoints { needed: usize, got: usize },
    #[error("point pairs are degenerate (collinear or coincident): {0}")]
    Degenerate(String),
    #[error("point lists differ in length: {0} vs {1}")]
    LengthMismatch(usize, usize),
    #[error("RANSAC found only {inliers} inliers of {total} (need {needed})")]
    TooFewInliers {
        inliers: usize,
        total: usize,
        needed: usize,
    },
}

/// `Ok` if `v` is finite, else the error naming `field`.
pub(crate) fn check_finite(field: &str, v: f64) -> Result<(), CalibError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(CalibError::InvalidField {
            field: field.to_string(),
            reason: format!("must be finite, got {v}"),
        })
    }
}
