//! The real cell's hardware edge: the two D435i on capture threads of their own (the bin
//! camera's frames fused into heightmaps, the conveyor camera's measured into items, each
//! handed to the control loop through [`controller::camera`]'s latest-value slot), and
//! [`RealCell`], the hardware traits of the controller over them and the robot's RTDE link.
//! Nothing here waits on a camera: the control thread takes the newest value when there is one.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use calibration::{CalibrationFile, FusionParams, HeightmapFusion, ItemMeasurer, ItemParams};
use controller::camera::{self, latest, Latest};
use controller::hw::{BinCamera, CellPanel, Conveyor, ConveyorCamera, RobotLink, Suction};
use controller::io::{BinObs, CellSignals, ItemObs, Outputs, RobotInputs};

use super::{DepthCamera, DepthStreamConfig, RealsenseError};
use crate::cell_link::UrLink;
use crate::panel::PanelFlags;

/// How long a capture thread waits for a frame before it looks at its stop flag again.
const FRAME_WAIT: Duration = Duration::from_millis(500);

/// Errors of starting the cameras.
#[derive(Debug, thiserror::Error)]
pub enum CellCameraError {
    #[error("camera {serial}: {source}")]
    Camera {
        serial: String,
        source: RealsenseError,
    },
    #[error(transparent)]
    Setup(#[from] controller::camera::CameraSetupError),
}

impl From<std::io::Error> for CellCameraError {
    fn from(e: std::io::Error) -> Self {
        CellCameraError::Setup(e.into())
    }
}

/// The stream a camera is opened with: its calibrated resolution at 30 fps.
pub fn stream_of(i: &calibration::Intrinsics) -> DepthStreamConfig {
    DepthStreamConfig {
        width: i.width,
        height: i.height,
        fps: 30,
    }
}

/// Both cameras' capture threads; they stop (and are joined) when this is dropped.
pub struct RealCameras {
    bin: Latest<BinObs>,
    item: Latest<ItemObs>,
    /// The control tick, stored by the control thread: a bin frame records when it was taken.
    tick: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl RealCameras {
    /// Opens the two D435i by the serial numbers of `cal` (as configured) and starts them.
    pub fn open(
        bin_serial: &str,
        conveyor_serial: &str,
        cal: &CalibrationFile,
    ) -> Result<RealCameras, CellCameraError> {
        let open = |serial: &str, i: &calibration::Intrinsics| {
            DepthCamera::open(serial, stream_of(i), None).map_err(|source| {
                CellCameraError::Camera {
                    serial: serial.into(),
                    source,
                }
            })
        };
        let bin = open(bin_serial, &cal.bin_camera.intrinsics)?;
        let conveyor = open(conveyor_serial, &cal.conveyor_camera.intrinsics)?;
        RealCameras::start(bin, Some(conveyor), cal)
    }

    /// Capture threads over cameras already open (live, or `.bag` playback): the bin camera,
    /// and the conveyor camera if given (without it no item is ever reported).
    pub fn start(
        bin: DepthCamera,
        conveyor: Option<DepthCamera>,
        cal: &CalibrationFile,
    ) -> Result<RealCameras, CellCameraError> {
        RealCameras::start_at(bin, conveyor, cal, 0)
    }

    /// [`RealCameras::start`] with the control tick already at `tick`, so that even the first
    /// frame records it (a tick set after the start races the first frame).
    pub fn start_at(
        bin: DepthCamera,
        conveyor: Option<DepthCamera>,
        cal: &CalibrationFile,
        tick: u64,
    ) -> Result<RealCameras, CellCameraError> {
        let fusion = HeightmapFusion::from_calibration(cal, FusionParams::default())
            .map_err(camera::CameraSetupError::from)?;
        let measurer = ItemMeasurer::from_calibration(cal, ItemParams::default())
            .map_err(camera::CameraSetupError::from)?;
        let tick = Arc::new(AtomicU64::new(tick));
        let stop = Arc::new(AtomicBool::new(false));
        let (bin_tx, bin_rx) = latest();
        let (item_tx, item_rx) = latest();
        let mut threads = Vec::new();
        let (t, s) = (tick.clone(), stop.clone());
        threads.push(
            std::thread::Builder::new()
                .name("bin-camera".into())
                .spawn(move || bin_thread(bin, fusion, &t, &s, &bin_tx))?,
        );
        if let Some(conveyor) = conveyor {
            let s = stop.clone();
            threads.push(
                std::thread::Builder::new()
                    .name("conveyor-camera".into())
                    .spawn(move || conveyor_thread(conveyor, measurer, &s, &item_tx))?,
            );
        }
        Ok(RealCameras {
            bin: bin_rx,
            item: item_rx,
            tick,
            stop,
            threads,
        })
    }

    /// Tells the capture threads the control tick (a bin frame records the tick it was taken).
    pub fn set_tick(&self, tick: u64) {
        self.tick.store(tick, Ordering::Relaxed);
    }

    /// The bin camera's newest observation since the last poll.
    pub fn poll_bin(&self) -> Option<BinObs> {
        self.bin.poll()
    }

    /// The conveyor camera's newest measured item since the last poll.
    pub fn poll_item(&self) -> Option<ItemObs> {
        self.item.poll()
    }
}

impl Drop for RealCameras {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn bin_thread(
    mut cam: DepthCamera,
    mut fusion: HeightmapFusion,
    tick: &AtomicU64,
    stop: &AtomicBool,
    out: &camera::Publisher<BinObs>,
) {
    let mut frame = 0u32;
    while !stop.load(Ordering::Relaxed) {
        // The tick when the frame came, not when the wait for it began.
        match cam.next_frame(FRAME_WAIT, |f| {
            let captured = tick.load(Ordering::Relaxed);
            fusion
                .fuse(f)
                .map(|hm| camera::bin_obs(frame, captured, hm))
        }) {
            Ok(Ok(obs)) => {
                frame = frame.wrapping_add(1);
                if !out.publish(obs) {
                    return;
                }
            }
            Ok(Err(e)) => log::warn!("bin camera fusion: {e}"),
            Err(e) => log::warn!("bin camera: {e}"),
        }
    }
}

fn conveyor_thread(
    mut cam: DepthCamera,
    mut measurer: ItemMeasurer,
    stop: &AtomicBool,
    out: &camera::Publisher<ItemObs>,
) {
    let mut frame = 0u32;
    while !stop.load(Ordering::Relaxed) {
        match cam.next_frame(FRAME_WAIT, |f| {
            measurer.measure(f).map(|m| camera::item_of(&m))
        }) {
            Ok(Ok(item)) => {
                frame = frame.wrapping_add(1);
                if !out.publish(ItemObs { frame, item }) {
                    return;
                }
            }
            // No item under the camera is the usual case between arrivals.
            Ok(Err(e)) => log::debug!("conveyor camera: {e}"),
            Err(e) => log::warn!("conveyor camera: {e}"),
        }
    }
}

/// The real cell: the robot over RTDE (suction and conveyor on its digital outputs), the two
/// cameras, and the operator's stop and resume (the bin exchange is confirmed by a resume).
pub struct RealCell {
    link: UrLink,
    cameras: RealCameras,
    flags: PanelFlags,
    exchange: bool,
}

impl RealCell {
    pub fn new(link: UrLink, cameras: RealCameras, flags: PanelFlags) -> RealCell {
        RealCell {
            link,
            cameras,
            flags,
            exchange: false,
        }
    }
}

impl RobotLink for RealCell {
    fn read_state(&mut self, tick: u64, out: &mut RobotInputs) {
        self.cameras.set_tick(tick);
        self.link.read_state(tick, out);
    }
    fn write_command(&mut self, out: &Outputs) {
        self.link.write_command(out);
    }
}

impl BinCamera for RealCell {
    fn poll_bin(&mut self, _tick: u64) -> Option<BinObs> {
        self.cameras.poll_bin()
    }
}

impl ConveyorCamera for RealCell {
    fn poll_item(&mut self, _tick: u64) -> Option<ItemObs> {
        self.cameras.poll_item()
    }
}

impl Conveyor for RealCell {
    fn set_running(&mut self, on: bool) {
        self.link.set_running(on);
    }
}

impl Suction for RealCell {
    fn set_suction(&mut self, on: bool) {
        self.link.set_suction(on);
    }
}

impl CellPanel for RealCell {
    fn signals(&mut self, _tick: u64) -> CellSignals {
        let resume = self.flags.take_resume();
        CellSignals {
            shutdown: self.flags.shutdown(),
            resume,
            bin_ready: self.exchange && resume,
        }
    }
    fn set_exchange_request(&mut self, on: bool) {
        if on && !self.exchange {
            log::info!("bin full: exchange it, then send SIGUSR1");
        }
        self.exchange = on;
    }
}
