//! Fuzzes the RTDE package decoder (both directions) and the data-package layout decoder of
//! the ur-rtde receive recipe. Run: `cd drivers/fuzz && cargo +nightly fuzz run rtde_decode`.
#![no_main]

use drivers::rtde::names::{output_field_type, UR_RTDE_RECEIVE_OUTPUTS};
use drivers::rtde::{
    Direction, FieldSpec, FieldType, InputLayout, InputValues, OutputLayout, Package, RobotState,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let recipe: Vec<FieldSpec> = UR_RTDE_RECEIVE_OUTPUTS
        .iter()
        .filter_map(|n| output_field_type(n).map(|t| FieldSpec::new(n, t)))
        .collect();
    let layout = OutputLayout::new(1, &recipe);
    for dir in [Direction::ToController, Direction::FromController] {
        if let Ok(Package::Data { recipe_id, payload }) = Package::decode(data, dir) {
            let mut s = RobotState::default();
            let _ = layout.decode(recipe_id, payload, &mut s);
            let input = InputLayout::new(
                recipe_id,
                [
                    ("input_int_register_24", FieldType::Int32),
                    ("standard_digital_output", FieldType::Uint8),
                ],
            );
            let mut v = InputValues::default();
            let _ = input.decode(payload, &mut v);
        }
        if let Ok(p) = Package::decode(data, dir) {
            let mut buf = vec![0u8; 70_000];
            let n = p.encode(&mut buf).expect("a decoded package re-encodes");
            assert_eq!(
                &buf[..n],
                data,
                "decode/encode is the identity on valid packages"
            );
        }
    }
});
