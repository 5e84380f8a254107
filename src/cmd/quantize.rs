//! `cell quantize`: makes the int8 model of an f32 export again, calibrated as `cell train`
//! calibrates its own export (the arg-max policy's states on 50 generated sequences of the
//! dataset, seeds 2 000 000..), with the exporter's current weight range, in the MDP `cell eval`
//! plays the network alone in. For a fine-tuned network (`--init`) that is the MDP it was trained
//! and calibrated in, so the file is the same; a run from scratch with no per-item unpack limit
//! is calibrated at `cell eval`'s limit (2), which `pun.env` does not record.

use anyhow::{anyhow, bail, Context};
use clap::Args;
use planner::dataset::DatasetKind;
use planner::mdp::EnvConfig;
use planner::pun::onnx;
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct QuantizeArgs {
    /// The f32 model (ONNX from `cell train`).
    #[arg(long)]
    pub model: PathBuf,
    /// data1 | data2 | data3: the generator of the calibration sequences (data1 for a model
    /// trained on the mix, as `cell train` does).
    #[arg(long)]
    pub dataset: String,
    /// Buffer capacity B the model was trained for.
    #[arg(long, default_value_t = 12)]
    pub buffer: usize,
    /// Calibration sequences.
    #[arg(long, default_value_t = super::train::CALIBRATION_SEQUENCES)]
    pub sequences: usize,
    /// Output file (the int8 ONNX model).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: QuantizeArgs) -> anyhow::Result<()> {
    let kind = DatasetKind::parse(&args.dataset)
        .ok_or_else(|| anyhow!("--dataset must be data1, data2 or data3"))?;
    if args.buffer > planner::mdp::MAX_BUFFER {
        bail!("--buffer at most {}", planner::mdp::MAX_BUFFER);
    }
    let bytes = std::fs::read(&args.model)
        .with_context(|| format!("cannot read --model {}", args.model.display()))?;
    let net = onnx::import_f32(&bytes).map_err(|e| anyhow!("{}: {e}", args.model.display()))?;
    // Calibrated in the MDP the network alone is played in (`cell eval`), which is the one
    // `cell train` fine-tuned and calibrated it in: the masks, swaps and unpack depth its
    // `pun.env` records (a model without it is a first-generation one, trained with the
    // heuristic masks), under the rule it was trained in.
    let trained = onnx::env_of(&bytes);
    let base = EnvConfig {
        rule: trained.map_or(planner::Rule::Code, |t| t.trained_rule()),
        ..EnvConfig::dataset(kind, args.buffer)
    };
    let env_cfg = super::pun_eval::env_for_model(
        &bytes,
        &super::pun_eval::PunArgs::default(),
        super::pun_eval::NETWORK_POLICY,
        base,
    );
    let want = planner::mdp::obs_len(env_cfg.dims, env_cfg.buffer)
        + net.cfg.derived * env_cfg.dims.cells();
    if net.cfg.obs_len != want {
        bail!(
            "the model takes {} inputs, a {}-item buffer gives {want}: pass the --buffer it was trained for",
            net.cfg.obs_len,
            env_cfg.buffer,
        );
    }
    let (out, calib, states) =
        super::train::int8_export(&net, env_cfg, kind, args.sequences, trained)?;
    std::fs::write(&args.out, &out)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    log::info!(
        "{}: {} calibration states, layer input maxima {:?} -> {} ({} bytes)",
        args.model.display(),
        states,
        calib.max_input,
        args.out.display(),
        out.len()
    );
    Ok(())
}
