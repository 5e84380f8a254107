//! `cell`: the packing-cell controller binary.
//!
//! Every subcommand lives in its own module under `src/cmd/`; this file only parses the command
//! line and dispatches.

mod cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "cell", version = concat!(env!("CARGO_PKG_VERSION"), " (", env!("CELL_GIT_REV"), ")"), about = "Robotic packing cell controller")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the cell: simulated (--sim) or real (--config cell.toml).
    Run(cmd::run::RunArgs),
    /// Re-run a recorded cycle log and check every output.
    Replay(cmd::replay::ReplayArgs),
    /// Control-step compute time and simulated throughput.
    Bench(cmd::bench::BenchArgs),
    /// Evaluate packing policies over a benchmark dataset.
    Eval(cmd::eval::EvalArgs),
    /// Calibrate cameras and the bin frame (extrinsics, bin-frame, check, --sim-auto N).
    Calibrate(cmd::calibrate::CalibrateArgs),
    /// Print the bin heightmap of a depth recording.
    Heightmap(cmd::heightmap::HeightmapArgs),
    /// Train PUN (A2C) and export it to ONNX.
    Train(cmd::train::TrainArgs),
    /// Expert iteration: train PUN's network on what pun-search decides (rounds, --resume).
    Distill(cmd::distill::DistillArgs),
    /// Make the int8 model of an f32 PUN export again (calibrated like `cell train`'s).
    Quantize(cmd::quantize::QuantizeArgs),
    /// Learn a state value for pun-search from its own episodes.
    Value(cmd::value::ValueArgs),
    /// Many simulated bins with random faults, every bin checked (ledger, world, model, recovery).
    Soak(cmd::soak::SoakArgs),
    /// Run a simulated UR5 controller (RTDE, dashboard, script port) on loopback.
    SimUr5(cmd::sim_ur5::SimUr5Args),
    /// Plot a CSV table (x, then one column per series) as a PNG.
    Plot(cmd::plot::PlotArgs),
}

fn main() -> anyhow::Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    match cli.command {
        Command::Run(args) => cmd::run::run(args),
        Command::Replay(args) => cmd::replay::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Calibrate(args) => cmd::calibrate::run(args),
        Command::Heightmap(args) => cmd::heightmap::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Distill(args) => cmd::distill::run(args),
        Command::Quantize(args) => cmd::quantize::run(args),
        Command::Value(args) => cmd::value::run(args),
        Command::SimUr5(args) => cmd::sim_ur5::run(args),
        Command::Soak(args) => cmd::soak::run(args),
        Command::Plot(args) => cmd::plot::run(args),
    }
}
