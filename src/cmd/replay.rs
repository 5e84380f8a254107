//! `cell replay LOG`: re-runs the control steps of a recorded log and checks that every output
//! and cycle record is identical; `--animate FILE` draws the run as an animation instead.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use controller::interlock::Interlock;
use controller::io::{BinSpot, Decision, DecisionKind};
use controller::replay::{replay, ReplayOutcome};
use planner::geometry::BinDims;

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

/// The bin as the decisions of a log built it (the planner's model, which the controller
/// checks against the bin camera), with the buffer.
#[derive(Default)]
struct Scene {
    bin: u32,
    items: u16,
    boxes: Vec<(u32, BinSpot, bool)>,
    buffer: Vec<(u32, BinSpot)>,
    packed: u32,
    unpacked: u32,
}

impl Scene {
    fn apply(&mut self, d: &Decision) -> Option<String> {
        match d.kind {
            DecisionKind::BinStarted { items } => {
                *self = Scene {
                    bin: self.bin + u32::from(self.items > 0 || !self.boxes.is_empty()),
                    items,
                    ..Scene::default()
                };
                None
            }
            DecisionKind::Pack => {
                let from_buffer = self.buffer.iter().position(|(s, _)| *s == d.seq);
                let again = from_buffer.is_some();
                if let Some(k) = from_buffer {
                    self.buffer.remove(k);
                }
                self.boxes.push((d.seq, d.spot, again));
                self.packed += 1;
                Some(format!(
                    "PACK ITEM {}{} AT {},{},{}",
                    d.seq + 1,
                    if again { " FROM THE BUFFER" } else { "" },
                    d.spot.x,
                    d.spot.y,
                    d.spot.z
                ))
            }
            DecisionKind::Unpack => {
                if let Some(k) = self.boxes.iter().position(|(s, _, _)| *s == d.seq) {
                    let (s, spot, _) = self.boxes.remove(k);
                    self.buffer.push((s, spot));
                }
                self.unpacked += 1;
                Some(format!("UNPACK ITEM {} TO THE BUFFER", d.seq + 1))
            }
            DecisionKind::Reconciled { moved: true } => {
                if let Some(b) = self.boxes.iter_mut().find(|(s, _, _)| *s == d.seq) {
                    b.1 = d.spot;
                }
                Some(format!("ITEM {} FOUND MOVED: MODEL CORRECTED", d.seq + 1))
            }
            _ => None,
        }
    }

    fn frame(
        &self,
        dims: BinDims,
        moved: Option<u32>,
        what: &str,
        alert: Option<&str>,
        tick: u64,
        period_s: f64,
    ) -> anyhow::Result<tiny_skia::Pixmap> {
        use crate::pictures::{ramp, render, Box3, Picture};
        let last = f64::from(self.items.saturating_sub(1).max(1));
        let to_box = |seq: u32, s: &BinSpot, again: bool| Box3 {
            at: [s.x, s.y, s.z],
            size: [s.size.l, s.size.w, s.size.h],
            colour: ramp(f64::from(seq) / last),
            outline: if moved == Some(seq) {
                Some([230, 30, 30])
            } else {
                again.then_some([255, 255, 255])
            },
        };
        let boxes: Vec<Box3> = self
            .boxes
            .iter()
            .map(|(q, s, a)| to_box(*q, s, *a))
            .collect();
        let buffer: Vec<Box3> = self
            .buffer
            .iter()
            .rev()
            .map(|(q, s)| to_box(*q, s, false))
            .collect();
        let caption = [
            format!(
                "BIN {}  T {:.1} S  PACKED {}  UNPACKED {}",
                self.bin,
                tick as f64 * period_s,
                self.packed,
                self.unpacked
            ),
            what.to_string(),
        ];
        let hi = format!("{}", self.items.max(1));
        render(&Picture {
            dims,
            boxes: &boxes,
            buffer: &buffer,
            caption: &caption,
            key: Some(("ARRIVAL", "1", &hi)),
            swatches: &[
                ([230, 30, 30], "MOVED NOW"),
                ([255, 255, 255], "PACKED AGAIN"),
            ],
            alert,
        })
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
    let mut scene = Scene::default();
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
    let bytes = crate::pictures::gif(&frames, delay)?;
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
