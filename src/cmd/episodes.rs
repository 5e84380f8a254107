//! How `cell eval` plays a set of sequences: the settings of every episode and what an
//! episode leaves behind for its picture. Shared by the heuristics' and PUN's evaluations.

use planner::episode::PackSettings;
use planner::mdp::{PackUnpackEnv, UnpackRule};
use planner::metrics::EpisodeResult;

/// How every sequence of an evaluation is played.
#[derive(Clone, Copy, Debug)]
pub struct EvalSettings {
    pub pack: PackSettings,
    pub buffer: usize,
    pub unpack: UnpackRule,
    pub seed: u64,
    pub min_side: u8,
    /// [`EnvConfig::max_unpacks_per_item`].
    pub max_unpacks_per_item: u8,
    /// [`EnvConfig::unpack_depth`] of greedy unpacking.
    pub unpack_depth: u8,
}

/// How an episode ended, for its picture.
pub struct FinalBin {
    pub result: EpisodeResult,
    pub bin: planner::bin::Bin,
    /// Which of the bin's items (in its order) were unpacked and packed again.
    pub repacked: Vec<bool>,
    /// What the buffer still held, bottom first (left over: the reject lane's).
    pub buffer: Vec<planner::mdp::SeqItem>,
}

impl FinalBin {
    /// The end of the episode `env` just played.
    pub fn of(result: EpisodeResult, env: &PackUnpackEnv) -> FinalBin {
        FinalBin {
            result,
            bin: env.bin().clone(),
            repacked: env.repacked(),
            buffer: env.buffer().to_vec(),
        }
    }
}
