//! The deterministic heuristics on the released CUT-1 and CUT-2 test sets land within ±0.001 Uti
//! of the reference figures of `BENCHMARKS.md` (given to three decimals, so ±0.0005 of that is
//! rounding; measured: at most 0.00053 off, DBL on CUT-1). The heuristics' own figures lie
//! 0.002 and more apart on each set, so a policy swapped for another fails.
//!
//! The reference figures are means over the first 2000 sequences; on the first 200 alone the
//! sampling error of a policy with Sta ≈ 0.17 is ≈ 0.012 (DBL on CUT-1 gives 0.588 there), so
//! the test runs the full 2000 — it still takes only a few seconds.

use planner::dataset::{self, Sequence};
use planner::episode::{run_pack_only, PackSettings};
use planner::heuristics;
use planner::metrics::{EpisodeResult, Summary};
use planner::BinDims;

fn uti(name: &str, seqs: &[Sequence]) -> f64 {
    let results: Vec<EpisodeResult> = seqs
        .iter()
        .map(|s| {
            let mut p = heuristics::by_name(name, 0, 2).expect("known");
            run_pack_only(p.as_mut(), s, PackSettings::default()).0
        })
        .collect();
    Summary::of(&results).uti
}

fn check(file: &str, reference: &[(&str, f64)]) {
    let Some(dir) = dataset::shared_datasets_dir() else {
        assert!(
            std::env::var_os("CI").is_none() && std::env::var_os("CELL_REQUIRE_ORACLES").is_none(),
            "../shared/datasets is required under CI and scripts/test.sh"
        );
        eprintln!("SKIPPED: ../shared/datasets not found");
        return;
    };
    let mut seqs = dataset::load(&dir.join(file), BinDims::STANDARD, false).expect("loads");
    seqs.truncate(2000);
    for &(name, want) in reference {
        let got = uti(name, &seqs);
        eprintln!("{file} {name}: {got:.5} (reference {want:.3})");
        assert!(
            (got - want).abs() <= 0.001,
            "{file} {name}: {got:.3} vs reference {want:.3}"
        );
    }
}

#[test]
fn cut1_matches_reference() {
    check(
        "cut1.txt",
        &[
            ("first-fit", 0.536),
            ("floor", 0.580),
            ("column", 0.527),
            ("dbl", 0.564),
            ("hm", 0.546),
        ],
    );
}

#[test]
fn cut2_matches_reference() {
    check(
        "cut2.txt",
        &[
            ("first-fit", 0.546),
            ("floor", 0.541),
            ("column", 0.533),
            ("dbl", 0.548),
            ("hm", 0.556),
        ],
    );
}
