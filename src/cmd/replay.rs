//! `cell replay LOG`: re-runs the control steps of a recorded log and checks that every output
//! and cycle record is identical; `--animate FILE` draws the run as an animation instead.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use controller::interlock::Interlock;
use controller::io::DecisionKind;
use controller::replay::{replay, ReplayOutcome};
use planner::geometry::BinDims;

use cell::pictures::BinModel;

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A log written by `cell run --record`.
    pub log: PathBuf,
    /// Instead of checking: write an animated GIF of the run, one frame per pack or unpack
    /// (the item moved outlined in red), the buffer beside the bin, a frame per safe stop and
    /// recovery with its interlock. It reads only the log, so a real cell's log works too.
    #[arg(long, value_name = "FILE")]
    pub animate: Option<PathBuf>,
    /// With `--animate`: how long each frame shows (ms).
    #[arg(long, default_value_t = 500)]
    pub frame_ms: u32,
    /// With `--animate`: also write each frame as a PNG into this folder.
    #[arg(long, value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// With `--animate`: at most this many frames (the first ones).
    #[arg(long, default_value_t = 400)]
    pub max_frames: usize,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    if let Some(out) = &args.animate {
        return animate(&args, out);
    }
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

fn animate(args: &ReplayArgs, out: &std::path::Path) -> anyhow::Result<()> {
    use controller::record::{LogReader, LogRecord};
    let f = std::fs::File::open(&args.log)
        .with_context(|| format!("opening {}", args.log.display()))?;
    let mut r = LogReader::open(std::io::BufReader::new(f))
        .with_context(|| format!("reading {}", args.log.display()))?;
    let header: serde_json::Value = serde_json::from_str(&r.header)
        .with_context(|| format!("{}: the log header", args.log.display()))?;
    let cfg: controller::config::ControllerConfig =
        serde_json::from_value(header["config"].clone())
            .with_context(|| format!("{}: the configuration in the header", args.log.display()))?;
    let g = cfg.geometry.bin;
    let dims = BinDims {
        l: g.l,
        w: g.w,
        h: g.h,
    };
    let mut scene = BinModel::default();
    let mut frames = Vec::new();
    let mut stopped: Option<u8> = None;
    let mut stops = 0;
    while let Some(rec) = r
        .next_record()
        .with_context(|| format!("reading {}", args.log.display()))?
    {
        if frames.len() >= args.max_frames {
            break;
        }
        match rec {
            LogRecord::Decision { tick, d } => {
                if let Some(what) = scene.apply(&d) {
                    let moved = matches!(
                        d.kind,
                        DecisionKind::Pack | DecisionKind::Unpack | DecisionKind::Reconciled { .. }
                    )
                    .then_some(d.seq);
                    frames.push(scene.frame(dims, moved, &what, None, tick, cfg.period_s)?);
                }
            }
            LogRecord::Cycle(c) => {
                let now = (c.interlock != 0).then_some(c.interlock);
                if now != stopped {
                    let name = |code: u8| {
                        Interlock::from_code(code)
                            .map_or("unknown".to_string(), |i| i.name().to_uppercase())
                    };
                    let alert = match (stopped, now) {
                        (_, Some(code)) => {
                            stops += 1;
                            format!("SAFE STOP: {}", name(code))
                        }
                        (Some(code), None) => format!("RESUMED AFTER {}", name(code)),
                        (None, None) => String::new(),
                    };
                    frames.push(scene.frame(dims, None, "", Some(&alert), c.tick, cfg.period_s)?);
                    stopped = now;
                }
            }
            _ => {}
        }
    }
    if frames.is_empty() {
        bail!("{}: no pack, unpack or stop to animate", args.log.display());
    }
    if let Some(dir) = &args.frames {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (k, f) in frames.iter().enumerate() {
            let p = dir.join(format!("frame-{k:04}.png"));
            let png = f
                .encode_png()
                .map_err(|e| anyhow::anyhow!("encoding {}: {e}", p.display()))?;
            std::fs::write(&p, png).with_context(|| format!("writing {}", p.display()))?;
        }
    }
    let delay = (args.frame_ms / 10).clamp(1, u32::from(u16::MAX)) as u16;
    let bytes = cell::pictures::gif(&frames, delay)?;
    std::fs::write(out, &bytes).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}: {} frames ({} safe stops) written to {} ({} bytes)",
        args.log.display(),
        frames.len(),
        stops,
        out.display(),
        bytes.len()
    );
    Ok(())
}
