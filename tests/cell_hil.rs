//! `cell run --config` against the simulated UR5 (`cell sim-ur5`, real time, loopback RTDE,
//! dashboard and script ports) with `cameras.source = "sim"`: the real-cell run loop with
//! simulated peripherals. SIGTERM mid-run ends it cleanly: exit 0, the robot program stopped,
//! the cycle log complete (it replays).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use controller::config::ControllerConfig;
use planner::geometry::BinDims;

/// The tests that run a simulated UR5 in real time take turns: run side by side on two cores
/// (beside other work), a 2 ms control loop starves and misses its packets.
static REAL_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn real_time_turn() -> std::sync::MutexGuard<'static, ()> {
    REAL_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

struct Killer(Child);
impl Drop for Killer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cell-hil-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Starts `cell sim-ur5` on free ports; returns it and (rtde, dashboard, script).
fn sim_ur5() -> (Killer, [u16; 3]) {
    sim_ur5_version("5.11.1")
}

/// The same, reporting controller software `version` (3.x: a CB3).
fn sim_ur5_version(version: &str) -> (Killer, [u16; 3]) {
    sim_ur5_with(&["--version", version])
}

/// The same, with further `cell sim-ur5` arguments.
fn sim_ur5_with(extra: &[&str]) -> (Killer, [u16; 3]) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cell"))
        .arg("sim-ur5")
        .args(extra)
        .args([
            "--rtde-port",
            "0",
            "--dashboard-port",
            "0",
            "--script-port",
            "0",
        ])
        .arg("--powered")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line).unwrap();
    let port = |k: &str| -> u16 {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(k))
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("{k} in {line:?}"))
    };
    let ports = [port("rtde="), port("dashboard="), port("script=")];
    (Killer(child), ports)
}

#[derive(serde::Serialize)]
struct Wrapper<'a> {
    controller: &'a ControllerConfig,
}

/// The simulated cell's layout for a standalone `cell sim-ur5`, whose safety limits keep the
/// tool above z = −0.05 m: a 10×10×4 bin (3 cm cells), everything raised by 0.26 m.
fn hil_controller() -> ControllerConfig {
    let mut c = ControllerConfig::sim_default(BinDims { l: 10, w: 10, h: 4 }, 2);
    let g = &mut c.geometry;
    let up = 0.26;
    g.bin_origin[2] += up;
    g.conveyor_pick[2] += up;
    g.reject[2] += up;
    for s in &mut g.buffer_slots {
        s[2] += up;
    }
    for z in &mut g.zones {
        z.min[2] += up;
        z.max[2] += up;
    }
    c
}

/// A `cell.toml` for that layout, its calibration beside it.
fn write_config(
    d: &std::path::Path,
    ports: [u16; 3],
    source: &str,
    planner: &str,
) -> std::path::PathBuf {
    let controller = hil_controller();
    sim_hw::cell::perception::sim_calibration(&controller.geometry)
        .save(&d.join("calibration.toml"))
        .unwrap();
    let text = format!(
        "calibration = \"calibration.toml\"\nlog = \"cycle.log\"\n\n\
         [robot]\nhost = \"127.0.0.1\"\nrtde_port = {}\ndashboard_port = {}\nscript_port = {}\n\n\
         [cameras]\nsource = \"{source}\"\nbin_serial = \"sim-bin\"\nconveyor_serial = \"sim-conveyor\"\n\n\
         [planner]\n{planner}\n\n[orders]\nbins = 2\nitems_per_bin = 40\n\n{}",
        ports[0],
        ports[1],
        ports[2],
        toml::to_string(&Wrapper {
            controller: &controller
        })
        .unwrap()
    );
    let p = d.join("cell.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn dashboard(port: u16, cmd: &str) -> String {
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let mut d = drivers::dashboard::DashboardClient::connect(addr, Duration::from_secs(2)).unwrap();
    d.send(cmd).unwrap()
}

#[test]
fn sigterm_mid_run_stops_the_robot_and_completes_the_log() {
    let _turn = real_time_turn();
    let (_sim, ports) = sim_ur5();
    let d = dir();
    // The planner plays PUN (the embedded model, through tract on the planner thread); the
    // control thread asks for SCHED_FIFO and locked memory (granted or refused, it runs on).
    let cfg = write_config(
        &d,
        ports,
        "sim",
        "policy = \"pun\"\n\n[realtime]\npriority = 10\nlock_memory = true\n\n[status]\nlisten = \"127.0.0.1:0\"",
    );
    let mut cell = run_config(&cfg);
    // Let it pick and place (simulated UR5 in real time) until the cycle log, as far as it is
    // written, shows two moves commanded.
    let log = d.join("cycle.log");
    let started = Instant::now();
    let seen_cycles = until_moves(&mut cell, &log, 2);
    assert_eq!(
        dashboard(ports[1], "programState")
            .split_whitespace()
            .next(),
        Some("PLAYING")
    );
    let pid = cell.0.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let status = loop {
        if let Some(s) = cell.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "exits after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut cell.0.stdout.take().unwrap(), &mut stdout).unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut cell.0.stderr.take().unwrap(), &mut stderr).unwrap();
    println!("{stdout}");
    assert!(status.success(), "exit {status:?}\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("cell: status page on http://127.0.0.1:"),
        "{stdout}"
    );
    assert!(
        stdout.contains("cell: control thread real-time as configured")
            || stdout.contains("cell: control thread at normal priority: SCHED_FIFO refused"),
        "{stdout}"
    );
    // SIGTERM is the operator's stop: the run ends through the shutdown interlock, nothing else.
    assert!(stdout.contains("cell: stopped (shutdown), "), "{stdout}");
    // The robot program is stopped.
    let state = dashboard(ports[1], "programState");
    assert!(state.starts_with("STOPPED"), "{state}");
    // The log is complete: it reads to the end, replays identically, and ends finished.
    let bytes = std::fs::read(&log).unwrap();
    let outcome = controller::replay::replay(std::io::Cursor::new(&bytes)).unwrap();
    assert!(
        matches!(outcome, controller::replay::ReplayOutcome::Identical { cycles } if cycles >= seen_cycles),
        "{outcome:?}"
    );
    let mut r = controller::record::LogReader::open(std::io::Cursor::new(&bytes)).unwrap();
    let mut last = None;
    let mut moves = 0;
    while let Some(rec) = r.next_record().unwrap() {
        if let controller::record::LogRecord::Cycle(c) = rec {
            moves += (c.command == 1) as u32;
            last = Some(c);
        }
    }
    let last = last.unwrap();
    assert_eq!(last.phase, controller::Phase::Finished.code());
    assert!(moves >= 2, "it moved before the stop ({moves} moves)");
    assert!(
        last.out_flags & (1 << 3) != 0,
        "the last cycle asks the program to stop"
    );
}

/// `cell run --config cfg`, its output piped.
fn run_config(cfg: &std::path::Path) -> Killer {
    Killer(
        Command::new(env!("CARGO_BIN_EXE_cell"))
            .args(["run", "--config"])
            .arg(cfg)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

/// Waits (40 s at most) until the cycle log written so far shows `moves` move commands, the
/// cell still running; returns the cycles logged by then.
fn until_moves(cell: &mut Killer, log: &std::path::Path, moves: u32) -> u64 {
    let started = Instant::now();
    loop {
        if let Some(status) = cell.0.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(&mut cell.0.stderr.take().unwrap(), &mut err).unwrap();
            panic!("cell run ended early: {status}: {err}");
        }
        let (seen, cycles) = logged(log);
        if seen >= moves {
            return cycles;
        }
        assert!(
            started.elapsed() < Duration::from_secs(40),
            "no {moves} moves within 40 s ({seen} logged)"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Move commands and cycles in the cycle log's records written so far (a partly written log
/// reads up to its last whole record).
fn logged(log: &std::path::Path) -> (u32, u64) {
    let Ok(bytes) = std::fs::read(log) else {
        return (0, 0);
    };
    let Ok(mut r) = controller::record::LogReader::open(std::io::Cursor::new(&bytes)) else {
        return (0, 0);
    };
    let (mut moves, mut cycles) = (0, 0);
    while let Ok(Some(rec)) = r.next_record() {
        if let controller::record::LogRecord::Cycle(c) = rec {
            moves += (c.command == 1) as u32;
            cycles += 1;
        }
    }
    (moves, cycles)
}

/// `cell run --config cfg` fails; its error output.
fn refusal(cfg: &std::path::Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["run", "--config"])
        .arg(cfg)
        .output()
        .unwrap();
    assert!(!out.status.success(), "{cfg:?} is refused");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A PUN model that cannot be loaded is refused, naming the field, before the robot is touched
/// (nothing listens on the ports given).
#[test]
fn an_unloadable_pun_model_is_refused_by_name() {
    let d = dir().join("model");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("bad.onnx"), b"not a model").unwrap();
    for model in ["missing.onnx", "bad.onnx"] {
        let planner = format!("policy = \"pun\"\nmodel = \"{model}\"");
        let e = refusal(&write_config(&d, [9, 9, 9], "sim", &planner));
        assert!(e.contains("planner.model"), "{model}: {e}");
        assert!(
            !e.contains("connect"),
            "{model}: refused before the robot: {e}"
        );
    }
}

#[test]
fn realsense_source_without_the_feature_is_refused_by_name() {
    if cfg!(feature = "realsense") {
        return;
    }
    let d = dir().join("rs");
    std::fs::create_dir_all(&d).unwrap();
    let e = refusal(&write_config(&d, [30004, 29999, 30002], "realsense", ""));
    assert!(
        e.contains("`realsense`") && e.contains("--features realsense"),
        "{e}"
    );
}

/// The real cell sends `ProgramParams::default()`: its heartbeat watchdog must stop the arm
/// before it can travel more than a few centimetres at the example config's top speed (issue
/// 25, item 9: at the old 10 Hz that was 10 cm), and it must be armed at all (0 Hz is refused).
#[test]
fn the_default_watchdog_bounds_travel_at_the_example_configs_top_speed() {
    use drivers::urscript::ProgramParams;
    let example = include_str!("../deploy/cell.toml");
    let cfg = controller::cell_config::CellConfig::from_toml_str(example, "cell.toml")
        .expect("the example config parses");
    let params = ProgramParams::default();
    params.validate().expect("the default program is valid");
    let travel_m = cfg.controller.max_speed / params.watchdog_hz;
    assert!(
        travel_m <= 0.04 + 1e-12,
        "{travel_m} m at {} m/s",
        cfg.controller.max_speed
    );
    // The program text arms it with that frequency, and a disarmed one is refused.
    let text = params.render();
    assert_eq!(
        drivers::urscript::program::parse_header(&text).map(|(_, hz)| hz),
        Some(params.watchdog_hz)
    );
    let off = ProgramParams {
        watchdog_hz: 0.0,
        ..ProgramParams::default()
    };
    assert!(off.validate().is_err());
}

/// On a CB3 (125 Hz at most) a config written for 2 ms is refused by name, unless it leaves the
/// period to the controller: then the cell runs at 8 ms with every tick count rescaled to keep
/// its duration (the cycle log's header records the settings it ran with).
#[test]
fn on_a_cb3_the_period_comes_from_the_controller_with_durations_kept() {
    let _turn = real_time_turn();
    let (_sim, ports) = sim_ur5_version("3.15");
    let d = dir().join("cb3");
    std::fs::create_dir_all(&d).unwrap();
    let cfg = write_config(&d, ports, "sim", "policy = \"floor\"\nunpack = \"greedy\"");
    let e = refusal(&cfg);
    assert!(e.contains("125 Hz"), "{e}");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        text.replace("[robot]\n", "[robot]\nperiod_from_controller = true\n"),
    )
    .unwrap();
    let mut cell = run_config(&cfg);
    let log = d.join("cycle.log");
    until_moves(&mut cell, &log, 1);
    let pid = cell.0.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let out = std::mem::replace(&mut cell.0, Command::new("true").spawn().unwrap())
        .wait_with_output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains("control period 8 ms"), "{stdout}");
    let bytes = std::fs::read(&log).unwrap();
    let r = controller::record::LogReader::open(std::io::Cursor::new(&bytes)).unwrap();
    let header: serde_json::Value = serde_json::from_str(&r.header).unwrap();
    let c: ControllerConfig = serde_json::from_value(header["config"].clone()).unwrap();
    let written = hil_controller();
    assert_eq!(c.period_s, 0.008);
    assert_eq!(c.move_timeout_ticks, written.move_timeout_ticks / 4);
    assert_eq!(c.planner_timeout_ticks, written.planner_timeout_ticks / 4);
    assert_eq!(c.watchdog_packets, written.watchdog_packets);
}

/// An e-Series whose pendant is in Local mode would silently drop our program: `cell run`
/// asks first and refuses, naming the switch, before anything moves.
#[test]
fn an_e_series_in_local_mode_is_refused_by_name() {
    let _turn = real_time_turn();
    let (_sim, ports) = sim_ur5_with(&["--local-mode"]);
    let d = dir().join("local");
    std::fs::create_dir_all(&d).unwrap();
    let e = refusal(&write_config(&d, ports, "sim", "policy = \"floor\""));
    assert!(
        e.contains("Local mode") && e.contains("Remote Control"),
        "{e}"
    );
    assert_eq!(dashboard(ports[1], "running"), "Program running: false");
}
