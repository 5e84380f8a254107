//! The controller's UR link through the fault-injecting proxy (`sim_hw::netfault`) on each of
//! the three ports it uses: RTDE, the script port and the dashboard.

use std::time::Duration;

use controller::hw::RobotLink;
use controller::io::{Outputs, RobotInputs};
use drivers::cell_link::UrLink;
use drivers::rtde::ClientConfig;
use drivers::urscript::{send_program, ProgramParams};
use sim_hw::netfault::{FaultProxy, Framing, NetFault};
use sim_hw::ur5::{spawn, Clock, ControllerModel, SimConfig, SimHandle};

fn sim() -> SimHandle {
    spawn(SimConfig {
        clock: Clock::Lockstep,
        model: ControllerModel::ESeries,
        powered: true,
        ..SimConfig::default()
    })
    .expect("sim starts")
}

struct Driven {
    link: UrLink,
    inputs: RobotInputs,
    tick: u64,
}

impl Driven {
    fn new(link: UrLink) -> Driven {
        Driven {
            link,
            inputs: RobotInputs::default(),
            tick: 0,
        }
    }

    fn cycle(&mut self, n: u32) {
        let out = Outputs::none();
        for _ in 0..n {
            self.link.read_state(self.tick, &mut self.inputs);
            self.link.write_command(&out);
            self.tick += 1;
        }
    }

    /// Cycles with wall time for the script port until the program runs (at most `n`).
    fn until_running(&mut self, h: &SimHandle, n: u32) -> bool {
        for _ in 0..n {
            self.cycle(1);
            std::thread::sleep(Duration::from_millis(2));
            if h.state().program_running {
                return true;
            }
        }
        false
    }

    /// Simulated seconds the link's state is behind the robot after a cycle that found
    /// everything the robot had sent already there (in lockstep the robot answers each input
    /// a moment later: a cycle right after a write could not tell a backlog from the answer).
    fn lag(&mut self, h: &SimHandle) -> f64 {
        std::thread::sleep(Duration::from_millis(20));
        self.cycle(1);
        std::thread::sleep(Duration::from_millis(20));
        h.state().time - self.link.state().timestamp
    }
}

fn link_to(addr: std::net::SocketAddr) -> UrLink {
    let cfg = ClientConfig {
        read_timeout: Duration::from_millis(50),
        ..ClientConfig::default()
    };
    UrLink::connect(addr, cfg, 500.0, 0).expect("link")
}

fn start_program(h: &SimHandle) -> ProgramParams {
    let params = ProgramParams::default();
    send_program(h.script_addr(), &params, Duration::from_secs(2)).expect("program sent");
    for _ in 0..60 {
        if h.state().program_running {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(h.state().program_running);
    params
}

#[test]
fn late_and_repeated_state_packages_leave_the_link_on_the_freshest() {
    let h = sim();
    let proxy = FaultProxy::spawn(h.rtde_addr(), Framing::Rtde).expect("proxy");
    let mut d = Driven::new(link_to(proxy.addr()));
    d.cycle(20);
    let lag0 = d.lag(&h);
    assert!(
        lag0.abs() < 0.0105,
        "lockstep: at most a period behind ({lag0})"
    );
    // Both directions repeated: the robot ticks twice and answers three times.
    proxy.arm(NetFault::Duplicate);
    d.cycle(10);
    assert!(
        (d.lag(&h) - lag0).abs() < 1e-9,
        "a repeated package must not leave the link behind: lag {} against {lag0}",
        d.lag(&h)
    );
    // A package held past the read timeout comes late, with the ones sent after it.
    proxy.arm(NetFault::Delay(130));
    d.cycle(10);
    assert!(
        (d.lag(&h) - lag0).abs() < 1e-9,
        "a late package must not leave the link behind: lag {} against {lag0}",
        d.lag(&h)
    );
    assert!(d.link.stale_skipped() >= 2, "{}", d.link.stale_skipped());
    // Split packages are put together again; nothing is missed.
    proxy.arm(NetFault::Split);
    d.cycle(1);
    assert!(d.inputs.link_up);
    d.cycle(1);
    assert!(d.inputs.fresh);
    let s = proxy.stats();
    assert_eq!((s.duplicated, s.delayed, s.split), (1, 1, 1));
}

#[test]
fn a_cut_or_truncated_link_reads_as_disconnected_and_reconnects() {
    let h = sim();
    let proxy = FaultProxy::spawn(h.rtde_addr(), Framing::Rtde).expect("proxy");
    let mut d = Driven::new(link_to(proxy.addr()));
    d.cycle(10);
    assert!(d.inputs.fresh);
    proxy.arm(NetFault::Truncate);
    let mut down = 0;
    for _ in 0..10 {
        d.cycle(1);
        down += u32::from(!d.inputs.link_up);
    }
    assert!(down >= 1, "a half package then the end is a lost link");
    assert!(d.inputs.link_up && d.inputs.fresh, "and it comes back");
    // Cut, with the next three connections refused.
    proxy.arm(NetFault::Cut { refuse: 3 });
    let mut down = 0;
    for _ in 0..20 {
        d.cycle(1);
        down += u32::from(!d.inputs.link_up);
    }
    assert!(down >= 4, "down while the proxy refuses: {down} cycles");
    assert!(d.inputs.link_up && d.inputs.fresh);
    assert_eq!(d.link.reconnects, 2);
    assert_eq!(proxy.stats().refused, 3);
}

#[test]
fn a_program_cut_short_on_the_script_port_is_sent_again() {
    let h = sim();
    let params = start_program(&h);
    let script = FaultProxy::spawn(h.script_addr(), Framing::Bytes).expect("proxy");
    let mut d = Driven::new(link_to(h.rtde_addr()).resend_program_to(script.addr(), params));
    d.cycle(20);
    // The network drops and the robot's watchdog stops the program; the first send of it
    // again arrives cut in half.
    script.arm(NetFault::Truncate);
    h.drop_rtde_connections();
    h.with_robot(|r| r.stop_program());
    assert!(
        d.until_running(&h, 2000),
        "the program runs again (resends {})",
        d.link.resends
    );
    let s = script.stats();
    assert_eq!(s.truncated, 1);
    assert_eq!(
        s.connections, 2,
        "the cut-short send, then a whole one a second later"
    );
    // The cut-short send counts as sent when the robot's greeting got through before the cut.
    assert!((1..=2).contains(&d.link.resends), "{}", d.link.resends);
    // The link sees it playing (and stops trying).
    d.cycle(5);
    // Refused outright the next time: tried again a second later.
    script.arm(NetFault::Cut { refuse: 1 });
    h.drop_rtde_connections();
    h.with_robot(|r| r.stop_program());
    let ran = d.until_running(&h, 2000);
    assert!(
        ran,
        "the program runs again: resends {}, {:?}, error {:?}",
        d.link.resends,
        script.stats(),
        h.with_robot(|r| r.program_error.clone())
    );
    assert_eq!(script.stats().refused, 1);
}

#[test]
fn a_dashboard_refused_once_still_stops_the_paused_program() {
    let h = sim();
    let params = start_program(&h);
    let dash = FaultProxy::spawn(h.dashboard_addr(), Framing::Bytes).expect("proxy");
    let mut d = Driven::new(
        link_to(h.rtde_addr())
            .resend_program_to(h.script_addr(), params)
            .stop_paused_program_via(dash.addr()),
    );
    d.cycle(20);
    dash.arm(NetFault::Cut { refuse: 1 });
    h.protective_stop();
    d.cycle(5);
    assert_eq!(d.link.paused_stops, 0, "the dashboard was not reached");
    assert_eq!(h.state().runtime_state, 4, "still paused");
    d.cycle(600);
    assert_eq!(
        d.link.paused_stops, 1,
        "stopped at the next try, a second later"
    );
    assert_eq!(h.state().runtime_state, 1, "stopped, not paused");
    assert_eq!(dash.stats().refused, 1);
}

#[test]
fn a_program_the_cell_told_to_quit_is_not_sent_again_after_a_reconnect() {
    let h = sim();
    let params = start_program(&h);
    let mut d = Driven::new(link_to(h.rtde_addr()).resend_program_to(h.script_addr(), params));
    d.cycle(20);
    use controller::hw::RobotLink;
    let quit = Outputs {
        stop_program: true,
        ..Outputs::none()
    };
    for _ in 0..5 {
        d.link.read_state(d.tick, &mut d.inputs);
        d.link.write_command(&quit);
        d.tick += 1;
    }
    for _ in 0..50 {
        d.cycle(1);
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(!h.state().program_running, "the program quit");
    // The link drops and comes back: the quit program stays quit.
    h.drop_rtde_connections();
    assert!(!d.until_running(&h, 1200), "sent again after a quit");
    assert!(d.link.reconnects >= 1);
    assert_eq!(d.link.resends, 0);
}
