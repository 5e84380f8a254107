//! What a camera hands the control loop, one implementation for the simulated, the
//! hardware-in-the-loop and the real cell: a fused heightmap becomes a [`BinObs`] (heights
//! clamped below [`HOLE`], holes counted), an item measurement an [`Item`] in the conveyor's
//! axes, and a capture thread publishes its newest value through a latest-value slot that the
//! control thread polls without waiting.

use calibration::{BinHeightmap, ItemMeasurement};
use std::sync::{Arc, Weak};

use crossbeam_channel::{bounded, Receiver, Sender};
use planner::geometry::{Item, MAX_CELLS};

use crate::io::{BinObs, HOLE};

/// Errors of setting up a cell's cameras (simulated or real): the calibration they are built
/// from, the fusion and item measurement made from it, their capture threads.
#[derive(Debug, thiserror::Error)]
pub enum CameraSetupError {
    #[error("calibration: {0}")]
    Calibration(#[from] calibration::CalibError),
    #[error("fusion: {0}")]
    Fusion(#[from] calibration::FusionError),
    #[error("item measurement: {0}")]
    Item(#[from] calibration::ItemError),
    #[error("camera thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// The bin camera's observation of a fused heightmap: every measured cell's height (grid
/// units) clamped to `HOLE − 1`, every cell without depth a [`HOLE`], counted in `holes`. Cells
/// past [`MAX_CELLS`] are not carried (no bin has them: the configuration refuses such bins).
pub fn bin_obs(frame: u32, captured: u64, hm: &BinHeightmap) -> BinObs {
    let mut obs = BinObs {
        frame,
        captured,
        holes: 0,
        heights: [HOLE; MAX_CELLS],
    };
    for ((out, &h), &bad) in obs.heights.iter_mut().zip(&hm.heights).zip(&hm.invalid) {
        if bad {
            obs.holes = obs.holes.saturating_add(1);
        } else {
            *out = h.min(HOLE as u16 - 1) as u8;
        }
    }
    obs
}

/// A frame in which the bin camera saw nothing (fusion refused it): every one of the bin's
/// `cells` is a hole, so the controller's hole limit stops the cell rather than guess.
pub fn blind_bin_obs(frame: u32, captured: u64, cells: usize) -> BinObs {
    BinObs {
        frame,
        captured,
        holes: cells.clamp(1, u16::MAX as usize) as u16,
        heights: [HOLE; MAX_CELLS],
    }
}

/// The item of a measurement in the conveyor's axes: its long side along x unless it lies
/// across the belt (yaw beyond ±45°), sides clamped to 255 grid units (an item that large is
/// refused by the controller as larger than the bin).
pub fn item_in_conveyor_axes(size_cells: [u16; 3], yaw: f64) -> Item {
    let c = |v: u16| v.min(u8::MAX as u16) as u8;
    let across = yaw.abs() > std::f64::consts::FRAC_PI_4;
    let (l, w) = if across {
        (size_cells[1], size_cells[0])
    } else {
        (size_cells[0], size_cells[1])
    };
    Item {
        l: c(l),
        w: c(w),
        h: c(size_cells[2]),
    }
}

/// [`item_in_conveyor_axes`] of a measurement.
pub fn item_of(m: &ItemMeasurement) -> Item {
    item_in_conveyor_axes(m.size_cells, m.yaw_rad)
}

/// The publishing end of a latest-value slot (a capture thread's).
pub struct Publisher<T> {
    tx: Sender<T>,
    /// To drop a value the control thread has not taken yet.
    rx: Receiver<T>,
    /// Alive while the polling end is.
    polled: Weak<()>,
}

/// The polling end of a latest-value slot (the control thread's).
pub struct Latest<T> {
    rx: Receiver<T>,
    _alive: Arc<()>,
}

/// A slot holding at most one value, the newest published; neither end ever waits.
pub fn latest<T>() -> (Publisher<T>, Latest<T>) {
    let (tx, rx) = bounded(1);
    let alive = Arc::new(());
    (
        Publisher {
            tx,
            rx: rx.clone(),
            polled: Arc::downgrade(&alive),
        },
        Latest { rx, _alive: alive },
    )
}

impl<T> Publisher<T> {
    /// Puts `v` in the slot, replacing a value not taken yet. Returns false once the polling
    /// end is gone (the capture thread can stop).
    pub fn publish(&self, v: T) -> bool {
        if self.polled.strong_count() == 0 {
            return false;
        }
        let mut v = v;
        // Another publisher may refill the slot between the two calls: retry a few times, then
        // keep the slot's (equally new) value.
        for _ in 0..4 {
            match self.tx.try_send(v) {
                Ok(()) => return true,
                Err(crossbeam_channel::TrySendError::Full(back)) => {
                    v = back;
                    let _ = self.rx.try_recv();
                }
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => return false,
            }
        }
        true
    }
}

impl<T> Latest<T> {
    /// The value published since the last poll, if any.
    pub fn poll(&self) -> Option<T> {
        self.rx.try_recv().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_heightmap_becomes_clamped_heights_and_counted_holes() {
        let mut hm = BinHeightmap::new(2, 3);
        hm.heights = vec![0, 3, 254, 255, 900, 7];
        hm.invalid = vec![false, false, false, false, false, true];
        let obs = bin_obs(4, 99, &hm);
        assert_eq!((obs.frame, obs.captured, obs.holes), (4, 99, 1));
        assert_eq!(&obs.heights[..6], &[0, 3, 254, 254, 254, HOLE]);
        assert!(obs.heights[6..].iter().all(|&h| h == HOLE));
        let blind = blind_bin_obs(5, 100, 6);
        assert_eq!(blind.holes, 6);
        assert!(blind.heights.iter().all(|&h| h == HOLE));
    }

    #[test]
    fn a_heightmap_larger_than_any_bin_is_cut_not_a_panic() {
        let mut hm = BinHeightmap::new(MAX_CELLS, 2);
        hm.heights = vec![1; 2 * MAX_CELLS];
        hm.invalid = vec![false; 2 * MAX_CELLS];
        let obs = bin_obs(0, 0, &hm);
        assert_eq!(obs.holes, 0);
        assert!(obs.heights.iter().all(|&h| h == 1));
    }

    #[test]
    fn an_item_across_the_belt_is_turned_into_conveyor_axes() {
        assert_eq!(item_in_conveyor_axes([5, 3, 2], 0.1), Item::new(5, 3, 2));
        assert_eq!(item_in_conveyor_axes([5, 3, 2], 1.2), Item::new(3, 5, 2));
        assert_eq!(item_in_conveyor_axes([5, 3, 2], -1.2), Item::new(3, 5, 2));
        assert_eq!(
            item_in_conveyor_axes([300, 3, 2], 0.0),
            Item::new(255, 3, 2)
        );
    }

    #[test]
    fn the_slot_holds_only_the_newest_value() {
        let (tx, rx) = latest::<u32>();
        assert_eq!(rx.poll(), None);
        assert!(tx.publish(1));
        assert!(tx.publish(2));
        assert_eq!(rx.poll(), Some(2));
        assert_eq!(rx.poll(), None);
        assert!(tx.publish(3));
        drop(rx);
        assert!(
            !tx.publish(4),
            "a publisher learns that nobody polls any more"
        );
    }
}
