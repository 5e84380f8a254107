//! Property tests of the packing world: placements never overlap, each satisfied the rule when
//! placed, the heightmap always equals the recomputed one, and EMS spaces stay maximal and
//! disjoint from placed items.

use planner::dataset::{generate, DatasetKind};
use planner::episode::{run_pack_only, PackSettings};
use planner::heuristics::{self, EmptyMaximalSpaces, Space};
use planner::{Bin, BinDims, FeasibilityMask, Item, PackContext, Policy, Rule};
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
