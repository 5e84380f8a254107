//! The planner thread: answers [`PlanRequest`]s with fixed-size [`Decision`]s through bounded
//! channels. It owns the online model of the current bin ([`OnlineBin`]) and the policy. It
//! never sees a bin's item sequence: it knows how many items each bin's order has, and each
//! item only once the conveyor camera has measured it ([`PlanRequest::Arrived`]). Asking again
//! for the same step returns the same answer, so a retry after a safe stop is harmless.

use crate::io::{BinObs, BinSpot, Decision, DecisionKind, PlanRequest, NO_SEQ};
use crate::online_bin::{Next, OnlineBin, Reconciled};
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Select, Sender, TrySendError};
use planner::geometry::{Item, Orientation, Placement};
use planner::mdp::{Action, Agent, EnvConfig};
use planner::spec::{PolicySpec, SpecError};
use std::time::Duration;

/// What the planner plays, one online model per bin, for bins whose orders have `orders[k]`
/// items: the planner's [`PolicySpec`] (a heuristic with its unpacking rule, a PUN policy with
/// its model, `pun-search` with its lookahead). For PUN, `env` must carry the masks the model
/// was trained under (its `pun.env` metadata).
#[derive(Clone, Debug)]
pub struct PlannerSpec {
    pub policy: PolicySpec,
    pub seed: u64,
    pub env: EnvConfig,
    pub orders: Vec<usize>,
}

impl PlannerSpec {
    /// The agent of bin `bin` (seeded by the spec's seed plus the bin index, as `cell eval`
    /// seeds sequence `k`).
    pub fn agent(&self, bin: u32) -> Result<Box<dyn Agent>, PlannerError> {
        Ok(self
            .policy
            .agent(&self.env, self.seed.wrapping_add(bin as u64))?)
    }
}

/// How far (cells) a placed item is searched for when the bin camera disagrees.
pub const SLIP_REACH: u8 = 2;

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error(transparent)]
    Policy(#[from] SpecError),
    #[error("bin order {bin} has {len} items; at most {max} are supported")]
    ManifestTooLong { bin: usize, len: usize, max: usize },
    #[error("cannot start the planner thread: {0}")]
    Spawn(#[from] std::io::Error),
}

/// A request with the bin frame it is about (for [`PlanRequest::Reconcile`]); fixed size.
#[derive(Clone, Copy, Debug)]
struct Message {
    req: PlanRequest,
    seen: Option<BinObs>,
}

/// The planner as the control thread sees it.
pub struct PlannerLink {
    tx: Sender<Message>,
    rx: Receiver<Decision>,
    /// Lockstep (simulation): the answer is delivered exactly `latency` ticks after the
    /// request, waiting for the thread if needed, so runs are reproducible.
    lockstep_latency: Option<u64>,
    outstanding: Option<u64>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl PlannerLink {
    pub fn spawn(spec: PlannerSpec, lockstep_latency: Option<u64>) -> Result<Self, PlannerError> {
        // A bad policy name or model fails here, not at the first bin.
        spec.agent(0)?;
        for (bin, &len) in spec.orders.iter().enumerate() {
            if len > crate::ledger::MAX_ITEMS {
                return Err(PlannerError::ManifestTooLong {
                    bin,
                    len,
                    max: crate::ledger::MAX_ITEMS,
                });
            }
        }
        let (tx, req_rx) = bounded::<Message>(4);
        let (dec_tx, rx) = bounded::<Decision>(4);
        let handle = std::thread::Builder::new()
            .name("planner".into())
            .spawn(move || serve(spec, req_rx, dec_tx))?;
        // The first receive that blocks allocates: the thread's waiting context and a slot in
        // the channel's list of waiters. Do that now, on the control thread, not in the middle
        // of a run. A plain `recv_timeout` spins before it blocks and, on a loaded machine, can
        // reach its deadline without ever blocking; a select on the empty channel always
        // registers as a waiter before it waits.
        let mut sel = Select::new();
        sel.recv(&rx);
        if let Ok(op) = sel.select_timeout(Duration::from_millis(1)) {
            // Nothing was asked yet, so nothing can be ready; complete the operation anyway.
            let _ = op.recv(&rx);
        }
        Ok(PlannerLink {
            tx,
            rx,
            lockstep_latency,
            outstanding: None,
            handle: Some(handle),
        })
    }

    /// Sends a request with the bin frame it concerns, if any (never waits; a full queue drops
    /// it and the controller's timeout acts).
    pub fn request(&mut self, tick: u64, r: PlanRequest, seen: Option<&BinObs>) {
        let m = Message {
            req: r,
            seen: seen.copied(),
        };
        match self.tx.try_send(m) {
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
    model: OnlineBin,
    answered: u32,
    last: Option<Decision>,
}

fn serve(spec: PlannerSpec, rx: Receiver<Message>, tx: Sender<Decision>) {
    let mut cur: Option<BinState> = None;
    for m in rx {
        let d = answer(&spec, &mut cur, m.req, m.seen.as_ref());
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

fn answer(
    spec: &PlannerSpec,
    cur: &mut Option<BinState>,
    req: PlanRequest,
    seen: Option<&BinObs>,
) -> Decision {
    match req {
        PlanRequest::NewBin { id, bin } => {
            let Some(&n) = spec.orders.get(bin as usize) else {
                return reply(id, DecisionKind::Finished);
            };
            if cur.as_ref().map(|c| c.bin) != Some(bin) {
                let agent = match spec.agent(bin) {
                    Ok(a) => a,
                    Err(e) => {
                        log::error!("planner: bin {bin}: {e}");
                        return reply(id, DecisionKind::Finished);
                    }
                };
                *cur = Some(BinState {
                    bin,
                    model: OnlineBin::new(spec.env, n, agent),
                    answered: 0,
                    last: None,
                });
            }
            reply(id, DecisionKind::BinStarted { items: n as u16 })
        }
        PlanRequest::Decide { id, bin, step } => {
            let Some(st) = cur.as_mut().filter(|c| c.bin == bin) else {
                return reply(id, DecisionKind::BinFull);
            };
            if let Some(d) = retry(st, id, step) {
                return d;
            }
            decide(st, id, step)
        }
        PlanRequest::Arrived {
            id,
            bin,
            step,
            item,
        } => {
            let Some(st) = cur.as_mut().filter(|c| c.bin == bin) else {
                return reply(id, DecisionKind::BinFull);
            };
            if let Some(d) = retry(st, id, step) {
                return d;
            }
            if st.model.arrive(item).is_none() {
                log::warn!("planner: an item arrived that the order did not expect");
                return reply(id, DecisionKind::Unexplained);
            }
            decide(st, id, step)
        }
        PlanRequest::Lost { id, bin, seq, .. } => {
            let Some(st) = cur.as_mut().filter(|c| c.bin == bin) else {
                return reply(id, DecisionKind::Unexplained);
            };
            if st.model.forget(seq) {
                log::info!("planner: bin {bin}: item {seq} left the cell; packing goes on");
                reply(id, DecisionKind::Reconciled { moved: false })
            } else {
                reply(id, DecisionKind::Unexplained)
            }
        }
        PlanRequest::Reconcile { id, bin, last, .. } => {
            let Some(st) = cur.as_mut().filter(|c| c.bin == bin) else {
                return reply(id, DecisionKind::Unexplained);
            };
            let Some(seen) = seen else {
                return reply(id, DecisionKind::Unexplained);
            };
            let last = (last != NO_SEQ).then_some(last);
            match st.model.reconcile(&seen.heights, last, SLIP_REACH) {
                Reconciled::Explained { moved, obstacles } => {
                    log::debug!(
                        "planner: bin {bin} reconciled with frame {}: moved {moved:?}, \
                         {obstacles} obstacle columns",
                        seen.frame
                    );
                    let mut d = reply(
                        id,
                        DecisionKind::Reconciled {
                            moved: moved.is_some(),
                        },
                    );
                    if let Some((seq, p)) = moved {
                        d.seq = seq;
                        d.spot = spot_of(&p);
                        if let Some(it) = st.model.bin().items().iter().find(|i| i.seq == seq) {
                            d.item = it.item;
                        }
                    }
                    d
                }
                Reconciled::Unexplained => reply(id, DecisionKind::Unexplained),
            }
        }
    }
}

/// The answer already given for `step`, if this asks for it again.
fn retry(st: &BinState, id: u32, step: u32) -> Option<Decision> {
    if step + 1 == st.answered {
        if let Some(mut d) = st.last {
            d.id = id;
            return Some(d);
        }
    }
    None
}

fn decide(st: &mut BinState, id: u32, step: u32) -> Decision {
    let d = match st.model.next_action() {
        // Waiting for the conveyor is not a step: the same question is asked again with the item.
        Next::Fetch => return reply(id, DecisionKind::Fetch),
        Next::Done => reply(id, DecisionKind::BinFull),
        Next::Act(a, it, p) => Decision {
            id,
            kind: match a {
                Action::Pack { .. } => DecisionKind::Pack,
                Action::Unpack { .. } => DecisionKind::Unpack,
            },
            seq: it.seq,
            item: it.item,
            spot: spot_of(&p),
        },
    };
    st.answered = step + 1;
    st.last = Some(d);
    d
}

fn spot_of(p: &Placement) -> BinSpot {
    BinSpot {
        x: p.x,
        y: p.y,
        z: p.z,
        size: p.size,
        swapped: p.orientation == Orientation::Swapped,
    }
}
