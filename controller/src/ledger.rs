//! The item ledger: where every item of the current bin's manifest is.

use crate::io::BinSpot;
use planner::geometry::Item;

/// Most items one bin's manifest can hold.
pub const MAX_ITEMS: usize = 256;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ItemLocation {
    /// Still upstream on the conveyor (or never sent).
    #[default]
    NotDelivered,
    /// At the pick position of the conveyor.
    AtPick,
    Gripper,
    Bin(BinSpot),
    /// In buffer slot `k`.
    Buffer(u8),
    Reject,
}

impl ItemLocation {
    pub fn code(&self) -> u8 {
        match self {
            ItemLocation::NotDelivered => 0,
            ItemLocation::AtPick => 1,
            ItemLocation::Gripper => 2,
            ItemLocation::Bin(_) => 3,
            ItemLocation::Buffer(_) => 4,
            ItemLocation::Reject => 5,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Entry {
    pub item: Item,
    pub location: ItemLocation,
}

impl Default for Entry {
    fn default() -> Self {
        Entry {
            item: crate::io::NO_ITEM,
            location: ItemLocation::NotDelivered,
        }
    }
}

/// Counts per location.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Census {
    pub not_delivered: u16,
    pub at_pick: u16,
    pub gripper: u16,
    pub bin: u16,
    pub buffer: u16,
    pub reject: u16,
}

impl Census {
    pub fn total(&self) -> u16 {
        self.not_delivered + self.at_pick + self.gripper + self.bin + self.buffer + self.reject
    }
}

#[derive(Clone, Debug)]
pub struct Ledger {
    entries: [Entry; MAX_ITEMS],
    len: usize,
    /// Bin volume in cells (for utilization).
    bin_volume: u32,
    /// Items of earlier bins that were shipped in a bin / rejected / returned undelivered.
    pub shipped: u32,
    pub rejected_total: u32,
    pub returned: u32,
}

impl Ledger {
    pub fn new() -> Ledger {
        Ledger {
            entries: [Entry::default(); MAX_ITEMS],
            len: 0,
            bin_volume: 1,
            shipped: 0,
            rejected_total: 0,
            returned: 0,
        }
    }

    /// Starts a bin with `n` items announced on the manifest; items are known as they are
    /// measured (`set_item`).
    pub fn start_bin(&mut self, n: usize, bin_volume: u32) {
        let n = n.min(MAX_ITEMS);
        for e in &mut self.entries[..n] {
            *e = Entry::default();
        }
        self.len = n;
        self.bin_volume = bin_volume.max(1);
    }

    /// Closes the bin (shipped): everything is accounted for in the totals.
    pub fn close_bin(&mut self) {
        let c = self.census();
        self.shipped += c.bin as u32;
        self.rejected_total += c.reject as u32;
        self.returned += c.not_delivered as u32;
        self.len = 0;
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn get(&self, seq: u32) -> Option<&Entry> {
        self.entries[..self.len].get(seq as usize)
    }

    pub fn location(&self, seq: u32) -> Option<ItemLocation> {
        self.get(seq).map(|e| e.location)
    }

    pub fn set_item(&mut self, seq: u32, item: Item) -> bool {
        match self.entries[..self.len].get_mut(seq as usize) {
            Some(e) => {
                e.item = item;
                true
            }
            None => false,
        }
    }

    /// Moves item `seq`; false if no such item.
    pub fn move_to(&mut self, seq: u32, to: ItemLocation) -> bool {
        match self.entries[..self.len].get_mut(seq as usize) {
            Some(e) => {
                e.location = to;
                true
            }
            None => false,
        }
    }

    pub fn entries(&self) -> &[Entry] {
        &self.entries[..self.len]
    }

    /// The item in the gripper, if any.
    pub fn in_gripper(&self) -> Option<u32> {
        self.entries()
            .iter()
            .position(|e| e.location == ItemLocation::Gripper)
            .map(|i| i as u32)
    }

    /// The item at the conveyor's pick position, if any.
    pub fn at_pick(&self) -> Option<u32> {
        self.entries()
            .iter()
            .position(|e| e.location == ItemLocation::AtPick)
            .map(|i| i as u32)
    }

    /// The item in buffer slot `k`.
    pub fn in_slot(&self, k: u8) -> Option<u32> {
        self.entries()
            .iter()
            .position(|e| e.location == ItemLocation::Buffer(k))
            .map(|i| i as u32)
    }

    /// Number of occupied buffer slots.
    pub fn buffer_len(&self) -> u8 {
        self.census().buffer as u8
    }

    /// The lowest free slot among the first `slots`.
    pub fn free_slot(&self, slots: u8) -> Option<u8> {
        (0..slots).find(|&k| self.in_slot(k).is_none())
    }

    pub fn census(&self) -> Census {
        let mut c = Census::default();
        for e in self.entries() {
            match e.location {
                ItemLocation::NotDelivered => c.not_delivered += 1,
                ItemLocation::AtPick => c.at_pick += 1,
                ItemLocation::Gripper => c.gripper += 1,
                ItemLocation::Bin(_) => c.bin += 1,
                ItemLocation::Buffer(_) => c.buffer += 1,
                ItemLocation::Reject => c.reject += 1,
            }
        }
        c
    }

    /// Volume packed in the bin / bin volume.
    pub fn utilization(&self) -> f64 {
        let v: u32 = self
            .entries()
            .iter()
            .filter(|e| matches!(e.location, ItemLocation::Bin(_)))
            .map(|e| e.item.volume())
            .sum();
        v as f64 / self.bin_volume as f64
    }

    /// The heightmap the bin should show (row-major L×W into `out`).
    pub fn expected_heights(&self, l: u8, w: u8, out: &mut [u8]) {
        let (l, w) = (l as usize, w as usize);
        for c in out.iter_mut().take(l * w) {
            *c = 0;
        }
        for e in self.entries() {
            if let ItemLocation::Bin(s) = e.location {
                let top = s.z.saturating_add(s.size.h);
                for x in s.x as usize..(s.x as usize + s.size.l as usize).min(l) {
                    for y in s.y as usize..(s.y as usize + s.size.w as usize).min(w) {
                        let c = &mut out[x * w + y];
                        *c = (*c).max(top);
                    }
                }
            }
        }
    }

    /// At most one item in the gripper, at most one at pick, at most one per buffer slot.
    pub fn consistent(&self) -> bool {
        let c = self.census();
        if c.gripper > 1 || c.at_pick > 1 {
            return false;
        }
        (0..crate::config::MAX_BUFFER_SLOTS as u8).all(|k| {
            self.entries()
                .iter()
                .filter(|e| e.location == ItemLocation::Buffer(k))
                .count()
                <= 1
        })
    }

    /// A digest of every location (for the cycle log).
    pub fn digest(&self) -> u32 {
        let mut h: u32 = 0x811c_9dc5;
        for e in self.entries() {
            let (a, b, c, d) = match e.location {
                ItemLocation::Bin(s) => (s.x, s.y, s.z, s.swapped as u8),
                ItemLocation::Buffer(k) => (k, 0, 0, 0),
                _ => (0, 0, 0, 0),
            };
            for byte in [e.location.code(), a, b, c, d] {
                h = (h ^ byte as u32).wrapping_mul(0x0100_0193);
            }
        }
        h
    }
}

impl Default for Ledger {
    fn default() -> Self {
        Ledger::new()
    }
}
