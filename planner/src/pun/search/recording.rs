//! Training data from the search: the value features of the states it chooses.

use super::*;

impl SearchAgent {
    /// Records the value features of the state after every placement the lookahead chooses.
    pub fn recording(mut self) -> Self {
        self.record = Some(Vec::new());
        self
    }

    /// While recording: take a uniformly random candidate instead of the best with chance
    /// `eps`, from a random source seeded with `seed` (so the value also sees states off the
    /// agent's own path).
    pub fn explore(&mut self, eps: f32, seed: u64) {
        use rand::SeedableRng;
        self.explore = Some((eps, rand_chacha::ChaCha8Rng::seed_from_u64(seed)));
    }

    /// How many feature rows are recorded and not yet taken.
    pub fn recorded_rows(&self) -> usize {
        let f = value::feature_len(self.pun.space().cells);
        self.record.as_ref().map_or(0, |r| r.len() / f.max(1))
    }

    /// The features recorded since the last call (rows of [`value::feature_len`]).
    pub fn take_recorded(&mut self) -> Vec<f32> {
        self.record.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// While recording: the candidate placements (score, pack-mask bit) of the last decision,
    /// if the one-step lookahead made it and had more than one; best score first.
    pub fn last_candidates(&self) -> &[(f32, usize)] {
        &self.last_room
    }

    /// The value features of the state after packing the current item of `env` by pack-mask
    /// bit `bit` (as the lookahead sees it), into `out`; `false` if that placement is invalid.
    pub fn features_after(&mut self, env: &PackUnpackEnv, bit: usize, out: &mut Vec<f32>) -> bool {
        if self.probe_after(env, bit).is_none() {
            return false;
        }
        self.prior_fits(env.config());
        let (seen, buffered) = seen_and_buffered(env);
        let Some(p) = self.probe.as_ref() else {
            return false;
        };
        out.clear();
        out.resize(value::feature_len(p.dims().cells()), 0.0);
        let uti = p.utilization() as f32;
        value::features(p.heightmap(), uti, seen, buffered, &self.fits, out);
        true
    }
}
