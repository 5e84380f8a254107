//! Property tests of the packing world: placements never overlap, each satisfied the rule when
//! placed, the heightmap always equals the recomputed one, and EMS spaces stay maximal and
//! disjoint from placed items.

use planner::dataset::{generate, DatasetKind};
use planner::episode::{run_pack_only, PackSettings};
use planner::feasibility::FitCounter;
use planner::heuristics::{self, EmptyMaximalSpaces, Space};
use planner::{Bin, BinDims, FeasibilityMask, Heightmap, Item, PackContext, Policy, Rule};
use proptest::prelude::*;

fn rules() -> impl Strategy<Value = Rule> {
    prop_oneof![
        Just(Rule::Code),
        Just(Rule::Paper),
        (0.3f32..1.0).prop_map(Rule::Support)
    ]
}

fn kinds() -> impl Strategy<Value = DatasetKind> {
    prop_oneof![
        Just(DatasetKind::Data1),
        Just(DatasetKind::Data2),
        Just(DatasetKind::Data3),
        Just(DatasetKind::Rs)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn every_heuristic_packs_validly(kind in kinds(), seed in 0u64..10_000, rule in rules(), rotation: bool, pi in 0usize..9) {
        let seq = generate(kind, BinDims::STANDARD, seed);
        let name = heuristics::NAMES[pi];
        let mut policy = heuristics::by_name(name, seed, kind.min_side()).expect("known");
        let s = PackSettings { dims: BinDims::STANDARD, rule, rotation };
        // Replay step by step and check each placement against the rule at its time.
        let mut bin = Bin::new(s.dims);
        let mut mask = FeasibilityMask::default();
        policy.reset(&bin);
        for (k, &item) in seq.iter().enumerate() {
            mask.compute(bin.heightmap(), item, rule, rotation);
            let ctx = PackContext { bin: &bin, item, rule, rotation, feasible: &mask };
            let Some(p) = policy.choose(&ctx) else { break };
            prop_assert_eq!(rule.check(bin.heightmap(), p.size, p.x as usize, p.y as usize), Some(p.z));
            prop_assert!(p.orientation == planner::Orientation::Upright || rotation);
            bin.place(item, k as u32, p).expect("in bounds");
            policy.placed(&bin, &p);
            prop_assert_eq!(bin.heightmap(), &bin.recomputed_heightmap());
        }
        let items = bin.items();
        for (i, a) in items.iter().enumerate() {
            for b in &items[i + 1..] {
                prop_assert!(!a.placement.overlaps(&b.placement), "{:?} overlaps {:?}", a, b);
            }
        }
        // The episode runner agrees with the replay.
        let mut again = heuristics::by_name(name, seed, kind.min_side()).expect("known");
        let (r, b2) = run_pack_only(again.as_mut(), &seq, s);
        prop_assert_eq!(r.num as usize, items.len());
        prop_assert_eq!(b2.items(), items);
    }

    #[test]
    fn ems_spaces_stay_maximal_and_empty(kind in kinds(), seed in 0u64..10_000) {
        let seq = generate(kind, BinDims::STANDARD, seed);
        let mut ems = EmptyMaximalSpaces::new(kind.min_side());
        let mut bin = Bin::new(BinDims::STANDARD);
        let mut mask = FeasibilityMask::default();
        ems.reset(&bin);
        for (k, &item) in seq.iter().enumerate() {
            mask.compute(bin.heightmap(), item, Rule::Code, false);
            let ctx = PackContext { bin: &bin, item, rule: Rule::Code, rotation: false, feasible: &mask };
            let Some(p) = ems.choose(&ctx) else { break };
            bin.place(item, k as u32, p).expect("in bounds");
            ems.placed(&bin, &p);
            let spaces = ems.spaces();
            for (i, s) in spaces.iter().enumerate() {
                for it in bin.items() {
                    prop_assert!(!s.intersects(&Space::of_placement(&it.placement)), "space {:?} meets {:?}", s, it);
                }
                for (j, o) in spaces.iter().enumerate() {
                    prop_assert!(i == j || !o.contains(s), "space {:?} inside {:?}", s, o);
                }
                prop_assert!((0..3).all(|a| s.side(a) >= kind.min_side()));
            }
        }
    }

    #[test]
    fn removing_uncovered_items_keeps_the_registry_consistent(seed in 0u64..10_000, picks in proptest::collection::vec(0usize..100, 1..20)) {
        let seq = generate(DatasetKind::Data1, BinDims::STANDARD, seed);
        let mut policy = heuristics::by_name("dbl", 0, 1).expect("known");
        let (_, mut bin) = run_pack_only(policy.as_mut(), &seq, PackSettings::default());
        for pick in picks {
            let n = bin.items().len();
            if n == 0 { break; }
            let i = pick % n;
            let p = bin.items()[i].placement;
            let uncovered = bin.is_uncovered(i);
            let res = bin.remove_at(p.x, p.y);
            if uncovered {
                prop_assert!(res.is_ok());
                // Nothing that remains floats: every item rests on the floor or on a support.
                for (k, it) in bin.items().iter().enumerate() {
                    prop_assert!(it.placement.z == 0 || bin.supports_of(k).next().is_some(), "{:?} rests on nothing", it);
                }
            } else {
                // The topmost item at that corner may differ from item i; if it was refused it
                // was covered.
                if let Err(e) = res {
                    let covered = matches!(e, planner::BinError::Covered { .. });
                    prop_assert!(covered, "unexpected error {}", e);
                }
            }
            prop_assert_eq!(bin.heightmap(), &bin.recomputed_heightmap());
            let vol: u32 = bin.items().iter().map(|i| i.item.volume()).sum();
            prop_assert_eq!(bin.volume(), vol);
        }
    }
}

#[test]
fn item_larger_than_the_bin_has_no_placement() {
    let bin = Bin::new(BinDims::STANDARD);
    let mut m = FeasibilityMask::default();
    m.compute(bin.heightmap(), Item::new(11, 2, 2), Rule::Code, true);
    assert!(m.is_empty());
    m.compute(bin.heightmap(), Item::new(2, 2, 11), Rule::Code, true);
    assert!(m.is_empty());
}

/// A random heightmap of a 10 × 10 × 10 bin made of flat blocks, as packed bins are (random
/// single cells would almost never be stable under any rule).
fn blocky_heightmap() -> impl Strategy<Value = Heightmap> {
    proptest::collection::vec(
        (0usize..10, 0usize..10, 1usize..6, 1usize..6, 0u8..11),
        0..12,
    )
    .prop_map(|blocks| {
        let mut hm = Heightmap::new(BinDims::STANDARD);
        for (x, y, l, w, h) in blocks {
            let (l, w) = (l.min(10 - x), w.min(10 - y));
            hm.fill(x, y, l, w, h);
        }
        hm
    })
}

fn sizes() -> impl Strategy<Value = Item> {
    (1u8..12, 1u8..12, 1u8..12).prop_map(|(l, w, h)| Item::new(l, w, h))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn the_mask_agrees_with_single_checks_everywhere(hm in blocky_heightmap(), item in sizes(), rule in rules(), rotation: bool) {
        let mut m = FeasibilityMask::default();
        m.compute(&hm, item, rule, rotation);
        let mut want = 0;
        for (oi, size) in item.orientations(rotation).iter().enumerate() {
            let Some(size) = *size else { continue };
            for x in 0..10 {
                for y in 0..10 {
                    let bit = oi * planner::geometry::MAX_CELLS + x * 10 + y;
                    let z = rule.check(&hm, size, x, y);
                    prop_assert_eq!(m.mask.get(bit), z.is_some(), "{} {} o{} ({},{})", rule, item, oi, x, y);
                    if let Some(z) = z {
                        prop_assert_eq!(m.z0[bit], z);
                        want += 1;
                    }
                }
            }
        }
        prop_assert_eq!(m.mask.count(), want);
    }

    /// The shared counter gives the mask's count for every item, whatever heightmaps and items
    /// it was asked about before (its cache must follow the heightmap and the rule).
    #[test]
    fn the_fit_counter_counts_what_the_mask_holds(
        hms in proptest::collection::vec(blocky_heightmap(), 1..4),
        asks in proptest::collection::vec((0usize..4, sizes(), rules(), any::<bool>()), 1..80),
    ) {
        let mut counter = FitCounter::default();
        let mut m = FeasibilityMask::default();
        for (hi, item, rule, rotation) in asks {
            let hm = &hms[hi % hms.len()];
            m.compute(hm, item, rule, rotation);
            prop_assert_eq!(counter.count(hm, item, rule, rotation), m.mask.count(), "{} {} {}", item, rule, rotation);
        }
    }
}
