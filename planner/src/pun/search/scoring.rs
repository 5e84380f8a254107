//! How the state after a candidate placement is scored: the room left for the next item, a
//! learned state value, wasted space.

use super::*;

/// Weight of the number of places the next item fits in [`Scoring::Room`]. Chosen on held-back
/// generated sequences (models/MODEL_CARD.md): 0 (the fit probability alone) is 0.03–0.04 worse;
/// from 0.003 up to 1 (the count dominating) the results are within 0.005 of each other.
pub const ROOM_PLACES: f32 = 0.03;

/// [`Scoring::Room`]'s share of a next item of probability `w` that fits at `places` places.
pub(super) fn room_term(w: f32, places: usize) -> f32 {
    w * (1.0 + ROOM_PLACES * places as f32)
}

/// How a state after a candidate placement is scored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scoring {
    /// The probability that the next item still fits somewhere plus [`ROOM_PLACES`] times the
    /// expected number of places it fits: keep room for what is likely to come.
    Room,
    /// The expected volume of the next item if it fits (then the number of places): keep room
    /// above all for the large items.
    RoomVolume,
    /// The network's pack critic on the state with the next item, 0 where it fits nowhere.
    Critic,
}

impl std::str::FromStr for Scoring {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "room" => Ok(Scoring::Room),
            "room-volume" => Ok(Scoring::RoomVolume),
            "critic" => Ok(Scoring::Critic),
            _ => Err(format!(
                "unknown search scoring {s:?}: room, room-volume or critic"
            )),
        }
    }
}

impl SearchAgent {
    /// [`Scoring::Room`] of the bin of `env` for the next item drawn from the prior.
    pub(super) fn room(&mut self, env: &PackUnpackEnv) -> f32 {
        let (hm, cfg) = (env.bin().heightmap(), env.config());
        let mut total = 0.0;
        let weights = self.prior.weights_for(env);
        let mut fits = self.fit.on(hm, cfg.rule);
        for (i, &(item, _)) in self.prior.items().iter().enumerate() {
            let places = fits.count(item, cfg.rotation);
            if places > 0 {
                total += room_term(weights.get(i), places);
            }
        }
        total
    }

    /// The scores of `bits` as the last placement of a plan: the room over the prior (as
    /// [`Self::score`] with [`Next::Prior`]) plus the weighted learned value of the state after
    /// it, the values predicted in one batch (the same sums, row by row, as one at a time). `(score, bit)` into `out` for the bits that place.
    pub(super) fn leaf_scores(
        &mut self,
        env: &PackUnpackEnv,
        bits: impl IntoIterator<Item = usize>,
        out: &mut Vec<(f32, usize)>,
    ) {
        out.clear();
        let mut rows = std::mem::take(&mut self.leaf_x);
        rows.clear();
        let (seen, buffered) = seen_and_buffered(env);
        let f = value::feature_len(env.config().dims.cells());
        for bit in bits {
            let Some(v) = self.score(env, bit, Next::Prior) else {
                continue;
            };
            out.push((v, bit));
            if let (Some(_), Some(p)) = (self.value.as_ref(), self.probe.as_ref()) {
                let at = rows.len();
                rows.resize(at + f, 0.0);
                let uti = p.utilization() as f32;
                value::features(
                    p.heightmap(),
                    uti,
                    seen,
                    buffered,
                    &self.fits,
                    &mut rows[at..],
                );
            }
        }
        if let Some((model, w)) = self.value.as_mut() {
            if !out.is_empty() && rows.len() == out.len() * f {
                let v = model.predict(&rows, out.len());
                for (s, &v) in out.iter_mut().zip(v) {
                    s.0 += *w * v;
                }
            }
        }
        self.leaf_x = rows;
    }

    /// [`Self::fits`] on the probe bin: places per prior item over the cells.
    pub(super) fn prior_fits(&mut self, cfg: &EnvConfig) {
        self.fits.clear();
        self.fits.resize(value::PRIOR_SLOTS, 0.0);
        let Some(probe) = self.probe.as_ref() else {
            return;
        };
        let cells = cfg.dims.cells() as f32;
        let mut fits = self.fit.on(probe.heightmap(), cfg.rule);
        for (i, &(item, _)) in self
            .prior
            .items()
            .iter()
            .take(value::PRIOR_SLOTS)
            .enumerate()
        {
            let places = fits.count(item, cfg.rotation);
            self.fits[i] = places as f32 / cells;
        }
    }

    /// Places the current item by pack-mask bit `bit` on the probe bin.
    pub(super) fn probe_after(&mut self, env: &PackUnpackEnv, bit: usize) -> Option<&Bin> {
        let cur = env.current()?;
        let Action::Pack { x, y, o } = pack_action_of_bit(env.config().dims, bit) else {
            return None;
        };
        let probe = self.probe.get_or_insert_with(|| env.bin().clone());
        probe.clone_from(env.bin());
        let p = probe.placement_at(cur.item.oriented(o), o, x, y)?;
        probe.place(cur.item, cur.seq, p).ok()?;
        Some(probe)
    }

    /// Expected critic value after packing the current item by pack-mask bit `bit`.
    pub(super) fn score(&mut self, env: &PackUnpackEnv, bit: usize, next: Next) -> Option<f32> {
        let cfg = *env.config();
        self.probe_after(env, bit)?;
        let probe = self.probe.as_ref()?;
        self.obs.resize(env.obs_len(), 0.0);
        let buffer = env.buffer();
        let (items, rest): (&[(Item, f32)], &[SeqItem]) = match next {
            Next::BufferTop(ref one) => (std::slice::from_ref(one), &buffer[..buffer.len() - 1]),
            Next::Prior => (self.prior.items(), buffer),
        };
        let mut total = 0.0f32;
        let prior = matches!(next, Next::Prior);
        self.work += if prior { 2 } else { 1 };
        let weights = self.prior.weights_for(env);
        if prior {
            self.fits.clear();
            self.fits.resize(value::PRIOR_SLOTS, 0.0);
        }
        let cells = cfg.dims.cells() as f32;
        let mut fits = self.fit.on(probe.heightmap(), cfg.rule);
        for (i, &(item, w)) in items.iter().enumerate() {
            let w = if prior { weights.get(i) } else { w };
            let places = fits.count(item, cfg.rotation);
            if places == 0 {
                continue;
            }
            if prior && i < value::PRIOR_SLOTS {
                self.fits[i] = places as f32 / cells;
            }
            match self.scoring {
                Scoring::Room => {
                    total += room_term(w, places);
                    continue;
                }
                Scoring::RoomVolume => {
                    total += w * (item.volume() as f32 + ROOM_PLACES * places as f32);
                    continue;
                }
                Scoring::Critic => {}
            }
            observe_state(&cfg, probe, Some(item), rest, &mut self.obs);
            match self.pun.values(&self.obs, cfg.buffer) {
                Ok((vp, _)) => total += w * vp,
                Err(e) => {
                    log::error!("PUN model failed: {e}");
                    return None;
                }
            }
        }
        Some(total - self.waste_of(probe, &cfg))
    }
}

impl SearchAgent {
    /// The weighted wasted space of `bin` (0 without the term, and then not computed).
    pub(super) fn waste_of(&self, bin: &Bin, cfg: &EnvConfig) -> f32 {
        if self.waste > 0.0 {
            self.waste * wasted_ratio(bin, cfg.min_item_side) as f32
        } else {
            0.0
        }
    }
}

/// What the next conveyor item's distribution is conditioned on: the volume seen so far (as
/// [`seen_and_buffered`]) and how many conveyor items are still to come.
pub(super) fn progress(env: &PackUnpackEnv) -> (f32, usize) {
    let remaining = env.expected().saturating_sub(env.next_index());
    (seen_and_buffered(env).0, remaining)
}

/// The volume of the items seen so far (from the conveyor) and of those in the buffer, as
/// fractions of the bin volume.
pub(super) fn seen_and_buffered(env: &PackUnpackEnv) -> (f32, f32) {
    let total = env.config().dims.volume() as f32;
    let seq = env.sequence();
    let seen: u32 = seq[..env.next_index().min(seq.len())]
        .iter()
        .map(|i| i.volume())
        .sum();
    let buffered: u32 = env.buffer().iter().map(|s| s.item.volume()).sum();
    (seen as f32 / total, buffered as f32 / total)
}

/// What comes after the current item.
#[derive(Clone, Copy)]
pub(super) enum Next {
    BufferTop((Item, f32)),
    Prior,
}
