//! The controller's field dictionary: the type of every output and input name we know.
//!
//! Types follow the RTDE guide; the simulated controller answers setups from these tables, and
//! the client checks declared recipes against the controller's answer.

use super::field::FieldType::{self, *};

/// Register numbers 0..=47 for `*_register_N` names.
fn register_index(name: &str, prefix: &str) -> Option<usize> {
    let n: usize = name.strip_prefix(prefix)?.parse().ok()?;
    (n < 48).then_some(n)
}

/// The type of an output field, or `None` when the controller does not know it (`NOT_FOUND`).
pub fn output_field_type(name: &str) -> Option<FieldType> {
    if register_index(name, "output_int_register_").is_some()
        || register_index(name, "input_int_register_").is_some()
    {
        return Some(Int32);
    }
    if register_index(name, "output_double_register_").is_some()
        || register_index(name, "input_double_register_").is_some()
    {
        return Some(Double);
    }
    for prefix in ["output_bit_register_", "input_bit_register_"] {
        if let Some(n) = name
            .strip_prefix(prefix)
            .and_then(|n| n.parse::<u32>().ok())
        {
            return (64..128).contains(&n).then_some(Bool);
        }
    }
    Some(match name {
        "timestamp"
        | "actual_execution_time"
        | "speed_scaling"
        | "target_speed_fraction"
        | "actual_momentum"
        | "actual_main_voltage"
        | "actual_robot_voltage"
        | "actual_robot_current"
        | "standard_analog_input0"
        | "standard_analog_input1"
        | "standard_analog_output0"
        | "standard_analog_output1"
        | "io_current"
        | "euromap67_24V_voltage"
        | "euromap67_24V_current"
        | "tool_analog_input0"
        | "tool_analog_input1"
        | "tool_output_current"
        | "tool_temperature"
        | "tcp_force_scalar"
        | "payload"
        | "joint_position_deviation_ratio"
        | "collision_detection_ratio"
        | "target_speed_fraction_limit" => Double,
        "target_q"
        | "target_qd"
        | "target_qdd"
        | "target_current"
        | "target_moment"
        | "actual_q"
        | "actual_qd"
        | "actual_current"
        | "actual_current_window"
        | "joint_control_output"
        | "actual_TCP_pose"
        | "actual_TCP_speed"
        | "actual_TCP_force"
        | "target_TCP_pose"
        | "target_TCP_speed"
        | "joint_temperatures"
        | "actual_joint_voltage"
        | "ft_raw_wrench"
        | "payload_inertia"
        | "actual_current_as_torque" => Vector6d,
        "actual_tool_accelerometer" | "elbow_position" | "elbow_velocity" | "payload_cog" => {
            Vector3d
        }
        "joint_mode" => Vector6Int32,
        "robot_mode" | "safety_mode" | "safety_status" | "tool_output_voltage" => Int32,
        "runtime_state"
        | "robot_status_bits"
        | "safety_status_bits"
        | "analog_io_types"
        | "euromap67_input_bits"
        | "euromap67_output_bits"
        | "tool_mode"
        | "tool_analog_input_types"
        | "output_bit_registers0_to_31"
        | "output_bit_registers32_to_63"
        | "input_bit_registers0_to_31"
        | "input_bit_registers32_to_63"
        | "script_control_line"
        | "time_scale_source" => Uint32,
        "actual_digital_input_bits" | "actual_digital_output_bits" => Uint64,
        "tool_output_mode" | "tool_digital_output0_mode" | "tool_digital_output1_mode" => Uint8,
        _ => return None,
    })
}

/// The type of an input field, or `None` when unknown (`NOT_FOUND`).
pub fn input_field_type(name: &str) -> Option<FieldType> {
    if register_index(name, "input_int_register_").is_some() {
        return Some(Int32);
    }
    if register_index(name, "input_double_register_").is_some() {
        return Some(Double);
    }
    if let Some(n) = name
        .strip_prefix("input_bit_register_")
        .and_then(|n| n.parse::<u32>().ok())
    {
        return (64..128).contains(&n).then_some(Bool);
    }
    Some(match name {
        "standard_digital_output_mask"
        | "standard_digital_output"
        | "configurable_digital_output_mask"
        | "configurable_digital_output"
        | "tool_digital_output_mask"
        | "tool_digital_output"
        | "standard_analog_output_mask"
        | "standard_analog_output_type" => Uint8,
        "speed_slider_mask" | "input_bit_registers0_to_31" | "input_bit_registers32_to_63" => {
            Uint32
        }
        "speed_slider_fraction" | "standard_analog_output_0" | "standard_analog_output_1" => Double,
        "external_force_torque" => Vector6d,
        _ => return None,
    })
}

/// The output names `ur-rtde`'s `RTDEReceiveInterface` asks for with an empty variable list.
pub const UR_RTDE_RECEIVE_OUTPUTS: [&str; 58] = [
    "timestamp",
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "actual_digital_input_bits",
    "joint_temperatures",
    "actual_execution_time",
    "robot_mode",
    "joint_mode",
    "safety_mode",
    "actual_tool_accelerometer",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "actual_joint_voltage",
    "actual_digital_output_bits",
    "runtime_state",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "robot_status_bits",
    "safety_status_bits",
    "ft_raw_wrench",
    "payload",
    "payload_cog",
    "payload_inertia",
    "output_int_register_2",
    "output_int_register_12",
    "output_int_register_13",
    "output_int_register_14",
    "output_int_register_15",
    "output_int_register_16",
    "output_int_register_17",
    "output_int_register_18",
    "output_int_register_19",
    "output_double_register_12",
    "output_double_register_13",
    "output_double_register_14",
    "output_double_register_15",
    "output_double_register_16",
    "output_double_register_17",
    "output_double_register_18",
    "output_double_register_19",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_types() {
        assert_eq!(output_field_type("actual_q"), Some(Vector6d));
        assert_eq!(output_field_type("joint_mode"), Some(Vector6Int32));
        assert_eq!(output_field_type("output_int_register_24"), Some(Int32));
        assert_eq!(output_field_type("output_double_register_47"), Some(Double));
        assert_eq!(output_field_type("output_double_register_48"), None);
        assert_eq!(output_field_type("output_bit_register_64"), Some(Bool));
        assert_eq!(output_field_type("output_bit_register_3"), None);
        assert_eq!(output_field_type("nonsense"), None);
        assert_eq!(input_field_type("standard_digital_output"), Some(Uint8));
        assert_eq!(input_field_type("speed_slider_mask"), Some(Uint32));
        assert_eq!(input_field_type("actual_q"), None);
    }

    #[test]
    fn every_ur_rtde_output_is_known() {
        for n in UR_RTDE_RECEIVE_OUTPUTS {
            assert!(output_field_type(n).is_some(), "{n}");
        }
    }
}
