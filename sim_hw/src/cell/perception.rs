//! The simulated cell's two cameras through the real perception path: the world's boxes are
//! rendered into Z16 depth frames ([`crate::camera`]) and turned into what the controller sees
//! by `calibration`'s [`HeightmapFusion`] (bin camera) and [`ItemMeasurer`] (conveyor camera),
//! the code the real cell runs on RealSense frames.
//!
//! Each camera has a thread of its own (rendering allocates and takes milliseconds; the control
//! thread must do neither). The control thread hands it a fixed-size job — a copy of the bin's
//! boxes, or the item at the pick position — and collects the fixed-size result exactly
//! [`CAMERA_LATENCY_TICKS`] ticks later (lockstep: it waits for the thread if needed), so a run
//! stays a pure function of its settings while rendering overlaps the control ticks.

use std::sync::mpsc::{sync_channel, Receiver, SyncSender};

use calibration::file::{
    BinCalibration, BufferCalibration, CameraCalibration, ConveyorCalibration,
};
use calibration::transform::RigidTransform;
use calibration::{
    CalibrationFile, DepthFrame, FusionParams, HeightmapFusion, Intrinsics, ItemMeasurer,
    ItemParams, CALIBRATION_VERSION,
};
use controller::camera;
use controller::config::CellGeometry;
use controller::io::BinObs;
use nalgebra::Isometry3;
use planner::geometry::Item;

use super::world::BinBox;
use crate::camera::cell::looking_down;
use crate::camera::{BinScene, ConveyorScene, DepthRenderer, NoiseModel};

/// Ticks from a frame's capture to its result reaching the control loop.
pub const CAMERA_LATENCY_TICKS: u64 = 3;
/// Most boxes a bin snapshot carries.
pub const MAX_BOXES: usize = 256;

/// Which depth noise the simulated cameras add.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraNoise {
    /// `None`: exact depth, only quantised to 1 mm.
    pub model: Option<NoiseModel>,
    /// Seed of the per-frame noise.
    pub seed: u64,
}

impl CameraNoise {
    pub fn none() -> CameraNoise {
        CameraNoise {
            model: None,
            seed: 0,
        }
    }

    /// The D435i-like model of [`NoiseModel::default`], optionally with more random holes.
    pub fn d435(seed: u64, hole_probability: Option<f64>) -> CameraNoise {
        let mut m = NoiseModel::default();
        if let Some(p) = hole_probability {
            m.hole_probability = p;
        }
        CameraNoise {
            model: Some(m),
            seed,
        }
    }

    fn model(&self) -> NoiseModel {
        self.model.unwrap_or_else(NoiseModel::none)
    }
}

/// The simulated cell's calibration: the bin frame at the bin's inner floor corner (axes
/// parallel to the robot base), its camera 0.9 m above the floor over the bin's centre, tilted
/// by 2° and 1°; the conveyor frame on the belt at the pick position, its camera 0.6 m above.
/// Both cameras stream 848×480 (a 3 cm cell is ~15 pixels wide in the bin camera).
pub fn sim_calibration(g: &CellGeometry) -> CalibrationFile {
    let o = g.bin_origin;
    let size = [
        g.bin.l as f64 * g.grid_m,
        g.bin.w as f64 * g.grid_m,
        g.bin.h as f64 * g.grid_m,
    ];
    let bin_pose = Isometry3::translation(o[0], o[1], o[2]);
    let bin_cam = bin_pose * looking_down([size[0] / 2.0, size[1] / 2.0, 0.9], 2.0, 1.0);
    let p = g.conveyor_pick;
    let conveyor_pose = Isometry3::translation(p[0], p[1], p[2]);
    let conveyor_cam = conveyor_pose * looking_down([0.0, 0.0, 0.6], 0.0, 0.0);
    CalibrationFile {
        version: CALIBRATION_VERSION,
        grid_unit_m: g.grid_m,
        bin: BinCalibration {
            pose: RigidTransform::from_isometry(&bin_pose),
            size_cells: [g.bin.l as u16, g.bin.w as u16, g.bin.h as u16],
        },
        buffer: BufferCalibration {
            pose: RigidTransform::from_isometry(&Isometry3::translation(-0.50, -0.50, -0.30)),
            size_m: [0.3, 0.3],
            slots: g.buffer_slots.len() as u16,
        },
        conveyor: ConveyorCalibration {
            pose: RigidTransform::from_isometry(&conveyor_pose),
            size_m: [0.4, 0.4],
        },
        bin_camera: CameraCalibration {
            serial: "sim-bin".into(),
            intrinsics: Intrinsics::d435_like(848, 480),
            camera_to_base: RigidTransform::from_isometry(&bin_cam),
        },
        conveyor_camera: CameraCalibration {
            serial: "sim-conveyor".into(),
            intrinsics: Intrinsics::d435_like(848, 480),
            camera_to_base: RigidTransform::from_isometry(&conveyor_cam),
        },
    }
}

/// Errors of starting the simulated cameras: those of starting any cell's cameras.
pub type PerceptionError = controller::camera::CameraSetupError;

/// The bin's boxes, copied into a fixed-size message.
#[derive(Clone, Copy, Debug)]
pub struct BinJob {
    pub frame: u32,
    pub captured: u64,
    pub boxes: [BinBox; MAX_BOXES],
    pub len: u16,
    /// Render a frame without any depth (a blinded camera).
    pub blind: bool,
}

/// What a bin frame fused into, and how long rendering and fusion took (wall clock,
/// informational only: it never reaches the control step).
impl BinJob {
    /// The job of a snapshot of the bin's boxes (the first [`MAX_BOXES`] of them).
    pub fn of(frame: u32, captured: u64, boxes: &[BinBox], blind: bool) -> BinJob {
        let mut job = BinJob {
            frame,
            captured,
            boxes: [BinBox {
                x: 0,
                y: 0,
                z: 0,
                size: controller::io::NO_ITEM,
                arrival: 0,
                repacked: false,
            }; MAX_BOXES],
            len: boxes.len().min(MAX_BOXES) as u16,
            blind,
        };
        for (d, b) in job.boxes.iter_mut().zip(boxes) {
            *d = *b;
        }
        job
    }
}

#[derive(Clone, Copy, Debug)]
pub struct BinResult {
    pub obs: BinObs,
    pub render_us: u32,
    pub fuse_us: u32,
}

#[derive(Clone, Copy, Debug)]
pub struct ItemJob {
    pub frame: u32,
    pub item: Item,
    pub blind: bool,
}

/// A camera worker: jobs in, results out, in order, at most one outstanding.
pub struct Worker<J, R> {
    tx: SyncSender<J>,
    rx: Receiver<R>,
}

impl<J: Send + 'static, R: Send + 'static> Worker<J, R> {
    fn spawn(name: &str, mut f: impl FnMut(J) -> R + Send + 'static) -> std::io::Result<Self> {
        let (tx, jobs) = sync_channel::<J>(1);
        let (done, rx) = sync_channel::<R>(1);
        std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                for j in jobs {
                    if done.send(f(j)).is_err() {
                        break;
                    }
                }
            })?;
        // The blocking receive sets up its per-thread context on first use: do it now.
        let _ = rx.recv_timeout(std::time::Duration::from_millis(1));
        Ok(Worker { tx, rx })
    }

    pub fn send(&self, j: J) -> bool {
        self.tx.send(j).is_ok()
    }

    /// The next result (waits: lockstep).
    pub fn recv(&self) -> Option<R> {
        self.rx.recv().ok()
    }

    /// The next result if it is ready (real time: never waits).
    pub fn try_recv(&self) -> Option<R> {
        self.rx.try_recv().ok()
    }
}

/// Renders and fuses bin frames.
struct BinCamera {
    renderer: DepthRenderer,
    fusion: HeightmapFusion,
    noise: CameraNoise,
    dims: [u16; 3],
    grid: f64,
    pixels: Vec<u16>,
}

impl BinCamera {
    fn run(&mut self, j: BinJob) -> BinResult {
        let started = std::time::Instant::now();
        let mut scene = BinScene::empty(self.dims, self.grid);
        for b in &j.boxes[..j.len as usize] {
            scene.add_cells(
                [b.x as u16, b.y as u16, b.z as u16],
                [b.size.l as u16, b.size.w as u16, b.size.h as u16],
            );
        }
        let mut model = self.noise.model();
        if j.blind {
            model.hole_probability = 1.0;
        }
        let seed = self.noise.seed ^ (j.frame as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        self.renderer
            .render(&scene.primitives(), &model, seed, &mut self.pixels);
        let rendered = std::time::Instant::now();
        let i = *self.renderer.intrinsics();
        let frame = DepthFrame {
            width: i.width,
            height: i.height,
            depth_units_m: model.depth_units_m as f32,
            pixels: &self.pixels,
        };
        let obs = match self.fusion.fuse(&frame) {
            Ok(hm) => camera::bin_obs(j.frame, j.captured, hm),
            Err(e) => {
                log::warn!("bin camera: {e}");
                camera::blind_bin_obs(
                    j.frame,
                    j.captured,
                    self.dims[0] as usize * self.dims[1] as usize,
                )
            }
        };
        let us = |d: std::time::Duration| d.as_micros().min(u32::MAX as u128) as u32;
        BinResult {
            obs,
            render_us: us(rendered - started),
            fuse_us: us(rendered.elapsed()),
        }
    }
}

/// Renders the conveyor and measures the item at the pick position.
struct ConveyorCamera {
    renderer: DepthRenderer,
    measurer: ItemMeasurer,
    noise: CameraNoise,
    grid: f64,
    pixels: Vec<u16>,
}

impl ConveyorCamera {
    fn run(&mut self, j: ItemJob) -> Option<Item> {
        let g = self.grid;
        // The item lies with its l side along the belt (the conveyor frame's x).
        let scene = ConveyorScene {
            centre: [0.0, 0.0],
            size_m: [
                j.item.l as f64 * g,
                j.item.w as f64 * g,
                j.item.h as f64 * g,
            ],
            yaw: 0.0,
        };
        let mut model = self.noise.model();
        if j.blind {
            model.hole_probability = 1.0;
        }
        let seed = !self.noise.seed ^ (j.frame as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        self.renderer
            .render(&scene.primitives(), &model, seed, &mut self.pixels);
        let i = *self.renderer.intrinsics();
        let frame = DepthFrame {
            width: i.width,
            height: i.height,
            depth_units_m: model.depth_units_m as f32,
            pixels: &self.pixels,
        };
        match self.measurer.measure(&frame) {
            Ok(m) => Some(camera::item_of(&m)),
            Err(e) => {
                log::debug!("conveyor camera: {e}");
                None
            }
        }
    }
}

/// Both simulated cameras of the cell.
pub struct Cameras {
    pub bin: Worker<BinJob, BinResult>,
    pub conveyor: Worker<ItemJob, Option<Item>>,
    pub calibration: CalibrationFile,
}

impl Cameras {
    pub fn start(g: &CellGeometry, noise: CameraNoise) -> Result<Cameras, PerceptionError> {
        let cal = sim_calibration(g);
        let bin_cam = cal.bin_camera_to_bin()?;
        let conv_cam = cal.conveyor_camera_to_conveyor()?;
        let mut bin = BinCamera {
            renderer: DepthRenderer::new(&cal.bin_camera.intrinsics, &bin_cam, true),
            fusion: HeightmapFusion::from_calibration(&cal, FusionParams::default())?,
            noise,
            dims: cal.bin.size_cells,
            grid: cal.grid_unit_m,
            pixels: Vec::with_capacity(cal.bin_camera.intrinsics.pixel_count()),
        };
        let mut conveyor = ConveyorCamera {
            renderer: DepthRenderer::new(&cal.conveyor_camera.intrinsics, &conv_cam, true),
            measurer: ItemMeasurer::from_calibration(&cal, ItemParams::default())?,
            noise,
            grid: cal.grid_unit_m,
            pixels: Vec::with_capacity(cal.conveyor_camera.intrinsics.pixel_count()),
        };
        Ok(Cameras {
            bin: Worker::spawn("sim-bin-camera", move |j| bin.run(j))?,
            conveyor: Worker::spawn("sim-conveyor-camera", move |j| conveyor.run(j))?,
            calibration: cal,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::io::HOLE;
    use planner::geometry::BinDims;

    fn cameras() -> Cameras {
        let g = CellGeometry::sim_default(BinDims::STANDARD);
        Cameras::start(&g, CameraNoise::none()).unwrap()
    }

    fn job(scene: &BinScene, frame: u32, blind: bool) -> BinJob {
        let u = scene.grid_unit_m;
        let c = |v: f64| (v / u).round() as u8;
        let boxes: Vec<BinBox> = scene
            .boxes
            .iter()
            .map(|(min, max)| BinBox {
                x: c(min[0]),
                y: c(min[1]),
                z: c(min[2]),
                size: Item::new(c(max[0] - min[0]), c(max[1] - min[1]), c(max[2] - min[2])),
                arrival: 0,
                repacked: false,
            })
            .collect();
        BinJob::of(frame, 0, &boxes, blind)
    }

    #[test]
    fn noise_free_bin_frames_fuse_to_the_true_heightmap() {
        let cams = cameras();
        let (mut holes, mut cells) = (0, 0);
        for seed in 0..12 {
            let scene = BinScene::random([10, 10, 10], 0.03, 25, seed);
            let truth = scene.heightmap();
            assert!(cams.bin.send(job(&scene, seed as u32, false)));
            let r = cams.bin.recv().unwrap();
            for (k, &t) in truth.iter().enumerate() {
                let seen = r.obs.heights[k];
                cells += 1;
                if seen == HOLE {
                    holes += 1;
                } else {
                    assert_eq!(seen as u16, t, "seed {seed}, cell {k}");
                }
            }
            assert_eq!(
                r.obs.holes as usize,
                r.obs.heights[..100].iter().filter(|h| **h == HOLE).count()
            );
        }
        // Occluded pits are flagged, not guessed; most of the bin is seen.
        assert!(holes * 10 < cells, "{holes} holes of {cells} cells");
    }

    #[test]
    fn a_blind_frame_is_all_holes() {
        let cams = cameras();
        let scene = BinScene::random([10, 10, 10], 0.03, 10, 1);
        assert!(cams.bin.send(job(&scene, 1, true)));
        let r = cams.bin.recv().unwrap();
        assert_eq!(r.obs.holes, 100);
        assert!(r.obs.heights[..100].iter().all(|h| *h == HOLE));
    }

    #[test]
    fn every_data1_item_size_is_measured_exactly() {
        let cams = cameras();
        let mut frame = 0;
        for l in 1..=5u8 {
            for w in 1..=5u8 {
                for h in [1u8, 3, 5] {
                    frame += 1;
                    let item = Item::new(l, w, h);
                    assert!(cams.conveyor.send(ItemJob {
                        frame,
                        item,
                        blind: false
                    }));
                    assert_eq!(cams.conveyor.recv(), Some(Some(item)), "{item:?}");
                }
            }
        }
        assert!(cams.conveyor.send(ItemJob {
            frame: 0,
            item: Item::new(2, 3, 1),
            blind: true
        }));
        assert_eq!(cams.conveyor.recv(), Some(None));
    }
}
