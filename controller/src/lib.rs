//! The control loop of the packing cell.
//!
//! * [`step::Controller::step`] is one control step, `(state, inputs) → (state, outputs)`: no
//!   wall clock, no lock, no unseeded randomness, no allocation after start-up.
//! * [`camera`] is what every cell's cameras hand the loop (heightmap and item, newest first).
//! * [`hw`] holds the hardware traits the simulated and the real cell implement, and
//!   [`runner`] the control thread that reads them, steps, writes them and logs.
//! * [`interlock`] names every reason the cell stops safely; [`ledger`] tracks every item.
//! * [`planner_thread`] and [`logger`] are the two helper threads; [`online_bin`] is the
//!   planner's model of the bin, fed item by item and reconciled with the bin camera; [`record`] is the binary
//!   cycle log and its reader; [`replay`] re-runs a log and checks every output.

pub mod camera;
pub mod cell_config;
pub mod config;
pub mod hw;
pub mod interlock;
pub mod io;
pub mod ledger;
pub mod logger;
pub mod online_bin;
pub mod planner_thread;
pub mod record;
pub mod replay;
pub mod runner;
pub mod step;
pub mod ur;

pub use config::{CellGeometry, ConfigError, ControllerConfig, Zone};
pub use interlock::Interlock;
pub use io::{Decision, DecisionKind, Inputs, LinkEvent, MotionCommand, Outputs, RobotInputs};
pub use ledger::{ItemLocation, Ledger};
pub use step::{Controller, Phase};
