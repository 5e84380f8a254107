//! Item sequences: the benchmark generators (DATA-1, DATA-2 = CUT-1 order, DATA-3 = CUT-2 order,
//! RS) and the loader for the released text format.
//!
//! Cutting (from `BENCHMARKS.md`): start with the bin as one box; while some box has a side
//! outside `[low, high]`, pick one of its offending axes uniformly and cut it at a uniform integer
//! position in `[low, side − low]`. `low = 1, high = L/2` for DATA-1; `low = 2, high = 5` for
//! DATA-2/3. The pieces keep their positions, which CUT-1 and CUT-2 use to order them.

use crate::world::geometry::{BinDims, Item};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// A conveyor sequence of items.
pub type Sequence = Vec<Item>;

/// The benchmark datasets by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetKind {
    /// Cut with sides in 1..=L/2, shuffled uniformly.
    Data1,
    /// CUT-1: sides in 2..=5, ordered by bottom z.
    Data2,
    /// CUT-2: sides in 2..=5, ordered by stacking dependency.
    Data3,
    /// 100 items drawn i.i.d. from the 64 types {2,3,4,5}³.
    Rs,
}

impl DatasetKind {
    pub fn parse(s: &str) -> Option<DatasetKind> {
        match s {
            "data1" => Some(DatasetKind::Data1),
            "data2" => Some(DatasetKind::Data2),
            "data3" => Some(DatasetKind::Data3),
            "rs" => Some(DatasetKind::Rs),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DatasetKind::Data1 => "data1",
            DatasetKind::Data2 => "data2",
            DatasetKind::Data3 => "data3",
            DatasetKind::Rs => "rs",
        }
    }

    /// The file of `../shared/datasets` holding the released test set, if one exists.
    pub fn released_file(self) -> Option<&'static str> {
        match self {
            DatasetKind::Data1 => None,
            DatasetKind::Data2 => Some("cut1.txt"),
            DatasetKind::Data3 => Some("cut2.txt"),
            DatasetKind::Rs => Some("rs.txt"),
        }
    }

    /// The smallest side an item of this dataset can have.
    pub fn min_side(self) -> u8 {
        match self {
            DatasetKind::Data1 => 1,
            _ => 2,
        }
    }
}

/// A box of the cut with its position in the bin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CutPiece {
    pub pos: [u8; 3],
    pub size: [u8; 3],
}

impl CutPiece {
    pub fn item(&self) -> Item {
        Item::new(self.size[0], self.size[1], self.size[2])
    }
}

/// Cuts the bin into pieces with every side in `[low, high]`.
pub fn cut_bin(dims: BinDims, low: u8, high: u8, rng: &mut impl Rng) -> Vec<CutPiece> {
    let mut work = vec![CutPiece {
        pos: [0, 0, 0],
        size: [dims.l, dims.w, dims.h],
    }];
    let mut done = Vec::new();
    while let Some(b) = work.pop() {
        let mut axes = [0usize; 3];
        let mut n = 0;
        for (a, &s) in b.size.iter().enumerate() {
            // A side can only be cut if both pieces can be at least `low`.
            if (s < low || s > high) && s >= 2 * low {
                axes[n] = a;
                n += 1;
            }
        }
        if n == 0 {
            done.push(b);
            continue;
        }
        let a = axes[rng.random_range(0..n)];
        let s = b.size[a];
        let cut = rng.random_range(low..=s - low);
        let mut p1 = b;
        let mut p2 = b;
        p1.size[a] = cut;
        p2.size[a] = s - cut;
        p2.pos[a] = b.pos[a] + cut;
        work.push(p2);
        work.push(p1);
    }
    done
}

/// CUT-2 order: repeatedly pick, uniformly at random, one remaining piece whose whole footprint
/// is at a height equal to its bottom z.
pub fn stacking_order(
    dims: BinDims,
    mut pieces: Vec<CutPiece>,
    rng: &mut impl Rng,
) -> Vec<CutPiece> {
    let mut hm = crate::world::heightmap::Heightmap::new(dims);
    let mut out = Vec::with_capacity(pieces.len());
    let mut ready = Vec::with_capacity(pieces.len());
    while !pieces.is_empty() {
        ready.clear();
        for (i, p) in pieces.iter().enumerate() {
            let ok = (p.pos[0]..p.pos[0] + p.size[0]).all(|x| {
                (p.pos[1]..p.pos[1] + p.size[1]).all(|y| hm.get(x as usize, y as usize) == p.pos[2])
            });
            if ok {
                ready.push(i);
            }
        }
        // A cut of the bin always has a piece ready (the lowest piece over any cell); guard anyway.
        let Some(&i) = ready.get(rng.random_range(0..ready.len().max(1))) else {
            break;
        };
        let p = pieces.swap_remove(i);
        hm.fill(
            p.pos[0] as usize,
            p.pos[1] as usize,
            p.size[0] as usize,
            p.size[1] as usize,
            p.pos[2] + p.size[2],
        );
        out.push(p);
    }
    out
}

/// One generated sequence of a dataset, from a seed; the same (kind, dims, seed) always gives the
/// same sequence.
pub fn generate(kind: DatasetKind, dims: BinDims, seed: u64) -> Sequence {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ (kind as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    match kind {
        DatasetKind::Data1 => {
            let high = (dims.l.min(dims.w).min(dims.h) / 2).max(1);
            let mut items: Vec<Item> = cut_bin(dims, 1, high, &mut rng)
                .iter()
                .map(CutPiece::item)
                .collect();
            items.shuffle(&mut rng);
            items
        }
        DatasetKind::Data2 => {
            let mut pieces = cut_bin(dims, 2, 5, &mut rng);
            pieces.shuffle(&mut rng);
            pieces.sort_by_key(|p| p.pos[2]);
            pieces.iter().map(CutPiece::item).collect()
        }
        DatasetKind::Data3 => {
            let pieces = cut_bin(dims, 2, 5, &mut rng);
            stacking_order(dims, pieces, &mut rng)
                .iter()
                .map(CutPiece::item)
                .collect()
        }
        DatasetKind::Rs => (0..100)
            .map(|_| {
                Item::new(
                    rng.random_range(2..=5),
                    rng.random_range(2..=5),
                    rng.random_range(2..=5),
                )
            })
            .collect(),
    }
}

/// `n` generated sequences with seeds `seed, seed+1, …`.
pub fn generate_many(kind: DatasetKind, dims: BinDims, seed: u64, n: usize) -> Vec<Sequence> {
    (0..n as u64)
        .map(|i| generate(kind, dims, seed.wrapping_add(i)))
        .collect()
}

/// Errors of loading a dataset file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}:{line}: item {item} ({text:?}): {reason}")]
    BadItem {
        path: String,
        line: usize,
        item: usize,
        text: String,
        reason: String,
    },
    #[error("{path}:{line}: empty sequence")]
    Empty { path: String, line: usize },
}

/// Parses one sequence line (`x,y,z x,y,z …`); `line` is 1-based, `item` in errors 1-based.
pub fn parse_line(
    path: &str,
    line_no: usize,
    line: &str,
    dims: BinDims,
    rotation: bool,
) -> Result<Sequence, DatasetError> {
    let mut seq = Vec::new();
    for (k, tok) in line.split_whitespace().enumerate() {
        let bad = |reason: String| DatasetError::BadItem {
            path: path.to_string(),
            line: line_no,
            item: k + 1,
            text: tok.to_string(),
            reason,
        };
        let mut parts = [0i64; 3];
        let mut n = 0;
        for p in tok.split(',') {
            if n == 3 {
                return Err(bad("more than three sides".into()));
            }
            parts[n] = p
                .trim()
                .parse::<i64>()
                .map_err(|_| bad(format!("side {p:?} is not an integer")))?;
            n += 1;
        }
        if n != 3 {
            return Err(bad("expected three sides x,y,z".into()));
        }
        if parts.iter().any(|&v| v <= 0) {
            return Err(bad("sides must be positive".into()));
        }
        if parts.iter().any(|&v| v > 255) {
            return Err(bad("larger than the bin".into()));
        }
        let item = Item::new(parts[0] as u8, parts[1] as u8, parts[2] as u8);
        if !dims.fits(item, rotation) {
            return Err(bad(format!(
                "larger than the {}x{}x{} bin",
                dims.l, dims.w, dims.h
            )));
        }
        seq.push(item);
    }
    if seq.is_empty() {
        return Err(DatasetError::Empty {
            path: path.to_string(),
            line: line_no,
        });
    }
    Ok(seq)
}

/// Loads a dataset file: one sequence per non-empty line.
pub fn load(path: &Path, dims: BinDims, rotation: bool) -> Result<Vec<Sequence>, DatasetError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
        path: name.clone(),
        source,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| parse_line(&name, i + 1, l, dims, rotation))
        .collect()
}

/// The `../shared/datasets` folder, searched from the working directory and the crate upwards.
pub fn shared_datasets_dir() -> Option<std::path::PathBuf> {
    if let Ok(p) = std::env::var("CELL_SHARED_DATASETS") {
        return Some(p.into());
    }
    let starts = [
        std::env::current_dir().ok(),
        Some(std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))),
    ];
    for start in starts.into_iter().flatten() {
        for dir in start.ancestors() {
            let cand = dir.join("shared").join("datasets");
            if cand.join("cut1.txt").exists() {
                return Some(cand);
            }
        }
    }
    None
}
