//! The hardware seam: the control loop sees the cell only through these traits. `drivers`
//! implements them for the real UR5, D435i cameras and IO; `sim_hw::cell` for the simulated
//! cell. Implementations do their I/O and decoding outside the control step and hand over
//! fixed-size values; none of these calls may block for longer than one control period.

use crate::io::{BinObs, CellSignals, ItemObs, Outputs, RobotInputs};

/// The robot: one state packet per tick in, motion commands and IO out.
pub trait RobotLink {
    /// Reads this tick's state packet (waits for it: the robot paces the loop). Sets
    /// `fresh = false` when none came in time and `link_up = false` when disconnected.
    fn read_state(&mut self, tick: u64, out: &mut RobotInputs);
    /// Writes the tick's outputs (motion command, heartbeat) in the next input packet.
    fn write_command(&mut self, out: &Outputs);
}

/// A depth camera looking into the bin, giving fused heightmaps.
pub trait BinCamera {
    /// The newest heightmap frame if one arrived since the last call (latest value wins).
    fn poll_bin(&mut self, tick: u64) -> Option<BinObs>;
}

/// The depth camera over the conveyor's pick position, measuring items.
pub trait ConveyorCamera {
    fn poll_item(&mut self, tick: u64) -> Option<ItemObs>;
}

/// The conveyor drive (the photo-eye comes in with the robot's digital inputs).
pub trait Conveyor {
    fn set_running(&mut self, on: bool);
}

/// The suction valve (the vacuum sensor comes in with the robot's digital inputs).
pub trait Suction {
    fn set_suction(&mut self, on: bool);
}

/// The operator panel and the bin exchange.
pub trait CellPanel {
    fn signals(&mut self, tick: u64) -> CellSignals;
    fn set_exchange_request(&mut self, on: bool);
}

/// Everything a cell has.
pub trait Hardware:
    RobotLink + BinCamera + ConveyorCamera + Conveyor + Suction + CellPanel
{
}
impl<T: RobotLink + BinCamera + ConveyorCamera + Conveyor + Suction + CellPanel> Hardware for T {}
