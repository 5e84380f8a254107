//! The item prior: what the next conveyor item can be (sizes and frequencies of generated
//! sequences, optionally conditioned on how far the sequence has come).

use super::*;

/// Seed of the generated sequences an item prior is counted from (not a training seed).
pub const PRIOR_SEED: u64 = 0x005E_A2C4_0000;

/// A distribution over item sizes: (item, probability), most frequent first; optionally also
/// conditioned on how far the sequence has come ([`ItemPrior::conditioned`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ItemPrior {
    items: Vec<(Item, f32)>,
    cond: Option<CondTable>,
}

/// The next item's distribution given the volume seen so far and how many items are still to
/// come: one row of probabilities per (seen bucket, remaining count) cell, aligned with
/// [`ItemPrior::items`].
#[derive(Clone, Debug, PartialEq)]
struct CondTable {
    buckets: usize,
    max_remaining: usize,
    rows: Vec<f32>,
}

impl CondTable {
    fn cell(&self, seen: f32, remaining: usize) -> usize {
        let b = ((seen.max(0.0) * self.buckets as f32) as usize).min(self.buckets - 1);
        let r = remaining.clamp(1, self.max_remaining) - 1;
        b * self.max_remaining + r
    }
}

impl ItemPrior {
    /// The `max` most frequent item sizes of `seqs`, their frequencies renormalized.
    pub fn from_sequences<'a>(seqs: impl IntoIterator<Item = &'a Sequence>, max: usize) -> Self {
        let mut counts: HashMap<Item, u32> = HashMap::new();
        for s in seqs {
            for &it in s {
                *counts.entry(it).or_default() += 1;
            }
        }
        let mut v: Vec<(Item, u32)> = counts.into_iter().collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v.truncate(max.max(1));
        let total: u32 = v.iter().map(|x| x.1).sum();
        ItemPrior {
            items: v
                .into_iter()
                .map(|(it, c)| (it, c as f32 / total.max(1) as f32))
                .collect(),
            cond: None,
        }
    }

    /// Adds the next item's distribution given the progress of the sequence, counted from
    /// `seqs` (whose bin volume is `volume`): the volume seen before an item, as a fraction of
    /// the bin in `buckets` equal buckets, and the number of items from it to the end of the
    /// sequence, capped at `max_remaining`. Each cell's counts are smoothed towards the
    /// unconditional prior with the weight of `alpha` items. Items outside the prior are not
    /// counted.
    pub fn conditioned<'a>(
        mut self,
        seqs: impl IntoIterator<Item = &'a Sequence>,
        volume: u32,
        buckets: usize,
        max_remaining: usize,
        alpha: f32,
    ) -> Self {
        let mut t = CondTable {
            buckets: buckets.max(1),
            max_remaining: max_remaining.max(1),
            rows: Vec::new(),
        };
        let n = self.items.len();
        let cells = t.buckets * t.max_remaining;
        let mut counts = vec![0.0f32; cells * n];
        let index: HashMap<Item, usize> = self
            .items
            .iter()
            .enumerate()
            .map(|(i, &(it, _))| (it, i))
            .collect();
        let volume = volume.max(1) as f32;
        for s in seqs {
            let mut seen = 0u32;
            for (i, it) in s.iter().enumerate() {
                if let Some(&k) = index.get(it) {
                    let c = t.cell(seen as f32 / volume, s.len() - i);
                    counts[c * n + k] += 1.0;
                }
                seen += it.volume();
            }
        }
        for row in counts.chunks_mut(n.max(1)) {
            let total: f32 = row.iter().sum::<f32>() + alpha;
            for (c, &(_, p)) in row.iter_mut().zip(&self.items) {
                *c = (*c + alpha * p) / total.max(f32::MIN_POSITIVE);
            }
        }
        t.rows = counts;
        self.cond = Some(t);
        self
    }

    /// [`ItemPrior::generated`] conditioned on the progress of the sequence
    /// ([`ItemPrior::conditioned`]), counted from `n_cond` generated sequences.
    pub fn generated_conditioned(
        kind: DatasetKind,
        dims: BinDims,
        n: usize,
        max: usize,
        n_cond: usize,
    ) -> Self {
        let seqs = generate_many(kind, dims, PRIOR_SEED, n.max(n_cond));
        ItemPrior::from_sequences(&seqs[..n.min(seqs.len())], max).conditioned(
            &seqs,
            dims.volume(),
            COND_BUCKETS,
            COND_REMAINING,
            COND_ALPHA,
        )
    }

    /// The probabilities of [`ItemPrior::items`] for the next conveyor item, when `seen` of the
    /// bin's volume has come so far (the current item included) and `remaining` items are still
    /// to come; the unconditional ones without a conditional table.
    pub fn weights(&self, seen: f32, remaining: usize) -> Weights<'_> {
        match &self.cond {
            Some(t) => {
                let n = self.items.len();
                let c = t.cell(seen, remaining);
                Weights::Cond(&t.rows[c * n..(c + 1) * n])
            }
            None => Weights::Plain(&self.items),
        }
    }

    /// [`ItemPrior::weights`] for the next conveyor item of `env`; the progress of its sequence
    /// is only read when the prior is conditioned on it.
    pub(super) fn weights_for(&self, env: &PackUnpackEnv) -> Weights<'_> {
        match self.cond {
            Some(_) => {
                let (seen, remaining) = progress(env);
                self.weights(seen, remaining)
            }
            None => Weights::Plain(&self.items),
        }
    }

    /// Whether the prior is conditioned on the progress of the sequence.
    pub fn is_conditioned(&self) -> bool {
        self.cond.is_some()
    }

    /// The prior of a dataset's generator: `n` generated sequences counted.
    pub fn generated(kind: DatasetKind, dims: BinDims, n: usize, max: usize) -> Self {
        ItemPrior::from_sequences(&generate_many(kind, dims, PRIOR_SEED, n), max)
    }

    pub fn items(&self) -> &[(Item, f32)] {
        &self.items
    }
}

/// Buckets of the seen volume of [`ItemPrior::generated_conditioned`].
pub const COND_BUCKETS: usize = 20;
/// Cap on the remaining item count of [`ItemPrior::generated_conditioned`].
pub const COND_REMAINING: usize = 4;
/// Smoothing weight (items) of [`ItemPrior::generated_conditioned`].
pub const COND_ALPHA: f32 = 8.0;

/// The next item's probabilities, aligned with [`ItemPrior::items`].
#[derive(Clone, Copy, Debug)]
pub enum Weights<'a> {
    Plain(&'a [(Item, f32)]),
    Cond(&'a [f32]),
}

impl Weights<'_> {
    /// The probability of the prior's `i`-th item.
    pub fn get(&self, i: usize) -> f32 {
        match self {
            Weights::Plain(v) => v.get(i).map_or(0.0, |x| x.1),
            Weights::Cond(v) => v.get(i).copied().unwrap_or(0.0),
        }
    }
}
