//! The pack-and-unpack MDP: transitions, terminations, masks, the wasted-space measure, and
//! property tests over random episodes.

use planner::dataset::{generate, DatasetKind};
use planner::episode::{run_pack_only, PackSettings};
use planner::heuristics;
use planner::mdp::wasted::wasted_voxels;
use planner::mdp::{
    pack_action_of_bit, run_episode, unpack_action_of_bit, Action, Agent, EnvConfig, EnvError,
    HeuristicAgent, ItemPlace, PackUnpackEnv, RewardKind, UnpackRule,
};
use planner::{Bin, BinDims, Item, Orientation, Rule};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cfg(buffer: usize) -> EnvConfig {
    EnvConfig {
        buffer,
        ..EnvConfig::default()
    }
}

fn pack(x: u8, y: u8) -> Action {
    Action::Pack {
        x,
        y,
        o: Orientation::Upright,
    }
}

#[test]
fn pack_then_next_item_from_the_conveyor() {
    let mut env = PackUnpackEnv::new(EnvConfig {
        heuristic_masks: false,
        ..cfg(2)
    });
    env.reset(vec![
        Item::new(5, 5, 5),
        Item::new(2, 2, 2),
        Item::new(3, 3, 3),
    ]);
    assert_eq!(env.current().map(|c| c.seq), Some(0));
    let out = env.step(pack(0, 0)).expect("valid");
    assert!(!out.done);
    assert_eq!(env.current().map(|c| c.seq), Some(1));
    assert_eq!(env.bin().items().len(), 1);
    assert_eq!(env.place_of(0), ItemPlace::Bin);
    assert_eq!(env.place_of(2), ItemPlace::NotYetSeen);
}

#[test]
fn unpack_pushes_to_buffer_and_repacks_last_in_first_out() {
    let mut env = PackUnpackEnv::new(EnvConfig {
        heuristic_masks: false,
        ..cfg(2)
    });
    env.reset(vec![
        Item::new(2, 2, 2),
        Item::new(2, 2, 2),
        Item::new(5, 5, 5),
        Item::new(1, 1, 1),
    ]);
    env.step(pack(0, 0)).expect("pack 0");
    env.step(pack(5, 5)).expect("pack 1");
    // Item 1 was just packed: not unpackable right away; item 0 is.
    assert!(!env.unpack_mask().get(55));
    assert!(env.unpack_mask().get(0));
    env.step(Action::Unpack { x: 0, y: 0 }).expect("unpack 0");
    assert_eq!(env.current().map(|c| c.seq), Some(2), "current stays");
    assert_eq!(env.buffer().len(), 1);
    assert_eq!(env.place_of(0), ItemPlace::Buffer);
    assert_eq!(env.bin().heightmap().get(0, 0), 0, "heightmap recomputed");
    env.step(Action::Unpack { x: 5, y: 5 }).expect("unpack 1");
    assert_eq!(env.buffer().len(), 2);
    assert!(
        env.unpack_mask().is_empty(),
        "buffer full: no unpack offered"
    );
    env.step(pack(0, 0)).expect("pack 2");
    // Last in, first out: item 1 comes back first, then item 0, then the conveyor (item 3).
    assert_eq!(env.current().map(|c| c.seq), Some(1));
    env.step(pack(5, 0)).expect("repack 1");
    assert_eq!(env.current().map(|c| c.seq), Some(0));
    env.step(pack(5, 5)).expect("repack 0");
    assert_eq!(env.current().map(|c| c.seq), Some(3));
    assert_eq!(env.unpacks(), 2);
}

#[test]
fn covered_items_cannot_be_unpacked_and_masked_actions_are_refused() {
    let mut env = PackUnpackEnv::new(EnvConfig {
        heuristic_masks: false,
        ..cfg(4)
    });
    env.reset(vec![
        Item::new(3, 3, 2),
        Item::new(3, 3, 2),
        Item::new(4, 4, 4),
        Item::new(1, 1, 1),
    ]);
    env.step(pack(0, 0)).expect("base");
    env.step(pack(0, 0)).expect("on top");
    env.step(pack(5, 5)).expect("elsewhere");
    // Corner (0,0) holds two items; the top one (item 1) is unpackable, the one below is not
    // reachable. Unpacking (0,0) removes item 1.
    env.step(Action::Unpack { x: 0, y: 0 }).expect("top one");
    assert_eq!(env.place_of(1), ItemPlace::Buffer);
    assert_eq!(env.place_of(0), ItemPlace::Bin);
    assert_eq!(
        env.step(Action::Unpack { x: 9, y: 9 }),
        Err(EnvError::Masked(Action::Unpack { x: 9, y: 9 }))
    );
    assert!(matches!(env.step(pack(10, 0)), Err(EnvError::Masked(_))));
}

#[test]
fn episode_ends_when_nothing_is_valid_and_when_exhausted() {
    // B = 0: a 10×10×6 item then a 10×10×5 item: the second fits nowhere, no unpack → done.
    let mut env = PackUnpackEnv::new(cfg(0));
    env.reset(vec![
        Item::new(10, 10, 6),
        Item::new(10, 10, 5),
        Item::new(1, 1, 1),
    ]);
    let out = env.step(pack(0, 0)).expect("fits");
    assert!(out.done);
    assert_eq!(env.place_of(1), ItemPlace::Current);
    assert_eq!(env.step(pack(0, 0)), Err(EnvError::Done));
    // Exhausted: one item packed, nothing left.
    let mut env = PackUnpackEnv::new(cfg(3));
    env.reset(vec![Item::new(1, 1, 1)]);
    assert!(env.step(pack(0, 0)).expect("fits").done);
    // With a buffer the stuck item can make room instead.
    let mut env = PackUnpackEnv::new(EnvConfig {
        heuristic_masks: false,
        ..cfg(1)
    });
    env.reset(vec![Item::new(10, 10, 6), Item::new(10, 10, 5)]);
    let out = env.step(pack(0, 0)).expect("fits");
    assert!(
        out.done,
        "item 0 was just packed, so it is not offered for unpacking"
    );
}

#[test]
fn step_limit_ends_pack_unpack_cycles() {
    let mut env = PackUnpackEnv::new(EnvConfig {
        heuristic_masks: false,
        max_steps_per_item: 1,
        // Two slots: the item taken back off the buffer keeps one until it is packed.
        ..cfg(2)
    });
    // 6 high: items cannot stack, so every pack goes to the floor.
    env.reset(vec![Item::new(2, 2, 6); 3]);
    env.step(pack(0, 0)).expect("0");
    let mut steps = 1;
    // Alternate unpack of the older item and pack of the current one until the limit.
    while !env.is_done() && steps < 100 {
        let a = env
            .unpack_mask()
            .first()
            .map(|b| unpack_action_of_bit(env.config().dims, b))
            .or_else(|| {
                env.pack_mask()
                    .first()
                    .map(|b| pack_action_of_bit(env.config().dims, b))
            });
        let Some(a) = a else { break };
        env.step(a).expect("masked action");
        steps += 1;
    }
    // Pack and unpack could go on forever; the limit is 1 step per item × 3 items + 16.
    assert!(env.is_done());
    assert_eq!(env.steps(), 3 + 16);
    assert!(env.unpacks() > 5);
}

#[test]
fn wasted_space_on_hand_made_scenes() {
    let d = BinDims::STANDARD;
    // Empty bin: nothing wasted.
    assert_eq!(wasted_voxels(&Bin::new(d), 1), 0);
    // Fig. 4 kind of scene: a 4×4×4 bridge over a 4×2×2 post leaves 4×2×2 = 16 voxels trapped.
    let mut bin = Bin::new(d);
    let post = bin
        .placement_at(Item::new(4, 2, 2), Orientation::Upright, 0, 0)
        .expect("in");
    bin.place(Item::new(4, 2, 2), 0, post).expect("place");
    // Hand-build the bridge resting on the post at z = 2 (a paper-rule-style overhang).
    let bridge = bin
        .placement_at(Item::new(4, 4, 4), Orientation::Upright, 0, 0)
        .expect("in");
    assert_eq!(bridge.z, 2);
    bin.place(Item::new(4, 4, 4), 1, bridge).expect("place");
    assert_eq!(wasted_voxels(&bin, 1), 16);
    // A 1-wide slot beside walls is wasted when the smallest side is 2: fill all but a 1×10
    // strip at x = 9 to height 5. With s = 2 the strip's free voxels up to the neighbours'
    // height 5 are wasted (10 cells × 5), with s = 1 nothing is.
    let mut bin = Bin::new(d);
    for (k, y) in [0u8, 5].iter().enumerate() {
        let p = bin
            .placement_at(Item::new(9, 5, 5), Orientation::Upright, 0, *y)
            .expect("in");
        bin.place(Item::new(9, 5, 5), k as u32, p).expect("place");
    }
    assert_eq!(wasted_voxels(&bin, 1), 0);
    assert_eq!(wasted_voxels(&bin, 2), 50);
    // A slab under the lid thinner than the smallest side: fill to height 9 everywhere; with
    // s = 2 the last layer (100 voxels) is wasted; with s = 1 it is not.
    let mut bin = Bin::new(d);
    let p = bin
        .placement_at(Item::new(10, 10, 9), Orientation::Upright, 0, 0)
        .expect("in");
    bin.place(Item::new(10, 10, 9), 0, p).expect("place");
    assert_eq!(wasted_voxels(&bin, 1), 0);
    assert_eq!(wasted_voxels(&bin, 2), 100);
}

#[test]
fn reward_variants() {
    let seq = vec![Item::new(5, 5, 5), Item::new(5, 5, 5)];
    let rewards = |kind| {
        let mut env = PackUnpackEnv::new(EnvConfig {
            reward: kind,
            heuristic_masks: false,
            ..cfg(1)
        });
        env.reset(seq.clone());
        let a = env.step(pack(0, 0)).expect("a").reward;
        let b = env.step(pack(5, 0)).expect("b");
        (a, b.reward, b.done)
    };
    let (a, b, done) = rewards(RewardKind::WastedSpace);
    assert!((a - 0.125).abs() < 1e-6 && (b - 0.25).abs() < 1e-6 && done);
    let (a, b, _) = rewards(RewardKind::WastedSpaceDelta);
    assert!((a - 0.125).abs() < 1e-6 && (b - 0.125).abs() < 1e-6);
    assert_eq!(rewards(RewardKind::Constant), (1.0, 1.0, true));
    let (a, b, _) = rewards(RewardKind::FinalVolume);
    assert!(a == 0.0 && (b - 0.25).abs() < 1e-6);
    assert_eq!(rewards(RewardKind::ItemCount), (1.0, 2.0, true));
}

#[test]
fn observation_layout() {
    let mut env = PackUnpackEnv::new(EnvConfig {
        heuristic_masks: false,
        ..cfg(2)
    });
    env.reset(vec![
        Item::new(2, 3, 4),
        Item::new(5, 4, 3),
        Item::new(1, 1, 1),
    ]);
    env.step(pack(0, 0)).expect("pack");
    env.step(Action::Unpack { x: 0, y: 0 }).ok();
    let mut obs = vec![0.0; env.obs_len()];
    assert_eq!(obs.len(), 4 * 100 + 3 * 2 + 1);
    env.observe(&mut obs);
    assert_eq!(obs[0], 0.4, "item 0 is 4 high at cell (0,0)");
    assert_eq!(obs[100], 0.5, "current item l = 5 of 10");
    assert_eq!(obs[250], 0.4);
    assert_eq!(obs[399], 0.3);
    // Item 0 was just packed and is not unpackable: the buffer is empty.
    assert_eq!(&obs[400..], &[0.0; 7]);
}

#[test]
fn heuristic_pack_mask_is_the_union_of_four_choices_within_physics() {
    for seed in 0..20 {
        let mut env = PackUnpackEnv::new(cfg(4));
        env.reset(generate(DatasetKind::Data1, BinDims::STANDARD, seed));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        while !env.is_done() {
            let m = env.pack_mask();
            assert!(m.count() <= 4);
            for b in m.iter() {
                assert!(env.feasible().mask.get(b), "heuristic mask outside physics");
            }
            assert_eq!(m.is_empty(), env.feasible().is_empty());
            let a = m.iter().nth(rng.random_range(0..m.count().max(1)));
            let Some(b) = a else { break };
            env.step(pack_action_of_bit(env.config().dims, b))
                .expect("masked");
        }
    }
}

#[test]
fn buffer_zero_reproduces_pack_only_exactly() {
    for kind in [
        DatasetKind::Data1,
        DatasetKind::Data2,
        DatasetKind::Data3,
        DatasetKind::Rs,
    ] {
        for name in heuristics::NAMES {
            for seed in 0..15 {
                let seq = generate(kind, BinDims::STANDARD, seed);
                let mut p = heuristics::by_name(name, seed, kind.min_side()).expect("known");
                let (want, bin) = run_pack_only(p.as_mut(), &seq, PackSettings::default());
                for rule in [UnpackRule::None, UnpackRule::Greedy, UnpackRule::Random] {
                    let mut env = PackUnpackEnv::new(EnvConfig {
                        heuristic_masks: false,
                        min_item_side: kind.min_side(),
                        ..cfg(0)
                    });
                    env.reset(seq.clone());
                    let policy = heuristics::by_name(name, seed, kind.min_side()).expect("known");
                    let mut agent = HeuristicAgent::new(policy, rule, seed);
                    let got = run_episode(&mut env, &mut agent);
                    assert_eq!(got, want, "{kind:?} {name} {rule:?} seed {seed}");
                    assert_eq!(env.bin().items(), bin.items());
                }
            }
        }
    }
}

#[test]
fn greedy_unpacking_helps_on_average() {
    let mut base = 0.0;
    let mut greedy = 0.0;
    for seed in 0..100 {
        let seq = generate(DatasetKind::Data1, BinDims::STANDARD, seed);
        for (rule, acc) in [
            (UnpackRule::None, &mut base),
            (UnpackRule::Greedy, &mut greedy),
        ] {
            let mut env = PackUnpackEnv::new(EnvConfig {
                heuristic_masks: false,
                ..cfg(8)
            });
            env.reset(seq.clone());
            let mut agent =
                HeuristicAgent::new(heuristics::by_name("first-fit", 0, 1).expect("ff"), rule, 0);
            *acc += run_episode(&mut env, &mut agent).uti;
        }
    }
    assert!(
        greedy > base + 1.0,
        "greedy {greedy} vs pack-only {base} over 100 sequences"
    );
}

/// A random agent over the masks (both branches) for the properties.
struct MaskedRandom(ChaCha8Rng);
impl Agent for MaskedRandom {
    fn name(&self) -> &str {
        "masked-random"
    }
    fn act(&mut self, env: &PackUnpackEnv) -> Option<Action> {
        let d = env.config().dims;
        let (p, u) = (env.pack_mask().count(), env.unpack_mask().count());
        if p + u == 0 {
            return None;
        }
        let k = self.0.random_range(0..p + u);
        Some(if k < p {
            pack_action_of_bit(d, env.pack_mask().iter().nth(k)?)
        } else {
            unpack_action_of_bit(d, env.unpack_mask().iter().nth(k - p)?)
        })
    }
}

proptest! {
    // The discrete parameters span 6 buffers × 2 × 3 rules × 4 kinds × 2 × 3 depths × 3 swaps =
    // 2592 combinations: 2048 cases (about a second) reach most of them, each with its own
    // sequence; 48 reached one in fifty.
    #![proptest_config(ProptestConfig::with_cases(2048))]

    #[test]
    fn random_episodes_keep_every_invariant(seed in 0u64..100_000, buffer in 0usize..6, masks: bool, rule_i in 0usize..3, kind_i in 0usize..4, stuck: bool, depth in 1u8..4, swap in 0u8..3) {
        let kind = [DatasetKind::Data1, DatasetKind::Data2, DatasetKind::Data3, DatasetKind::Rs][kind_i];
        let rule = [Rule::Code, Rule::Paper, Rule::Support(0.6)][rule_i];
        let seq = generate(kind, BinDims::STANDARD, seed);
        let mut env = PackUnpackEnv::new(EnvConfig { buffer, rule, heuristic_masks: masks, min_item_side: kind.min_side(), unpack_when_stuck: stuck, unpack_depth: depth, swap_unpacks: swap, ..EnvConfig::default() });
        env.reset(seq.clone());
        let mut agent = MaskedRandom(ChaCha8Rng::seed_from_u64(seed));
        let mut placed_ok: Vec<bool> = Vec::new();
        let mut moved = std::collections::HashSet::new();
        let mut since_pack = 0usize;
        while !env.is_done() {
            let Some(a) = agent.act(&env) else { break };

            if let Action::Pack { x, y, o } = a {
                let cur = env.current().expect("current").item;
                let size = cur.oriented(o);
                placed_ok.push(rule.check(env.bin().heightmap(), size, x as usize, y as usize).is_some());
            }
            let before = env.bin().items().len();
            if stuck && matches!(a, Action::Unpack { .. }) {
                // A swap only for an item just off the conveyor, at most `swap` of them, every
                // item in the buffer unpacked for it since the last pack.
                let held = env.buffer().len();
                let fresh = held < swap as usize && held == since_pack && env.current().is_some_and(|c| !moved.contains(&c.seq));
                prop_assert!(env.pack_mask().is_empty() || fresh, "an unpack offered while the item fits");
            }
            env.step(a).expect("masked actions are valid");
            since_pack = if matches!(a, Action::Unpack { .. }) { since_pack + 1 } else { 0 };
            if matches!(a, Action::Unpack { .. }) {
                if let Some(b) = env.buffer().last() {
                    moved.insert(b.seq);
                }
            }
            // Every item is in exactly one place.
            for k in 0..seq.len() {
                let places = [
                    env.bin().items().iter().filter(|i| i.seq == k as u32).count(),
                    env.buffer().iter().filter(|i| i.seq == k as u32).count(),
                    (env.current().map(|c| c.seq) == Some(k as u32)) as usize,
                ];
                let seen = k < env.next_index();
                prop_assert_eq!(places.iter().sum::<usize>(), seen as usize, "item {} in {:?}", k, places);
            }
            prop_assert!(env.buffer().len() <= buffer);
            prop_assert_eq!(env.bin().heightmap(), &env.bin().recomputed_heightmap());
            let items = env.bin().items();
            for (i, a) in items.iter().enumerate() {
                prop_assert!(a.placement.z == 0 || env.bin().supports_of(i).next().is_some(), "item rests on nothing");
                for b in &items[i + 1..] {
                    prop_assert!(!a.placement.overlaps(&b.placement));
                }
            }
            if matches!(a, Action::Unpack { .. }) {
                prop_assert_eq!(env.bin().items().len() + 1, before);
            }
        }
        prop_assert!(placed_ok.iter().all(|&ok| ok), "a packed item broke the rule");
    }
}

/// Most unpacks of one item in an episode, first-fit with random unpacking on generated DATA-2
/// sequences under stuck-only unpacking.
fn most_unpacks_of_one_item(cap: u8) -> u32 {
    let cfg = EnvConfig {
        buffer: 2,
        heuristic_masks: false,
        unpack_when_stuck: true,
        max_unpacks_per_item: cap,
        ..EnvConfig::default()
    };
    let mut most = 0;
    for s in 0..40u64 {
        let seq = generate(DatasetKind::Data2, BinDims::STANDARD, 3000 + s);
        let mut env = PackUnpackEnv::new(cfg);
        env.reset(seq.clone());
        let p = heuristics::by_name("first-fit", s, 1).unwrap();
        let mut agent = HeuristicAgent::new(p, UnpackRule::Random, s);
        agent.reset(&env);
        let mut count = vec![0u32; seq.len()];
        while !env.is_done() {
            let Some(a) = agent.act(&env) else { break };
            if let Action::Unpack { x, y } = a {
                let i = env.bin().item_at_corner(x, y).unwrap();
                count[env.bin().items()[i].seq as usize] += 1;
            }
            env.step(a).unwrap();
        }
        most = most.max(count.into_iter().max().unwrap_or(0));
    }
    most
}

/// The per-item unpack limit binds: without it some item goes back and forth more often than
/// the limit allows; with it, no item is unpacked more often.
#[test]
fn the_unpack_limit_per_item_ends_cycles() {
    let free = most_unpacks_of_one_item(0);
    assert!(free > 2, "cycles happen without the limit ({free})");
    assert!(most_unpacks_of_one_item(2) <= 2);
    assert!(most_unpacks_of_one_item(1) <= 1);
}

fn stuck_only(buffer: usize, depth: u8) -> EnvConfig {
    EnvConfig {
        heuristic_masks: false,
        unpack_when_stuck: true,
        unpack_depth: depth,
        ..cfg(buffer)
    }
}

/// A 10 × 10 × 9 item on a floor covered by two slabs fits only once both are gone: one unpack
/// at a time, and only where the rule's depth allows reaching room.
#[test]
fn unpack_depth_lets_two_unpacks_clear_a_stuck_item() {
    let seq = vec![
        Item::new(5, 10, 2),
        Item::new(5, 10, 2),
        Item::new(10, 10, 9),
    ];
    let mut shallow = PackUnpackEnv::new(stuck_only(4, 1));
    shallow.reset(seq.clone());
    shallow.step(pack(0, 0)).unwrap();
    let out = shallow.step(pack(5, 0)).unwrap();
    assert!(shallow.pack_mask().is_empty());
    assert!(
        out.done,
        "no single unpack frees the item: the bin is finished"
    );

    let mut env = PackUnpackEnv::new(stuck_only(4, 2));
    env.reset(seq);
    env.step(pack(0, 0)).unwrap();
    let out = env.step(pack(5, 0)).unwrap();
    assert!(!out.done);
    let offered: Vec<Action> = env
        .unpack_mask()
        .iter()
        .map(|b| unpack_action_of_bit(env.config().dims, b))
        .collect();
    assert_eq!(
        offered,
        [Action::Unpack { x: 0, y: 0 }, Action::Unpack { x: 5, y: 0 }]
    );
    env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
    assert!(env.pack_mask().is_empty(), "still stuck after one");
    assert_eq!(env.unpack_mask().count(), 1);
    env.step(Action::Unpack { x: 5, y: 0 }).unwrap();
    assert!(!env.pack_mask().is_empty(), "both gone: the item fits");
    assert_eq!(env.buffer().len(), 2);
    // No further unpack is offered once the depth is used up, even with room in the buffer.
    let mut capped = PackUnpackEnv::new(stuck_only(1, 2));
    capped.reset(vec![
        Item::new(5, 10, 2),
        Item::new(5, 10, 2),
        Item::new(10, 10, 9),
    ]);
    capped.step(pack(0, 0)).unwrap();
    let out = capped.step(pack(5, 0)).unwrap();
    assert!(
        out.done,
        "a buffer of one cannot hold the two unpacks the item needs"
    );
}

/// The item packed last may make room for a stuck item that was never unpacked, but not for
/// one that was (that would be the same swap back and forth).
#[test]
fn the_last_item_packed_moves_only_for_a_fresh_item() {
    let mut env = PackUnpackEnv::new(stuck_only(2, 1));
    env.reset(vec![Item::new(10, 10, 5), Item::new(10, 10, 6)]);
    env.step(pack(0, 0)).unwrap();
    assert!(env.pack_mask().is_empty());
    assert!(
        env.unpack_mask().get(0),
        "the fresh item may move the one packed last"
    );
    env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
    let out = env.step(pack(0, 0)).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(0));
    assert!(env.pack_mask().is_empty());
    assert!(out.done, "the unpacked item may not swap back");
}

/// A fork knows the bin, the buffer and the current item, and nothing of the conveyor after
/// them: packing what it knows leaves it waiting, not done, and the original is untouched.
#[test]
fn a_fork_of_the_known_items_waits_instead_of_seeing_the_future() {
    let mut env = PackUnpackEnv::new(stuck_only(2, 1));
    env.reset(vec![
        Item::new(2, 2, 2),
        Item::new(3, 3, 3),
        Item::new(4, 4, 4),
    ]);
    let mut fork = env.fork_known();
    fork.step(pack(0, 0)).unwrap();
    assert_eq!(fork.current(), None);
    assert!(!fork.is_done());
    assert!(fork.needs_item());
    assert_eq!(env.current().map(|c| c.seq), Some(0));
    assert!(env.bin().items().is_empty());
    // The last item of a sequence: the fork waits as well.
    env.step(pack(0, 0)).unwrap();
    env.step(pack(2, 0)).unwrap();
    let mut last = env.fork_known();
    last.step(pack(5, 0)).unwrap();
    assert_eq!(last.current(), None);
    assert!(!last.is_done());
}

/// Greedy unpacking under a deeper rule packs at least as much as under the single-unpack rule
/// on generated DATA-2 sequences, and unpacks more.
#[test]
fn greedy_unpacking_uses_the_deeper_rule() {
    let run = |depth: u8| {
        let mut uti = 0.0;
        let mut unpacks = 0;
        for s in 0..30u64 {
            let mut env = PackUnpackEnv::new(EnvConfig {
                max_unpacks_per_item: 2,
                min_item_side: 2,
                ..stuck_only(12, depth)
            });
            env.reset(generate(DatasetKind::Data2, BinDims::STANDARD, 7000 + s));
            let p = heuristics::by_name("hm", s, 2).unwrap();
            let mut agent = HeuristicAgent::new(p, UnpackRule::Greedy, s);
            let r = run_episode(&mut env, &mut agent);
            uti += r.uti;
            unpacks += env.unpacks();
        }
        (uti / 30.0, unpacks)
    };
    let (u1, n1) = run(1);
    let (u2, n2) = run(2);
    println!("depth 1: Uti {u1:.3}, {n1} unpacks; depth 2: Uti {u2:.3}, {n2} unpacks");
    assert!(n2 > n1);
    assert!(u2 > u1, "{u2} vs {u1}");
}

/// An item taken off the buffer keeps its slot until it is packed (it is still lying there):
/// while it is current, an unpack needs a second slot.
#[test]
fn the_current_item_off_the_buffer_still_takes_its_slot() {
    let seq = vec![
        Item::new(10, 5, 6),
        Item::new(10, 5, 6),
        Item::new(10, 5, 5),
    ];
    let play = |buffer: usize| {
        let mut env = PackUnpackEnv::new(stuck_only(buffer, 1));
        env.reset(seq.clone());
        env.step(pack(0, 0)).unwrap();
        env.step(pack(0, 5)).unwrap();
        assert!(env.pack_mask().is_empty());
        env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
        env.step(pack(0, 0)).unwrap();
        // Item 0 is back from the buffer and fits nowhere; unpacking item 1 would free it.
        assert_eq!(env.current().map(|c| c.seq), Some(0));
        assert!(env.buffer().is_empty());
        env
    };
    let one = play(1);
    assert!(
        one.unpack_mask().is_empty() && one.is_done(),
        "its slot is the only one"
    );
    let two = play(2);
    assert!(two.unpack_mask().get(5), "with a second slot item 1 may go");
    assert!(!two.is_done());
}

/// Swaps: while the current item fits, every uncovered item, the one packed last included, is
/// offered for unpacking once, when the item has just arrived; not after that unpack, not to the
/// unpacked item when it comes back, and never without the setting.
#[test]
fn a_swap_is_offered_once_per_arriving_item() {
    let seq = vec![Item::new(5, 10, 2), Item::new(5, 10, 3), Item::new(2, 2, 2)];
    let swaps = EnvConfig {
        swap_unpacks: 1,
        max_unpacks_per_item: 2,
        ..stuck_only(4, 2)
    };
    let mut plain = PackUnpackEnv::new(stuck_only(4, 2));
    plain.reset(seq.clone());
    plain.step(pack(0, 0)).unwrap();
    assert!(!plain.pack_mask().is_empty() && plain.unpack_mask().is_empty());

    let mut env = PackUnpackEnv::new(swaps);
    env.reset(seq);
    assert!(env.unpack_mask().is_empty(), "nothing in the bin to swap");
    env.step(pack(0, 0)).unwrap();
    assert!(!env.pack_mask().is_empty());
    assert_eq!(
        env.unpack_mask().iter().collect::<Vec<_>>(),
        [0],
        "the item packed last may move for the new one"
    );
    env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(1));
    assert!(env.unpack_mask().is_empty(), "one swap per item");
    env.step(pack(0, 0)).unwrap();
    assert_eq!(
        env.current().map(|c| c.seq),
        Some(0),
        "the unpacked item comes back"
    );
    assert!(!env.pack_mask().is_empty());
    assert!(
        env.unpack_mask().is_empty(),
        "no swap for an item off the buffer"
    );
    env.step(pack(5, 0)).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(2));
    assert_eq!(
        env.unpack_mask().count(),
        2,
        "the next arrival may swap either uncovered item"
    );
    assert_eq!(env.unpacks(), 1);

    // A slab level with its neighbour carries the new item; without either of them the surface
    // is a step the item cannot stand on, so neither is offered as a swap.
    let mut env = PackUnpackEnv::new(swaps);
    env.reset(vec![
        Item::new(5, 10, 2),
        Item::new(5, 10, 4),
        Item::new(5, 10, 2),
        Item::new(10, 10, 6),
    ]);
    env.step(pack(0, 0)).unwrap();
    env.step(pack(5, 0)).unwrap();
    env.step(pack(0, 0)).unwrap();
    assert!(env.pack_mask().get(0), "the item fits on the level top");
    assert!(env.unpack_mask().is_empty(), "no swap that leaves it stuck");
}

/// Swaps of two: with `swap_unpacks = 2` a second uncovered item may be set aside for the same
/// arriving item after the first, never a third; the two come back last in, first out, and
/// neither may swap in turn.
#[test]
fn a_swap_of_two_is_offered_once_and_no_further() {
    let seq = vec![
        Item::new(5, 10, 2),
        Item::new(5, 10, 2),
        Item::new(2, 2, 2),
        Item::new(2, 2, 2),
    ];
    let cfg = |n| EnvConfig {
        swap_unpacks: n,
        max_unpacks_per_item: 2,
        ..stuck_only(4, 2)
    };
    let mut env = PackUnpackEnv::new(cfg(2));
    env.reset(seq.clone());
    env.step(pack(0, 0)).unwrap();
    env.step(pack(5, 0)).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(2));
    assert_eq!(env.unpack_mask().count(), 2, "both slabs are uncovered");
    env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
    assert_eq!(
        env.unpack_mask().iter().collect::<Vec<_>>(),
        [50],
        "a second item may go for the same arrival"
    );
    env.step(Action::Unpack { x: 5, y: 0 }).unwrap();
    assert_eq!(env.buffer().len(), 2);
    assert!(env.unpack_mask().is_empty(), "never a third");
    assert!(env.pack_mask().get(0), "the new item still fits");
    env.step(pack(0, 0)).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(1), "last in, first out");
    assert!(
        env.unpack_mask().is_empty(),
        "no swap for an item off the buffer"
    );
    env.step(pack(5, 0)).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(0));
    assert!(env.unpack_mask().is_empty());
    env.step(pack(5, 0)).unwrap();
    assert_eq!(env.current().map(|c| c.seq), Some(3));
    assert!(
        !env.unpack_mask().is_empty(),
        "the next arrival may swap again"
    );
    assert_eq!(env.unpacks(), 2);

    // With one, the first unpack is the only one.
    let mut one = PackUnpackEnv::new(cfg(1));
    one.reset(seq);
    one.step(pack(0, 0)).unwrap();
    one.step(pack(5, 0)).unwrap();
    one.step(Action::Unpack { x: 0, y: 0 }).unwrap();
    assert!(one.unpack_mask().is_empty(), "one swap per item");
}
