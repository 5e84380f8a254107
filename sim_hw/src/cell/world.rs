//! The simulated world of boxes: conveyor, bin, buffer slots, gripper, reject lane.

use controller::config::CellGeometry;
use nalgebra::{Rotation3, Vector3};
use planner::dataset::Sequence;
use planner::geometry::{Item, MAX_CELLS};

/// A box in the bin (grid units).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BinBox {
    pub x: u8,
    pub y: u8,
    pub z: u8,
    pub size: Item,
    /// Its place in the bin's order (0: the first item that arrived).
    pub arrival: u16,
    /// It was unpacked (to the buffer) and packed again.
    pub repacked: bool,
}

/// A bin that left the cell.
#[derive(Clone, Debug)]
pub struct FinishedBin {
    pub index: usize,
    pub boxes: Vec<BinBox>,
    pub heights: [u8; MAX_CELLS],
}

#[derive(Clone, Copy, Debug)]
struct Held {
    /// Sides as it lay where it was picked (l along x).
    item: Item,
    yaw: f64,
    /// See [`BinBox::arrival`] and [`BinBox::repacked`].
    arrival: u16,
    unpacked: bool,
}

/// Everything physical in the cell apart from the robot.
pub struct World {
    g: CellGeometry,
    manifests: Vec<Sequence>,
    manifest: usize,
    next: usize,
    conveyor_progress: u32,
    at_pick: Option<Item>,
    bin: Vec<BinBox>,
    heights: Vec<u8>,
    buffer: Vec<Option<Item>>,
    /// Arrival order of the item in each buffer slot.
    buffer_arrival: Vec<u16>,
    /// Arrival order of the item at the pick position.
    pick_arrival: u16,
    held: Option<Held>,
    dropped: Option<Item>,
    pub rejected: u32,
    pub dropped_total: u32,
    pub misplaced: u32,
    pub finished: Vec<FinishedBin>,
    spare: Vec<Vec<BinBox>>,
    /// Counts changes of the bin's contents (the bin camera re-renders only after one).
    version: u64,
    /// Counts items arriving at the pick position.
    arrivals: u64,
    /// Fault: the next item released into the bin lands shifted by this many cells.
    displace_next: Option<(i8, i8)>,
    pub displaced: u32,
}

/// Tolerance of "the cup touches the top face" (m).
const TOUCH: f64 = 0.004;

/// Yaw of the tool (the commanded orientation: the simulated arm's linear moves track
/// position exactly but not orientation).
pub fn yaw_of(pose: &[f64; 6]) -> f64 {
    let r = Rotation3::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
    let x = r * Vector3::x();
    x[1].atan2(x[0])
}

impl World {
    pub fn new(g: CellGeometry, manifests: Vec<Sequence>) -> World {
        let cells = g.bin.l as usize * g.bin.w as usize;
        let slots = g.buffer_slots.len();
        let n = manifests.len();
        World {
            g,
            manifests,
            manifest: 0,
            next: 0,
            conveyor_progress: 0,
            at_pick: None,
            bin: Vec::with_capacity(MAX_CELLS),
            heights: vec![0; cells],
            buffer: vec![None; slots],
            buffer_arrival: vec![0; slots],
            pick_arrival: 0,
            held: None,
            dropped: None,
            rejected: 0,
            dropped_total: 0,
            misplaced: 0,
            finished: Vec::with_capacity(n),
            spare: (0..n).map(|_| Vec::with_capacity(MAX_CELLS)).collect(),
            version: 0,
            arrivals: 0,
            displace_next: None,
            displaced: 0,
        }
    }

    /// Changes so far of the bin's contents.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Items that arrived at the pick position so far.
    pub fn arrivals(&self) -> u64 {
        self.arrivals
    }

    /// The next item released into the bin lands `(dx, dy)` cells off where the cup put it
    /// (kept inside the bin).
    pub fn displace_next(&mut self, dx: i8, dy: i8) {
        self.displace_next = Some((dx, dy));
    }

    pub fn heights(&self) -> &[u8] {
        &self.heights
    }

    pub fn bin_boxes(&self) -> &[BinBox] {
        &self.bin
    }

    pub fn at_pick(&self) -> Option<Item> {
        self.at_pick
    }

    pub fn holding(&self) -> bool {
        self.held.is_some()
    }

    pub fn buffer(&self) -> &[Option<Item>] {
        &self.buffer
    }

    pub fn dropped(&self) -> Option<Item> {
        self.dropped
    }

    /// The operator puts a dropped item into the reject lane.
    pub fn clear_dropped(&mut self) {
        if self.dropped.take().is_some() {
            self.rejected += 1;
        }
    }

    fn recompute(&mut self) {
        self.version += 1;
        let w = self.g.bin.w as usize;
        self.heights.iter_mut().for_each(|h| *h = 0);
        for b in &self.bin {
            for x in b.x as usize..(b.x + b.size.l) as usize {
                for y in b.y as usize..(b.y + b.size.w) as usize {
                    if let Some(c) = self.heights.get_mut(x * w + y) {
                        *c = (*c).max(b.z + b.size.h);
                    }
                }
            }
        }
    }

    /// The bin cell under a base-frame point, if inside the bin.
    fn cell_under(&self, p: &[f64]) -> Option<(usize, usize)> {
        let gx = (p[0] - self.g.bin_origin[0]) / self.g.grid_m;
        let gy = (p[1] - self.g.bin_origin[1]) / self.g.grid_m;
        (gx >= 0.0 && gy >= 0.0 && gx < self.g.bin.l as f64 && gy < self.g.bin.w as f64)
            .then_some((gx as usize, gy as usize))
    }

    fn slot_near(&self, p: &[f64]) -> Option<usize> {
        self.g
            .buffer_slots
            .iter()
            .position(|s| (s[0] - p[0]).abs() < 0.02 && (s[1] - p[1]).abs() < 0.02)
    }

    fn near(a: &[f64; 3], p: &[f64]) -> bool {
        (a[0] - p[0]).abs() < 0.02 && (a[1] - p[1]).abs() < 0.02
    }

    /// What the cup would grip at this pose: (top height in m) of the thing under it.
    fn surface_under(&self, p: &[f64; 6]) -> Option<f64> {
        let g = &self.g;
        if let Some(it) = self.at_pick {
            if Self::near(&g.conveyor_pick, p) {
                return Some(g.conveyor_pick[2] + it.h as f64 * g.grid_m);
            }
        }
        if let Some(k) = self.slot_near(p) {
            if let Some(it) = self.buffer[k] {
                return Some(g.buffer_slots[k][2] + it.h as f64 * g.grid_m);
            }
        }
        let (x, y) = self.cell_under(p)?;
        let h = self.heights[x * g.bin.w as usize + y];
        (h > 0).then(|| g.bin_origin[2] + h as f64 * g.grid_m)
    }

    /// Whether the cup is on an item (or holds one).
    pub fn item_under_cup(&self, tcp: &[f64; 6]) -> bool {
        self.held.is_some()
            || self
                .surface_under(tcp)
                .is_some_and(|z| (tcp[2] - z).abs() < TOUCH)
    }

    /// One tick of physics after the robot reported its state.
    pub fn update(
        &mut self,
        tcp: &[f64; 6],
        yaw: f64,
        suction: bool,
        vacuum: bool,
        conveyor: bool,
        conveyor_ticks: u32,
    ) {
        if conveyor && self.at_pick.is_none() {
            if let Some(seq) = self.manifests.get(self.manifest) {
                if self.next < seq.len() {
                    self.conveyor_progress += 1;
                    if self.conveyor_progress >= conveyor_ticks {
                        self.at_pick = Some(seq[self.next]);
                        self.pick_arrival = self.next as u16;
                        self.arrivals += 1;
                        self.next += 1;
                        self.conveyor_progress = 0;
                    }
                }
            }
        }
        match (self.held, vacuum) {
            (None, true) => self.grip(tcp, yaw),
            (Some(h), false) => {
                self.held = None;
                if suction {
                    // Vacuum lost while carrying: it falls.
                    self.dropped = Some(h.item);
                    self.dropped_total += 1;
                } else {
                    self.release(h, tcp, yaw);
                }
            }
            _ => {}
        }
    }

    fn grip(&mut self, tcp: &[f64; 6], yaw: f64) {
        let g = &self.g;
        if let Some(it) = self.at_pick {
            if Self::near(&g.conveyor_pick, tcp) {
                self.at_pick = None;
                self.held = Some(Held {
                    item: it,
                    yaw,
                    arrival: self.pick_arrival,
                    unpacked: false,
                });
                return;
            }
        }
        if let Some(k) = self.slot_near(tcp) {
            if let Some(it) = self.buffer[k].take() {
                self.held = Some(Held {
                    item: it,
                    yaw,
                    arrival: self.buffer_arrival[k],
                    unpacked: true,
                });
                return;
            }
        }
        if let Some((x, y)) = self.cell_under(tcp) {
            let top = self.heights[x * g.bin.w as usize + y];
            let found = self.bin.iter().position(|b| {
                (b.x as usize..(b.x + b.size.l) as usize).contains(&x)
                    && (b.y as usize..(b.y + b.size.w) as usize).contains(&y)
                    && b.z + b.size.h == top
            });
            if let Some(i) = found {
                let b = self.bin.swap_remove(i);
                self.recompute();
                self.held = Some(Held {
                    item: b.size,
                    yaw,
                    arrival: b.arrival,
                    unpacked: true,
                });
            }
        }
    }

    fn release(&mut self, h: Held, tcp: &[f64; 6], yaw: f64) {
        let turn = (yaw - h.yaw).rem_euclid(std::f64::consts::PI);
        let quarter = (turn - std::f64::consts::FRAC_PI_2).abs() < 0.3;
        let item = if quarter {
            Item {
                l: h.item.w,
                w: h.item.l,
                h: h.item.h,
            }
        } else {
            h.item
        };
        let g = &self.g;
        if let Some(k) = self.slot_near(tcp) {
            if self.buffer[k].is_none() {
                self.buffer[k] = Some(item);
                self.buffer_arrival[k] = h.arrival;
                return;
            }
        }
        if Self::near(&g.reject, tcp) {
            self.rejected += 1;
            return;
        }
        if self.cell_under(tcp).is_some() {
            let fx = (tcp[0] - g.bin_origin[0]) / g.grid_m - item.l as f64 / 2.0;
            let fy = (tcp[1] - g.bin_origin[1]) / g.grid_m - item.w as f64 / 2.0;
            let (mut fx, mut fy) = (fx.round(), fy.round());
            if let Some((dx, dy)) = self.displace_next.take() {
                fx += dx as f64;
                fy += dy as f64;
                self.displaced += 1;
            }
            let (x, y) = (fx.max(0.0) as u8, fy.max(0.0) as u8);
            let (x, y) = (
                x.min(g.bin.l.saturating_sub(item.l)),
                y.min(g.bin.w.saturating_sub(item.w)),
            );
            let w = g.bin.w as usize;
            let mut z = 0u8;
            for cx in x as usize..(x + item.l) as usize {
                for cy in y as usize..(y + item.w) as usize {
                    if let Some(&c) = self.heights.get(cx * w + cy) {
                        z = z.max(c);
                    }
                }
            }
            self.bin.push(BinBox {
                x,
                y,
                z,
                size: item,
                arrival: h.arrival,
                repacked: h.unpacked,
            });
            self.recompute();
            return;
        }
        if Self::near(&g.conveyor_pick, tcp) && self.at_pick.is_none() {
            // Let go over the pick position (a stop between grip and lift, then the suction
            // off): the item stays on the conveyor where it was picked.
            self.at_pick = Some(item);
            self.pick_arrival = h.arrival;
            return;
        }
        self.misplaced += 1;
        self.dropped = Some(item);
    }

    /// The operator takes the full bin away and puts an empty one; the conveyor moves on to the
    /// next manifest (items of this one not delivered are returned upstream).
    pub fn exchange_bin(&mut self) {
        if self.finished.len() < self.finished.capacity() {
            let fresh = self.spare.pop().unwrap_or_default();
            let mut heights = [0u8; MAX_CELLS];
            heights[..self.heights.len()].copy_from_slice(&self.heights);
            self.finished.push(FinishedBin {
                index: self.manifest,
                boxes: std::mem::replace(&mut self.bin, fresh),
                heights,
            });
        } else {
            self.bin.clear();
        }
        self.recompute();
        self.manifest += 1;
        self.next = 0;
        self.conveyor_progress = 0;
        self.at_pick = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::config::CellGeometry;
    use planner::geometry::BinDims;

    #[test]
    fn an_item_let_go_over_the_pick_position_stays_on_the_conveyor() {
        let g = CellGeometry::sim_default(BinDims::STANDARD);
        let item = Item::new(3, 4, 2);
        let mut w = World::new(g.clone(), vec![vec![item]]);
        let mut steps = 0;
        while w.at_pick().is_none() {
            w.update(&[0.0; 6], 0.0, false, false, true, 3);
            steps += 1;
            assert!(steps < 10, "the conveyor delivers");
        }
        let p = g.conveyor_pick;
        let tcp = [p[0], p[1], p[2] + 2.0 * g.grid_m, 0.0, 0.0, 0.0];
        // Suction and vacuum: gripped.
        w.update(&tcp, 0.0, true, true, false, 3);
        assert!(w.holding() && w.at_pick().is_none());
        // Suction off where it was gripped: it is back at the pick position, not on the floor.
        w.update(&tcp, 0.0, false, false, false, 3);
        assert!(!w.holding());
        assert_eq!(w.at_pick(), Some(item));
        assert_eq!((w.dropped(), w.misplaced), (None, 0));
    }
}
