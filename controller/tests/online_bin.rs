//! The planner's online bin model: fed one measured item at a time it makes exactly the
//! decisions of the MDP that knows the whole sequence; reconciled with a camera heightmap it
//! follows a slipped item, enters obstacles, and refuses a bin it cannot explain.

use controller::io::HOLE;
use controller::online_bin::{Next, OnlineBin, Reconciled, OBSTACLE_SEQ};
use planner::dataset::{generate, DatasetKind};
use planner::geometry::{BinDims, Item, Placement, MAX_CELLS};
use planner::heuristics;
use planner::mdp::{Action, Agent, EnvConfig, HeuristicAgent, PackUnpackEnv, UnpackRule};
use planner::pun::{PunAgent, UnpackMode};
use planner::{Heightmap, Rule};

fn env_cfg(buffer: usize, heuristic_masks: bool) -> EnvConfig {
    EnvConfig {
        dims: BinDims::STANDARD,
        rule: Rule::Code,
        rotation: false,
        buffer,
        heuristic_masks,
        ..EnvConfig::default()
    }
}

/// Plays a sequence online: the model sees an item only when it asks for it.
fn online_actions(
    cfg: EnvConfig,
    seq: &[Item],
    policy: &str,
    rule: UnpackRule,
    seed: u64,
) -> Vec<Action> {
    let p = heuristics::by_name(policy, seed, cfg.min_item_side).unwrap();
    play_online(OnlineBin::heuristic(cfg, seq.len(), p, rule, seed), seq)
}

fn play_online(mut m: OnlineBin, seq: &[Item]) -> Vec<Action> {
    let mut out = Vec::new();
    let mut next_item = 0;
    loop {
        let before = m.bin().heightmap().clone();
        match m.next_action() {
            Next::Fetch => {
                assert_eq!(m.arrive(seq[next_item]), Some(next_item as u32));
                next_item += 1;
            }
            Next::Act(a, it, p) => {
                // The item and placement reported are the ones the step moved.
                match a {
                    Action::Pack { .. } => assert!(
                        m.bin()
                            .items()
                            .iter()
                            .any(|i| i.seq == it.seq && i.placement == p),
                        "pack {a:?}: item {} not at {p:?}",
                        it.seq
                    ),
                    Action::Unpack { x, y } => {
                        assert_eq!(m.buffer().last(), Some(&it), "unpack {a:?}");
                        assert_eq!((p.x, p.y), (x, y));
                        assert!(m.bin().items().iter().all(|i| i.seq != it.seq));
                        // It was the uncovered one: its top was the height over its footprint.
                        for cx in p.x..p.x + p.size.l {
                            for cy in p.y..p.y + p.size.w {
                                assert_eq!(before.get(cx as usize, cy as usize), p.top(), "{a:?}");
                            }
                        }
                    }
                }
                out.push(a)
            }
            Next::Done => break,
        }
    }
    out
}

fn offline_actions(
    cfg: EnvConfig,
    seq: &[Item],
    policy: &str,
    rule: UnpackRule,
    seed: u64,
) -> Vec<Action> {
    let p = heuristics::by_name(policy, seed, cfg.min_item_side).unwrap();
    play_offline(cfg, &mut HeuristicAgent::new(p, rule, seed), seq)
}

fn play_offline(cfg: EnvConfig, agent: &mut dyn Agent, seq: &[Item]) -> Vec<Action> {
    let mut env = PackUnpackEnv::new(cfg);
    env.reset(seq.to_vec());
    agent.reset(&env);
    let mut out = Vec::new();
    while !env.is_done() {
        let Some(a) = agent.act(&env) else { break };
        env.step(a).unwrap();
        out.push(a);
    }
    out
}

fn unpacks_in(actions: &[Action]) -> usize {
    actions
        .iter()
        .filter(|a| matches!(a, Action::Unpack { .. }))
        .count()
}

#[test]
fn online_decisions_equal_the_mdp_on_the_whole_sequence() {
    let mut unpacks = 0;
    for (k, kind) in [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3]
        .into_iter()
        .enumerate()
    {
        for s in 0..4u64 {
            let seq = generate(kind, BinDims::STANDARD, 100 + s);
            for policy in heuristics::NAMES {
                for rule in [UnpackRule::None, UnpackRule::Random, UnpackRule::Greedy] {
                    let masks = s % 2 == 1;
                    let cfg = env_cfg(2 + k, masks);
                    let seed = s * 7 + k as u64;
                    let on = online_actions(cfg, &seq, policy, rule, seed);
                    let off = offline_actions(cfg, &seq, policy, rule, seed);
                    assert_eq!(on, off, "{kind:?} seq {s} {policy} {rule:?}");
                    unpacks += unpacks_in(&on);
                }
            }
        }
    }
    assert!(unpacks > 50, "the comparison covers unpacking ({unpacks})");
}

/// A PUN agent on an untrained network (deterministic for its seed; the comparison needs no
/// trained model).
fn pun_agent(cfg: EnvConfig, seed: u64, mode: UnpackMode) -> PunAgent {
    PunAgent::untrained(&cfg, 32, seed).with_unpack_mode(mode, seed)
}

/// PUN plays the online model too, under both unpacking regimes of the MDP (free, and only
/// when stuck), decision for decision as on the whole sequence.
#[test]
fn online_pun_decisions_equal_the_mdp_on_the_whole_sequence() {
    let mut unpacks = 0;
    for (k, kind) in [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3]
        .into_iter()
        .enumerate()
    {
        for s in 0..3u64 {
            let seq = generate(kind, BinDims::STANDARD, 200 + s);
            for stuck in [false, true] {
                for mode in [UnpackMode::Learned, UnpackMode::Random] {
                    let cfg = EnvConfig {
                        unpack_when_stuck: stuck,
                        ..env_cfg(2 + k, s == 1)
                    };
                    let seed = s * 5 + k as u64;
                    let m = OnlineBin::new(cfg, seq.len(), Box::new(pun_agent(cfg, seed, mode)));
                    let on = play_online(m, &seq);
                    let off = play_offline(cfg, &mut pun_agent(cfg, seed, mode), &seq);
                    assert_eq!(on, off, "{kind:?} seq {s} stuck={stuck} {mode:?}");
                    assert!(on.len() >= 3, "{kind:?} seq {s}: the episode acts");
                    unpacks += unpacks_in(&on);
                }
            }
        }
    }
    assert!(unpacks > 20, "the comparison covers unpacking ({unpacks})");
}

fn heights(m: &OnlineBin) -> [u8; MAX_CELLS] {
    let mut h = [0u8; MAX_CELLS];
    controller::online_bin::heights_of(m.bin(), &mut h);
    h
}

/// A model with two items packed by first-fit, both on the floor: a 1×1×3 post and a 2×2×1
/// (which cannot rest on the post).
/// Where the model has item `seq`.
fn placement_of(m: &OnlineBin, seq: u32) -> Placement {
    m.bin()
        .items()
        .iter()
        .find(|i| i.seq == seq)
        .expect("the item is in the bin")
        .placement
}

fn two_items() -> (OnlineBin, u32) {
    let p = heuristics::by_name("first-fit", 0, 1).unwrap();
    let mut m = OnlineBin::heuristic(env_cfg(2, false), 5, p, UnpackRule::Greedy, 0);
    let mut last = 0;
    for item in [Item::new(1, 1, 3), Item::new(2, 2, 1)] {
        assert_eq!(m.next_action(), Next::Fetch);
        m.arrive(item).unwrap();
        match m.next_action() {
            Next::Act(Action::Pack { .. }, it, _) => last = it.seq,
            o => panic!("{o:?}"),
        }
    }
    assert!(m.bin().items().iter().all(|i| i.placement.z == 0));
    (m, last)
}

#[test]
fn a_slipped_item_is_found_and_followed() {
    let (mut m, last) = two_items();
    let before = placement_of(&m, last);
    // The camera sees the last item one cell further along y (and one cell is a hole).
    let mut seen = heights(&m);
    let w = 10usize;
    for x in before.x as usize..(before.x + before.size.l) as usize {
        for y in before.y as usize..(before.y + before.size.w) as usize {
            seen[x * w + y] = 0;
        }
        for y in before.y as usize + 1..(before.y + before.size.w) as usize + 1 {
            seen[x * w + y] = 1;
        }
    }
    seen[9 * w + 9] = HOLE;
    match m.reconcile(&seen, Some(last), 2) {
        Reconciled::Explained {
            moved: Some((seq, p)),
            obstacles: 0,
        } => {
            assert_eq!(seq, last);
            assert_eq!((p.x, p.y, p.z), (before.x, before.y + 1, 0));
        }
        o => panic!("{o:?}"),
    }
    let now = heights(&m);
    for k in 0..100 {
        if seen[k] != HOLE {
            assert_eq!(now[k], seen[k], "cell {k}");
        }
    }
    // The next item is placed on the model that explains the frame.
    assert_eq!(m.next_action(), Next::Fetch);
    m.arrive(Item::new(2, 2, 2)).unwrap();
    let Next::Act(Action::Pack { .. }, _, p) = m.next_action() else {
        panic!("packs")
    };
    let mut obs = seen;
    obs[99] = now[99];
    let hm = Heightmap::from_rows(
        BinDims::STANDARD,
        &obs[..100].chunks(10).collect::<Vec<_>>(),
    );
    let z = Rule::Code.check(&hm, p.size, p.x as usize, p.y as usize);
    assert_eq!(z, Some(p.z), "feasible on the observed heightmap: {p:?}");
}

/// An item measured one unit too long: the frame shows one row of its footprint at the height
/// below. The model takes it one unit shorter (where the frame has it) and goes on; the size
/// reported with the move is the new one.
#[test]
fn an_item_measured_too_large_is_shrunk_to_what_is_seen() {
    let (mut m, last) = two_items();
    let before = placement_of(&m, last);
    assert_eq!((before.size.l, before.size.w), (2, 2));
    // Only the second of its two rows along x is there.
    let mut seen = heights(&m);
    let w = 10usize;
    for y in before.y as usize..(before.y + before.size.w) as usize {
        seen[before.x as usize * w + y] = 0;
    }
    match m.reconcile(&seen, Some(last), 2) {
        Reconciled::Explained {
            moved: Some((seq, p)),
            obstacles: 0,
        } => {
            assert_eq!(seq, last);
            assert_eq!((p.x, p.y, p.z), (before.x + 1, before.y, 0));
            assert_eq!((p.size.l, p.size.w, p.size.h), (1, 2, 1));
        }
        o => panic!("{o:?}"),
    }
    let item = m.bin().items().iter().find(|i| i.seq == last).unwrap();
    assert_eq!(item.item.volume(), 2, "the model's item is the smaller one");
    let now = heights(&m);
    assert_eq!(now[..100], seen[..100]);
    // A missing item is still not explained by shrinking it.
    let mut gone = heights(&m);
    gone[(before.x as usize + 1) * w + before.y as usize] = 0;
    gone[(before.x as usize + 1) * w + before.y as usize + 1] = 0;
    assert_eq!(m.reconcile(&gone, Some(last), 2), Reconciled::Unexplained);
}

#[test]
fn an_unknown_obstacle_is_entered_and_never_unpacked() {
    let (mut m, last) = two_items();
    let mut seen = heights(&m);
    seen[99] = 4; // something 4 high in the far corner
    let r = m.reconcile(&seen, Some(last), 2);
    assert_eq!(
        r,
        Reconciled::Explained {
            moved: None,
            obstacles: 1
        }
    );
    assert_eq!(heights(&m)[99], 4);
    let obstacle = m
        .bin()
        .items()
        .iter()
        .find(|i| i.seq >= OBSTACLE_SEQ)
        .unwrap();
    assert_eq!((obstacle.placement.x, obstacle.placement.y), (9, 9));
}

#[test]
fn a_missing_item_cannot_be_explained() {
    let (mut m, last) = two_items();
    let mut seen = heights(&m);
    // The first item (not the one placed last) is gone.
    let first = m
        .bin()
        .items()
        .iter()
        .find(|i| i.seq != last)
        .unwrap()
        .placement;
    seen[first.x as usize * 10 + first.y as usize] = 0;
    let items_before = m.bin().items().len();
    assert_eq!(m.reconcile(&seen, Some(last), 2), Reconciled::Unexplained);
    assert_eq!(
        m.bin().items().len(),
        items_before,
        "the model is left alone"
    );
}

#[test]
fn a_cell_misread_low_is_not_a_missing_item_and_a_vanished_obstacle_is_dropped() {
    // A 2×2 top read one lower on one of its four cells: a misreading, the model stands.
    let (mut m, last) = two_items();
    let before = heights(&m);
    let square = placement_of(&m, last);
    let mut seen = before;
    seen[square.x as usize * 10 + square.y as usize] = 0;
    assert_eq!(
        m.reconcile(&seen, Some(last), 2),
        Reconciled::Explained {
            moved: None,
            obstacles: 0
        }
    );
    assert_eq!(heights(&m), before);
    // An obstacle entered from one frame and gone in the next is dropped again.
    let mut seen = before;
    seen[99] = 2;
    m.reconcile(&seen, None, 2);
    assert_eq!(heights(&m)[99], 2);
    assert_eq!(
        m.reconcile(&before, None, 2),
        Reconciled::Explained {
            moved: None,
            obstacles: 0
        }
    );
    assert_eq!(heights(&m), before);
    assert!(m.bin().items().iter().all(|i| i.seq < OBSTACLE_SEQ));
}

/// An item that fell from the gripper is dropped from the model, wherever the model had it
/// (just packed, or just unpacked into the buffer); an item the model cannot drop is refused.
#[test]
fn a_lost_item_is_forgotten_and_packing_goes_on() {
    let (mut m, last) = two_items();
    let before = m.bin().items().len();
    assert!(m.forget(last), "the item just packed");
    assert_eq!(m.bin().items().len(), before - 1);
    assert!(m.bin().items().iter().all(|i| i.seq != last));
    assert!(!m.forget(last), "already gone");
    assert!(!m.forget(77), "never seen");
    // Packing goes on: the next arrival is placed.
    assert_eq!(m.next_action(), Next::Fetch);
    m.arrive(Item::new(1, 1, 1)).unwrap();
    assert!(matches!(
        m.next_action(),
        Next::Act(Action::Pack { .. }, _, _)
    ));
    // Bottom items under another are not where a fallen item could come from.
    let p = heuristics::by_name("first-fit", 0, 1).unwrap();
    let mut m = OnlineBin::heuristic(env_cfg(2, false), 5, p, UnpackRule::Greedy, 0);
    for item in [Item::new(10, 10, 1), Item::new(2, 2, 1)] {
        assert_eq!(m.next_action(), Next::Fetch);
        m.arrive(item).unwrap();
        assert!(matches!(
            m.next_action(),
            Next::Act(Action::Pack { .. }, _, _)
        ));
    }
    assert!(!m.forget(0), "covered by item 1");
    assert!(m.forget(1));
}

/// An earlier item found a cell off (released displaced; the frame that confirmed it could not
/// tell): the frame shows one row of its 3 × 3 top low and the row beside it high. The last
/// item has not moved, and a third of the earlier item's top low passes for misreadings, so
/// before the earlier item was tried the model kept it where it was meant to be: higher than
/// the camera on the low row (soak bins 139, 259 of seed 5). Now it is relocated.
#[test]
fn an_earlier_item_found_a_cell_off_is_relocated() {
    let p = heuristics::by_name("floor", 0, 1).unwrap();
    let mut m = OnlineBin::heuristic(env_cfg(2, false), 5, p, UnpackRule::Greedy, 0);
    let mut seqs = Vec::new();
    for item in [Item::new(3, 3, 1), Item::new(1, 1, 3)] {
        assert_eq!(m.next_action(), Next::Fetch);
        m.arrive(item).unwrap();
        match m.next_action() {
            Next::Act(Action::Pack { .. }, it, _) => seqs.push(it.seq),
            o => panic!("{o:?}"),
        }
    }
    let (first, last) = (seqs[0], seqs[1]);
    let a = placement_of(&m, first);
    let b = placement_of(&m, last);
    assert!(a.z == 0 && b.z == 0, "both on the floor: {a:?} {b:?}");
    let w = 10i32;
    let covers = |p: &Placement, x: i32, y: i32| {
        (p.x as i32..(p.x + p.size.l) as i32).contains(&x)
            && (p.y as i32..(p.y + p.size.w) as i32).contains(&y)
    };
    // Floor building keeps the post on the floor beside the square. A shift of one cell that
    // stays in the bin and off the post.
    let (dx, dy) = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        .into_iter()
        .find(|&(dx, dy)| {
            (a.x as i32 + dx..(a.x + a.size.l) as i32 + dx).all(|x| {
                (a.y as i32 + dy..(a.y + a.size.w) as i32 + dy)
                    .all(|y| (0..10).contains(&x) && (0..10).contains(&y) && !covers(&b, x, y))
            })
        })
        .expect("room to shift");
    let mut seen = heights(&m);
    for x in 0..10 {
        for y in 0..10 {
            if covers(&a, x, y) {
                seen[(x * w + y) as usize] = 0;
            }
        }
    }
    for x in 0..10 {
        for y in 0..10 {
            if covers(&a, x - dx, y - dy) {
                seen[(x * w + y) as usize] = 1;
            }
        }
    }
    match m.reconcile(&seen, Some(last), 2) {
        Reconciled::Explained {
            moved: Some((seq, p)),
            obstacles: 0,
        } => {
            assert_eq!(seq, first);
            assert_eq!(
                (p.x as i32, p.y as i32, p.z),
                (a.x as i32 + dx, a.y as i32 + dy, 0)
            );
        }
        o => panic!("{o:?}"),
    }
    let now = heights(&m);
    assert_eq!(now[..100], seen[..100], "the model is what the camera sees");
    assert_eq!(placement_of(&m, last), b, "the last item stays");
}
