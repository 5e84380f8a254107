//! The real client against the simulated UR5: `ur-rtde` (PyPI) from Python.
//!
//! Needs `CELL_PYTHON` pointing at a Python with `ur-rtde` installed
//! (`scripts/setup.d/20-ur-rtde.sh`). Without it the test prints a skip message, except under
//! `CI`, where a missing peer is a failure.
//!
//! `ur-rtde` only talks to port 30004, so each run binds the simulator on its own loopback
//! address (127.0.0.2, 127.0.0.3) with the real ports.

use std::io::Read;
use std::net::IpAddr;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use drivers::urscript::{send_program, ProgramParams};
use sim_hw::ur5::{spawn, Clock, ControllerModel, SimConfig};

const Q: [f64; 6] = [0.15, -1.4, 1.3, -1.45, -1.6, 0.25];

#[path = "../../tests/support/python.rs"]
mod support;

fn python() -> Option<String> {
    support::python("20-ur-rtde.sh")
}

/// Runs the Python client with a deadline; returns its JSON output.
fn run_client(python: &str, host: &str, dashboard_port: u16) -> serde_json::Value {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/rtde_peer/ur_rtde_client.py"
    );
    let mut child = Command::new(python)
        .args([script, host, &dashboard_port.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python starts");
    let deadline = Instant::now() + Duration::from_secs(25);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait works") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("ur-rtde client did not finish in 25 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    let mut err = String::new();
    child
        .stdout
        .take()
        .expect("piped")
        .read_to_string(&mut out)
        .expect("utf-8 stdout");
    child
        .stderr
        .take()
        .expect("piped")
        .read_to_string(&mut err)
        .expect("utf-8 stderr");
    assert!(
        status.success(),
        "ur-rtde client failed: {status}\n{err}\n{out}"
    );
    let line = out.lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("bad JSON {line:?}: {e}\n{err}"))
}

fn check(python: &str, model: ControllerModel, ip: &str) {
    let bind: IpAddr = ip.parse().expect("ip");
    let h = spawn(SimConfig {
        model,
        clock: Clock::RealTime,
        bind_ip: bind,
        rtde_port: 30004,
        dashboard_port: 29999,
        script_port: 30003,
        powered: true,
        initial_q: Q,
        ..SimConfig::default()
    })
    .expect("sim binds the real ports on its own loopback address");
    // Our program with a watchdog it never reaches within the test (0.01 Hz: 100 s; ur-rtde
    // writes no heartbeat), so the runtime state reads PLAYING.
    let params = ProgramParams {
        watchdog_hz: 0.01,
        ..ProgramParams::default()
    };
    send_program(h.script_addr(), &params, Duration::from_secs(2)).expect("program sent");
    let t0 = Instant::now();
    while !h.state().program_running && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let sim = h.state();
    assert!(sim.program_running);

    let out = run_client(python, ip, 29999);
    println!("{model:?}: {out}");
    assert_eq!(out["receive_connected"], true);
    let q: Vec<f64> = serde_json::from_value(out["actual_q"].clone()).expect("actual_q list");
    let pose: Vec<f64> = serde_json::from_value(out["actual_tcp_pose"].clone()).expect("pose list");
    for i in 0..6 {
        assert!(
            (q[i] - sim.q[i]).abs() < 1e-12,
            "actual_q {q:?} vs {:?}",
            sim.q
        );
        assert!(
            (pose[i] - sim.tcp_pose[i]).abs() < 1e-12,
            "pose {pose:?} vs {:?}",
            sim.tcp_pose
        );
    }
    assert_eq!(out["robot_mode"], 7);
    assert_eq!(out["safety_mode"], 1);
    assert_eq!(out["runtime_state"], 2);
    assert!(out["timestamp"].as_f64().expect("timestamp") > 0.0);
    // RTDEIOInterface set standard digital output 3; the simulator shows it.
    assert_eq!(out["set_output"], true);
    assert_ne!(
        out["digital_output_bits"].as_u64().expect("bits") & (1 << 3),
        0
    );
    assert_ne!(h.state().digital_outputs & (1 << 3), 0);
    // Dashboard replies as ur-rtde expects them.
    assert_eq!(out["dashboard_connected"], true);
    // ur-rtde parses `URSoftware 5.11.1.108318 (...)` down to the version number.
    let v = model.version();
    assert_eq!(
        out["polyscope_version"],
        format!("{}.{}.{}.{}", v.major, v.minor, v.bugfix, v.build)
    );
    assert_eq!(out["robotmode"], "Robotmode: RUNNING");
    assert_eq!(out["safetystatus"], "Safetystatus: NORMAL");
    assert_eq!(out["programState"], "PLAYING cell_program");
    assert_eq!(out["loaded"], "Loaded program: cell.urp");
    assert_eq!(out["running"], true);
}

#[test]
fn ur_rtde_reads_and_writes_the_simulated_ur5() {
    let Some(py) = python() else { return };
    check(&py, ControllerModel::ESeries, "127.0.0.2");
    check(&py, ControllerModel::Cb3, "127.0.0.3");
}
