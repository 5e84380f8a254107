//! `cell sim-ur5`: the simulated UR5 controller, standalone (like URSim).

use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;
use sim_hw::ur5::{spawn, Clock, ControllerModel, SimConfig};

#[derive(Args, Debug)]
pub struct SimUr5Args {
    /// RTDE port (the real controller uses 30004).
    #[arg(long, default_value_t = 30004)]
    pub rtde_port: u16,
    /// Dashboard port (the real controller uses 29999).
    #[arg(long, default_value_t = 29999)]
    pub dashboard_port: u16,
    /// Script port our program is sent to (the real controller uses 30003).
    #[arg(long, default_value_t = 30003)]
    pub script_port: u16,
    /// Controller software version to report: 5.x (e-Series, 500 Hz) or 3.x (CB3, 125 Hz).
    #[arg(long, default_value = "5.11.1")]
    pub version: String,
    /// Deterministic stepped clock: package k+1 only after the input package for tick k.
    #[arg(long)]
    pub lockstep: bool,
    /// Start powered on with brakes released instead of POWER_OFF.
    #[arg(long)]
    pub powered: bool,
    /// The teach pendant switched to Local mode (e-Series): scripts from the network, `play`
    /// and `load` are refused until it is switched back to Remote Control.
    #[arg(long)]
    pub local_mode: bool,
    /// Address to bind (loopback by default).
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: std::net::IpAddr,
}

pub fn run(args: SimUr5Args) -> anyhow::Result<()> {
    let Some(model) = ControllerModel::from_version(&args.version) else {
        bail!(
            "unsupported controller version {:?}: use 5.x or 3.x",
            args.version
        );
    };
    let cfg = SimConfig {
        model,
        clock: if args.lockstep {
            Clock::Lockstep
        } else {
            Clock::RealTime
        },
        rtde_port: args.rtde_port,
        dashboard_port: args.dashboard_port,
        script_port: args.script_port,
        bind_ip: args.bind,
        powered: args.powered,
        ..SimConfig::default()
    };
    let sim = spawn(cfg).context("starting the simulated UR5")?;
    if args.local_mode {
        sim.set_remote_control(false);
    }
    // Machine-readable line for scripts that start the simulator on port 0.
    println!(
        "sim-ur5 ready rtde={} dashboard={} script={}",
        sim.rtde_addr().port(),
        sim.dashboard_addr().port(),
        sim.script_addr().port()
    );
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}
