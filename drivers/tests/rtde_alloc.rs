//! Decoding, encoding, the client's receive/send path and the host state machine allocate
//! nothing after setup, checked by a counting global allocator (per thread).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::{Read, Write};
use std::net::TcpListener;

use drivers::rtde::names::{output_field_type, UR_RTDE_RECEIVE_OUTPUTS};
use drivers::rtde::package::split_list;
use drivers::rtde::{
    ClientConfig, ControllerVersion, Direction, FieldSpec, InputLayout, InputValues, OutputLayout,
    Package, RobotState, RtdeClient, Value, HOST_INPUT_RECIPE, ROBOT_STATE_RECIPE,
};
use drivers::urscript::{HostProtocol, Request};

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; only counts calls on this thread.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(Cell::get)
}

fn ur_rtde_recipe() -> Vec<FieldSpec> {
    UR_RTDE_RECEIVE_OUTPUTS
        .iter()
        .map(|n| FieldSpec::new(n, output_field_type(n).expect("known field")))
        .collect()
}

/// A data package of `recipe` with every field set to a recognisable value.
fn data_package(recipe: &[FieldSpec]) -> Vec<u8> {
    let mut buf = vec![0u8; 4 + recipe.iter().map(|f| f.ty.size()).sum::<usize>()];
    let len = buf.len();
    let mut at = 4;
    for f in recipe {
        at += Value::zero(f.ty).encode(&mut buf[at..]).unwrap();
    }
    buf[..2].copy_from_slice(&(len as u16).to_be_bytes());
    buf[2] = b'U';
    buf[3] = 1;
    buf
}

#[test]
fn decode_and_encode_allocate_nothing() {
    let recipe = ur_rtde_recipe();
    let layout = OutputLayout::new(1, &recipe);
    let pkg = data_package(&recipe);
    let ours = OutputLayout::new(1, &ROBOT_STATE_RECIPE);
    let ours_pkg = data_package(&ROBOT_STATE_RECIPE);
    let input = InputLayout::new(2, HOST_INPUT_RECIPE.iter().map(|f| (f.name, f.ty)));
    let mut out = [0u8; 512];
    let mut state = RobotState::default();
    let mut values = InputValues::default();
    let mut host = HostProtocol::new(0, 0);
    host.request(Request::MoveJ {
        q: [0.1; 6],
        v: 1.0,
        a: 1.0,
    })
    .unwrap();

    let before = allocs();
    for k in 0..10_000 {
        let Package::Data { recipe_id, payload } =
            Package::decode(&pkg, Direction::FromController).unwrap()
        else {
            panic!("not data")
        };
        layout.decode(recipe_id, payload, &mut state).unwrap();
        let Package::Data { recipe_id, payload } =
            Package::decode(&ours_pkg, Direction::FromController).unwrap()
        else {
            panic!("not data")
        };
        ours.decode(recipe_id, payload, &mut state).unwrap();
        host.tick(&state, &mut values);
        values.int_registers[30] = k;
        let n = input.encode(&values, &mut out).unwrap();
        assert_eq!(n, input.package_len());
    }
    assert_eq!(
        allocs() - before,
        0,
        "allocations in the decode/encode loop"
    );
}

/// A minimal controller for the client: answers setup by hand and then streams packages.
fn fake_controller(listener: TcpListener, packages: usize, recipe_types: String) {
    let (mut s, _) = listener.accept().unwrap();
    let mut buf = [0u8; 65536];
    let mut reply = [0u8; 65536];
    loop {
        s.read_exact(&mut buf[..3]).unwrap();
        let n = usize::from(u16::from_be_bytes([buf[0], buf[1]]));
        s.read_exact(&mut buf[3..n]).unwrap();
        let p = Package::decode(&buf[..n], Direction::ToController).unwrap();
        let answer = match p {
            Package::RequestProtocolVersion { .. } => {
                Package::ProtocolVersionReply { accepted: true }
            }
            Package::GetControllerVersion => Package::ControllerVersion(ControllerVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 1,
            }),
            Package::SetupOutputs { .. } => Package::SetupOutputsReply {
                recipe_id: 1,
                types: &recipe_types,
            },
            Package::SetupInputs { names } => {
                let t: Vec<&str> = split_list(names)
                    .map(|n| {
                        if n.starts_with("input_int") {
                            "INT32"
                        } else if n.starts_with("input_double") {
                            "DOUBLE"
                        } else {
                            "UINT8"
                        }
                    })
                    .collect();
                let t = t.join(",");
                let m = Package::SetupInputsReply {
                    recipe_id: 1,
                    types: &t,
                }
                .encode(&mut reply)
                .unwrap();
                s.write_all(&reply[..m]).unwrap();
                continue;
            }
            Package::Start => {
                let m = Package::StartReply { accepted: true }
                    .encode(&mut reply)
                    .unwrap();
                s.write_all(&reply[..m]).unwrap();
                break;
            }
            other => panic!("unexpected {other:?}"),
        };
        let m = answer.encode(&mut reply).unwrap();
        s.write_all(&reply[..m]).unwrap();
    }
    let pkg = data_package(&ROBOT_STATE_RECIPE);
    for _ in 0..packages {
        s.write_all(&pkg).unwrap();
        // Drain the client's input packages so its sends never block.
        let mut hdr = [0u8; 3];
        s.read_exact(&mut hdr).unwrap();
        let n = usize::from(u16::from_be_bytes([hdr[0], hdr[1]]));
        s.read_exact(&mut buf[..n - 3]).unwrap();
    }
}

#[test]
fn client_receive_and_send_allocate_nothing() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let types: Vec<&str> = ROBOT_STATE_RECIPE.iter().map(|f| f.ty.name()).collect();
    let types = types.join(",");
    let n = 3000;
    let server = std::thread::spawn(move || fake_controller(listener, n, types));
    let mut c = RtdeClient::connect(addr, &ClientConfig::default()).unwrap();
    c.negotiate_protocol_version().unwrap();
    c.controller_version().unwrap();
    c.setup_outputs(500.0, &ROBOT_STATE_RECIPE).unwrap();
    let inputs = c.setup_inputs(&HOST_INPUT_RECIPE).unwrap();
    c.start().unwrap();
    let mut state = RobotState::default();
    let mut values = InputValues::default();
    let mut host = HostProtocol::new(0, 0);
    // Warm up.
    for _ in 0..100 {
        c.receive_state(&mut state).unwrap();
        host.tick(&state, &mut values);
        c.send_inputs(&inputs, &values).unwrap();
    }
    let before = allocs();
    for _ in 100..n {
        c.receive_state(&mut state).unwrap();
        host.tick(&state, &mut values);
        c.send_inputs(&inputs, &values).unwrap();
    }
    assert_eq!(
        allocs() - before,
        0,
        "allocations in the client's receive/send loop"
    );
    server.join().unwrap();
}
