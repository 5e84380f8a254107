//! RTDE (Real-Time Data Exchange), protocol version 2: the codec and a blocking client.
//!
//! - [`field`]: field types and values.
//! - [`package`]: every package type in both directions.
//! - [`names`]: the controller's field dictionary.
//! - [`recipe`]: recipes declared in code, [`RobotState`], [`InputValues`] and the layouts that
//!   decode and encode them without allocating.
//! - [`client`]: [`RtdeClient`] over `socket2`.

pub mod client;
pub mod field;
pub mod names;
pub mod package;
pub mod recipe;

pub use client::{ClientConfig, InputRecipe, RtdeClient};
pub use field::{FieldType, Value};
pub use package::{kind, ControllerVersion, Direction, MessageLevel, Package};
pub use recipe::{
    FieldSpec, InputLayout, InputValues, OutputLayout, RobotState, HOST_INPUT_RECIPE,
    ROBOT_STATE_RECIPE,
};

/// Everything that can go wrong speaking RTDE.
#[derive(Debug, thiserror::Error)]
pub enum RtdeError {
    #[error("package truncated")]
    Truncated,
    #[error("package declares an impossible size {0}")]
    BadSize(usize),
    #[error("{0} bytes after the end of the package")]
    TrailingBytes(usize),
    #[error("unknown package type {0:#04x}")]
    UnknownPackageType(u8),
    #[error("invalid {0}: {1}")]
    BadField(&'static str, u32),
    #[error("text is not UTF-8")]
    NotUtf8,
    #[error("package or string too long")]
    TooLong,
    #[error("buffer too small: {needed} bytes needed")]
    BufferTooSmall { needed: usize },
    #[error("data package for unexpected recipe {0}")]
    UnexpectedRecipe(u8),
    #[error("data package payload is {got} bytes, recipe needs {expected}")]
    PayloadLength { expected: usize, got: usize },
    #[error("controller does not know field `{0}` (NOT_FOUND)")]
    NotFound(String),
    #[error("input `{0}` is owned by another client (IN_USE)")]
    InUse(String),
    #[error("field `{name}`: recipe declares {declared}, controller reports {reported}")]
    TypeMismatch {
        name: String,
        declared: &'static str,
        reported: String,
    },
    #[error("controller answered {got} types for {expected} fields")]
    FieldCount { expected: usize, got: usize },
    #[error("controller refused the setup (recipe id 0)")]
    SetupRefused,
    #[error("{asked} Hz asked of a controller of major version {major}, which serves RTDE at up to {max} Hz (CB3: 125 Hz, e-Series: 500 Hz); lengthen the control period")]
    FrequencyTooHigh { asked: f64, max: f64, major: u32 },
    #[error("controller refused protocol version {0}")]
    VersionRefused(u16),
    #[error("controller refused {0}")]
    Refused(&'static str),
    #[error("expected a reply of type {expected:?}, got {got:?}")]
    UnexpectedReply { expected: char, got: char },
    #[error("connection closed by the controller")]
    Disconnected,
    #[error("no package within the read timeout")]
    Timeout,
    #[error("socket error: {0}")]
    Io(#[from] std::io::Error),
}
