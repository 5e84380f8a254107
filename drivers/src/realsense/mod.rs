//! RealSense D435i depth cameras through `realsense-rust` 1.3 (librealsense 2.56): open a
//! camera by serial number with a depth stream configuration, read its intrinsics and depth
//! units, hand frames to fusion with at most one copy, record to `.bag`, and play `.bag` files
//! back.

pub mod cell;

use std::path::Path;
use std::time::Duration;

use calibration::depth_dump::DepthRecording;
use calibration::{DepthFrame, DistortionModel, Intrinsics};
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{DepthFrame as RsDepthFrame, FrameEx};
use realsense_rust::kind::{Rs2DistortionModel, Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, FrameWaitError, InactivePipeline};
use thiserror::Error;

/// Errors of the RealSense driver.
#[derive(Debug, Error)]
pub enum RealsenseError {
    #[error("librealsense: {0}")]
    Sdk(String),
    #[error("timed out waiting for a frame")]
    Timeout,
    #[error("the frame set holds no depth frame")]
    NoDepth,
    #[error("unexpected depth frame: {0}")]
    Format(String),
    #[error("unsupported distortion model {0}")]
    Distortion(String),
}

fn sdk(e: impl std::fmt::Display) -> RealsenseError {
    RealsenseError::Sdk(e.to_string())
}

/// Depth stream settings (a D435i supports e.g. 1280×720 and 848×480 at 30 fps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DepthStreamConfig {
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

impl Default for DepthStreamConfig {
    fn default() -> Self {
        DepthStreamConfig {
            width: 1280,
            height: 720,
            fps: 30,
        }
    }
}

/// Converts librealsense intrinsics into ours.
pub fn intrinsics_from_rs(
    i: &realsense_rust::base::Rs2Intrinsics,
) -> Result<Intrinsics, RealsenseError> {
    let d = i.distortion();
    let model = match d.model {
        Rs2DistortionModel::None => DistortionModel::None,
        Rs2DistortionModel::BrownConrady => DistortionModel::BrownConrady,
        Rs2DistortionModel::BrownConradyInverse => DistortionModel::InverseBrownConrady,
        other => return Err(RealsenseError::Distortion(format!("{other:?}"))),
    };
    Ok(Intrinsics {
        width: i.width() as u32,
        height: i.height() as u32,
        fx: f64::from(i.fx()),
        fy: f64::from(i.fy()),
        ppx: f64::from(i.ppx()),
        ppy: f64::from(i.ppy()),
        model,
        coeffs: d.coeffs.map(f64::from),
    })
}

/// A running depth stream: a live camera or a `.bag` playback.
pub struct DepthCamera {
    // Field order: the pipeline is dropped before the context it came from.
    pipeline: ActivePipeline,
    _context: Context,
    intrinsics: Intrinsics,
    depth_units_m: f32,
    /// Used only when a frame's rows are padded (stride ≠ width · 2): the single copy.
    packed: Vec<u16>,
}

impl DepthCamera {
    /// Opens the camera with serial number `serial`; records everything to `record_to` (a
    /// `.bag`) when given.
    pub fn open(
        serial: &str,
        stream: DepthStreamConfig,
        record_to: Option<&Path>,
    ) -> Result<Self, RealsenseError> {
        let serial = std::ffi::CString::new(serial).map_err(sdk)?;
        let mut config = Config::new();
        config.enable_device_from_serial(&serial).map_err(sdk)?;
        config.disable_all_streams().map_err(sdk)?;
        config
            .enable_stream(
                Rs2StreamKind::Depth,
                None,
                stream.width as usize,
                stream.height as usize,
                Rs2Format::Z16,
                stream.fps as usize,
            )
            .map_err(sdk)?;
        if let Some(path) = record_to {
            config.enable_record_to_file(path).map_err(sdk)?;
        }
        Self::start(config)
    }

    /// Plays a `.bag` recording back (in real time, as librealsense does; no looping).
    pub fn open_bag(path: &Path) -> Result<Self, RealsenseError> {
        let mut config = Config::new();
        config.enable_device_from_file(path, false).map_err(sdk)?;
        Self::start(config)
    }

    fn start(config: Config) -> Result<Self, RealsenseError> {
        let context = Context::new().map_err(sdk)?;
        let pipeline = InactivePipeline::try_from(&context).map_err(sdk)?;
        let pipeline = pipeline.start(Some(config)).map_err(sdk)?;
        let profile = pipeline
            .profile()
            .streams()
            .iter()
            .find(|s| s.kind() == Rs2StreamKind::Depth)
            .ok_or(RealsenseError::NoDepth)?;
        let intrinsics = intrinsics_from_rs(&profile.intrinsics().map_err(sdk)?)?;
        log::info!(
            "depth stream {}×{} ({:?}), fx {:.1}",
            intrinsics.width,
            intrinsics.height,
            intrinsics.model,
            intrinsics.fx
        );
        Ok(DepthCamera {
            pipeline,
            _context: context,
            intrinsics,
            depth_units_m: 0.001,
            packed: Vec::with_capacity(intrinsics.pixel_count()),
        })
    }

    /// Intrinsics of the depth stream, as the device reports them.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// Depth units of the last frame (metres per count; 0.001 before the first frame).
    pub fn depth_units_m(&self) -> f32 {
        self.depth_units_m
    }

    /// Waits for the next depth frame and lends it to `f`. The pixels are the SDK's own buffer
    /// when rows are unpadded (no copy), else packed once into a buffer of ours.
    pub fn next_frame<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&DepthFrame<'_>) -> R,
    ) -> Result<R, RealsenseError> {
        let frames = match self.pipeline.wait(Some(timeout)) {
            Ok(f) => f,
            Err(FrameWaitError::DidTimeoutBeforeFrameArrival) => {
                return Err(RealsenseError::Timeout)
            }
            Err(e) => return Err(sdk(e)),
        };
        let depth: Vec<RsDepthFrame> = frames.frames_of_type();
        let frame = depth.first().ok_or(RealsenseError::NoDepth)?;
        if frame.stream_profile().format() != Rs2Format::Z16 {
            return Err(RealsenseError::Format(format!(
                "{:?}",
                frame.stream_profile().format()
            )));
        }
        self.depth_units_m = frame.depth_units().map_err(sdk)?;
        let (w, h, stride) = (frame.width(), frame.height(), frame.stride());
        if w != self.intrinsics.width as usize || h != self.intrinsics.height as usize {
            return Err(RealsenseError::Format(format!("{w}×{h} frame")));
        }
        if stride < w * 2 || frame.get_data_size() < stride * h {
            return Err(RealsenseError::Format(format!(
                "stride {stride}, {} bytes",
                frame.get_data_size()
            )));
        }
        // SAFETY: `get_data` points at the frame's pixel buffer, which librealsense keeps alive
        // while `frame` lives (it does until the end of this function); its size was checked
        // above to hold `h` rows of `stride` bytes, and Z16 pixels are 2-byte aligned u16s.
        let bytes: &[u8] = unsafe {
            std::slice::from_raw_parts(
                (frame.get_data() as *const std::os::raw::c_void).cast::<u8>(),
                stride * h,
            )
        };
        let units = self.depth_units_m;
        let pixels: &[u16] = if stride == w * 2 && bytes.as_ptr().align_offset(2) == 0 {
            // SAFETY: same buffer, viewed as `w * h` u16 values; alignment checked just above.
            unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<u16>(), w * h) }
        } else {
            self.packed.clear();
            for row in bytes.chunks_exact(stride).take(h) {
                self.packed.extend(
                    row[..w * 2]
                        .chunks_exact(2)
                        .map(|c| u16::from_ne_bytes([c[0], c[1]])),
                );
            }
            &self.packed
        };
        Ok(f(&DepthFrame {
            width: w as u32,
            height: h as u32,
            depth_units_m: units,
            pixels,
        }))
    }
}

/// Reads up to `max_frames` depth frames of a `.bag` (the end of the file shows as a timeout).
pub fn read_bag_depth(path: &Path, max_frames: usize) -> Result<DepthRecording, RealsenseError> {
    let mut cam = DepthCamera::open_bag(path)?;
    let mut rec = DepthRecording {
        width: cam.intrinsics().width,
        height: cam.intrinsics().height,
        depth_units_m: 0.001,
        frames: Vec::new(),
    };
    while rec.frames.len() < max_frames {
        match cam.next_frame(Duration::from_millis(2000), |f| {
            (f.pixels.to_vec(), f.depth_units_m)
        }) {
            Ok((px, units)) => {
                rec.depth_units_m = units;
                rec.frames.push(px);
            }
            Err(RealsenseError::Timeout) if !rec.frames.is_empty() => break,
            Err(e) => return Err(e),
        }
    }
    Ok(rec)
}

/// Intrinsics of the depth stream recorded in a `.bag`.
pub fn bag_intrinsics(path: &Path) -> Result<Intrinsics, RealsenseError> {
    Ok(*DepthCamera::open_bag(path)?.intrinsics())
}
