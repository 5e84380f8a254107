//! The parts of the `cell` binary that stand on their own and are tested from outside: the
//! bin pictures and animations ([`pictures`]), the charts ([`plotting`]) and the live status
//! page ([`status`]).

pub mod pictures;
pub mod plotting;
pub mod status;
