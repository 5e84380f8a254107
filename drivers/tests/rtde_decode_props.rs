//! Property tests of the RTDE decoder: arbitrary bytes never panic, and valid packages round
//! trip. (The coverage-guided `cargo fuzz` target is in drivers/fuzz.)

use drivers::rtde::names::{output_field_type, UR_RTDE_RECEIVE_OUTPUTS};
use drivers::rtde::{
    ControllerVersion, Direction, FieldSpec, FieldType, InputLayout, InputValues, MessageLevel,
    OutputLayout, Package, RobotState, Value,
};
use proptest::prelude::*;

fn ur_layout() -> OutputLayout {
    let recipe: Vec<FieldSpec> = UR_RTDE_RECEIVE_OUTPUTS
        .iter()
        .map(|n| FieldSpec::new(n, output_field_type(n).expect("known")))
        .collect();
    OutputLayout::new(1, &recipe)
}

fn any_package() -> impl Strategy<Value = (Vec<u8>, Direction)> {
    let text = "[ -~]{0,40}";
    prop_oneof![
        any::<u16>().prop_map(|version| (
            enc(Package::RequestProtocolVersion { version }),
            Direction::ToController
        )),
        any::<bool>().prop_map(|accepted| (
            enc(Package::ProtocolVersionReply { accepted }),
            Direction::FromController
        )),
        Just((enc(Package::GetControllerVersion), Direction::ToController)),
        any::<[u32; 4]>().prop_map(|v| (
            enc(Package::ControllerVersion(ControllerVersion {
                major: v[0],
                minor: v[1],
                bugfix: v[2],
                build: v[3]
            })),
            Direction::FromController
        )),
        (text, text, 0u8..4).prop_map(|(m, s, l)| {
            let level = [
                MessageLevel::Exception,
                MessageLevel::Error,
                MessageLevel::Warning,
                MessageLevel::Info,
            ][usize::from(l)];
            (
                enc(Package::TextMessage {
                    message: &m,
                    source: &s,
                    level,
                }),
                Direction::FromController,
            )
        }),
        (any::<u8>(), proptest::collection::vec(any::<u8>(), 0..300)).prop_map(|(id, p)| (
            enc(Package::Data {
                recipe_id: id,
                payload: &p
            }),
            Direction::FromController
        )),
        (any::<f64>(), text).prop_map(|(f, n)| (
            enc(Package::SetupOutputs {
                frequency: f,
                names: &n
            }),
            Direction::ToController
        )),
        (any::<u8>(), text).prop_map(|(id, t)| (
            enc(Package::SetupOutputsReply {
                recipe_id: id,
                types: &t
            }),
            Direction::FromController
        )),
        text.prop_map(|n| (
            enc(Package::SetupInputs { names: &n }),
            Direction::ToController
        )),
        (any::<u8>(), text).prop_map(|(id, t)| (
            enc(Package::SetupInputsReply {
                recipe_id: id,
                types: &t
            }),
            Direction::FromController
        )),
        Just((enc(Package::Start), Direction::ToController)),
        any::<bool>().prop_map(|accepted| (
            enc(Package::StartReply { accepted }),
            Direction::FromController
        )),
        Just((enc(Package::Pause), Direction::ToController)),
        any::<bool>().prop_map(|accepted| (
            enc(Package::PauseReply { accepted }),
            Direction::FromController
        )),
    ]
}

fn enc(p: Package<'_>) -> Vec<u8> {
    let mut buf = vec![0u8; 1024];
    let n = p.encode(&mut buf).expect("fits");
    buf.truncate(n);
    buf
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let layout = ur_layout();
        for dir in [Direction::ToController, Direction::FromController] {
            if let Ok(Package::Data { recipe_id, payload }) = Package::decode(&bytes, dir) {
                let mut s = RobotState::default();
                let _ = layout.decode(recipe_id, payload, &mut s);
            }
        }
        // Raw payloads of the right length always decode.
        let mut s = RobotState::default();
        let mut padded = bytes.clone();
        padded.resize(layout.payload_len(), 0);
        prop_assert!(layout.decode(1, &padded, &mut s).is_ok());
        let input = InputLayout::new(1, [("input_int_register_24", FieldType::Int32), ("standard_digital_output", FieldType::Uint8)]);
        let mut v = InputValues::default();
        let _ = input.decode(&bytes, &mut v);
    }

    #[test]
    fn valid_packages_round_trip((bytes, dir) in any_package()) {
        let p = Package::decode(&bytes, dir).expect("valid package decodes");
        let again = enc(p);
        prop_assert_eq!(again, bytes);
    }

    #[test]
    fn corrupted_valid_packages_never_panic((bytes, dir) in any_package(), at in any::<usize>(), byte in any::<u8>()) {
        let mut b = bytes;
        let i = at % b.len();
        b[i] = byte;
        let _ = Package::decode(&b, dir);
        b.truncate(i);
        let _ = Package::decode(&b, dir);
    }

    #[test]
    fn values_round_trip(t in 0usize..10, seed in any::<[u8; 48]>()) {
        let ty = FieldType::ALL[t];
        let v = Value::decode(ty, &seed).expect("48 bytes cover every type");
        let mut buf = [0u8; 48];
        let n = v.encode(&mut buf).expect("fits");
        if ty == FieldType::Bool {
            // Any non-zero byte is true; true encodes as 1.
            prop_assert_eq!(buf[0], u8::from(seed[0] != 0));
        } else {
            prop_assert_eq!(&buf[..n], &seed[..n]);
        }
    }
}
