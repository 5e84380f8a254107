//! `cell heightmap`: the bin heightmap of the first frames of a depth recording.
//!
//! Recordings are RealSense `.bag` files (needs the `realsense` feature) or CELLZ16 raw depth
//! dumps (`calibration::depth_dump`, always available). With several frames, each cell gets the
//! median of its valid per-frame heights and is invalid only if no frame measured it.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use calibration::depth_dump::{DepthRecording, MAGIC};
use calibration::{CalibrationFile, DepthFrame, FusionParams, HeightmapFusion};
use clap::Args;

#[derive(Args, Debug)]
pub struct HeightmapArgs {
    /// Depth recording: a RealSense .bag (feature `realsense`) or a CELLZ16 dump.
    #[arg(long)]
    pub bag: PathBuf,
    #[arg(long)]
    pub calibration: PathBuf,
    /// Frames to fuse from the start of the recording.
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// Print `{"heightmap": [[...]], "invalid": [[...]]}` (rows along the bin's x axis).
    #[arg(long)]
    pub json: bool,
}

/// Reads up to `max_frames` frames of a recording, by content: CELLZ16 dumps by their magic,
/// anything else as a RealSense .bag.
pub fn read_recording_frames(path: &Path, max_frames: usize) -> anyhow::Result<DepthRecording> {
    let mut head = [0u8; 8];
    {
        use std::io::Read;
        let mut f =
            std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
        let n = f.read(&mut head)?;
        if n == 8 && &head == MAGIC {
            let mut r = std::io::BufReader::new(std::fs::File::open(path)?);
            let mut rec = DepthRecording::read_from(&mut r)
                .with_context(|| format!("reading {}", path.display()))?;
            rec.frames.truncate(max_frames);
            return Ok(rec);
        }
    }
    read_bag(path, max_frames)
}

/// All frames of a recording (see [`read_recording_frames`]).
pub fn read_recording(path: &Path) -> anyhow::Result<DepthRecording> {
    read_recording_frames(path, usize::MAX)
}

#[cfg(feature = "realsense")]
fn read_bag(path: &Path, max_frames: usize) -> anyhow::Result<DepthRecording> {
    Ok(drivers::realsense::read_bag_depth(path, max_frames)?)
}

#[cfg(not(feature = "realsense"))]
fn read_bag(path: &Path, _max_frames: usize) -> anyhow::Result<DepthRecording> {
    bail!(
        "{} is not a CELLZ16 depth dump; reading RealSense .bag files needs a build with the \
         `realsense` feature (cargo build --release --features realsense, see README)",
        path.display()
    )
}

pub fn run(args: HeightmapArgs) -> anyhow::Result<()> {
    let cal = CalibrationFile::load(&args.calibration)?;
    let rec = read_recording_frames(&args.bag, args.frames.max(1))?;
    if rec.frames.is_empty() {
        bail!("{} holds no depth frame", args.bag.display());
    }
    let mut fusion = HeightmapFusion::from_calibration(&cal, FusionParams::default())?;
    let cells = usize::from(cal.bin.size_cells[0]) * usize::from(cal.bin.size_cells[1]);
    let mut per_cell: Vec<Vec<u16>> = vec![Vec::new(); cells];
    let mut last = None;
    for px in &rec.frames {
        let hm = fusion.fuse(&DepthFrame {
            width: rec.width,
            height: rec.height,
            depth_units_m: rec.depth_units_m,
            pixels: px,
        })?;
        for (i, cell) in per_cell.iter_mut().enumerate() {
            if !hm.invalid[i] {
                cell.push(hm.heights[i]);
            }
        }
        last = Some(hm.clone());
    }
    let Some(mut hm) = last else {
        bail!("no frame fused");
    };
    for (i, cell) in per_cell.iter_mut().enumerate() {
        cell.sort_unstable();
        hm.invalid[i] = cell.is_empty();
        hm.heights[i] = cell.get(cell.len() / 2).copied().unwrap_or(0);
    }
    if args.json {
        let out = serde_json::json!({
            "heightmap": hm.height_rows(),
            "invalid": hm.invalid_rows(),
        });
        println!("{out}");
    } else {
        println!(
            "{} frame(s), {}×{} cells (rows along x), {} invalid (shown as '?'):",
            rec.frames.len(),
            hm.length,
            hm.width,
            hm.invalid_count()
        );
        for x in 0..hm.length {
            let row: Vec<String> = (0..hm.width)
                .map(|y| {
                    if hm.is_invalid(x, y) {
                        "  ?".to_string()
                    } else {
                        format!("{:3}", hm.height(x, y))
                    }
                })
                .collect();
            println!("{}", row.join(""));
        }
    }
    Ok(())
}
