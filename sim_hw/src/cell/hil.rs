//! Hardware in the loop: the real robot link (a UR controller, or `cell sim-ur5`, over RTDE in
//! real time) with simulated peripherals around it — the conveyor and its photo-eye, the
//! vacuum sensor, the world of boxes, and both cameras rendered and fused through the real
//! perception path ([`super::perception`]). Nothing here waits on a camera: frames are handed
//! over when their thread has them (latest value), as on the real cell.
//!
//! The simulated operator exchanges full bins; resuming after a safe stop and shutting down
//! are the caller's (signals, see `cell run --config`).

use controller::config::CellGeometry;
use controller::hw::{BinCamera, CellPanel, Conveyor, ConveyorCamera, RobotLink, Suction};
use controller::io::{BinObs, CellSignals, ItemObs, MotionCommand, Outputs, RobotInputs};
use drivers::cell_link::UrLink;
use drivers::panel::PanelFlags;
use planner::dataset::Sequence;
use planner::geometry::Item;

use super::perception::{BinJob, CameraNoise, Cameras, ItemJob, PerceptionError};
use super::world::{yaw_of, World};
use super::IkThread;

/// A real robot link with simulated peripherals.
pub struct HilCell {
    pub link: UrLink,
    pub world: World,
    cameras: Cameras,
    ik: IkThread,
    flags: PanelFlags,
    camera_period: u32,
    conveyor_ticks: u32,
    exchange_ticks: u32,
    yaw: f64,
    frame: u32,
    bin_busy: bool,
    last_bin: Option<(u64, BinObs)>,
    rendering: u64,
    item_busy: Option<u64>,
    measured: Option<(u64, Item)>,
    exchange_request: bool,
    exchange_count: u32,
}

impl HilCell {
    pub fn new(
        link: UrLink,
        geometry: CellGeometry,
        manifests: Vec<Sequence>,
        flags: PanelFlags,
        cameras: Cameras,
    ) -> Result<HilCell, PerceptionError> {
        Ok(HilCell {
            link,
            cameras,
            world: World::new(geometry, manifests),
            ik: IkThread::spawn()?,
            flags,
            camera_period: 15,
            conveyor_ticks: 250,
            exchange_ticks: 500,
            yaw: 0.0,
            frame: 0,
            bin_busy: false,
            last_bin: None,
            rendering: 0,
            item_busy: None,
            measured: None,
            exchange_request: false,
            exchange_count: 0,
        })
    }

    /// A cell with the simulated cameras (noise-free, through the real fusion and measurement)
    /// of `geometry` around the link `connect` opens once they run: what `cameras.source =
    /// "sim"` runs (the link last, so the robot's data stream does not queue up unread).
    pub fn with_sim_cameras<E: From<PerceptionError>>(
        connect: impl FnOnce() -> Result<UrLink, E>,
        geometry: CellGeometry,
        manifests: Vec<Sequence>,
        flags: PanelFlags,
    ) -> Result<HilCell, E> {
        let cameras = Cameras::start(&geometry, CameraNoise::none())?;
        Ok(HilCell::new(
            connect()?,
            geometry,
            manifests,
            flags,
            cameras,
        )?)
    }
}

impl RobotLink for HilCell {
    fn read_state(&mut self, tick: u64, out: &mut RobotInputs) {
        self.link.read_state(tick, out);
        let s = *self.link.state();
        let suction = s.digital_output(drivers::io::SUCTION_OUTPUT as u32);
        let conveyor = s.digital_output(drivers::io::CONVEYOR_OUTPUT as u32);
        // The simulated vacuum sensor: suction on and the cup on an item (or holding one).
        let vacuum = suction && self.world.item_under_cup(&s.actual_tcp_pose);
        if out.fresh {
            self.world.update(
                &s.actual_tcp_pose,
                self.yaw,
                suction,
                vacuum,
                conveyor,
                self.conveyor_ticks,
            );
        }
        out.vacuum = vacuum;
        out.photo_eye = self.world.at_pick().is_some();
    }

    fn write_command(&mut self, out: &Outputs) {
        if let Some(MotionCommand::MoveL { pose, .. }) = out.command {
            self.yaw = yaw_of(&pose);
            // As in the simulated cell: transit in joint space, to the solution nearest home.
            if let Some(q) = self.ik.solve(pose) {
                self.link.request_joint_move(q, 3.0, 12.0);
                let mut o = *out;
                o.command = None;
                self.link.write_command(&o);
                return;
            }
        }
        self.link.write_command(out);
    }
}

impl BinCamera for HilCell {
    fn poll_bin(&mut self, tick: u64) -> Option<BinObs> {
        let mut out = None;
        if self.bin_busy {
            if let Some(r) = self.cameras.bin.try_recv() {
                self.bin_busy = false;
                self.last_bin = Some((self.rendering, r.obs));
                out = Some(r.obs);
            }
        }
        if self.bin_busy || !tick.is_multiple_of(self.camera_period as u64) {
            return out;
        }
        self.frame += 1;
        let version = self.world.version();
        if let Some((v, mut obs)) = self.last_bin {
            if v == version {
                // Noise-free and unchanged: the frame would be the same.
                obs.frame = self.frame;
                obs.captured = tick;
                return Some(obs);
            }
        }
        let boxes = self.world.bin_boxes();
        let job = BinJob::of(self.frame, tick, boxes, false);
        if self.cameras.bin.send(job) {
            self.bin_busy = true;
            self.rendering = version;
        }
        out
    }
}

impl ConveyorCamera for HilCell {
    fn poll_item(&mut self, tick: u64) -> Option<ItemObs> {
        let arrival = self.world.arrivals();
        if let Some(of) = self.item_busy {
            if let Some(r) = self.cameras.conveyor.try_recv() {
                self.item_busy = None;
                if let (Some(item), true) = (r, of == arrival) {
                    self.measured = Some((of, item));
                }
            }
        }
        if !tick.is_multiple_of(self.camera_period as u64) {
            return None;
        }
        let at_pick = self.world.at_pick()?;
        match self.measured {
            Some((a, item)) if a == arrival => Some(ItemObs {
                frame: self.frame,
                item,
            }),
            _ => {
                if self.item_busy.is_none() {
                    let job = ItemJob {
                        frame: self.frame,
                        item: at_pick,
                        blind: false,
                    };
                    if self.cameras.conveyor.send(job) {
                        self.item_busy = Some(arrival);
                    }
                }
                None
            }
        }
    }
}

impl Conveyor for HilCell {
    fn set_running(&mut self, on: bool) {
        self.link.set_running(on);
    }
}

impl Suction for HilCell {
    fn set_suction(&mut self, on: bool) {
        self.link.set_suction(on);
    }
}

impl CellPanel for HilCell {
    fn signals(&mut self, _tick: u64) -> CellSignals {
        let mut s = CellSignals {
            shutdown: self.flags.shutdown(),
            resume: self.flags.take_resume(),
            bin_ready: false,
        };
        if self.exchange_request {
            self.exchange_count += 1;
            if self.exchange_count == self.exchange_ticks {
                self.world.exchange_bin();
            }
            s.bin_ready = self.exchange_count >= self.exchange_ticks;
        } else {
            self.exchange_count = 0;
        }
        s
    }

    fn set_exchange_request(&mut self, on: bool) {
        self.exchange_request = on;
    }
}
