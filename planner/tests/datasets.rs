//! Generators and the loader.

use planner::dataset::{self, cut_bin, generate, stacking_order, DatasetKind};
use planner::{BinDims, Heightmap, Item};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const D: BinDims = BinDims::STANDARD;

#[test]
fn generated_cuts_fill_the_bin_with_sides_in_range() {
    for kind in [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3] {
        let (lo, hi) = if kind == DatasetKind::Data1 {
            (1, 5)
        } else {
            (2, 5)
        };
        for seed in 0..200 {
            let s = generate(kind, D, seed);
            let vol: u32 = s.iter().map(|i| i.volume()).sum();
            assert_eq!(vol, 1000, "{kind:?} seed {seed}");
            for i in &s {
                for side in [i.l, i.w, i.h] {
                    assert!((lo..=hi).contains(&side), "{kind:?} seed {seed}: {i}");
                }
            }
        }
    }
}

#[test]
fn generators_are_deterministic_and_seed_dependent() {
    for kind in [
        DatasetKind::Data1,
        DatasetKind::Data2,
        DatasetKind::Data3,
        DatasetKind::Rs,
    ] {
        assert_eq!(generate(kind, D, 7), generate(kind, D, 7));
        assert_ne!(generate(kind, D, 7), generate(kind, D, 8));
    }
    let rs = generate(DatasetKind::Rs, D, 3);
    assert_eq!(rs.len(), 100);
    assert!(rs
        .iter()
        .all(|i| [i.l, i.w, i.h].iter().all(|s| (2..=5).contains(s))));
}

#[test]
fn data1_has_about_37_items() {
    let n: usize = (0..500)
        .map(|s| generate(DatasetKind::Data1, D, s).len())
        .sum();
    let mean = n as f64 / 500.0;
    assert!((30.0..45.0).contains(&mean), "mean {mean}");
}

#[test]
fn cut1_order_is_by_bottom_z_and_cut2_respects_stacking() {
    for seed in 0..100 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pieces = cut_bin(D, 2, 5, &mut rng);
        // The pieces tile the bin: no two overlap and volumes sum to 1000.
        for (i, a) in pieces.iter().enumerate() {
            for b in &pieces[i + 1..] {
                let overlap = (0..3)
                    .all(|k| a.pos[k] < b.pos[k] + b.size[k] && b.pos[k] < a.pos[k] + a.size[k]);
                assert!(!overlap);
            }
        }
        let ordered = stacking_order(D, pieces.clone(), &mut rng);
        assert_eq!(ordered.len(), pieces.len());
        let mut hm = Heightmap::new(D);
        for p in &ordered {
            for x in p.pos[0]..p.pos[0] + p.size[0] {
                for y in p.pos[1]..p.pos[1] + p.size[1] {
                    assert_eq!(
                        hm.get(x as usize, y as usize),
                        p.pos[2],
                        "seed {seed}: piece placed before its support"
                    );
                    hm.set(x as usize, y as usize, p.pos[2] + p.size[2]);
                }
            }
        }
        assert!(hm.as_slice().iter().all(|&h| h == 10));
    }
    // The DATA-2 generator orders by bottom z, so its sequence opens with the pieces that stand
    // on the floor: a prefix whose footprints tile the floor exactly (Σ l·w = L·W). That is
    // checkable from the sizes alone; a shuffled order of the same pieces rarely has one (the
    // same check on the shuffled sequences finds one in 9 of 50, bounded below, so the
    // property is not a tautology of the cut).
    let floor = D.l as u32 * D.w as u32;
    let floor_prefix = |s: &[Item]| {
        let mut area = 0;
        s.iter().any(|i| {
            area += i.l as u32 * i.w as u32;
            area == floor
        })
    };
    let mut shuffled_with_prefix = 0;
    for seed in 0..50 {
        let s = generate(DatasetKind::Data2, D, seed);
        assert_eq!(s.iter().map(|i| i.volume()).sum::<u32>(), 1000);
        assert!(
            floor_prefix(&s),
            "seed {seed}: no prefix tiles the floor: {s:?}"
        );
        let mut t = s.clone();
        t.shuffle(&mut ChaCha8Rng::seed_from_u64(seed + 1000));
        shuffled_with_prefix += floor_prefix(&t) as u32;
    }
    assert!(
        shuffled_with_prefix < 25,
        "{shuffled_with_prefix} of 50 shuffled sequences have a floor prefix"
    );
}

fn write(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("planner-ds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

#[test]
fn loader_reads_the_format_and_rejects_bad_lines_with_position() {
    let p = write("ok.txt", "2,3,4 5,5,5\n\n1,1,1\n");
    let s = dataset::load(&p, D, false).expect("loads");
    assert_eq!(s.len(), 2);
    assert_eq!(s[0][1], planner::Item::new(5, 5, 5));

    let cases = [
        ("bad1.txt", "2,3,4 2,x,4\n", "bad1.txt:1: item 2"),
        ("bad2.txt", "2,3,4\n2,3\n", "bad2.txt:2: item 1"),
        ("bad3.txt", "2,0,4\n", "positive"),
        ("bad4.txt", "2,3,-4\n", "positive"),
        ("bad5.txt", "2,3,4 11,2,2\n", "larger than the 10x10x10 bin"),
        ("bad6.txt", "2,3,4,5\n", "more than three"),
    ];
    for (name, text, want) in cases {
        let p = write(name, text);
        let e = dataset::load(&p, D, false).expect_err(name).to_string();
        assert!(e.contains(want), "{name}: {e}");
    }
    let missing = dataset::load(std::path::Path::new("/nonexistent/x.txt"), D, false);
    assert!(missing.is_err());
}

#[test]
fn released_files_load_when_present() {
    let Some(dir) = dataset::shared_datasets_dir() else {
        assert!(
            std::env::var_os("CI").is_none() && std::env::var_os("CELL_REQUIRE_ORACLES").is_none(),
            "../shared/datasets is required under CI and scripts/test.sh"
        );
        eprintln!("SKIPPED: ../shared/datasets not found");
        return;
    };
    for f in ["cut1.txt", "cut2.txt", "rs.txt"] {
        let s = dataset::load(&dir.join(f), D, false).expect(f);
        assert_eq!(s.len(), 2100, "{f}");
    }
}
