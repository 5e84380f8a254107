//! `cell eval`: policies over benchmark sequences.
use clap::Args;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Comma-separated policy names.
    #[arg(long, default_value = "first-fit")]
    pub policy: String,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("eval of {} not implemented yet", args.policy)
}
