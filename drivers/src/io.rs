//! The cell's digital IO on the UR controller's standard digital inputs and outputs.
//!
//! | signal | controller bit |
//! |---|---|
//! | suction valve | standard digital output 0 |
//! | conveyor run | standard digital output 1 |
//! | vacuum sensor (vacuum reached) | standard digital input 0 |
//! | photo-eye (item at pick position) | standard digital input 1 |
//!
//! Outputs are written through RTDE `standard_digital_output_mask` / `standard_digital_output`.

use crate::rtde::{InputValues, RobotState};

/// Standard digital output driving the suction valve.
pub const SUCTION_OUTPUT: u8 = 0;
/// Standard digital output running the conveyor.
pub const CONVEYOR_OUTPUT: u8 = 1;
/// Standard digital input of the vacuum sensor.
pub const VACUUM_INPUT: u8 = 0;
/// Standard digital input of the photo-eye.
pub const PHOTO_EYE_INPUT: u8 = 1;

/// Sets (or clears) standard digital output `bit` in the next input package.
pub fn set_output(values: &mut InputValues, bit: u8, on: bool) {
    let m = 1u8 << (bit & 7);
    values.standard_digital_output_mask |= m;
    if on {
        values.standard_digital_output |= m;
    } else {
        values.standard_digital_output &= !m;
    }
}

/// The cell's inputs decoded from a robot state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CellInputs {
    pub vacuum: bool,
    pub photo_eye: bool,
    pub suction_on: bool,
    pub conveyor_on: bool,
}

impl CellInputs {
    pub fn from_state(s: &RobotState) -> Self {
        CellInputs {
            vacuum: s.digital_input(u32::from(VACUUM_INPUT)),
            photo_eye: s.digital_input(u32::from(PHOTO_EYE_INPUT)),
            suction_on: s.digital_output(u32::from(SUCTION_OUTPUT)),
            conveyor_on: s.digital_output(u32::from(CONVEYOR_OUTPUT)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_bits_set_and_clear_under_the_mask() {
        let mut v = InputValues::default();
        set_output(&mut v, SUCTION_OUTPUT, true);
        set_output(&mut v, CONVEYOR_OUTPUT, true);
        assert_eq!(
            (v.standard_digital_output_mask, v.standard_digital_output),
            (0b11, 0b11)
        );
        set_output(&mut v, SUCTION_OUTPUT, false);
        assert_eq!(
            (v.standard_digital_output_mask, v.standard_digital_output),
            (0b11, 0b10)
        );
        let s = RobotState {
            actual_digital_input_bits: 0b10,
            actual_digital_output_bits: 0b1,
            ..Default::default()
        };
        let c = CellInputs::from_state(&s);
        assert!(!c.vacuum && c.photo_eye && c.suction_on && !c.conveyor_on);
    }
}
