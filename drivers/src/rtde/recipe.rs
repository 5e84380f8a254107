//! Recipes declared in code, the fixed robot-state struct they decode into, and the input
//! values they encode from. Layouts are built once at setup; decoding and encoding through them
//! never allocates.

use super::field::{be_f64, be_u32, be_u64, FieldType};
use super::package::{write_header, HEADER_LEN};
use super::{kind, RtdeError};

/// One field of a recipe: its name and the type we expect the controller to report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldSpec {
    pub name: &'static str,
    pub ty: FieldType,
}

impl FieldSpec {
    pub const fn new(name: &'static str, ty: FieldType) -> Self {
        FieldSpec { name, ty }
    }
}

/// First register number of the range reserved for external RTDE clients.
pub const UPPER_REGISTER_BASE: usize = 24;
/// Registers in the upper range (24..=47).
pub const UPPER_REGISTERS: usize = 24;

/// The robot's state as one fixed struct, filled from whichever fields the output recipe has.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotState {
    /// Seconds since the controller started.
    pub timestamp: f64,
    pub actual_q: [f64; 6],
    pub target_q: [f64; 6],
    pub actual_qd: [f64; 6],
    /// x, y, z in metres, then a rotation vector in radians.
    pub actual_tcp_pose: [f64; 6],
    pub actual_tcp_speed: [f64; 6],
    pub target_tcp_pose: [f64; 6],
    pub actual_digital_input_bits: u64,
    pub actual_digital_output_bits: u64,
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub safety_status_bits: u32,
    pub runtime_state: u32,
    pub speed_scaling: f64,
    /// `output_int_register_24..=47`.
    pub output_int_registers: [i32; UPPER_REGISTERS],
    /// `output_double_register_24..=47`.
    pub output_double_registers: [f64; UPPER_REGISTERS],
}

impl RobotState {
    /// `output_int_register_n` for n in 24..=47 (0 otherwise).
    pub fn output_int_register(&self, n: usize) -> i32 {
        n.checked_sub(UPPER_REGISTER_BASE)
            .and_then(|i| self.output_int_registers.get(i).copied())
            .unwrap_or(0)
    }

    /// Whether standard digital input `bit` (0..=7) is high.
    pub fn digital_input(&self, bit: u32) -> bool {
        bit < 64 && self.actual_digital_input_bits & (1 << bit) != 0
    }

    /// Whether standard digital output `bit` (0..=7) is high.
    pub fn digital_output(&self, bit: u32) -> bool {
        bit < 64 && self.actual_digital_output_bits & (1 << bit) != 0
    }
}

/// Where a decoded output field goes in [`RobotState`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StateSlot {
    Timestamp,
    ActualQ,
    TargetQ,
    ActualQd,
    ActualTcpPose,
    ActualTcpSpeed,
    TargetTcpPose,
    DigitalInputs,
    DigitalOutputs,
    RobotMode,
    SafetyMode,
    SafetyStatusBits,
    RuntimeState,
    SpeedScaling,
    IntRegister(u8),
    DoubleRegister(u8),
    /// A field the state struct does not hold; its bytes are skipped.
    Skip,
}

fn upper_register(name: &str, prefix: &str) -> Option<u8> {
    let n: usize = name.strip_prefix(prefix)?.parse().ok()?;
    let i = n.checked_sub(UPPER_REGISTER_BASE)?;
    (i < UPPER_REGISTERS).then_some(i as u8)
}

fn state_slot(spec: &FieldSpec) -> StateSlot {
    use FieldType::*;
    let slot = match spec.name {
        "timestamp" => StateSlot::Timestamp,
        "actual_q" => StateSlot::ActualQ,
        "target_q" => StateSlot::TargetQ,
        "actual_qd" => StateSlot::ActualQd,
        "actual_TCP_pose" => StateSlot::ActualTcpPose,
        "actual_TCP_speed" => StateSlot::ActualTcpSpeed,
        "target_TCP_pose" => StateSlot::TargetTcpPose,
        "actual_digital_input_bits" => StateSlot::DigitalInputs,
        "actual_digital_output_bits" => StateSlot::DigitalOutputs,
        "robot_mode" => StateSlot::RobotMode,
        "safety_mode" => StateSlot::SafetyMode,
        "safety_status_bits" => StateSlot::SafetyStatusBits,
        "runtime_state" => StateSlot::RuntimeState,
        "speed_scaling" => StateSlot::SpeedScaling,
        n => match (
            upper_register(n, "output_int_register_"),
            upper_register(n, "output_double_register_"),
        ) {
            (Some(i), _) => StateSlot::IntRegister(i),
            (_, Some(i)) => StateSlot::DoubleRegister(i),
            _ => StateSlot::Skip,
        },
    };
    // A slot only takes the field when the type is the one the struct holds.
    let expected = match slot {
        StateSlot::Timestamp | StateSlot::SpeedScaling | StateSlot::DoubleRegister(_) => Double,
        StateSlot::ActualQ
        | StateSlot::TargetQ
        | StateSlot::ActualQd
        | StateSlot::ActualTcpPose
        | StateSlot::ActualTcpSpeed
        | StateSlot::TargetTcpPose => Vector6d,
        StateSlot::DigitalInputs | StateSlot::DigitalOutputs => Uint64,
        StateSlot::RobotMode | StateSlot::SafetyMode | StateSlot::IntRegister(_) => Int32,
        StateSlot::SafetyStatusBits | StateSlot::RuntimeState => Uint32,
        StateSlot::Skip => spec.ty,
    };
    if expected == spec.ty {
        slot
    } else {
        StateSlot::Skip
    }
}

/// How an output recipe's data packages map onto [`RobotState`]. Built at setup.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputLayout {
    recipe_id: u8,
    fields: Vec<(FieldType, StateSlot)>,
    payload_len: usize,
}

impl OutputLayout {
    /// Lays out `recipe` for recipe id `recipe_id`.
    pub fn new(recipe_id: u8, recipe: &[FieldSpec]) -> Self {
        let fields: Vec<_> = recipe.iter().map(|s| (s.ty, state_slot(s))).collect();
        let payload_len = recipe.iter().map(|s| s.ty.size()).sum();
        OutputLayout {
            recipe_id,
            fields,
            payload_len,
        }
    }

    pub fn recipe_id(&self) -> u8 {
        self.recipe_id
    }

    /// Bytes of field data in one data package (recipe id byte excluded).
    pub fn payload_len(&self) -> usize {
        self.payload_len
    }

    /// Decodes a data package's payload (after the recipe id) into `state`, without allocating.
    pub fn decode(
        &self,
        recipe_id: u8,
        payload: &[u8],
        state: &mut RobotState,
    ) -> Result<(), RtdeError> {
        if recipe_id != self.recipe_id {
            return Err(RtdeError::UnexpectedRecipe(recipe_id));
        }
        if payload.len() != self.payload_len {
            return Err(RtdeError::PayloadLength {
                expected: self.payload_len,
                got: payload.len(),
            });
        }
        let mut at = 0;
        for &(ty, slot) in &self.fields {
            let b = &payload[at..at + ty.size()];
            at += ty.size();
            match slot {
                StateSlot::Timestamp => state.timestamp = be_f64(b),
                StateSlot::SpeedScaling => state.speed_scaling = be_f64(b),
                StateSlot::ActualQ => read6(b, &mut state.actual_q),
                StateSlot::TargetQ => read6(b, &mut state.target_q),
                StateSlot::ActualQd => read6(b, &mut state.actual_qd),
                StateSlot::ActualTcpPose => read6(b, &mut state.actual_tcp_pose),
                StateSlot::ActualTcpSpeed => read6(b, &mut state.actual_tcp_speed),
                StateSlot::TargetTcpPose => read6(b, &mut state.target_tcp_pose),
                StateSlot::DigitalInputs => state.actual_digital_input_bits = be_u64(b),
                StateSlot::DigitalOutputs => state.actual_digital_output_bits = be_u64(b),
                StateSlot::RobotMode => state.robot_mode = be_u32(b) as i32,
                StateSlot::SafetyMode => state.safety_mode = be_u32(b) as i32,
                StateSlot::SafetyStatusBits => state.safety_status_bits = be_u32(b),
                StateSlot::RuntimeState => state.runtime_state = be_u32(b),
                StateSlot::IntRegister(i) => {
                    state.output_int_registers[usize::from(i)] = be_u32(b) as i32
                }
                StateSlot::DoubleRegister(i) => {
                    state.output_double_registers[usize::from(i)] = be_f64(b)
                }
                StateSlot::Skip => {}
            }
        }
        Ok(())
    }
}

fn read6(b: &[u8], out: &mut [f64; 6]) {
    for (x, chunk) in out.iter_mut().zip(b.chunks_exact(8)) {
        *x = be_f64(chunk);
    }
}

/// Values a client writes to the controller; a recipe sends the subset it names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputValues {
    /// `input_int_register_0..=47`.
    pub int_registers: [i32; 48],
    /// `input_double_register_0..=47`.
    pub double_registers: [f64; 48],
    pub standard_digital_output_mask: u8,
    pub standard_digital_output: u8,
    pub configurable_digital_output_mask: u8,
    pub configurable_digital_output: u8,
    pub tool_digital_output_mask: u8,
    pub tool_digital_output: u8,
    pub speed_slider_mask: u32,
    pub speed_slider_fraction: f64,
    pub standard_analog_output_mask: u8,
    pub standard_analog_output_type: u8,
    pub standard_analog_output: [f64; 2],
}

impl Default for InputValues {
    fn default() -> Self {
        InputValues {
            int_registers: [0; 48],
            double_registers: [0.0; 48],
            standard_digital_output_mask: 0,
            standard_digital_output: 0,
            configurable_digital_output_mask: 0,
            configurable_digital_output: 0,
            tool_digital_output_mask: 0,
            tool_digital_output: 0,
            speed_slider_mask: 0,
            speed_slider_fraction: 0.0,
            standard_analog_output_mask: 0,
            standard_analog_output_type: 0,
            standard_analog_output: [0.0; 2],
        }
    }
}

/// Where an input field's value comes from in [`InputValues`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum InputSlot {
    Int(u8),
    Double(u8),
    StdMask,
    Std,
    ConfMask,
    Conf,
    ToolMask,
    Tool,
    SliderMask,
    Slider,
    AnalogMask,
    AnalogType,
    Analog(u8),
    /// Known to the controller but not held by [`InputValues`]: sent as zero, ignored on decode.
    Zero,
}

fn input_slot(name: &str) -> InputSlot {
    let reg = |prefix: &str| -> Option<u8> {
        let n: u8 = name.strip_prefix(prefix)?.parse().ok()?;
        (n < 48).then_some(n)
    };
    if let Some(n) = reg("input_int_register_") {
        return InputSlot::Int(n);
    }
    if let Some(n) = reg("input_double_register_") {
        return InputSlot::Double(n);
    }
    match name {
        "standard_digital_output_mask" => InputSlot::StdMask,
        "standard_digital_output" => InputSlot::Std,
        "configurable_digital_output_mask" => InputSlot::ConfMask,
        "configurable_digital_output" => InputSlot::Conf,
        "tool_digital_output_mask" => InputSlot::ToolMask,
        "tool_digital_output" => InputSlot::Tool,
        "speed_slider_mask" => InputSlot::SliderMask,
        "speed_slider_fraction" => InputSlot::Slider,
        "standard_analog_output_mask" => InputSlot::AnalogMask,
        "standard_analog_output_type" => InputSlot::AnalogType,
        "standard_analog_output_0" => InputSlot::Analog(0),
        "standard_analog_output_1" => InputSlot::Analog(1),
        _ => InputSlot::Zero,
    }
}

/// How an input recipe's data packages are written from [`InputValues`]. Built at setup.
#[derive(Debug, Clone, PartialEq)]
pub struct InputLayout {
    recipe_id: u8,
    fields: Vec<(FieldType, InputSlot)>,
    payload_len: usize,
}

impl InputLayout {
    /// Lays out input `recipe` for recipe id `recipe_id`.
    pub fn new<'a, I: IntoIterator<Item = (&'a str, FieldType)>>(recipe_id: u8, recipe: I) -> Self {
        let fields: Vec<_> = recipe
            .into_iter()
            .map(|(n, t)| (t, input_slot(n)))
            .collect();
        let payload_len = fields.iter().map(|(t, _)| t.size()).sum();
        InputLayout {
            recipe_id,
            fields,
            payload_len,
        }
    }

    pub fn recipe_id(&self) -> u8 {
        self.recipe_id
    }

    /// Length of a whole encoded data package of this recipe (header and id included).
    pub fn package_len(&self) -> usize {
        HEADER_LEN + 1 + self.payload_len
    }

    /// Encodes a whole `U` package at the start of `out`, without allocating; returns its length.
    pub fn encode(&self, values: &InputValues, out: &mut [u8]) -> Result<usize, RtdeError> {
        let len = self.package_len();
        let out = out
            .get_mut(..len)
            .ok_or(RtdeError::BufferTooSmall { needed: len })?;
        write_header(out, len, kind::DATA_PACKAGE)?;
        out[HEADER_LEN] = self.recipe_id;
        let mut at = HEADER_LEN + 1;
        for &(ty, slot) in &self.fields {
            let dst = &mut out[at..at + ty.size()];
            at += ty.size();
            dst.fill(0);
            let bytes8;
            let bytes4;
            let src: &[u8] = match slot {
                InputSlot::Int(i) => {
                    bytes4 = values.int_registers[usize::from(i)].to_be_bytes();
                    &bytes4
                }
                InputSlot::Double(i) => {
                    bytes8 = values.double_registers[usize::from(i)].to_be_bytes();
                    &bytes8
                }
                InputSlot::Slider => {
                    bytes8 = values.speed_slider_fraction.to_be_bytes();
                    &bytes8
                }
                InputSlot::Analog(i) => {
                    bytes8 = values.standard_analog_output[usize::from(i)].to_be_bytes();
                    &bytes8
                }
                InputSlot::SliderMask => {
                    bytes4 = values.speed_slider_mask.to_be_bytes();
                    &bytes4
                }
                InputSlot::StdMask => std::slice::from_ref(&values.standard_digital_output_mask),
                InputSlot::Std => std::slice::from_ref(&values.standard_digital_output),
                InputSlot::ConfMask => {
                    std::slice::from_ref(&values.configurable_digital_output_mask)
                }
                InputSlot::Conf => std::slice::from_ref(&values.configurable_digital_output),
                InputSlot::ToolMask => std::slice::from_ref(&values.tool_digital_output_mask),
                InputSlot::Tool => std::slice::from_ref(&values.tool_digital_output),
                InputSlot::AnalogMask => std::slice::from_ref(&values.standard_analog_output_mask),
                InputSlot::AnalogType => std::slice::from_ref(&values.standard_analog_output_type),
                InputSlot::Zero => &[],
            };
            if src.len() == dst.len() {
                dst.copy_from_slice(src);
            }
        }
        Ok(len)
    }

    /// Decodes a data package's payload into `values`, touching only the fields the recipe
    /// names (the controller side of [`InputLayout::encode`]).
    pub fn decode(&self, payload: &[u8], values: &mut InputValues) -> Result<(), RtdeError> {
        if payload.len() != self.payload_len {
            return Err(RtdeError::PayloadLength {
                expected: self.payload_len,
                got: payload.len(),
            });
        }
        let mut at = 0;
        for &(ty, slot) in &self.fields {
            let b = &payload[at..at + ty.size()];
            at += ty.size();
            let same = |t: FieldType| t == ty;
            match slot {
                InputSlot::Int(i) if same(FieldType::Int32) => {
                    values.int_registers[usize::from(i)] = be_u32(b) as i32
                }
                InputSlot::Double(i) if same(FieldType::Double) => {
                    values.double_registers[usize::from(i)] = be_f64(b)
                }
                InputSlot::Slider if same(FieldType::Double) => {
                    values.speed_slider_fraction = be_f64(b)
                }
                InputSlot::Analog(i) if same(FieldType::Double) => {
                    values.standard_analog_output[usize::from(i)] = be_f64(b)
                }
                InputSlot::SliderMask if same(FieldType::Uint32) => {
                    values.speed_slider_mask = be_u32(b)
                }
                InputSlot::StdMask => values.standard_digital_output_mask = b[0],
                InputSlot::Std => values.standard_digital_output = b[0],
                InputSlot::ConfMask => values.configurable_digital_output_mask = b[0],
                InputSlot::Conf => values.configurable_digital_output = b[0],
                InputSlot::ToolMask => values.tool_digital_output_mask = b[0],
                InputSlot::Tool => values.tool_digital_output = b[0],
                InputSlot::AnalogMask => values.standard_analog_output_mask = b[0],
                InputSlot::AnalogType => values.standard_analog_output_type = b[0],
                _ => {}
            }
        }
        Ok(())
    }
}

use FieldType::*;

/// The output recipe the cell controller streams: everything [`RobotState`] holds that the
/// host protocol and interlocks need.
pub const ROBOT_STATE_RECIPE: [FieldSpec; 19] = [
    FieldSpec::new("timestamp", Double),
    FieldSpec::new("actual_q", Vector6d),
    FieldSpec::new("target_q", Vector6d),
    FieldSpec::new("actual_qd", Vector6d),
    FieldSpec::new("actual_TCP_pose", Vector6d),
    FieldSpec::new("actual_TCP_speed", Vector6d),
    FieldSpec::new("target_TCP_pose", Vector6d),
    FieldSpec::new("actual_digital_input_bits", Uint64),
    FieldSpec::new("actual_digital_output_bits", Uint64),
    FieldSpec::new("robot_mode", Int32),
    FieldSpec::new("safety_mode", Int32),
    FieldSpec::new("safety_status_bits", Uint32),
    FieldSpec::new("runtime_state", Uint32),
    FieldSpec::new("speed_scaling", Double),
    FieldSpec::new("output_int_register_24", Int32),
    FieldSpec::new("output_int_register_25", Int32),
    FieldSpec::new("output_int_register_26", Int32),
    FieldSpec::new("output_double_register_24", Double),
    FieldSpec::new("output_double_register_25", Double),
];

/// The input recipe of the host side of our register protocol plus the standard digital
/// outputs (suction, conveyor).
pub const HOST_INPUT_RECIPE: [FieldSpec; 14] = [
    FieldSpec::new("input_int_register_24", Int32),
    FieldSpec::new("input_int_register_25", Int32),
    FieldSpec::new("input_int_register_26", Int32),
    FieldSpec::new("input_double_register_24", Double),
    FieldSpec::new("input_double_register_25", Double),
    FieldSpec::new("input_double_register_26", Double),
    FieldSpec::new("input_double_register_27", Double),
    FieldSpec::new("input_double_register_28", Double),
    FieldSpec::new("input_double_register_29", Double),
    FieldSpec::new("input_double_register_30", Double),
    FieldSpec::new("input_double_register_31", Double),
    FieldSpec::new("input_double_register_33", Double),
    FieldSpec::new("standard_digital_output_mask", Uint8),
    FieldSpec::new("standard_digital_output", Uint8),
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rtde::field::Value;
    use crate::rtde::{Direction, Package};

    #[test]
    fn robot_state_decodes_from_golden_payload() {
        let recipe = [
            FieldSpec::new("timestamp", Double),
            FieldSpec::new("robot_mode", Int32),
            FieldSpec::new("joint_mode", Vector6Int32),
            FieldSpec::new("actual_digital_input_bits", Uint64),
            FieldSpec::new("output_int_register_25", Int32),
            FieldSpec::new("output_int_register_2", Int32),
            // A known name with the wrong type is skipped, not misread.
            FieldSpec::new("safety_mode", Uint8),
        ];
        let layout = OutputLayout::new(1, &recipe);
        let mut payload = vec![0x3F, 0xF0, 0, 0, 0, 0, 0, 0]; // 1.0
        payload.extend_from_slice(&[0, 0, 0, 7]); // RUNNING
        payload.extend_from_slice(&[0xAA; 24]);
        payload.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0, 0b101]);
        payload.extend_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF]); // -1
        payload.extend_from_slice(&[0, 0, 0, 9]);
        payload.push(3);
        assert_eq!(layout.payload_len(), payload.len());
        let mut s = RobotState::default();
        layout.decode(1, &payload, &mut s).unwrap();
        assert_eq!(s.timestamp, 1.0);
        assert_eq!(s.robot_mode, 7);
        assert_eq!(s.safety_mode, 0);
        assert!(s.digital_input(0) && !s.digital_input(1) && s.digital_input(2));
        assert_eq!(s.output_int_register(25), -1);
        assert!(matches!(
            layout.decode(2, &payload, &mut s),
            Err(RtdeError::UnexpectedRecipe(2))
        ));
        assert!(matches!(
            layout.decode(1, &payload[1..], &mut s),
            Err(RtdeError::PayloadLength { .. })
        ));
    }

    #[test]
    fn input_package_round_trips_through_the_controller_side() {
        let layout = InputLayout::new(3, HOST_INPUT_RECIPE.iter().map(|f| (f.name, f.ty)));
        let mut v = InputValues::default();
        v.int_registers[24] = 2;
        v.int_registers[25] = 41;
        v.int_registers[26] = -7;
        for i in 24..34 {
            v.double_registers[i] = i as f64 * 0.5;
        }
        v.standard_digital_output_mask = 0b11;
        v.standard_digital_output = 0b01;
        let mut buf = [0u8; 256];
        let n = layout.encode(&v, &mut buf).unwrap();
        assert_eq!(n, 3 + 1 + 12 + 9 * 8 + 2);
        assert_eq!(&buf[..8], &[0, n as u8, b'U', 3, 0, 0, 0, 2]);
        let Package::Data { recipe_id, payload } =
            Package::decode(&buf[..n], Direction::ToController).unwrap()
        else {
            panic!("not a data package")
        };
        assert_eq!(recipe_id, 3);
        let mut back = InputValues::default();
        layout.decode(payload, &mut back).unwrap();
        // Register 32 is not in the recipe, so it does not travel.
        let mut expected = v;
        expected.double_registers[32] = 0.0;
        assert_eq!(back, expected);
    }

    #[test]
    fn every_field_type_round_trips_in_a_data_package() {
        // One field of each type through Value, packed after a recipe id.
        let mut buf = [0u8; 512];
        let mut at = 4;
        let values: Vec<Value> = FieldType::ALL.iter().map(|t| Value::zero(*t)).collect();
        for v in &values {
            at += v.encode(&mut buf[at..]).unwrap();
        }
        buf[3] = 9;
        write_header(&mut buf, at, b'U').unwrap();
        let Package::Data {
            recipe_id: 9,
            payload,
        } = Package::decode(&buf[..at], Direction::FromController).unwrap()
        else {
            panic!("not a data package of recipe 9")
        };
        let mut off = 0;
        for v in &values {
            let t = v.field_type();
            assert_eq!(Value::decode(t, &payload[off..]).unwrap(), *v);
            off += t.size();
        }
        assert_eq!(off, payload.len());
    }
}
