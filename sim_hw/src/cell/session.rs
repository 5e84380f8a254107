//! A whole simulated run: the simulated cell, the controller, the planner thread and the
//! logger, stepped on the calling thread (the control thread).

use std::path::Path;

use controller::config::ControllerConfig;
use controller::logger::LogSender;
use controller::planner_thread::{PlannerLink, PlannerSpec};
use controller::replay::LogHeader;
use controller::runner::Runner;
use controller::step::{BinReport, Controller, Phase};
use planner::mdp::EnvConfig;
use planner::spec::PolicySpec;

use super::{Fault, SimCell, SimCellConfig, SimCellError};

/// What a simulated run plays.
#[derive(Clone, Debug)]
pub struct SimRunSpec {
    pub controller: ControllerConfig,
    pub cell: SimCellConfig,
    /// What plays the bins (a heuristic and its unpacking rule, PUN and its model, or
    /// `pun-search` with its lookahead).
    pub policy: PolicySpec,
    pub seed: u64,
    pub env: EnvConfig,
    /// Faults to inject: (tick, fault).
    pub faults: Vec<(u64, Fault)>,
    /// Stop after this many ticks whatever happens.
    pub max_ticks: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Cell(#[from] SimCellError),
    #[error(transparent)]
    Planner(#[from] controller::planner_thread::PlannerError),
    #[error(transparent)]
    Config(#[from] controller::config::ConfigError),
    #[error("log: {0}")]
    Log(#[from] std::io::Error),
}

/// A simulated run in progress.
pub struct SimSession {
    pub runner: Runner<SimCell>,
    faults: Vec<(u64, Fault)>,
    next_fault: usize,
    max_ticks: u64,
    reported: u32,
}

impl SimSession {
    pub fn start(spec: SimRunSpec, record: Option<&Path>) -> Result<SimSession, SessionError> {
        Self::start_tapped(spec, record, None)
    }

    /// [`SimSession::start`], with `tap` shown every log record on the logger thread (a log
    /// is kept, to `record` or to nowhere, whenever either is given).
    pub fn start_tapped(
        spec: SimRunSpec,
        record: Option<&Path>,
        tap: Option<controller::logger::Tap>,
    ) -> Result<SimSession, SessionError> {
        spec.controller.validate()?;
        let cell = SimCell::start(spec.cell.clone(), spec.controller.move_timeout_ticks)?;
        let planner = PlannerLink::spawn(
            PlannerSpec {
                policy: spec.policy.clone(),
                seed: spec.seed,
                env: spec.env,
                // The orders' sizes only: items become known as the conveyor camera measures them.
                orders: spec.cell.manifests.iter().map(|m| m.len()).collect(),
            },
            Some(2),
        )?;
        let log = if record.is_some() || tap.is_some() {
            let header = LogHeader {
                config: spec.controller.clone(),
                run: serde_json::json!({
                    "policy": spec.policy.name(),
                    "seed": spec.seed,
                    "bins": spec.cell.manifests.len(),
                }),
            };
            let text = serde_json::to_string(&header).map_err(std::io::Error::other)?;
            let w: Box<dyn std::io::Write + Send> = match record {
                Some(path) => Box::new(std::fs::File::create(path)?),
                None => Box::new(std::io::sink()),
            };
            Some(LogSender::spawn_tapped(w, text, 1 << 16, tap)?)
        } else {
            None
        };
        let mut faults = spec.faults;
        faults.sort_by_key(|f| f.0);
        Ok(SimSession {
            runner: Runner::new(cell, Controller::new(spec.controller), planner, log),
            faults,
            next_fault: 0,
            max_ticks: spec.max_ticks,
            reported: 0,
        })
    }

    pub fn controller(&self) -> &Controller {
        &self.runner.ctrl
    }

    pub fn cell(&mut self) -> &mut SimCell {
        &mut self.runner.hw
    }

    /// One tick, with the scheduled faults and the operator.
    pub fn cycle(&mut self) {
        let tick = self.runner.tick;
        while let Some(&(at, f)) = self.faults.get(self.next_fault) {
            if at > tick {
                break;
            }
            self.runner.hw.inject(f, tick);
            self.next_fault += 1;
        }
        self.runner.cycle();
        if self.runner.ctrl.phase() == Phase::Stopped && self.runner.hw.auto_recover() {
            self.runner.hw.press_resume();
        }
    }

    /// The next finished bin, if one finished since the last call.
    pub fn take_report(&mut self) -> Option<BinReport> {
        let c = &self.runner.ctrl;
        (c.bins_done() > self.reported).then(|| {
            self.reported = c.bins_done();
            c.last_report()
        })
    }

    pub fn finished(&self) -> bool {
        self.runner.ctrl.phase() == Phase::Finished || self.runner.tick >= self.max_ticks
    }

    /// Runs to the end, calling `on_bin` for each finished bin.
    pub fn run(&mut self, mut on_bin: impl FnMut(&BinReport)) {
        while !self.finished() {
            self.cycle();
            if let Some(r) = self.take_report() {
                on_bin(&r);
            }
        }
    }

    /// Closes the log; returns (records written, records dropped).
    pub fn finish_log(&mut self) -> std::io::Result<(u64, u64)> {
        match self.runner.log.take() {
            Some(l) => {
                let dropped = l.dropped();
                Ok((l.finish()?, dropped))
            }
            None => Ok((0, 0)),
        }
    }
}

impl Drop for SimSession {
    fn drop(&mut self) {
        self.runner.hw.sim.shutdown();
    }
}
