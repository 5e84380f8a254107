//! Our RTDE client, URScript program and host state machine against the simulated UR5.

use std::time::Duration;

use drivers::rtde::{
    ClientConfig, FieldSpec, FieldType, InputRecipe, InputValues, RobotState, RtdeClient,
    RtdeError, HOST_INPUT_RECIPE, ROBOT_STATE_RECIPE,
};
use drivers::urscript::{
    send_program, AbortReason, HostEvent, HostProtocol, ProgramParams, Request,
};
use sim_hw::ur5::{spawn, Clock, ControllerModel, SimConfig, SimHandle, HOME_Q};

fn sim(clock: Clock, model: ControllerModel) -> SimHandle {
    spawn(SimConfig {
        clock,
        model,
        powered: true,
        ..SimConfig::default()
    })
    .expect("sim starts")
}

struct Session {
    client: RtdeClient,
    inputs: InputRecipe,
    state: RobotState,
    values: InputValues,
}

fn connect(h: &SimHandle, frequency: f64) -> Session {
    let mut client = RtdeClient::connect(h.rtde_addr(), &ClientConfig::default()).unwrap();
    client.negotiate_protocol_version().unwrap();
    let v = client.controller_version().unwrap();
    assert_eq!(v, h.model().version());
    assert_eq!(
        client
            .setup_outputs(frequency, &ROBOT_STATE_RECIPE)
            .unwrap(),
        1
    );
    let inputs = client.setup_inputs(&HOST_INPUT_RECIPE).unwrap();
    assert_eq!(inputs.recipe_id(), 1);
    client.start().unwrap();
    Session {
        client,
        inputs,
        state: RobotState::default(),
        values: InputValues::default(),
    }
}

impl Session {
    /// One lockstep cycle: receive a package, run the host machine, answer with inputs.
    fn cycle(&mut self, host: &mut HostProtocol) -> HostEvent {
        self.client.receive_state(&mut self.state).unwrap();
        let ev = host.tick(&self.state, &mut self.values);
        self.client.send_inputs(&self.inputs, &self.values).unwrap();
        ev
    }

    /// Runs cycles until the host reports something other than Busy (or `max` cycles).
    fn run(&mut self, host: &mut HostProtocol, max: u32) -> (HostEvent, u32) {
        for k in 0..max {
            let ev = self.cycle(host);
            if ev != HostEvent::Busy {
                return (ev, k);
            }
        }
        panic!("no outcome within {max} cycles");
    }
}

/// Sends our program and cycles until the sim reports it running.
fn start_program(h: &SimHandle, s: &mut Session, host: &mut HostProtocol) {
    let params = ProgramParams {
        watchdog_hz: 5.0,
        ..ProgramParams::default()
    };
    send_program(h.script_addr(), &params, Duration::from_secs(2)).unwrap();
    for _ in 0..10_000 {
        s.cycle(host);
        if s.state.runtime_state == 2 && s.state.output_int_register(24) == 1 {
            return;
        }
        // The script port works asynchronously: give it wall time without breaking lockstep.
        std::thread::sleep(Duration::from_micros(200));
    }
    panic!("program did not start");
}

#[test]
fn lockstep_streams_ten_seconds_at_500_hz_without_a_missed_package() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut host = HostProtocol::new(0, 0);
    let mut missed = 0u64;
    let mut last = None::<f64>;
    let n = 5000;
    for _ in 0..n {
        s.cycle(&mut host);
        if let Some(prev) = last {
            let gap = ((s.state.timestamp - prev) / 0.002).round() as i64;
            missed += (gap - 1).max(0) as u64;
        }
        last = Some(s.state.timestamp);
    }
    println!("lockstep: {n} packages, {missed} missed");
    assert_eq!(missed, 0);
    // Package k carries time k periods: exactly 10 s of virtual time after 5000 packages.
    assert!(
        (s.state.timestamp - 4999.0 * 0.002).abs() < 1e-9,
        "{}",
        s.state.timestamp
    );
    assert_eq!(s.state.robot_mode, 7);
    assert_eq!(s.state.safety_mode, 1);
    assert_eq!(s.state.actual_q, HOME_Q);
}

#[test]
fn real_time_streams_ten_seconds_and_counts_missed_packages() {
    let h = sim(Clock::RealTime, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut received = 0u64;
    let mut first = None;
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(10) {
        s.client.receive_state(&mut s.state).unwrap();
        received += 1;
        first.get_or_insert(s.state.timestamp);
    }
    let span = ((s.state.timestamp - first.unwrap()) / 0.002).round() as u64 + 1;
    // A reader that fell behind takes the freshest of what is already there and counts the
    // packages it passed over.
    let skipped = s.client.stale_skipped();
    let missed = span - received - skipped;
    println!(
        "real time: {received} packages taken and {skipped} passed over for fresher ones over \
         {span} ticks, {missed} missed"
    );
    // Every tick of the span was received (taken or passed over), and TCP loses nothing.
    assert_eq!(missed, 0);
    assert!(received > 100);
}

#[test]
fn cb3_streams_at_125_hz_and_refuses_500() {
    let h = sim(Clock::Lockstep, ControllerModel::Cb3);
    let mut c = RtdeClient::connect(h.rtde_addr(), &ClientConfig::default()).unwrap();
    c.negotiate_protocol_version().unwrap();
    assert_eq!(c.controller_version().unwrap().major, 3);
    assert!(matches!(
        c.setup_outputs(500.0, &ROBOT_STATE_RECIPE),
        Err(RtdeError::SetupRefused)
    ));
    let mut s = connect(&h, 125.0);
    let mut host = HostProtocol::new(0, 0);
    s.cycle(&mut host);
    let t0 = s.state.timestamp;
    s.cycle(&mut host);
    assert!((s.state.timestamp - t0 - 0.008).abs() < 1e-12);
}

#[test]
fn not_found_and_in_use_are_typed_errors() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let _first = connect(&h, 500.0);
    let mut c = RtdeClient::connect(h.rtde_addr(), &ClientConfig::default()).unwrap();
    c.negotiate_protocol_version().unwrap();
    let bad = [
        FieldSpec::new("timestamp", FieldType::Double),
        FieldSpec::new("no_such_field", FieldType::Double),
    ];
    assert!(
        matches!(c.setup_outputs(500.0, &bad), Err(RtdeError::NotFound(n)) if n == "no_such_field")
    );
    let wrong = [FieldSpec::new("robot_mode", FieldType::Uint32)];
    assert!(matches!(
        c.setup_outputs(500.0, &wrong),
        Err(RtdeError::TypeMismatch { .. })
    ));
    assert!(matches!(
        c.setup_inputs(&HOST_INPUT_RECIPE),
        Err(RtdeError::InUse(n)) if n == "input_int_register_24"
    ));
    // A free register works, numbered 1 on this connection.
    let free = [FieldSpec::new("input_int_register_40", FieldType::Int32)];
    assert_eq!(c.setup_inputs(&free).unwrap().recipe_id(), 1);
}

#[test]
fn movej_and_movel_through_our_program_reach_their_targets() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut host = HostProtocol::new(0, 20_000);
    start_program(&h, &mut s, &mut host);

    let target = [0.4, -1.3, 1.2, -1.5, -1.57, 0.3];
    host.request(Request::MoveJ {
        q: target,
        v: 1.0,
        a: 2.0,
    })
    .unwrap();
    let (ev, ticks) = s.run(&mut host, 20_000);
    assert_eq!(ev, HostEvent::Done);
    assert!(ticks > 100, "a real move takes time: {ticks}");
    let st = h.state();
    for (i, t) in target.iter().enumerate() {
        assert!((st.q[i] - t).abs() < 1e-9, "joint {i}: {:?}", st.q);
        assert!((s.state.actual_q[i] - t).abs() < 1e-9);
    }

    let mut pose = s.state.actual_tcp_pose;
    pose[0] += 0.08;
    pose[2] -= 0.05;
    // Release phase back to ready, then the linear move.
    while host.is_busy() {
        s.cycle(&mut host);
    }
    host.request(Request::MoveL {
        pose,
        v: 0.2,
        a: 1.0,
    })
    .unwrap();
    let (ev, _) = s.run(&mut host, 20_000);
    assert_eq!(ev, HostEvent::Done);
    let st = h.state();
    for i in 0..3 {
        assert!(
            (st.tcp_pose[i] - pose[i]).abs() < 1e-6,
            "{:?} vs {pose:?}",
            st.tcp_pose
        );
    }

    while host.is_busy() {
        s.cycle(&mut host);
    }
    // The suction valve is the host's RTDE standard digital output (its one writer).
    drivers::io::set_output(&mut s.values, drivers::io::SUCTION_OUTPUT, true);
    h.set_item_under_cup(true);
    for _ in 0..5 {
        s.cycle(&mut host);
    }
    assert!(s.state.digital_output(0), "suction output on");
    assert!(
        s.state.digital_input(0),
        "vacuum follows suction with an item under the cup"
    );
}

#[test]
fn protective_stop_mid_move_is_seen_by_the_host() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut host = HostProtocol::new(0, 0);
    start_program(&h, &mut s, &mut host);
    host.request(Request::MoveJ {
        q: [1.0, -1.0, 1.0, -1.0, -1.0, 1.0],
        v: 0.5,
        a: 1.0,
    })
    .unwrap();
    for _ in 0..200 {
        assert_eq!(s.cycle(&mut host), HostEvent::Busy);
    }
    assert!(h.state().moving);
    h.protective_stop();
    let (ev, ticks) = s.run(&mut host, 10);
    assert_eq!(ev, HostEvent::Aborted(AbortReason::ProtectiveStop));
    assert!(ticks <= 1);
    assert_eq!(s.state.safety_mode, 3);
    // A category 2 stop: the arm brakes to rest along its path within a few cycles (0.5
    // rad/s at the 15 rad/s² limit: 33 ms), then stays.
    let mut braking = 0;
    while h.state().moving {
        s.cycle(&mut host);
        braking += 1;
        assert!(braking <= 50, "still moving after {braking} cycles");
    }
    assert!(braking >= 5, "halted on the spot ({braking} cycles)");
    let at = h.state().q;
    for _ in 0..100 {
        s.cycle(&mut host);
    }
    assert_eq!(h.state().q, at);
}

#[test]
fn stop_mid_move_decelerates_the_arm_short_of_the_target() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut host = HostProtocol::new(0, 20_000);
    start_program(&h, &mut s, &mut host);
    let mut target = HOME_Q;
    target[0] += 2.0;
    host.request(Request::MoveJ {
        q: target,
        v: 1.0,
        a: 2.0,
    })
    .unwrap();
    // 0.5 s to reach 1 rad/s, then cruise: well inside the move after 400 cycles.
    for _ in 0..400 {
        assert_eq!(s.cycle(&mut host), HostEvent::Busy);
    }
    assert!(h.state().moving);
    let period = 0.002;
    let v_at_stop = s.state.actual_qd[0];
    assert!((v_at_stop - 1.0).abs() < 1e-6, "cruising: {v_at_stop}");
    let q_at_stop = s.state.actual_q[0];
    let decel = 4.0;
    host.interrupt(decel);
    let mut prev_v = v_at_stop;
    let mut cycles = 0;
    let ev = loop {
        let ev = s.cycle(&mut host);
        cycles += 1;
        let v = s.state.actual_qd[0];
        // Bounded deceleration, never an instant halt.
        assert!(
            prev_v - v <= decel * period + 1e-6,
            "cycle {cycles}: speed {prev_v} -> {v}"
        );
        prev_v = v;
        if ev != HostEvent::Busy {
            break ev;
        }
        assert!(cycles < 2000, "the stop never completed");
    };
    // The host saw its stop acknowledged and done only once the arm was at rest.
    assert_eq!(ev, HostEvent::Done);
    assert_eq!(s.state.output_int_register(25), host.sequence());
    assert!(!h.state().moving);
    let t_stop = v_at_stop / decel;
    assert!(
        (cycles as f64 - t_stop / period).abs() <= 3.0,
        "{cycles} cycles to stop, expected about {}",
        t_stop / period
    );
    let braked = s.state.actual_q[0] - q_at_stop;
    let expected = v_at_stop * v_at_stop / (2.0 * decel);
    assert!(
        (braked - expected).abs() < 0.01,
        "braked over {braked} rad, expected {expected}"
    );
    assert!(
        s.state.actual_q[0] < target[0] - 0.5,
        "stopped short of the target"
    );
    // Back to ready, the program takes the next command.
    while host.is_busy() {
        s.cycle(&mut host);
    }
    host.request(Request::Stop { a: 1.0 }).unwrap();
    assert_eq!(s.run(&mut host, 100).0, HostEvent::Done);
}

#[test]
fn target_outside_limits_protective_stops_and_reports_error() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut host = HostProtocol::new(0, 0);
    start_program(&h, &mut s, &mut host);
    let mut pose = s.state.actual_tcp_pose;
    pose[2] = -0.45; // below the table (the tool floor is 0.35 m below the base)
    host.request(Request::MoveL {
        pose,
        v: 0.2,
        a: 1.0,
    })
    .unwrap();
    let (ev, _) = s.run(&mut host, 100);
    assert_eq!(ev, HostEvent::Aborted(AbortReason::ProtectiveStop));
    assert_eq!(h.state().safety_mode, 3);
}

#[test]
fn dropped_connection_is_reported() {
    let h = sim(Clock::RealTime, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    s.client.receive_state(&mut s.state).unwrap();
    h.drop_rtde_connections();
    let err = loop {
        match s.client.receive_state(&mut s.state) {
            Ok(()) => continue,
            Err(e) => break e,
        }
    };
    assert!(matches!(err, RtdeError::Disconnected), "{err:?}");
    assert!(matches!(
        s.client.receive_state(&mut s.state),
        Err(RtdeError::Disconnected)
    ));
}

#[test]
fn stalled_packages_time_out_then_resume() {
    let h = sim(Clock::RealTime, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    s.client.receive_state(&mut s.state).unwrap();
    s.client
        .set_read_timeout(Duration::from_millis(50))
        .unwrap();
    h.stall_packets(u64::MAX);
    // Drain what was already sent, then the stall shows as a timeout.
    let err = loop {
        match s.client.receive_state(&mut s.state) {
            Ok(()) => continue,
            Err(e) => break e,
        }
    };
    assert!(matches!(err, RtdeError::Timeout), "{err:?}");
    h.stall_packets(0);
    s.client.set_read_timeout(Duration::from_secs(2)).unwrap();
    let before = s.state.timestamp;
    s.client.receive_state(&mut s.state).unwrap();
    assert!(s.state.timestamp > before);
    assert!(h.state().packages_withheld > 0);
}

#[test]
fn watchdog_stops_the_program_when_heartbeats_stop() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut s = connect(&h, 500.0);
    let mut host = HostProtocol::new(0, 0);
    start_program(&h, &mut s, &mut host);
    // No more input packages: step the sim directly. The last package of `start_program` may
    // still be in flight on the sim's RTDE thread: applied after a few steps it resets the
    // heartbeat age late (a later trip), and stepped past before it lands the age counts from
    // the package before it (one tick earlier, seen on a loaded machine). So the trip may come
    // from tick 100 on, anywhere within 1 s (5 watchdog periods), rather than at exactly 101.
    let mut ticks = 0;
    while h.state().watchdog_trips == 0 && ticks < 500 {
        h.step(1);
        ticks += 1;
    }
    assert!(
        ticks >= 100,
        "tripped after {ticks} ticks, before 1/5 s without heartbeat"
    );
    assert_eq!(h.state().watchdog_trips, 1, "no trip within {ticks} ticks");
    assert_eq!(h.state().runtime_state, 1);
    // It trips once: the stopped program has no watchdog left to trip.
    h.step(200);
    assert_eq!(h.state().watchdog_trips, 1);
}

#[test]
fn dashboard_client_powers_up_and_recovers_from_a_protective_stop() {
    use drivers::dashboard::{
        DashboardClient, DashboardError, ProgramState, RobotMode, SafetyStatus,
    };
    let h = spawn(SimConfig {
        clock: Clock::Lockstep,
        ..SimConfig::default()
    })
    .unwrap();
    let mut d = DashboardClient::connect(h.dashboard_addr(), Duration::from_secs(2)).unwrap();
    assert_eq!(d.robot_mode().unwrap(), RobotMode::PowerOff);
    d.power_on().unwrap();
    assert_eq!(d.robot_mode().unwrap(), RobotMode::Idle);
    d.brake_release().unwrap();
    assert_eq!(d.robot_mode().unwrap(), RobotMode::Running);
    assert_eq!(d.safety_status().unwrap(), SafetyStatus::Normal);
    assert_eq!(d.polyscope_version().unwrap().major, 5);
    d.load("cell.urp").unwrap();
    assert_eq!(
        d.program_state().unwrap(),
        (ProgramState::Stopped, "cell.urp".to_owned())
    );
    h.protective_stop();
    assert_eq!(d.safety_status().unwrap(), SafetyStatus::ProtectiveStop);
    assert!(matches!(
        d.unlock_protective_stop(),
        Err(DashboardError::Refused { .. })
    ));
    h.step(5 * 500 + 1);
    d.unlock_protective_stop().unwrap();
    d.close_safety_popup().unwrap();
    assert_eq!(d.safety_status().unwrap(), SafetyStatus::Normal);
    d.play().unwrap();
    d.stop().unwrap();
    let reply = d.send("make coffee").unwrap();
    assert_eq!(reply, "could not understand: 'make coffee'");
}

#[test]
fn ur_link_stop_program_quits_our_program() {
    use controller::hw::RobotLink;
    use controller::io::{Outputs, RobotInputs};
    use drivers::cell_link::UrLink;

    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    h.with_robot(|r| r.start_program("cell_program", 5.0))
        .unwrap();
    let mut link = UrLink::connect(h.rtde_addr(), ClientConfig::default(), 500.0, 0).unwrap();
    let mut inputs = RobotInputs::default();
    let mut out = Outputs::none();
    for tick in 0..20 {
        link.read_state(tick, &mut inputs);
        link.write_command(&out);
    }
    assert!(h.state().program_running);
    // The program has acknowledged the sequence number the host holds (none sent yet, both
    // 0): a Quit under that number would be ignored, so it must carry a new one.
    assert_eq!(link.state().output_int_register(25), 0);
    out.stop_program = true;
    for tick in 20..25 {
        link.read_state(tick, &mut inputs);
        link.write_command(&out);
    }
    let st = h.state();
    assert!(!st.program_running, "the program quit");
    assert_eq!(st.runtime_state, 1);
}

/// Waits up to 3 s for the simulated controller to settle on whether a program runs.
fn program_after_send(h: &SimHandle) -> (bool, Option<String>) {
    let mut last = (false, None);
    for _ in 0..60 {
        std::thread::sleep(Duration::from_millis(50));
        last = h.with_robot(|r| (r.program.is_some(), r.program_error.clone()));
        if last.0 || last.1.is_some() {
            break;
        }
    }
    last
}

#[test]
fn the_script_port_discards_a_script_whose_sender_did_not_read_and_runs_ours() {
    use std::io::{Read, Write};
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let text = ProgramParams::default().render();
    // What the sender used to do: write, close, never read the controller's stream.
    {
        let mut c = std::net::TcpStream::connect(h.script_addr()).unwrap();
        c.write_all(text.as_bytes()).unwrap();
        c.shutdown(std::net::Shutdown::Write).unwrap();
    }
    let (running, why) = program_after_send(&h);
    assert!(!running);
    assert!(why.unwrap_or_default().contains("discarded"));
    // A client that reads the reply: the version message comes first.
    let mut c = std::net::TcpStream::connect(h.script_addr()).unwrap();
    let old_style = format!("{text}cell_program()\n");
    c.write_all(old_style.as_bytes()).unwrap();
    c.shutdown(std::net::Shutdown::Write).unwrap();
    let mut reply = Vec::new();
    c.read_to_end(&mut reply).unwrap_or(0);
    assert!(reply.len() >= 79, "{} bytes", reply.len());
    assert_eq!(reply[4], 20, "a robot message");
    assert_eq!(reply[14], 3, "of kind version");
    drop(c);
    // ... but the line after `end` is outside the program: the controller refuses it.
    let (running, why) = program_after_send(&h);
    assert!(!running);
    assert!(why.unwrap_or_default().contains("outside def"));
    // Our sender reads the reply before closing, and our program has nothing after `end`.
    h.with_robot(|r| r.program_error = None);
    send_program(
        h.script_addr(),
        &ProgramParams::default(),
        Duration::from_secs(2),
    )
    .unwrap();
    let (running, why) = program_after_send(&h);
    assert!(running, "{why:?}");
}

#[test]
fn in_local_mode_an_e_series_refuses_scripts_play_and_load() {
    use drivers::dashboard::DashboardClient;
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    h.set_remote_control(false);
    let mut d = DashboardClient::connect(h.dashboard_addr(), Duration::from_secs(2)).unwrap();
    assert_eq!(d.is_in_remote_control().unwrap(), Some(false));
    assert!(d.play().is_err());
    assert!(d.load("cell.urp").is_err());
    send_program(
        h.script_addr(),
        &ProgramParams::default(),
        Duration::from_secs(2),
    )
    .unwrap();
    let (running, why) = program_after_send(&h);
    assert!(!running);
    assert!(why.unwrap_or_default().contains("Local mode"));
    h.set_remote_control(true);
    assert_eq!(d.is_in_remote_control().unwrap(), Some(true));
    h.with_robot(|r| r.program_error = None);
    send_program(
        h.script_addr(),
        &ProgramParams::default(),
        Duration::from_secs(2),
    )
    .unwrap();
    assert!(program_after_send(&h).0);
}

#[test]
fn a_cb3_is_not_asked_for_500_hz_and_the_error_says_so() {
    use drivers::cell_link::UrLink;
    let h = sim(Clock::Lockstep, ControllerModel::Cb3);
    let e = UrLink::connect(h.rtde_addr(), ClientConfig::default(), 500.0, 0)
        .err()
        .expect("500 Hz refused on a CB3");
    assert!(
        matches!(e, RtdeError::FrequencyTooHigh { max, major: 3, .. } if max == 125.0),
        "{e}"
    );
    assert!(e.to_string().contains("125 Hz"), "{e}");
    UrLink::connect(h.rtde_addr(), ClientConfig::default(), 125.0, 0).expect("125 Hz is served");
}

/// A `UrLink` driven cycle by cycle, as the control loop drives it.
struct Driven {
    link: drivers::cell_link::UrLink,
    inputs: controller::io::RobotInputs,
    tick: u64,
}

impl Driven {
    /// Our program sent (its watchdog at `watchdog_hz`) and running, and a link to the
    /// simulator that sends it again when it finds it stopped.
    fn start(h: &SimHandle, watchdog_hz: f64) -> Driven {
        let params = ProgramParams {
            watchdog_hz,
            ..ProgramParams::default()
        };
        send_program(h.script_addr(), &params, Duration::from_secs(2)).unwrap();
        assert!(program_after_send(h).0);
        let link =
            drivers::cell_link::UrLink::connect(h.rtde_addr(), ClientConfig::default(), 500.0, 0)
                .unwrap()
                .resend_program_to(h.script_addr(), params);
        Driven {
            link,
            inputs: controller::io::RobotInputs::default(),
            tick: 0,
        }
    }

    fn cycle(&mut self, out: &controller::io::Outputs, n: u32) {
        use controller::hw::RobotLink;
        for _ in 0..n {
            self.link.read_state(self.tick, &mut self.inputs);
            self.link.write_command(out);
            self.tick += 1;
        }
    }

    /// Cycles (with wall time for the script port) until the program runs; whether it did
    /// within 400 cycles.
    fn until_running(&mut self, h: &SimHandle, out: &controller::io::Outputs) -> bool {
        for _ in 0..400 {
            self.cycle(out, 1);
            std::thread::sleep(Duration::from_millis(2));
            if h.state().program_running {
                return true;
            }
        }
        false
    }
}

#[test]
fn after_a_watchdog_stop_a_reconnecting_link_sends_the_program_again() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut d = Driven::start(&h, ProgramParams::default().watchdog_hz);
    let out = controller::io::Outputs::none();
    d.cycle(&out, 20);
    assert!(h.state().program_running);
    assert_eq!(
        d.link.resends, 0,
        "nothing to resend while the program plays"
    );
    // The network drops; the heartbeat watchdog stops the program meanwhile.
    h.drop_rtde_connections();
    h.with_robot(|r| r.stop_program());
    let running = d.until_running(&h, &out);
    assert!(d.link.reconnects >= 1);
    assert_eq!(d.link.resends, 1);
    assert!(running, "the program runs again");
}

#[test]
fn after_a_protective_stop_the_link_stops_the_paused_program_and_sends_it_again() {
    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut d = Driven::start(&h, 5.0);
    d.link = d.link.stop_paused_program_via(h.dashboard_addr());
    let out = controller::io::Outputs::none();
    d.cycle(&out, 20);
    let target = [1.0, -1.0, 1.0, -1.0, -1.0, 1.0];
    d.link.request_joint_move(target, 0.5, 1.0);
    d.cycle(&out, 200);
    assert!(h.state().moving);
    h.protective_stop();
    d.cycle(&out, 5);
    // Paused with the move pending: the link stops the program from the dashboard at once.
    assert_eq!(d.link.paused_stops, 1);
    assert_eq!(h.state().runtime_state, 1, "stopped, not paused");
    // The operator unlocks the stop after UR's 5 s (the arm braked to rest meanwhile); the
    // link sends the program again.
    d.cycle(&out, 5 * 500);
    let at = h.state().q;
    assert!(!h.state().moving);
    assert_eq!(d.link.resends, 0, "not while the protective stop is active");
    assert!(h.with_robot(|r| r.unlock_protective_stop()));
    assert!(d.until_running(&h, &out), "the program runs again");
    assert_eq!(d.link.resends, 1);
    // The abandoned move never continues: the arm stays where the stop left it.
    d.cycle(&out, 500);
    assert_eq!(h.state().q, at);
    assert!(!h.state().moving);
    assert_eq!(d.link.paused_stops, 1);
}

#[test]
fn after_an_emergency_stop_the_link_sends_the_program_again_but_not_after_a_quit() {
    use drivers::dashboard::DashboardClient;

    let h = sim(Clock::Lockstep, ControllerModel::ESeries);
    let mut d = Driven::start(&h, 5.0);
    let mut out = controller::io::Outputs::none();
    d.cycle(&out, 20);
    h.with_robot(|r| r.emergency_stop());
    d.cycle(&out, 50);
    assert_eq!(d.link.resends, 0, "not while the emergency stop is active");
    // The operator releases the button, powers on and releases the brakes.
    h.with_robot(|r| r.release_emergency_stop());
    let mut dash = DashboardClient::connect(h.dashboard_addr(), Duration::from_secs(2)).unwrap();
    dash.power_on().unwrap();
    dash.brake_release().unwrap();
    assert!(d.until_running(&h, &out), "the program runs again");
    assert_eq!(d.link.resends, 1);
    // A program the cell told to quit stays stopped.
    out.stop_program = true;
    d.cycle(&out, 5);
    out.stop_program = false;
    for _ in 0..100 {
        d.cycle(&out, 1);
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(!h.state().program_running);
    assert_eq!(d.link.resends, 1);
}
