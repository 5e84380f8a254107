//! Decoding one data package of the ur-rtde receive recipe; encoding one input package.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use drivers::rtde::names::{output_field_type, UR_RTDE_RECEIVE_OUTPUTS};
use drivers::rtde::{
    Direction, FieldSpec, InputLayout, InputValues, OutputLayout, Package, RobotState, Value,
    HOST_INPUT_RECIPE, ROBOT_STATE_RECIPE,
};

fn package(recipe: &[FieldSpec]) -> Vec<u8> {
    let len = 4 + recipe.iter().map(|f| f.ty.size()).sum::<usize>();
    let mut buf = vec![0u8; len];
    let mut at = 4;
    for (i, f) in recipe.iter().enumerate() {
        let v = match Value::zero(f.ty) {
            Value::Double(_) => Value::Double(i as f64 * 0.1),
            Value::Vector6d(_) => Value::Vector6d([i as f64; 6]),
            other => other,
        };
        at += v.encode(&mut buf[at..]).expect("fits");
    }
    buf[..2].copy_from_slice(&(len as u16).to_be_bytes());
    buf[2] = b'U';
    buf[3] = 1;
    buf
}

fn bench(c: &mut Criterion) {
    let ur: Vec<FieldSpec> = UR_RTDE_RECEIVE_OUTPUTS
        .iter()
        .map(|n| FieldSpec::new(n, output_field_type(n).expect("known")))
        .collect();
    for (name, recipe) in [
        ("decode ur-rtde recipe (58 fields)", ur.as_slice()),
        ("decode cell recipe", &ROBOT_STATE_RECIPE[..]),
    ] {
        let layout = OutputLayout::new(1, recipe);
        let pkg = package(recipe);
        let mut state = RobotState::default();
        c.bench_function(name, |b| {
            b.iter(|| {
                let Ok(Package::Data { recipe_id, payload }) =
                    Package::decode(black_box(&pkg), Direction::FromController)
                else {
                    unreachable!("bench package is a data package")
                };
                layout
                    .decode(recipe_id, payload, &mut state)
                    .expect("decodes");
                black_box(&state);
            })
        });
    }
    let input = InputLayout::new(1, HOST_INPUT_RECIPE.iter().map(|f| (f.name, f.ty)));
    let mut values = InputValues::default();
    values.int_registers[24] = 1;
    values.double_registers[24..30].copy_from_slice(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
    let mut out = [0u8; 256];
    c.bench_function("encode host input package", |b| {
        b.iter(|| {
            let n = input.encode(black_box(&values), &mut out).expect("fits");
            black_box(&out[..n]);
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
