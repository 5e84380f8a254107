//! Replay: re-run the control steps of a log and check every output and cycle record.

use crate::config::ControllerConfig;
use crate::io::Inputs;
use crate::record::{CycleRecord, LogError, LogReader, LogRecord};
use crate::step::Controller;
use std::io::Read;

/// The log header: the config the controller ran with, plus free-form run facts.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct LogHeader {
    pub config: ControllerConfig,
    #[serde(default)]
    pub run: serde_json::Value,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub enum ReplayOutcome {
    /// Every cycle matched.
    Identical { cycles: u64 },
    /// The first divergence.
    Diverged {
        tick: u64,
        field: &'static str,
        recorded: String,
        replayed: String,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Log(#[from] LogError),
    #[error("log header: {0}")]
    Header(String),
    #[error("invalid config in the log: {0}")]
    Config(#[from] crate::config::ConfigError),
}

/// Replays a whole log.
pub fn replay(r: impl Read) -> Result<ReplayOutcome, ReplayError> {
    let mut reader = LogReader::open(r)?;
    let header: LogHeader =
        serde_json::from_str(&reader.header).map_err(|e| ReplayError::Header(e.to_string()))?;
    header.config.validate()?;
    let mut ctrl = Controller::new(header.config);
    let mut pending = Inputs::idle(0);
    let mut pending_tick: Option<u64> = None;
    let mut cycles = 0u64;
    while let Some(rec) = reader.next_record()? {
        let mut note = |t: u64| {
            if pending_tick != Some(t) {
                pending = Inputs::idle(t);
                pending_tick = Some(t);
            }
        };
        match rec {
            LogRecord::Bin { tick, obs, .. } => {
                note(tick);
                pending.bin = Some(obs);
            }
            LogRecord::Item { tick, obs } => {
                note(tick);
                pending.item = Some(obs);
            }
            LogRecord::Decision { tick, d } => {
                note(tick);
                pending.decision = Some(d);
            }
            LogRecord::Cycle(c) => {
                note(c.tick);
                let mut inp = pending;
                inp.tick = c.tick;
                inp.robot = c.robot;
                inp.signals = c.signals;
                let out = ctrl.step(&inp);
                let mine = CycleRecord::of(&inp, &out, &ctrl);
                if let Some(field) = c.first_difference(&mine) {
                    return Ok(ReplayOutcome::Diverged {
                        tick: c.tick,
                        field,
                        recorded: format!("{c:?}"),
                        replayed: format!("{mine:?}"),
                    });
                }
                pending_tick = None;
                cycles += 1;
            }
        }
    }
    Ok(ReplayOutcome::Identical { cycles })
}

/// Replays a log timing each control step (nanoseconds, in order) — the compute cost of the
/// step alone, for `cell bench`.
pub fn time_steps(r: impl Read) -> Result<Vec<u64>, ReplayError> {
    let mut reader = LogReader::open(r)?;
    let header: LogHeader =
        serde_json::from_str(&reader.header).map_err(|e| ReplayError::Header(e.to_string()))?;
    header.config.validate()?;
    let mut ctrl = Controller::new(header.config);
    let mut pending = Inputs::idle(0);
    let mut times = Vec::new();
    while let Some(rec) = reader.next_record()? {
        match rec {
            LogRecord::Bin { obs, .. } => pending.bin = Some(obs),
            LogRecord::Item { obs, .. } => pending.item = Some(obs),
            LogRecord::Decision { d, .. } => pending.decision = Some(d),
            LogRecord::Cycle(c) => {
                let mut inp = pending;
                inp.tick = c.tick;
                inp.robot = c.robot;
                inp.signals = c.signals;
                let t = std::time::Instant::now();
                let out = ctrl.step(std::hint::black_box(&inp));
                let ns = t.elapsed().as_nanos() as u64;
                std::hint::black_box(out);
                times.push(ns);
                pending = Inputs::idle(c.tick + 1);
            }
        }
    }
    Ok(times)
}
