//! A learned state value for `pun-search`'s placements: what utilization a bin will still gain
//! from a state, learned from the agent's own episodes (one round of policy iteration).
//!
//! The state is the one right after a placement: the heightmap, the utilization, the volume of
//! the items seen so far and the volume waiting in the buffer (fractions of the bin volume). The
//! target is the episode's final utilization minus the utilization of that state, so the net
//! learns only what is still to come. It is a five-layer ReLU MLP ([`super::net`]) whose pack
//! value column is the prediction; the other head columns are unused.

use serde::{Deserialize, Serialize};

use crate::world::heightmap::Heightmap;

use super::net::{backward, forward, Net, NetConfig, Workspace, N_TRUNK};
use super::optim::Adam;

/// Features after the heightmap: utilization, seen volume, buffered volume.
pub const EXTRA_FEATURES: usize = 3;

/// Prior item sizes whose places are features (the most frequent first; padded with 0).
pub const PRIOR_SLOTS: usize = 64;

/// Length of the feature vector for a heightmap of `cells` cells.
pub fn feature_len(cells: usize) -> usize {
    cells + EXTRA_FEATURES + PRIOR_SLOTS
}

/// Writes the features of a state into `out` (length [`feature_len`]): the heights over the
/// bin height, the utilization, the seen and buffered volumes, then for each prior item size
/// the number of places it fits over the cells (`fits`, up to [`PRIOR_SLOTS`]).
pub fn features(hm: &Heightmap, uti: f32, seen: f32, buffered: f32, fits: &[f32], out: &mut [f32]) {
    let h = hm.dims().h as f32;
    let cells = hm.as_slice();
    for (o, &v) in out.iter_mut().zip(cells) {
        *o = v as f32 / h;
    }
    let n = cells.len();
    out[n] = uti;
    out[n + 1] = seen;
    out[n + 2] = buffered;
    let f = &mut out[n + EXTRA_FEATURES..n + EXTRA_FEATURES + PRIOR_SLOTS];
    f.fill(0.0);
    for (o, &v) in f.iter_mut().zip(fits) {
        *o = v;
    }
}

/// The value network's shape for `cells` heightmap cells.
pub fn net_config(cells: usize) -> NetConfig {
    NetConfig {
        obs_len: feature_len(cells),
        hidden: [128, 128, 128, 64, 64],
        pack_actions: 0,
        unpack_actions: 0,
        conv: None,
        derived: 0,
    }
}

/// A value network with its scratch, reused across calls.
#[derive(Clone, Debug)]
pub struct ValueModel {
    net: Net,
    ws: Workspace,
    out: Vec<f32>,
}

impl ValueModel {
    pub fn new(net: Net) -> ValueModel {
        ValueModel {
            net,
            ws: Workspace::new(),
            out: Vec::new(),
        }
    }

    pub fn net(&self) -> &Net {
        &self.net
    }

    /// Predicted gain of `n` states (`x` row-major `[n][feature_len]`).
    pub fn predict(&mut self, x: &[f32], n: usize) -> &[f32] {
        let width = self.net.cfg.head().width;
        let v = self.net.cfg.head().pack_value;
        let y = forward(&self.net.cfg, &self.net.params, x, n, &mut self.ws);
        self.out.clear();
        self.out.extend(y.chunks_exact(width).map(|r| r[v]));
        &self.out
    }
}

/// Settings of [`fit`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitSettings {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f32,
    pub seed: u64,
    /// Weight of the paired loss of [`fit_grouped`]: within a group of rows that are
    /// alternatives from one state played out on the same future, the differences of the
    /// predictions are fitted to the differences of the targets.
    #[serde(default)]
    pub pair_weight: f32,
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings {
            epochs: 6,
            batch: 256,
            lr: 1e-3,
            seed: 0,
            pair_weight: 0.0,
        }
    }
}

/// What [`fit`] measured: mean squared errors per epoch on the training and held-out rows, and
/// the held-out error of always predicting the training mean (the bar to beat).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub train_mse: Vec<f64>,
    pub heldout_mse: Vec<f64>,
    pub heldout_mse_of_mean: f64,
    /// Per epoch, on the held-out groups of two or more rows: the mean squared error of the
    /// prediction differences (each prediction and target minus its group's mean).
    #[serde(default)]
    pub heldout_pair_mse: Vec<f64>,
    /// The same error of a prediction that is equal within every group (the bar to beat).
    #[serde(default)]
    pub heldout_pair_mse_of_equal: f64,
}

/// Rows `rows` of `gid` gathered by group, in order of each group's first row.
fn groups_of(gid: &[u32], rows: std::ops::Range<usize>) -> Vec<Vec<usize>> {
    let mut at: std::collections::HashMap<u32, usize> = std::collections::HashMap::new();
    let mut out: Vec<Vec<usize>> = Vec::new();
    for r in rows {
        let g = gid.get(r).copied().unwrap_or(u32::MAX - r as u32);
        let k = *at.entry(g).or_insert_with(|| {
            out.push(Vec::new());
            out.len() - 1
        });
        out[k].push(r);
    }
    out
}

/// Mean squared error of the centred predictions against the centred targets over the groups
/// of two or more rows (`None`: the prediction equal within each group); 0 without such groups.
fn pair_mse(model: Option<&mut ValueModel>, x: &[f32], y: &[f32], groups: &[Vec<usize>]) -> f64 {
    let mut model = model;
    let (mut total, mut count) = (0.0f64, 0usize);
    let mut xb = Vec::new();
    for g in groups.iter().filter(|g| g.len() > 1) {
        let p: Vec<f32> = match model.as_deref_mut() {
            Some(m) => {
                let f = m.net.cfg.obs_len;
                xb.clear();
                for &r in g {
                    xb.extend_from_slice(&x[r * f..(r + 1) * f]);
                }
                m.predict(&xb, g.len()).to_vec()
            }
            None => vec![0.0; g.len()],
        };
        let mp = p.iter().map(|&v| v as f64).sum::<f64>() / g.len() as f64;
        let my = g.iter().map(|&r| y[r] as f64).sum::<f64>() / g.len() as f64;
        for (&r, &v) in g.iter().zip(&p) {
            total += ((v as f64 - mp) - (y[r] as f64 - my)).powi(2);
            count += 1;
        }
    }
    total / count.max(1) as f64
}

/// Mean squared error of `model` on rows `rows` of `(x, y)`.
fn mse(model: &mut ValueModel, x: &[f32], y: &[f32], rows: std::ops::Range<usize>) -> f64 {
    let f = model.net.cfg.obs_len;
    let mut total = 0.0;
    let mut k = rows.start;
    while k < rows.end {
        let m = (rows.end - k).min(1024);
        let p = model.predict(&x[k * f..(k + m) * f], m);
        total += p
            .iter()
            .zip(&y[k..k + m])
            .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
            .sum::<f64>();
        k += m;
    }
    total / (rows.end - rows.start).max(1) as f64
}

/// Fits a value network to `(x, y)` by mean squared error with Adam. The last tenth of the rows
/// is held out for the report (the caller orders rows by episode, so no episode straddles it).
pub fn fit(x: &[f32], y: &[f32], cells: usize, s: &FitSettings) -> (ValueModel, FitReport) {
    fit_grouped(x, y, &[], None, cells, s)
}

/// [`fit`] with groups: rows of equal `gid` (rows past its end are each their own group) are
/// alternatives from one state played out on the same future, and besides the squared error
/// each group's centred predictions are fitted to its centred targets with weight
/// `s.pair_weight`. That difference carries the choice between the alternatives without the
/// noise of the future they share. `init` starts from a fitted network instead of a new one.
pub fn fit_grouped(
    x: &[f32],
    y: &[f32],
    gid: &[u32],
    init: Option<ValueModel>,
    cells: usize,
    s: &FitSettings,
) -> (ValueModel, FitReport) {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let cfg = net_config(cells);
    let f = cfg.obs_len;
    let n = y.len().min(x.len() / f);
    let split = n - n / 10;
    let fresh = init.is_none();
    let mut model = init.unwrap_or_else(|| ValueModel::new(Net::new(cfg.clone(), s.seed)));
    let width = cfg.head().width;
    let col = cfg.head().pack_value;
    let mut adam = Adam::new(model.net.params.len());
    let mut grad = vec![0.0f32; model.net.params.len()];
    let mut order = groups_of(gid, 0..split);
    let held = groups_of(gid, split..n);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
    let mut xb = Vec::new();
    let mut gb = Vec::new();
    let mut rows: Vec<usize> = Vec::new();
    let mut units: Vec<(usize, usize)> = Vec::new();
    let mean = y[..split].iter().map(|&v| v as f64).sum::<f64>() / split.max(1) as f64;
    let mut report = FitReport {
        heldout_mse_of_mean: y[split..n]
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / (n - split).max(1) as f64,
        heldout_pair_mse_of_equal: pair_mse(None, x, y, &held),
        ..FitReport::default()
    };
    if fresh {
        // Start the output at the mean so the first steps fit the shape, not the offset.
        let last = cfg.layers()[N_TRUNK];
        model.net.params[last.b + col] = mean as f32;
    } else {
        log::info!(
            "value start: held-out mse {:.5}, paired {:.5} (equal within groups {:.5})",
            mse(&mut model, x, y, split..n),
            pair_mse(Some(&mut model), x, y, &held),
            report.heldout_pair_mse_of_equal
        );
    }
    let mut k = 0;
    for epoch in 0..s.epochs {
        order.shuffle(&mut rng);
        let lr = s.lr * (1.0 - 0.9 * epoch as f32 / s.epochs.max(1) as f32);
        let mut next = 0;
        while next < order.len() {
            rows.clear();
            units.clear();
            while next < order.len() && rows.len() < s.batch.max(1) {
                units.push((rows.len(), order[next].len()));
                rows.extend_from_slice(&order[next]);
                next += 1;
            }
            xb.clear();
            for &r in &rows {
                xb.extend_from_slice(&x[r * f..(r + 1) * f]);
            }
            let m = rows.len();
            let out = forward(&cfg, &model.net.params, &xb, m, &mut model.ws);
            gb.clear();
            gb.resize(m * width, 0.0);
            for (i, &r) in rows.iter().enumerate() {
                gb[i * width + col] = 2.0 * (out[i * width + col] - y[r]) / m as f32;
            }
            if s.pair_weight > 0.0 {
                for &(at, len) in units.iter().filter(|u| u.1 > 1) {
                    let span = at..at + len;
                    let mp = span.clone().map(|i| out[i * width + col]).sum::<f32>() / len as f32;
                    let my = span.clone().map(|i| y[rows[i]]).sum::<f32>() / len as f32;
                    for i in span {
                        let r = (out[i * width + col] - mp) - (y[rows[i]] - my);
                        gb[i * width + col] += s.pair_weight * 2.0 * r / m as f32;
                    }
                }
            }
            grad.fill(0.0);
            backward(&cfg, &model.net.params, &mut model.ws, &gb, &mut grad);
            adam.step(&mut model.net.params, &mut grad, lr, 1.0);
            k += 1;
        }
        report.train_mse.push(mse(&mut model, x, y, 0..split));
        report.heldout_mse.push(mse(&mut model, x, y, split..n));
        report
            .heldout_pair_mse
            .push(pair_mse(Some(&mut model), x, y, &held));
        log::info!(
            "value epoch {}: train mse {:.5}, held-out {:.5} (mean predictor {:.5}), paired {:.5} (equal {:.5}), {k} steps",
            epoch + 1,
            report.train_mse[epoch],
            report.heldout_mse[epoch],
            report.heldout_mse_of_mean,
            report.heldout_pair_mse[epoch],
            report.heldout_pair_mse_of_equal
        );
    }
    (model, report)
}

/// A value network on disk: the 8 bytes `PUNVAL01`, a little-endian u64 header length, the
/// JSON header (its shape and how it was made), then the parameters as little-endian f32.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ValueFile {
    pub net: NetConfig,
    /// The command's settings and the fit report.
    pub meta: serde_json::Value,
    #[serde(skip)]
    pub params: Vec<f32>,
}

const MAGIC: &[u8; 8] = b"PUNVAL01";

/// Errors of reading a value network.
#[derive(Debug, thiserror::Error)]
pub enum ValueError {
    #[error("not a value network file (no PUNVAL01 header)")]
    Magic,
    #[error("value network file is truncated")]
    Truncated,
    #[error("value network header: {0}")]
    Header(#[from] serde_json::Error),
    #[error("value network has {got} parameters, its shape needs {want}")]
    Params { got: usize, want: usize },
    #[error("value network takes {got} features, a {cells}-cell heightmap gives {want}")]
    Shape {
        got: usize,
        want: usize,
        cells: usize,
    },
    #[error("value network has a non-finite parameter")]
    NonFinite,
}

impl ValueFile {
    pub fn of(model: &ValueModel, meta: serde_json::Value) -> ValueFile {
        ValueFile {
            net: model.net.cfg.clone(),
            params: model.net.params.clone(),
            meta,
        }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(self).unwrap_or_default();
        let mut out = Vec::with_capacity(16 + header.len() + 4 * self.params.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(&header);
        for p in &self.params {
            out.extend_from_slice(&p.to_le_bytes());
        }
        out
    }

    /// Parses a file, without checking it against a bin.
    pub fn from_bytes(bytes: &[u8]) -> Result<ValueFile, ValueError> {
        if bytes.get(..8) != Some(&MAGIC[..]) {
            return Err(ValueError::Magic);
        }
        let len = bytes
            .get(8..16)
            .and_then(|b| b.try_into().ok())
            .map(u64::from_le_bytes)
            .ok_or(ValueError::Truncated)?;
        let end = usize::try_from(len)
            .ok()
            .and_then(|l| l.checked_add(16))
            .filter(|&e| e <= bytes.len())
            .ok_or(ValueError::Truncated)?;
        let mut f: ValueFile = serde_json::from_slice(&bytes[16..end])?;
        let body = &bytes[end..];
        let want = f.net.n_params();
        if body.len() != 4 * want {
            return Err(ValueError::Params {
                got: body.len() / 4,
                want,
            });
        }
        f.params = body
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(f)
    }

    /// Parses and checks a file for a heightmap of `cells` cells.
    pub fn model_from_bytes(bytes: &[u8], cells: usize) -> Result<ValueModel, ValueError> {
        let f = ValueFile::from_bytes(bytes)?;
        if f.net.obs_len != feature_len(cells) {
            return Err(ValueError::Shape {
                got: f.net.obs_len,
                want: feature_len(cells),
                cells,
            });
        }
        if f.params.iter().any(|p| !p.is_finite()) {
            return Err(ValueError::NonFinite);
        }
        Ok(ValueModel::new(Net {
            cfg: f.net,
            params: f.params,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::geometry::BinDims;

    /// Random heightmaps whose target is a nonlinear function of them.
    fn toy(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let dims = BinDims::STANDARD;
        let f = feature_len(dims.cells());
        let mut x = vec![0.0; n * f];
        let mut y = Vec::with_capacity(n);
        let mut hm = Heightmap::new(dims);
        for r in 0..n {
            for i in 0..dims.l as usize {
                for j in 0..dims.w as usize {
                    hm.set(i, j, rng.random_range(0..=dims.h));
                }
            }
            let uti = rng.random_range(0.0..1.0f32);
            features(&hm, uti, uti, 0.0, &[0.5], &mut x[r * f..(r + 1) * f]);
            // The mean height times what is not yet packed.
            let mean = hm.sum() as f32 / (dims.cells() as f32 * dims.h as f32);
            y.push(mean * (1.0 - uti));
        }
        (x, y)
    }

    #[test]
    fn the_features_are_the_heightmap_and_the_volumes() {
        let dims = BinDims::STANDARD;
        let mut hm = Heightmap::new(dims);
        hm.set(0, 1, 5);
        let mut out = vec![9.0; feature_len(dims.cells())];
        features(&hm, 0.25, 0.5, 0.125, &[0.75, 0.5], &mut out);
        assert_eq!(out[1], 0.5);
        assert_eq!(out[0], 0.0);
        let n = dims.cells();
        assert_eq!(&out[n..n + 5], &[0.25, 0.5, 0.125, 0.75, 0.5]);
        assert!(out[n + 5..].iter().all(|&v| v == 0.0));
    }

    /// The fit beats the mean predictor by far on a function it can learn, and the same seed
    /// gives the same network.
    #[test]
    fn the_fit_learns_a_function_of_the_state() {
        let (x, y) = toy(3000, 1);
        let s = FitSettings {
            epochs: 6,
            ..FitSettings::default()
        };
        let (model, report) = fit(&x, &y, BinDims::STANDARD.cells(), &s);
        let last = *report.heldout_mse.last().unwrap();
        assert!(
            last < 0.5 * report.heldout_mse_of_mean,
            "{last} vs {}",
            report.heldout_mse_of_mean
        );
        let (again, _) = fit(&x, &y, BinDims::STANDARD.cells(), &s);
        assert_eq!(model.net().params, again.net().params);
    }

    /// Pairs of rows that share a large random offset (the future both alternatives met): the
    /// paired loss learns the difference within each pair far better than the squared error
    /// alone, and the grouping is what does it (the same rows ungrouped learn no better).
    #[test]
    fn the_paired_loss_learns_differences_through_shared_noise() {
        use rand::{Rng, SeedableRng};
        let (x, mut y) = toy(4000, 5);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        for pair in y.chunks_mut(2) {
            let shared = rng.random_range(-0.4..0.4f32);
            for v in pair {
                *v += shared;
            }
        }
        let gid: Vec<u32> = (0..y.len() as u32).map(|r| r / 2).collect();
        let cells = BinDims::STANDARD.cells();
        let run = |gid: &[u32], w: f32| {
            let s = FitSettings {
                epochs: 6,
                pair_weight: w,
                ..FitSettings::default()
            };
            let (mut m, _) = fit_grouped(&x, &y, gid, None, cells, &s);
            // Judged on the pairs held out, whatever the fit saw.
            let held = groups_of(&gid_pairs(y.len()), y.len() - y.len() / 10..y.len());
            (
                pair_mse(Some(&mut m), &x, &y, &held),
                pair_mse(None, &x, &y, &held),
            )
        };
        let (paired, equal) = run(&gid, 20.0);
        let (plain, _) = run(&[], 0.0);
        println!("paired loss {paired:.5}, squared error only {plain:.5}, equal {equal:.5}");
        assert!(paired < 0.5 * equal, "{paired} vs {equal}");
        assert!(paired < 0.7 * plain, "{paired} vs {plain}");
        // Started from the paired fit, zero epochs change nothing.
        let s0 = FitSettings {
            epochs: 0,
            ..FitSettings::default()
        };
        let (m, _) = fit_grouped(
            &x,
            &y,
            &gid,
            None,
            cells,
            &FitSettings {
                epochs: 1,
                ..s0.clone()
            },
        );
        let (again, _) = fit_grouped(&x, &y, &gid, Some(m.clone()), cells, &s0);
        assert_eq!(m.net().params, again.net().params);
    }

    fn gid_pairs(n: usize) -> Vec<u32> {
        (0..n as u32).map(|r| r / 2).collect()
    }

    #[test]
    fn a_value_file_round_trips_and_bad_ones_are_refused() {
        let cells = BinDims::STANDARD.cells();
        let mut m = ValueModel::new(Net::new(net_config(cells), 3));
        let (x, _) = toy(4, 2);
        let want = m.predict(&x, 4).to_vec();
        let bytes = ValueFile::of(&m, serde_json::json!({"k": 1})).to_bytes();
        let mut back = ValueFile::model_from_bytes(&bytes, cells).unwrap();
        assert_eq!(back.predict(&x, 4), &want[..]);
        assert!(matches!(
            ValueFile::model_from_bytes(&bytes, 64),
            Err(ValueError::Shape { .. })
        ));
        assert!(matches!(
            ValueFile::model_from_bytes(b"{}", cells),
            Err(ValueError::Magic)
        ));
        assert!(matches!(
            ValueFile::model_from_bytes(&bytes[..bytes.len() - 3], cells),
            Err(ValueError::Params { .. })
        ));
        assert!(matches!(
            ValueFile::model_from_bytes(&bytes[..20], cells),
            Err(ValueError::Truncated)
        ));
        let mut f = ValueFile::from_bytes(&bytes).unwrap();
        assert_eq!(f.meta, serde_json::json!({"k": 1}));
        f.params[7] = f32::NAN;
        assert!(matches!(
            ValueFile::model_from_bytes(&f.to_bytes(), cells),
            Err(ValueError::NonFinite)
        ));
    }
}
