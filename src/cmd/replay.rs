//! `cell replay LOG`: re-runs the control steps of a recorded log and checks that every output
//! and cycle record is identical.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use controller::replay::{replay, ReplayOutcome};

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A log written by `cell run --record`.
    pub log: PathBuf,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let f = std::fs::File::open(&args.log)
        .with_context(|| format!("opening {}", args.log.display()))?;
    let outcome = replay(std::io::BufReader::new(f))
        .with_context(|| format!("replaying {}", args.log.display()))?;
    match outcome {
        ReplayOutcome::Identical { cycles } => {
            println!(
                "{}: {cycles} cycles replayed, all identical",
                args.log.display()
            );
            Ok(())
        }
        ReplayOutcome::Diverged {
            tick,
            field,
            recorded,
            replayed,
        } => {
            eprintln!("recorded: {recorded}\nreplayed: {replayed}");
            bail!(
                "{}: diverged at tick {tick}, field {field}",
                args.log.display()
            )
        }
    }
}
