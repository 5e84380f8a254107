//! Benchmark metrics over a set of episodes: Uti, Num, Sta (see `BENCHMARKS.md`).

use serde::Serialize;

/// What one episode left in the bin.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// Packed volume / bin volume at the end.
    pub uti: f64,
    /// Items in the bin at the end.
    pub num: u32,
    /// Unpack actions taken.
    pub unpacks: u32,
}

/// Uti = mean utilization, Num = mean item count, Sta = population std of utilization.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    pub n: usize,
    pub uti: f64,
    pub num: f64,
    pub sta: f64,
    pub unpacks: f64,
}

impl Summary {
    pub fn of(results: &[EpisodeResult]) -> Summary {
        let n = results.len();
        if n == 0 {
            return Summary::default();
        }
        let nf = n as f64;
        let uti = results.iter().map(|r| r.uti).sum::<f64>() / nf;
        let num = results.iter().map(|r| r.num as f64).sum::<f64>() / nf;
        let unpacks = results.iter().map(|r| r.unpacks as f64).sum::<f64>() / nf;
        let var = results.iter().map(|r| (r.uti - uti).powi(2)).sum::<f64>() / nf;
        Summary {
            n,
            uti,
            num,
            sta: var.sqrt(),
            unpacks,
        }
    }
}
