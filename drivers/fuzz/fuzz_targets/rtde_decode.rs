//! Fuzzes the RTDE package decoder (both directions) and the data-package layout decoder of
//! the ur-rtde receive recipe. Run: see `../README.md`.
#![no_main]

use std::sync::OnceLock;

use drivers::rtde::names::{output_field_type, UR_RTDE_RECEIVE_OUTPUTS};
use drivers::rtde::{
    Direction, FieldSpec, FieldType, InputLayout, InputValues, OutputLayout, Package, RobotState,
};
use libfuzzer_sys::fuzz_target;

/// The ur-rtde receive recipe's layout, built once (building it per input dominated the run).
fn receive_layout() -> &'static OutputLayout {
    static LAYOUT: OnceLock<OutputLayout> = OnceLock::new();
    LAYOUT.get_or_init(|| {
        let recipe: Vec<FieldSpec> = UR_RTDE_RECEIVE_OUTPUTS
            .iter()
            .filter_map(|n| output_field_type(n).map(|t| FieldSpec::new(n, t)))
            .collect();
        OutputLayout::new(1, &recipe)
    })
}

fuzz_target!(|data: &[u8]| {
    let layout = receive_layout();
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
            // A decoded package is at most as long as its input.
            let mut buf = vec![0u8; data.len()];
            let n = p.encode(&mut buf).expect("a decoded package re-encodes");
            assert_eq!(
                &buf[..n],
                data,
                "decode/encode is the identity on valid packages"
            );
        }
    }
});
