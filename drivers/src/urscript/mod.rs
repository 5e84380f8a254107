//! Our URScript control program and both sides of its register protocol.
//!
//! - [`protocol`]: register numbers, command and state codes.
//! - [`program`]: the program text, generated from typed parameters.
//! - [`sender`]: sends the program to the robot's script port.
//! - [`host`]: the host side, a tick-driven state machine the control loop calls once per
//!   RTDE package.

pub mod host;
pub mod program;
pub mod protocol;
pub mod sender;

pub use host::{AbortReason, HostEvent, HostProtocol, Request};
pub use program::ProgramParams;
pub use sender::{send_program, ScriptError};
