//! Each branch of each feasibility rule on hand-made heightmaps.

use planner::feasibility::{Rule, Support};
use planner::{BinDims, Heightmap, Item};

const D: BinDims = BinDims::STANDARD;

fn hm(rows: &[&[u8]]) -> Heightmap {
    Heightmap::from_rows(D, rows)
}

#[test]
fn rule_names_parse() {
    assert_eq!("code".parse::<Rule>(), Ok(Rule::Code));
    assert_eq!("paper".parse::<Rule>(), Ok(Rule::Paper));
    assert_eq!("support:0.6".parse::<Rule>(), Ok(Rule::Support(0.6)));
    assert!("support:1.5".parse::<Rule>().is_err());
    assert!("support:x".parse::<Rule>().is_err());
    assert!("loose".parse::<Rule>().is_err());
}

#[test]
fn flat_floor_is_feasible_for_every_rule() {
    let h = Heightmap::new(D);
    for rule in [Rule::Code, Rule::Paper, Rule::Support(1.0)] {
        assert_eq!(rule.check(&h, Item::new(3, 4, 2), 0, 0), Some(0));
        assert_eq!(rule.check(&h, Item::new(3, 4, 2), 7, 6), Some(0));
    }
}

#[test]
fn bounds_and_height_limit() {
    let h = hm(&[&[8, 8, 8], &[8, 8, 8], &[8, 8, 8]]);
    assert_eq!(Rule::Code.check(&h, Item::new(3, 3, 2), 0, 0), Some(8));
    assert_eq!(
        Rule::Code.check(&h, Item::new(3, 3, 3), 0, 0),
        None,
        "8 + 3 > 10"
    );
    let e = Heightmap::new(D);
    assert_eq!(
        Rule::Code.check(&e, Item::new(3, 3, 1), 8, 0),
        None,
        "x + l > L"
    );
    assert_eq!(
        Rule::Code.check(&e, Item::new(3, 3, 1), 0, 8),
        None,
        "y + w > W"
    );
}

/// A 4×5 footprint (area 20) at the origin over a base at height 2 with `holes` cells lowered.
fn base_with_holes(holes: &[(usize, usize)]) -> Heightmap {
    let mut h = Heightmap::new(D);
    for x in 0..4 {
        for y in 0..5 {
            h.set(x, y, 2);
        }
    }
    for &(x, y) in holes {
        h.set(x, y, 0);
    }
    h
}

#[test]
fn code_rule_corner_count_below_three_is_infeasible_even_with_high_support() {
    // Two corners low: sc = 2 < 3 → infeasible although r = 18/20 = 0.9.
    let h = base_with_holes(&[(0, 0), (3, 4)]);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!((s.corner_max, s.corners_at_max), (2, 2));
    assert!(!Rule::Code.stable(&s));
}

#[test]
fn code_rule_r_above_095_branch() {
    // 20 cells, all at z0: r = 1.
    let h = base_with_holes(&[]);
    assert!(Rule::Code.stable(&Support::measure(&h, 0, 0, 4, 5)));
    // One interior hole: r = 19/20 = 0.95, not > 0.95, but 4 corners at z0 → third branch.
    let h = base_with_holes(&[(1, 1)]);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!(s.at_z0, 19);
    assert!(Rule::Code.stable(&s));
}

#[test]
fn code_rule_three_corner_branch() {
    // One corner low (sc = 3) and r = 19/20 = 0.95 > 0.85 → feasible.
    let h = base_with_holes(&[(0, 0)]);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!((s.corners_at_max, s.at_z0), (3, 19));
    assert!(Rule::Code.stable(&s));
    // One corner low and r = 17/20 = 0.85, not > 0.85 → infeasible.
    let h = base_with_holes(&[(0, 0), (1, 1), (2, 2)]);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!(s.at_z0, 17);
    assert!(!Rule::Code.stable(&s));
    // r = 18/20 = 0.9 > 0.85 → feasible.
    let h = base_with_holes(&[(0, 0), (1, 1)]);
    assert!(Rule::Code.stable(&Support::measure(&h, 0, 0, 4, 5)));
}

#[test]
fn code_rule_four_corner_branch() {
    // Four corners at z0, interior holes: r = 11/20 = 0.55 > 0.5 → feasible; 10/20 → not.
    let inner: Vec<(usize, usize)> = (1..3).flat_map(|x| (1..4).map(move |y| (x, y))).collect();
    let mut holes = inner.clone();
    holes.extend([(0, 1), (0, 2), (0, 3)]);
    let h = base_with_holes(&holes);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!((s.corners_at_max, s.at_z0), (4, 11));
    assert!(Rule::Code.stable(&s));
    holes.push((3, 1));
    let h = base_with_holes(&holes);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!(s.at_z0, 10);
    assert!(!Rule::Code.stable(&s));
}

#[test]
fn code_rule_corner_max_above_z0_needs_r_above_095() {
    // A corner higher than... impossible: corner max ≤ z0. The corners are at z0 only if their
    // max is z0; with the max corner *below* z0 (a bump inside), only r > 0.95 can pass.
    let mut h = Heightmap::new(D);
    h.set(1, 1, 3); // the bump sets z0 = 3; corners are 0
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!((s.z0, s.corner_max, s.corners_at_max), (3, 0, 4));
    assert!(!Rule::Code.stable(&s));
}

#[test]
fn paper_rule_branches() {
    // r = 1 → feasible.
    assert!(Rule::Paper.stable(&Support::measure(&base_with_holes(&[]), 0, 0, 4, 5)));
    // 3 corners at z0, r = 17/20 = 0.85 > 0.80 → feasible (the code rule says no).
    let h = base_with_holes(&[(0, 0), (1, 1), (2, 2)]);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!(s.corners_at_z0, 3);
    assert!(Rule::Paper.stable(&s));
    assert!(!Rule::Code.stable(&s));
    // 3 corners, r = 16/20 = 0.8 → not > 0.8 → infeasible.
    let h = base_with_holes(&[(0, 0), (1, 1), (2, 2), (1, 2)]);
    assert!(!Rule::Paper.stable(&Support::measure(&h, 0, 0, 4, 5)));
    // 4 corners, r = 13/20 = 0.65 > 0.6 → feasible; 12/20 = 0.6 → infeasible.
    let mut holes: Vec<(usize, usize)> = (1..3).flat_map(|x| (1..4).map(move |y| (x, y))).collect();
    holes.push((0, 1));
    let s = Support::measure(&base_with_holes(&holes), 0, 0, 4, 5);
    assert_eq!((s.corners_at_z0, s.at_z0), (4, 13));
    assert!(Rule::Paper.stable(&s));
    holes.push((0, 2));
    assert!(!Rule::Paper.stable(&Support::measure(&base_with_holes(&holes), 0, 0, 4, 5)));
    // 2 corners at z0 with r = 0.9 → infeasible.
    let h = base_with_holes(&[(0, 0), (3, 4)]);
    assert!(!Rule::Paper.stable(&Support::measure(&h, 0, 0, 4, 5)));
}

#[test]
fn support_rule_threshold_is_inclusive() {
    let h = base_with_holes(&[
        (0, 0),
        (1, 1),
        (2, 2),
        (3, 3),
        (0, 4),
        (3, 0),
        (1, 3),
        (2, 1),
    ]);
    let s = Support::measure(&h, 0, 0, 4, 5);
    assert_eq!(s.at_z0, 12); // r = 0.6
    assert!(Rule::Support(0.6).stable(&s));
    assert!(!Rule::Support(0.61).stable(&s));
}

#[test]
fn mask_agrees_with_single_checks() {
    let h = hm(&[
        &[3, 3, 3, 0, 0, 0, 0, 0, 0, 5],
        &[3, 3, 3, 0, 0, 2, 2, 0, 0, 5],
        &[3, 3, 3, 0, 0, 2, 2, 0, 0, 5],
        &[0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        &[1, 1, 1, 1, 4, 4, 4, 0, 0, 0],
        &[1, 1, 1, 1, 4, 4, 4, 0, 0, 0],
    ]);
    let mut m = planner::FeasibilityMask::default();
    for rule in [Rule::Code, Rule::Paper, Rule::Support(0.6)] {
        for item in [
            Item::new(2, 3, 2),
            Item::new(4, 1, 5),
            Item::new(1, 1, 1),
            Item::new(5, 5, 5),
        ] {
            m.compute(&h, item, rule, true);
            for (oi, o) in planner::Orientation::ALL.iter().enumerate() {
                let size = item.oriented(*o);
                for x in 0..10 {
                    for y in 0..10 {
                        let bit = oi * planner::geometry::MAX_CELLS + x * 10 + y;
                        let allowed = oi == 0 || item.l != item.w;
                        let want = if allowed {
                            rule.check(&h, size, x, y)
                        } else {
                            None
                        };
                        assert_eq!(
                            m.mask.get(bit),
                            want.is_some(),
                            "{rule} {item} o{oi} ({x},{y})"
                        );
                        if let Some(z) = want {
                            assert_eq!(m.z0[bit], z);
                        }
                    }
                }
            }
        }
    }
}

/// The whole 10×10 floor at height 2 with `low` cells at height 1.
fn floor_with_low(low: &[(usize, usize)]) -> Heightmap {
    let mut h = Heightmap::new(D);
    for x in 0..10 {
        for y in 0..10 {
            h.set(x, y, 2);
        }
    }
    for &(x, y) in low {
        h.set(x, y, 1);
    }
    h
}

const CORNERS: [(usize, usize); 4] = [(0, 0), (9, 0), (0, 9), (9, 9)];

#[test]
fn code_rule_r_above_095_alone_decides_when_the_corners_are_below_the_landing_height() {
    // All four corners at 1, every other cell at 2: z0 = 2, corner_max = 1 ≠ z0, so the
    // corner branches are off and r = 96/100 > 0.95 alone makes it stable (worked by hand).
    let h = floor_with_low(&CORNERS);
    let s = Support::measure(&h, 0, 0, 10, 10);
    assert_eq!(
        (s.z0, s.corner_max, s.corners_at_max, s.at_z0),
        (2, 1, 4, 96)
    );
    assert!(Rule::Code.stable(&s));
    // Two more low cells: r = 94/100, not > 0.95 → not stable.
    let mut low = CORNERS.to_vec();
    low.extend([(4, 4), (5, 5)]);
    let s = Support::measure(&floor_with_low(&low), 0, 0, 10, 10);
    assert_eq!(s.at_z0, 94);
    assert!(!Rule::Code.stable(&s));
    // r = 95/100 exactly is not > 0.95.
    low.truncate(5);
    let s = Support::measure(&floor_with_low(&low), 0, 0, 10, 10);
    assert_eq!(s.at_z0, 95);
    assert!(!Rule::Code.stable(&s));
}

#[test]
fn paper_rule_r_above_095_alone_decides_with_fewer_than_three_corners_at_z0() {
    // Two corners low: corners_at_z0 = 2, so only r > 0.95 can make it stable: 98/100 does.
    let h = floor_with_low(&CORNERS[..2]);
    let s = Support::measure(&h, 0, 0, 10, 10);
    assert_eq!((s.corners_at_z0, s.at_z0), (2, 98));
    assert!(Rule::Paper.stable(&s));
    // Three corners and two interior cells low: r = 95/100, corners_at_z0 = 1 → not stable.
    let mut low = CORNERS[..3].to_vec();
    low.extend([(4, 4), (5, 5)]);
    let s = Support::measure(&floor_with_low(&low), 0, 0, 10, 10);
    assert_eq!((s.corners_at_z0, s.at_z0), (1, 95));
    assert!(!Rule::Paper.stable(&s));
}
