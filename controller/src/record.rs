//! The binary cycle log.
//!
//! File: `CELLLOG2`, a `u32` length and a JSON header (the controller config and run facts),
//! then records, each a tag byte and a fixed layout (big-endian):
//!
//! * `B` bin frame, `I` item measurement, `D` planner decision: inputs a step consumed, written
//!   before the `C` record of their tick;
//! * `C` cycle: the tick's robot inputs and signals, the step's outputs and a state summary.
//!
//! Text is made when a log is read ([`LogReader`]), never when it is written.

use crate::io::*;
use crate::step::Controller;
use planner::geometry::{Item, MAX_CELLS};
use std::io::{self, Read, Write};

pub const MAGIC: &[u8; 8] = b"CELLLOG2";

/// One tick: what the step read from the robot and the cell, what it wrote, where it is.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct CycleRecord {
    pub tick: u64,
    pub robot: RobotInputs,
    pub signals: CellSignals,
    pub command: u8,
    pub command_args: [f64; 8],
    pub out_flags: u8,
    pub plan_kind: u8,
    pub plan_args: [u32; 4],
    pub phase: u8,
    pub interlock: u8,
    pub waypoint: u8,
    pub ledger: u32,
    pub bins_done: u32,
    pub missed: u32,
}

pub const CYCLE_LEN: usize = 8 + 1 + 8 + 48 + 16 + 5 + 1 + 1 + 64 + 1 + 1 + 16 + 3 + 12;

impl CycleRecord {
    pub fn of(inp: &Inputs, out: &Outputs, c: &Controller) -> CycleRecord {
        let (command, command_args) = match out.command {
            None => (0, [0.0; 8]),
            Some(MotionCommand::MoveL { pose, v, a }) => (
                1,
                [pose[0], pose[1], pose[2], pose[3], pose[4], pose[5], v, a],
            ),
            Some(MotionCommand::Stop { a }) => (2, [a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        };
        let (plan_kind, plan_args) = match out.plan {
            None => (0, [0; 4]),
            Some(PlanRequest::NewBin { id, bin }) => (1, [id, bin, 0, 0]),
            Some(PlanRequest::Decide { id, bin, step }) => (2, [id, bin, step, 0]),
            Some(PlanRequest::Arrived {
                id,
                bin,
                step,
                item,
            }) => (
                3,
                [
                    id,
                    bin,
                    step,
                    (item.l as u32) << 16 | (item.w as u32) << 8 | item.h as u32,
                ],
            ),
            Some(PlanRequest::Reconcile {
                id,
                bin,
                step,
                last,
            }) => (4, [id, bin, step, last]),
            Some(PlanRequest::Lost { id, bin, step, seq }) => (5, [id, bin, step, seq]),
        };
        CycleRecord {
            tick: inp.tick,
            robot: inp.robot,
            signals: inp.signals,
            command,
            command_args,
            out_flags: flags(&[
                out.suction,
                out.conveyor,
                out.exchange_request,
                out.stop_program,
                out.heartbeat,
            ]),
            plan_kind,
            plan_args,
            phase: c.phase().code(),
            interlock: c.interlock().map_or(0, |i| i.code()),
            waypoint: c.task_step().code(),
            ledger: c.ledger().digest(),
            bins_done: c.bins_done(),
            missed: c.missed_packets(),
        }
    }

    pub fn encode(&self, b: &mut [u8; CYCLE_LEN]) {
        let mut w = Cursor { b, at: 0 };
        let r = &self.robot;
        w.u64(self.tick);
        w.u8(flags(&[r.link_up, r.fresh, r.vacuum, r.photo_eye]));
        w.f64(r.timestamp);
        for v in r.tcp_pose {
            w.f64(v);
        }
        w.i32(r.robot_mode);
        w.i32(r.safety_mode);
        w.u32(r.safety_status_bits);
        w.u32(r.runtime_state);
        let (lc, la) = r.link.code();
        w.u8(lc);
        w.i32(la);
        let s = &self.signals;
        w.u8(flags(&[s.resume, s.bin_ready, s.shutdown]));
        w.u8(self.command);
        for v in self.command_args {
            w.f64(v);
        }
        w.u8(self.out_flags);
        w.u8(self.plan_kind);
        for v in self.plan_args {
            w.u32(v);
        }
        w.u8(self.phase);
        w.u8(self.interlock);
        w.u8(self.waypoint);
        w.u32(self.ledger);
        w.u32(self.bins_done);
        w.u32(self.missed);
    }

    pub fn decode(b: &[u8; CYCLE_LEN]) -> Option<CycleRecord> {
        let mut r = Reader { b, at: 0 };
        let tick = r.u64();
        let f = r.u8();
        let timestamp = r.f64();
        let mut tcp_pose = [0.0; 6];
        for v in &mut tcp_pose {
            *v = r.f64();
        }
        let robot_mode = r.i32();
        let safety_mode = r.i32();
        let safety_status_bits = r.u32();
        let runtime_state = r.u32();
        let lc = r.u8();
        let la = r.i32();
        let link = LinkEvent::from_code(lc, la)?;
        let sf = r.u8();
        let command = r.u8();
        let mut command_args = [0.0; 8];
        for v in &mut command_args {
            *v = r.f64();
        }
        let out_flags = r.u8();
        let plan_kind = r.u8();
        let plan_args = [r.u32(), r.u32(), r.u32(), r.u32()];
        Some(CycleRecord {
            tick,
            robot: RobotInputs {
                link_up: bit(f, 0),
                fresh: bit(f, 1),
                vacuum: bit(f, 2),
                photo_eye: bit(f, 3),
                timestamp,
                tcp_pose,
                robot_mode,
                safety_mode,
                safety_status_bits,
                runtime_state,
                link,
            },
            signals: CellSignals {
                resume: bit(sf, 0),
                bin_ready: bit(sf, 1),
                shutdown: bit(sf, 2),
            },
            command,
            command_args,
            out_flags,
            plan_kind,
            plan_args,
            phase: r.u8(),
            interlock: r.u8(),
            waypoint: r.u8(),
            ledger: r.u32(),
            bins_done: r.u32(),
            missed: r.u32(),
        })
    }

    /// The first field (by name) in which `other` differs, comparing floats bit for bit.
    pub fn first_difference(&self, other: &CycleRecord) -> Option<&'static str> {
        let (a, b) = (&self.robot, &other.robot);
        let fb = |x: f64, y: f64| x.to_bits() != y.to_bits();
        let checks: [(&'static str, bool); 22] = [
            ("tick", self.tick != other.tick),
            ("robot.link_up", a.link_up != b.link_up),
            ("robot.fresh", a.fresh != b.fresh),
            ("robot.timestamp", fb(a.timestamp, b.timestamp)),
            (
                "robot.tcp_pose",
                (0..6).any(|i| fb(a.tcp_pose[i], b.tcp_pose[i])),
            ),
            ("robot.robot_mode", a.robot_mode != b.robot_mode),
            ("robot.safety_mode", a.safety_mode != b.safety_mode),
            (
                "robot.safety_status_bits",
                a.safety_status_bits != b.safety_status_bits,
            ),
            ("robot.runtime_state", a.runtime_state != b.runtime_state),
            ("robot.vacuum", a.vacuum != b.vacuum),
            ("robot.photo_eye", a.photo_eye != b.photo_eye),
            ("robot.link", a.link != b.link),
            ("signals", self.signals != other.signals),
            ("out.command", self.command != other.command),
            (
                "out.command_args",
                (0..8).any(|i| fb(self.command_args[i], other.command_args[i])),
            ),
            ("out.flags", self.out_flags != other.out_flags),
            (
                "out.plan",
                self.plan_kind != other.plan_kind || self.plan_args != other.plan_args,
            ),
            ("state.phase", self.phase != other.phase),
            ("state.interlock", self.interlock != other.interlock),
            ("state.waypoint", self.waypoint != other.waypoint),
            ("state.ledger", self.ledger != other.ledger),
            (
                "state.counters",
                self.bins_done != other.bins_done || self.missed != other.missed,
            ),
        ];
        checks.iter().find(|(_, d)| *d).map(|(n, _)| *n)
    }
}

/// A message to the logger thread (fixed size, `Copy`).
// Fixed size on purpose: boxing the frame would allocate on the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub enum LogRecord {
    Cycle(CycleRecord),
    Bin { tick: u64, obs: BinObs, cells: u16 },
    Item { tick: u64, obs: ItemObs },
    Decision { tick: u64, d: Decision },
}

fn flags(bits: &[bool]) -> u8 {
    bits.iter()
        .enumerate()
        .fold(0u8, |acc, (i, &b)| acc | ((b as u8) << i))
}

fn bit(f: u8, i: u8) -> bool {
    f & (1 << i) != 0
}

struct Cursor<'a> {
    b: &'a mut [u8],
    at: usize,
}

impl Cursor<'_> {
    fn put(&mut self, s: &[u8]) {
        self.b[self.at..self.at + s.len()].copy_from_slice(s);
        self.at += s.len();
    }
    fn u8(&mut self, v: u8) {
        self.put(&[v]);
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_be_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.put(&v.to_be_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.put(&v.to_be_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.put(&v.to_bits().to_be_bytes());
    }
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.b[self.at..self.at + N]);
        self.at += N;
        a
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_be_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_be_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_be_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_be_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
}

const DECISION_LEN: usize = 8 + 4 + 1 + 2 + 4 + 3 + 7;

/// Writes one record.
pub fn write_record(w: &mut impl Write, r: &LogRecord) -> io::Result<()> {
    match r {
        LogRecord::Cycle(c) => {
            let mut b = [0u8; CYCLE_LEN];
            c.encode(&mut b);
            w.write_all(b"C")?;
            w.write_all(&b)
        }
        LogRecord::Bin { tick, obs, cells } => {
            let n = (*cells as usize).min(MAX_CELLS);
            let mut h = [0u8; 8 + 4 + 8 + 2 + 2];
            let mut c = Cursor { b: &mut h, at: 0 };
            c.u64(*tick);
            c.u32(obs.frame);
            c.u64(obs.captured);
            c.put(&obs.holes.to_be_bytes());
            c.put(&(n as u16).to_be_bytes());
            w.write_all(b"B")?;
            w.write_all(&h)?;
            w.write_all(&obs.heights[..n])
        }
        LogRecord::Item { tick, obs } => {
            let mut h = [0u8; 8 + 4 + 3];
            let mut c = Cursor { b: &mut h, at: 0 };
            c.u64(*tick);
            c.u32(obs.frame);
            c.put(&[obs.item.l, obs.item.w, obs.item.h]);
            w.write_all(b"I")?;
            w.write_all(&h)
        }
        LogRecord::Decision { tick, d } => {
            let mut h = [0u8; DECISION_LEN];
            let mut c = Cursor { b: &mut h, at: 0 };
            c.u64(*tick);
            c.u32(d.id);
            let (k, items) = match d.kind {
                DecisionKind::BinStarted { items } => (0u8, items),
                DecisionKind::Pack => (1, 0),
                DecisionKind::Unpack => (2, 0),
                DecisionKind::BinFull => (3, 0),
                DecisionKind::Finished => (4, 0),
                DecisionKind::Fetch => (5, 0),
                DecisionKind::Reconciled { moved } => (6, moved as u16),
                DecisionKind::Unexplained => (7, 0),
            };
            c.u8(k);
            c.put(&items.to_be_bytes());
            c.u32(d.seq);
            c.put(&[d.item.l, d.item.w, d.item.h]);
            let s = &d.spot;
            c.put(&[s.x, s.y, s.z, s.size.l, s.size.w, s.size.h, s.swapped as u8]);
            w.write_all(b"D")?;
            w.write_all(&h)
        }
    }
}

/// Writes the file header.
pub fn write_header(w: &mut impl Write, header_json: &str) -> io::Result<()> {
    w.write_all(MAGIC)?;
    w.write_all(&(header_json.len() as u32).to_be_bytes())?;
    w.write_all(header_json.as_bytes())
}

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("log i/o: {0}")]
    Io(#[from] io::Error),
    #[error("not a cell log (bad magic)")]
    Magic,
    #[error("log header: {0}")]
    Header(String),
    #[error("record {index}: {why}")]
    Record { index: u64, why: String },
}

/// Reads a log record by record.
pub struct LogReader<R: Read> {
    r: R,
    pub header: String,
    index: u64,
}

impl<R: Read> LogReader<R> {
    pub fn open(mut r: R) -> Result<Self, LogError> {
        let mut m = [0u8; 8];
        r.read_exact(&mut m)?;
        if &m != MAGIC {
            return Err(LogError::Magic);
        }
        let mut l = [0u8; 4];
        r.read_exact(&mut l)?;
        let len = u32::from_be_bytes(l) as usize;
        if len > 1 << 24 {
            return Err(LogError::Header("header longer than 16 MiB".into()));
        }
        // Read as the bytes come, not a buffer of the claimed length up front.
        let mut h = Vec::new();
        let got = (&mut r).take(len as u64).read_to_end(&mut h)?;
        if got != len {
            return Err(LogError::Header(format!(
                "header of {len} bytes ends after {got}"
            )));
        }
        let header = String::from_utf8(h).map_err(|e| LogError::Header(e.to_string()))?;
        Ok(LogReader {
            r,
            header,
            index: 0,
        })
    }

    /// The next record, `None` at the end of the file.
    pub fn next_record(&mut self) -> Result<Option<LogRecord>, LogError> {
        let mut tag = [0u8; 1];
        match self.r.read_exact(&mut tag) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(e.into()),
        }
        let index = self.index;
        self.index += 1;
        let bad = |why: &str| LogError::Record {
            index,
            why: why.to_string(),
        };
        let rec = match tag[0] {
            b'C' => {
                let mut b = [0u8; CYCLE_LEN];
                self.r.read_exact(&mut b)?;
                LogRecord::Cycle(CycleRecord::decode(&b).ok_or_else(|| bad("bad link code"))?)
            }
            b'B' => {
                let mut h = [0u8; 24];
                self.r.read_exact(&mut h)?;
                let mut r = Reader { b: &h, at: 0 };
                let tick = r.u64();
                let frame = r.u32();
                let captured = r.u64();
                let holes = r.u16();
                let n = r.u16() as usize;
                if n > MAX_CELLS {
                    return Err(bad("bin frame larger than 32×32"));
                }
                let mut obs = BinObs {
                    frame,
                    captured,
                    holes,
                    heights: [0; MAX_CELLS],
                };
                self.r.read_exact(&mut obs.heights[..n])?;
                LogRecord::Bin {
                    tick,
                    obs,
                    cells: n as u16,
                }
            }
            b'I' => {
                let mut h = [0u8; 15];
                self.r.read_exact(&mut h)?;
                let mut r = Reader { b: &h, at: 0 };
                let tick = r.u64();
                let frame = r.u32();
                let item = Item {
                    l: r.u8(),
                    w: r.u8(),
                    h: r.u8(),
                };
                LogRecord::Item {
                    tick,
                    obs: ItemObs { frame, item },
                }
            }
            b'D' => {
                let mut h = [0u8; DECISION_LEN];
                self.r.read_exact(&mut h)?;
                let mut r = Reader { b: &h, at: 0 };
                let tick = r.u64();
                let id = r.u32();
                let k = r.u8();
                let items = r.u16();
                let kind = match k {
                    0 => DecisionKind::BinStarted { items },
                    1 => DecisionKind::Pack,
                    2 => DecisionKind::Unpack,
                    3 => DecisionKind::BinFull,
                    4 => DecisionKind::Finished,
                    5 => DecisionKind::Fetch,
                    6 => DecisionKind::Reconciled { moved: items != 0 },
                    7 => DecisionKind::Unexplained,
                    _ => return Err(bad("unknown decision kind")),
                };
                let seq = r.u32();
                let item = Item {
                    l: r.u8(),
                    w: r.u8(),
                    h: r.u8(),
                };
                let spot = BinSpot {
                    x: r.u8(),
                    y: r.u8(),
                    z: r.u8(),
                    size: Item {
                        l: r.u8(),
                        w: r.u8(),
                        h: r.u8(),
                    },
                    swapped: r.u8() != 0,
                };
                LogRecord::Decision {
                    tick,
                    d: Decision {
                        id,
                        kind,
                        seq,
                        item,
                        spot,
                    },
                }
            }
            t => return Err(bad(&format!("unknown tag {t:#04x}"))),
        };
        Ok(Some(rec))
    }
}
