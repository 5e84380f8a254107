//! Output fields of the simulated controller: every name of the RTDE dictionary, mapped once
//! per recipe onto the value it reads from [`Robot`].

use drivers::rtde::names::output_field_type;
use drivers::rtde::{FieldType, Value};

use super::robot::{robot_mode, Robot};

/// Where an output field's value comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutField {
    Timestamp,
    ActualQ,
    ActualQd,
    TargetQ,
    TargetQd,
    ActualTcpPose,
    ActualTcpSpeed,
    TargetTcpPose,
    TargetTcpSpeed,
    DigitalInputs,
    DigitalOutputs,
    JointTemperatures,
    ExecutionTime,
    RobotMode,
    JointMode,
    SafetyMode,
    Accelerometer,
    SpeedScaling,
    TargetSpeedFraction,
    MainVoltage,
    RobotVoltage,
    RobotCurrent,
    JointVoltage,
    RuntimeState,
    RobotStatusBits,
    SafetyStatusBits,
    OutputInt(u8),
    OutputDouble(u8),
    InputInt(u8),
    InputDouble(u8),
    /// Known to the dictionary, simulated as zero.
    Zero(FieldType),
}

fn register(name: &str, prefix: &str) -> Option<u8> {
    let n: u8 = name.strip_prefix(prefix)?.parse().ok()?;
    (n < 48).then_some(n)
}

/// The field for `name` with its wire type, or `None` (`NOT_FOUND`).
pub fn out_field(name: &str) -> Option<(OutField, FieldType)> {
    let ty = output_field_type(name)?;
    let f = match name {
        "timestamp" => OutField::Timestamp,
        "actual_q" => OutField::ActualQ,
        "actual_qd" => OutField::ActualQd,
        "target_q" => OutField::TargetQ,
        "target_qd" => OutField::TargetQd,
        "actual_TCP_pose" => OutField::ActualTcpPose,
        "actual_TCP_speed" => OutField::ActualTcpSpeed,
        "target_TCP_pose" => OutField::TargetTcpPose,
        "target_TCP_speed" => OutField::TargetTcpSpeed,
        "actual_digital_input_bits" => OutField::DigitalInputs,
        "actual_digital_output_bits" => OutField::DigitalOutputs,
        "joint_temperatures" => OutField::JointTemperatures,
        "actual_execution_time" => OutField::ExecutionTime,
        "robot_mode" => OutField::RobotMode,
        "joint_mode" => OutField::JointMode,
        "safety_mode" | "safety_status" => OutField::SafetyMode,
        "actual_tool_accelerometer" => OutField::Accelerometer,
        "speed_scaling" => OutField::SpeedScaling,
        "target_speed_fraction" => OutField::TargetSpeedFraction,
        "actual_main_voltage" => OutField::MainVoltage,
        "actual_robot_voltage" => OutField::RobotVoltage,
        "actual_robot_current" => OutField::RobotCurrent,
        "actual_joint_voltage" => OutField::JointVoltage,
        "runtime_state" => OutField::RuntimeState,
        "robot_status_bits" => OutField::RobotStatusBits,
        "safety_status_bits" => OutField::SafetyStatusBits,
        n => {
            if let Some(i) = register(n, "output_int_register_") {
                OutField::OutputInt(i)
            } else if let Some(i) = register(n, "output_double_register_") {
                OutField::OutputDouble(i)
            } else if let Some(i) = register(n, "input_int_register_") {
                OutField::InputInt(i)
            } else if let Some(i) = register(n, "input_double_register_") {
                OutField::InputDouble(i)
            } else {
                OutField::Zero(ty)
            }
        }
    };
    Some((f, ty))
}

/// The current value of `f`.
pub fn value(r: &Robot, f: OutField) -> Value {
    let running = r.robot_mode == robot_mode::RUNNING;
    match f {
        OutField::Timestamp => Value::Double(r.time),
        OutField::ActualQ | OutField::TargetQ => Value::Vector6d(r.q),
        OutField::ActualQd | OutField::TargetQd => Value::Vector6d(r.qd),
        OutField::ActualTcpPose | OutField::TargetTcpPose => Value::Vector6d(r.tcp_pose),
        OutField::ActualTcpSpeed | OutField::TargetTcpSpeed => Value::Vector6d(r.tcp_speed),
        OutField::DigitalInputs => Value::Uint64(u64::from(r.digital_inputs)),
        OutField::DigitalOutputs => Value::Uint64(
            u64::from(r.digital_outputs)
                | (u64::from(r.configurable_outputs) << 8)
                | (u64::from(r.tool_outputs & 0b11) << 16),
        ),
        OutField::JointTemperatures => Value::Vector6d([31.5; 6]),
        OutField::ExecutionTime => Value::Double(0.2),
        OutField::RobotMode => Value::Int32(r.robot_mode),
        // 253 running, 245 idle, 236 power off.
        OutField::JointMode => Value::Vector6Int32(
            [match r.robot_mode {
                robot_mode::RUNNING => 253,
                robot_mode::IDLE | robot_mode::POWER_ON => 245,
                _ => 236,
            }; 6],
        ),
        OutField::SafetyMode => Value::Int32(r.safety_mode),
        OutField::Accelerometer => Value::Vector3d([0.0, 0.0, 9.81]),
        OutField::SpeedScaling => Value::Double(if running { r.speed_slider } else { 0.0 }),
        OutField::TargetSpeedFraction => Value::Double(r.speed_slider),
        OutField::MainVoltage => Value::Double(48.0),
        OutField::RobotVoltage => Value::Double(if r.robot_mode >= robot_mode::POWER_ON {
            48.0
        } else {
            0.0
        }),
        OutField::RobotCurrent => Value::Double(if running { 0.6 } else { 0.0 }),
        OutField::JointVoltage => Value::Vector6d([if running { 47.8 } else { 0.0 }; 6]),
        OutField::RuntimeState => Value::Uint32(r.runtime_state),
        OutField::RobotStatusBits => Value::Uint32(r.robot_status_bits()),
        OutField::SafetyStatusBits => Value::Uint32(r.safety_status_bits()),
        OutField::OutputInt(i) => Value::Int32(r.output_int[usize::from(i)]),
        OutField::OutputDouble(i) => Value::Double(r.output_double[usize::from(i)]),
        OutField::InputInt(i) => Value::Int32(r.inputs.int_registers[usize::from(i)]),
        OutField::InputDouble(i) => Value::Double(r.inputs.double_registers[usize::from(i)]),
        OutField::Zero(t) => Value::zero(t),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::rtde::names::UR_RTDE_RECEIVE_OUTPUTS;

    #[test]
    fn every_ur_rtde_output_has_a_field_with_its_type() {
        for n in UR_RTDE_RECEIVE_OUTPUTS {
            let (_, ty) = out_field(n).unwrap_or_else(|| panic!("{n}"));
            assert_eq!(Some(ty), output_field_type(n));
        }
        assert_eq!(out_field("actual_q").map(|f| f.0), Some(OutField::ActualQ));
        assert_eq!(
            out_field("output_int_register_25").map(|f| f.0),
            Some(OutField::OutputInt(25))
        );
        assert!(out_field("bogus").is_none());
    }

    #[test]
    fn values_have_the_declared_types() {
        let r = Robot::new([0.0; 6], Default::default(), true);
        for n in UR_RTDE_RECEIVE_OUTPUTS {
            let (f, ty) = out_field(n).unwrap_or_else(|| panic!("{n}"));
            assert_eq!(value(&r, f).field_type(), ty, "{n}");
        }
    }
}
