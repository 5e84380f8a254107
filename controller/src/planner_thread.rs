//! The planner thread: answers [`PlanRequest`]s with fixed-size [`Decision`]s through bounded
//! channels. It owns the pack-and-unpack MDP of the current bin and the policy; asking again
//! for the same step returns the same answer, so a retry after a safe stop is harmless.

use crate::io::{BinSpot, Decision, DecisionKind, PlanRequest};
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};
use planner::dataset::Sequence;
use planner::geometry::{Item, Orientation};
use planner::heuristics;
use planner::mdp::{Action, Agent, EnvConfig, HeuristicAgent, PackUnpackEnv, UnpackRule};
use std::time::Duration;

/// What the planner plays: a heuristic policy plus an unpacking rule on one MDP per bin, over
/// the manifests of the bins (one conveyor sequence per bin).
#[derive(Clone, Debug)]
pub struct PlannerSpec {
    pub policy: String,
    pub unpack: UnpackRule,
    pub seed: u64,
    pub env: EnvConfig,
    pub manifests: Vec<Sequence>,
}

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("unknown policy {0:?}")]
    UnknownPolicy(String),
    #[error("bin manifest {bin} has {len} items; at most {max} are supported")]
    ManifestTooLong { bin: usize, len: usize, max: usize },
    #[error("cannot start the planner thread: {0}")]
    Spawn(#[from] std::io::Error),
}

/// The planner as the control thread sees it.
pub struct PlannerLink {
    tx: Sender<PlanRequest>,
    rx: Receiver<Decision>,
    /// Lockstep (simulation): the answer is delivered exactly `latency` ticks after the
    /// request, waiting for the thread if needed, so runs are reproducible.
    lockstep_latency: Option<u64>,
    outstanding: Option<u64>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl PlannerLink {
    pub fn spawn(spec: PlannerSpec, lockstep_latency: Option<u64>) -> Result<Self, PlannerError> {
        if heuristics::by_name(&spec.policy, 0, 1).is_none() {
            return Err(PlannerError::UnknownPolicy(spec.policy));
        }
        for (bin, m) in spec.manifests.iter().enumerate() {
            if m.len() > crate::ledger::MAX_ITEMS {
                return Err(PlannerError::ManifestTooLong {
                    bin,
                    len: m.len(),
                    max: crate::ledger::MAX_ITEMS,
                });
            }
        }
        let (tx, req_rx) = bounded::<PlanRequest>(4);
        let (dec_tx, rx) = bounded::<Decision>(4);
        let handle = std::thread::Builder::new()
            .name("planner".into())
            .spawn(move || serve(spec, req_rx, dec_tx))?;
        // A blocking receive sets up the channel's per-thread waiting context on its first use:
        // do that now, on the control thread, not in the middle of a run.
        let _ = rx.recv_timeout(Duration::from_millis(1));
        Ok(PlannerLink {
            tx,
            rx,
            lockstep_latency,
            outstanding: None,
            handle: Some(handle),
        })
    }

    /// Sends a request (never waits; a full queue drops it and the controller's timeout acts).
    pub fn request(&mut self, tick: u64, r: PlanRequest) {
        match self.tx.try_send(r) {
            Ok(()) => self.outstanding = Some(tick),
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                log::warn!("planner request dropped")
            }
        }
    }

    /// The answer for this tick, if any.
    pub fn poll(&mut self, tick: u64) -> Option<Decision> {
        match (self.lockstep_latency, self.outstanding) {
            (Some(lat), Some(at)) => {
                if tick < at + lat {
                    return None;
                }
                self.outstanding = None;
                match self.rx.recv_timeout(Duration::from_secs(30)) {
                    Ok(d) => Some(d),
                    Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => None,
                }
            }
            (Some(_), None) => None,
            (None, _) => {
                let d = self.rx.try_recv().ok();
                if d.is_some() {
                    self.outstanding = None;
                }
                d
            }
        }
    }
}

impl Drop for PlannerLink {
    fn drop(&mut self) {
        // Closing the request channel ends the thread.
        let (dead_tx, _) = bounded(0);
        drop(std::mem::replace(&mut self.tx, dead_tx));
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

struct BinState {
    bin: u32,
    env: PackUnpackEnv,
    agent: HeuristicAgent,
    answered: u32,
    last: Option<Decision>,
}

fn serve(spec: PlannerSpec, rx: Receiver<PlanRequest>, tx: Sender<Decision>) {
    let mut cur: Option<BinState> = None;
    for req in rx {
        let d = answer(&spec, &mut cur, req);
        if tx.send(d).is_err() {
            break;
        }
    }
}

fn reply(id: u32, kind: DecisionKind) -> Decision {
    Decision {
        id,
        kind,
        seq: 0,
        item: Item { l: 0, w: 0, h: 0 },
        spot: BinSpot::default(),
    }
}

/// One answer (public for tests and replay tools).
fn answer(spec: &PlannerSpec, cur: &mut Option<BinState>, req: PlanRequest) -> Decision {
    match req {
        PlanRequest::NewBin { id, bin } => {
            let Some(seq) = spec.manifests.get(bin as usize) else {
                return reply(id, DecisionKind::Finished);
            };
            let items = seq.len() as u16;
            if cur.as_ref().map(|c| c.bin) != Some(bin) {
                let seed = spec.seed.wrapping_add(bin as u64);
                let policy = heuristics::by_name(&spec.policy, seed, spec.env.min_item_side);
                let Some(policy) = policy else {
                    return reply(id, DecisionKind::Finished);
                };
                let mut env = PackUnpackEnv::new(spec.env);
                env.reset(seq.clone());
                let mut agent = HeuristicAgent::new(policy, spec.unpack, seed);
                agent.reset(&env);
                *cur = Some(BinState {
                    bin,
                    env,
                    agent,
                    answered: 0,
                    last: None,
                });
            }
            reply(id, DecisionKind::BinStarted { items })
        }
        PlanRequest::Decide { id, bin, step } => {
            let Some(st) = cur.as_mut().filter(|c| c.bin == bin) else {
                return reply(id, DecisionKind::BinFull);
            };
            if step + 1 == st.answered {
                if let Some(mut d) = st.last {
                    d.id = id;
                    return d;
                }
            }
            let d = decide(st, id);
            st.answered = step + 1;
            st.last = Some(d);
            d
        }
    }
}

fn decide(st: &mut BinState, id: u32) -> Decision {
    let env = &mut st.env;
    if env.is_done() {
        return reply(id, DecisionKind::BinFull);
    }
    let Some(a) = st.agent.act(env) else {
        return reply(id, DecisionKind::BinFull);
    };
    let Some(cur) = env.current() else {
        return reply(id, DecisionKind::BinFull);
    };
    match a {
        Action::Pack { .. } => {
            if env.step(a).is_err() {
                return reply(id, DecisionKind::BinFull);
            }
            let Some(p) = env.bin().items().iter().find(|p| p.seq == cur.seq) else {
                return reply(id, DecisionKind::BinFull);
            };
            Decision {
                id,
                kind: DecisionKind::Pack,
                seq: cur.seq,
                item: cur.item,
                spot: spot_of(p),
            }
        }
        Action::Unpack { x, y } => {
            let bin = env.bin();
            let found =
                bin.items().iter().enumerate().find(|(i, p)| {
                    p.placement.x == x && p.placement.y == y && bin.is_uncovered(*i)
                });
            let Some((_, p)) = found else {
                return reply(id, DecisionKind::BinFull);
            };
            let (seq, item, spot) = (p.seq, p.item, spot_of(p));
            if env.step(a).is_err() {
                return reply(id, DecisionKind::BinFull);
            }
            Decision {
                id,
                kind: DecisionKind::Unpack,
                seq,
                item,
                spot,
            }
        }
    }
}

fn spot_of(p: &planner::PlacedItem) -> BinSpot {
    BinSpot {
        x: p.placement.x,
        y: p.placement.y,
        z: p.placement.z,
        size: p.placement.size,
        swapped: p.placement.orientation == Orientation::Swapped,
    }
}
