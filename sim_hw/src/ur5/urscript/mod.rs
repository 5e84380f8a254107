//! The URScript the simulated controller runs: the subset our program uses, compiled and
//! scheduled as strictly as UR's controller does it, so the program text the cell sends is
//! what every simulated-cell test executes.

pub mod builtins;
pub mod interp;
pub mod parse;

pub use interp::{Interp, Machine, MoveKind, RuntimeError, Status, Target, Value};
pub use parse::{compile, CompileError, Program};

#[cfg(test)]
mod tests;
