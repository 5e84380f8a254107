//! The search's tests.
use super::*;
use crate::mdp::run_episode;
use crate::world::feasibility::Rule;

#[test]
fn the_prior_is_the_item_frequencies() {
    let a = Item::new(1, 1, 1);
    let b = Item::new(2, 1, 1);
    let c = Item::new(3, 1, 1);
    let seqs = vec![vec![a, b, b, c, b], vec![a, b]];
    let p = ItemPrior::from_sequences(&seqs, 2);
    assert_eq!(p.items(), &[(b, 4.0 / 6.0), (a, 2.0 / 6.0)]);
    let g = ItemPrior::generated(DatasetKind::Data2, BinDims::STANDARD, 50, 64);
    let total: f32 = g.items().iter().map(|x| x.1).sum();
    assert!((total - 1.0).abs() < 1e-5);
    assert!(g.items().windows(2).all(|w| w[0].1 >= w[1].1));
}

/// The conditional prior is a distribution in every cell, and it knows that on a cut the
/// last item fills what volume is left: with 5 % of the bin to come in one item, items
/// larger than that are rare, though common overall.
#[test]
fn the_conditional_prior_follows_the_sequence() {
    let dims = BinDims::STANDARD;
    let p = ItemPrior::generated_conditioned(DatasetKind::Data2, dims, 300, 64, 3000);
    assert!(p.is_conditioned());
    let n = p.items().len();
    for b in 0..COND_BUCKETS {
        for r in 1..=COND_REMAINING + 1 {
            let w = p.weights((b as f32 + 0.5) / COND_BUCKETS as f32, r);
            let total: f32 = (0..n).map(|i| w.get(i)).sum();
            assert!(
                (total - 1.0).abs() < 1e-4,
                "bucket {b} remaining {r}: {total}"
            );
        }
    }
    let big = |w: Weights| -> f32 {
        (0..n)
            .filter(|&i| p.items()[i].0.volume() > 50)
            .map(|i| w.get(i))
            .sum()
    };
    let plain = ItemPrior::generated(DatasetKind::Data2, dims, 300, 64);
    let overall = big(plain.weights(0.97, 1));
    let last = big(p.weights(0.97, 1));
    assert!(overall > 0.2, "{overall}");
    assert!(last < overall / 3.0, "last {last} vs overall {overall}");
    // Early in the sequence the conditional prior is close to the plain one.
    let early = big(p.weights(0.1, 20));
    assert!(
        (early - overall).abs() < 0.15,
        "early {early} vs overall {overall}"
    );
}

fn untrained(cfg: &EnvConfig) -> PunAgent {
    PunAgent::untrained(cfg, 32, 3)
}

/// The room lookahead over an untrained network, 32 candidates, no helpers.
fn room_search(cfg: &EnvConfig, prior: &ItemPrior) -> SearchAgent {
    SearchAgent::new(untrained(cfg), Scoring::Room, prior.clone(), 32, Vec::new())
}

/// Plays `agent` on `seqs`, every action checked by the env; the mean utilization.
fn mean_uti(cfg: EnvConfig, agent: &mut dyn Agent, seqs: &[Sequence]) -> f64 {
    let mut env = PackUnpackEnv::new(cfg);
    let mut total = 0.0;
    for s in seqs {
        env.reset(s.clone());
        agent.reset(&env);
        while !env.is_done() {
            let Some(a) = agent.act(&env) else { break };
            env.step(a).expect("the agent acts within the masks");
        }
        total += env.result().uti;
    }
    total / seqs.len() as f64
}

/// The wasted-space term does what it says: over the same bins the lookahead with it leaves
/// less space that no item can use, and packs more.
#[test]
fn the_waste_term_leaves_less_wasted_space() {
    let cfg = stuck_only(2);
    let seqs = generate_many(DatasetKind::Data3, cfg.dims, 900, 24);
    let prior = ItemPrior::generated(DatasetKind::Data3, cfg.dims, 100, 64);
    let play = |waste: f32| {
        let mut agent = room_search(&cfg, &prior).with_waste(waste);
        let mut env = PackUnpackEnv::new(cfg);
        let (mut uti, mut wasted) = (0.0, 0.0);
        for s in &seqs {
            env.reset(s.clone());
            let r = run_episode(&mut env, &mut agent);
            uti += r.uti;
            wasted += wasted_ratio(env.bin(), cfg.min_item_side);
        }
        let n = seqs.len() as f64;
        (uti / n, wasted / n)
    };
    let (uti0, wasted0) = play(0.0);
    let (uti1, wasted1) = play(20.0);
    println!("without: Uti {uti0:.3}, wasted {wasted0:.3}; with: {uti1:.3}, {wasted1:.3}");
    assert!(wasted1 < 0.7 * wasted0, "{wasted1} vs {wasted0}");
    assert!(uti1 > uti0, "{uti1} vs {uti0}");
}

/// The lookahead keeps to the masks and packs better than the network it wraps (here an
/// untrained one, whose own ranking is arbitrary).
#[test]
fn the_room_lookahead_improves_on_the_network() {
    let cfg = EnvConfig {
        dims: BinDims::STANDARD,
        rule: Rule::Code,
        buffer: 2,
        heuristic_masks: false,
        unpack_when_stuck: true,
        ..EnvConfig::default()
    };
    let seqs = generate_many(DatasetKind::Data1, cfg.dims, 900, 30);
    let plain = mean_uti(cfg, &mut untrained(&cfg), &seqs);
    let prior = ItemPrior::generated(DatasetKind::Data1, cfg.dims, 100, 64);
    let mut search = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new());
    let searched = mean_uti(cfg, &mut search, &seqs);
    println!("untrained PUN {plain:.3}, with the lookahead {searched:.3}");
    assert!(searched > plain + 0.05, "{searched} vs {plain}");
}

/// Swaps pay: over the same bins the lookahead with them (each taken only where its plan
/// beats the best direct placement) packs more than with stuck-only unpacking, and takes
/// some; without [`EnvConfig::swap_unpacks`] the agent's setting changes nothing. With
/// swaps of two allowed it takes some of those too (a second unpack for the same arrival,
/// the first still in the buffer) and still packs more than stuck-only; with three, some
/// third unpacks too.
#[test]
fn swaps_pack_more_than_stuck_only_unpacking() {
    let plain = stuck_only(2);
    let swaps = |n| EnvConfig {
        swap_unpacks: n,
        ..plain
    };
    let seqs = generate_many(DatasetKind::Data2, plain.dims, 900, 16);
    let prior = ItemPrior::generated(DatasetKind::Data2, plain.dims, 100, 64);
    // (Uti, unpacks, swaps taken, second unpacks of swaps of two, third ones)
    let play = |cfg: EnvConfig, margin: Option<f32>| {
        let mut agent = room_search(&cfg, &prior).with_waste(WASTE_WEIGHT);
        if let Some(m) = margin {
            agent = agent.with_swaps(m);
        }
        let mut env = PackUnpackEnv::new(cfg);
        let (mut uti, mut unpacks, mut taken, mut seconds, mut thirds) = (0.0, 0, 0, 0, 0);
        for s in &seqs {
            env.reset(s.clone());
            agent.reset(&env);
            while !env.is_done() {
                let Some(a) = agent.act(&env) else { break };
                if matches!(a, Action::Unpack { .. }) && !env.pack_mask().is_empty() {
                    taken += 1;
                    seconds += !env.buffer().is_empty() as usize;
                    thirds += (env.buffer().len() >= 2) as usize;
                }
                env.step(a).expect("the agent acts within the masks");
            }
            uti += env.result().uti;
            unpacks += env.unpacks();
        }
        (uti / seqs.len() as f64, unpacks, taken, seconds, thirds)
    };
    let (uti0, unpacks0, taken0, _, _) = play(plain, None);
    assert_eq!(taken0, 0);
    assert_eq!(play(plain, Some(SWAP_MARGIN)), (uti0, unpacks0, 0, 0, 0));
    let (uti1, unpacks1, taken1, seconds1, _) = play(swaps(1), Some(SWAP_MARGIN));
    let (uti2, unpacks2, taken2, seconds2, thirds2) = play(swaps(2), Some(SWAP_MARGIN));
    let (uti3, _, taken3, seconds3, thirds3) = play(swaps(3), Some(SWAP_MARGIN));
    println!(
        "stuck-only: Uti {uti0:.3}, {unpacks0} unpacks; swaps: {uti1:.3}, {unpacks1} \
         ({taken1} swaps); swaps of two: {uti2:.3}, {unpacks2} ({taken2} unpacks for an item \
         that fits, {seconds2} of them second ones); swaps of three: {uti3:.3} ({taken3}, \
         {seconds3} second, {thirds3} third)"
    );
    assert!(uti1 > uti0 + 0.005, "{uti1} vs {uti0}");
    assert!(taken1 > 0);
    assert_eq!(seconds1, 0, "one item per swap");
    assert!(uti2 > uti0 + 0.005, "{uti2} vs {uti0}");
    assert!(seconds2 > 0 && seconds2 < taken2);
    assert_eq!(thirds2, 0, "never a third of two");
    assert!(uti3 > uti0 + 0.005, "{uti3} vs {uti0}");
    assert!(thirds3 > 0 && thirds3 < seconds3, "{thirds3} of {seconds3}");
}

fn stuck_only(depth: u8) -> EnvConfig {
    EnvConfig {
        dims: BinDims::STANDARD,
        rule: Rule::Code,
        buffer: 4,
        heuristic_masks: false,
        unpack_when_stuck: true,
        unpack_depth: depth,
        max_unpacks_per_item: 2,
        min_item_side: 2,
        ..EnvConfig::default()
    }
}

/// States where the chain planner decides (an item in the buffer, or one stuck), met by
/// the lookahead with swaps of two on generated DATA-3 bins, as the planner sees them.
fn chain_states(cfg: EnvConfig, prior: &ItemPrior, bins: usize) -> Vec<PackUnpackEnv> {
    let seqs = generate_many(DatasetKind::Data3, cfg.dims, 950, bins);
    let mut agent = room_search(&cfg, prior)
        .with_waste(WASTE_WEIGHT)
        .with_swaps(SWAP_MARGIN_CUT);
    let mut env = PackUnpackEnv::new(cfg);
    let mut out = Vec::new();
    for s in &seqs {
        env.reset(s.clone());
        agent.reset(&env);
        while !env.is_done() {
            if !env.buffer().is_empty() || env.pack_mask().is_empty() {
                out.push(env.fork_known());
            }
            let Some(a) = agent.act(&env) else { break };
            env.step(a).expect("the agent acts within the masks");
        }
    }
    out
}

/// The limited-discrepancy chain planner searches the same plans as the depth-first one:
/// where the whole tree fits the budget both find the same best score. Where it does not,
/// on the same budget it resolves (packs every known item) more of the states and finds
/// the better plan more often than the worse: the depth-first pass spends the budget below
/// the first child.
#[test]
fn the_discrepancy_search_resolves_more_where_the_tree_is_larger_than_the_budget() {
    let cfg = EnvConfig {
        swap_unpacks: 2,
        ..stuck_only(2)
    };
    let prior = ItemPrior::generated(DatasetKind::Data3, cfg.dims, 100, 64);
    let states = chain_states(cfg, &prior, 8);
    let agent = |search| {
        room_search(&cfg, &prior)
            .with_waste(WASTE_WEIGHT)
            .with_chain(Chain { nodes: 0, search })
    };
    let (mut dfs, mut lds) = (agent(ChainSearch::Dfs), agent(ChainSearch::Lds));
    const BUDGET: usize = 400;
    let (mut complete, mut large) = (0, 0);
    let (mut resolved_dfs, mut resolved_lds) = (0, 0);
    let (mut better, mut worse) = (0, 0);
    for root in &states {
        let mut b = BUDGET;
        let (v_dfs, _) = dfs.chain(root, &mut b, CHAIN_DEPTH);
        let mut b2 = if b > 0 {
            BUDGET * (CHAIN_DEPTH + 1)
        } else {
            BUDGET
        };
        let (v_lds, _) = lds.chain(root, &mut b2, CHAIN_DEPTH);
        if b > 0 {
            complete += 1;
            assert_eq!(v_lds, v_dfs, "the same best plan on a complete search");
        } else {
            large += 1;
            resolved_dfs += (v_dfs >= CHAIN_RESOLVED) as usize;
            resolved_lds += (v_lds >= CHAIN_RESOLVED) as usize;
            better += (v_lds > v_dfs) as usize;
            worse += (v_lds < v_dfs) as usize;
        }
    }
    println!(
        "{} chain states, {complete} searched whole in {BUDGET} nodes; of the {large} \
         others, resolved depth first {resolved_dfs}, by discrepancy {resolved_lds}; a \
         better plan by discrepancy in {better}, worse in {worse}",
        states.len()
    );
    assert!(complete >= 20, "{complete}");
    assert!(large >= 10, "{large}");
    assert!(
        resolved_lds > resolved_dfs,
        "{resolved_lds} vs {resolved_dfs}"
    );
    assert!(better > worse, "{better} vs {worse}");
}

fn pack00() -> Action {
    Action::Pack {
        x: 0,
        y: 0,
        o: crate::world::geometry::Orientation::Upright,
    }
}

/// A full-floor slab is in a larger stuck item's way: the planner sees that the swap ends
/// with more in the bin than now (the slab is then stuck for good) and makes it; with the
/// sizes the other way round the swap would lose volume, and it closes the bin instead.
#[test]
fn the_chain_planner_unpacks_only_where_the_bin_gains() {
    let cfg = stuck_only(1);
    let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 20, 64);
    let mut agent = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new());
    let mut env = PackUnpackEnv::new(cfg);
    env.reset(vec![Item::new(10, 10, 5), Item::new(10, 10, 6)]);
    agent.reset(&env);
    env.step(pack00()).unwrap();
    assert!(env.pack_mask().is_empty() && env.unpack_mask().get(0));
    assert_eq!(agent.act(&env), Some(Action::Unpack { x: 0, y: 0 }));
    env.step(Action::Unpack { x: 0, y: 0 }).unwrap();
    assert_eq!(agent.act(&env), Some(pack00()));
    env.step(pack00()).unwrap();
    assert!(env.is_done());
    assert!((env.result().uti - 0.6).abs() < 1e-9);

    env.reset(vec![Item::new(10, 10, 6), Item::new(10, 10, 5)]);
    agent.reset(&env);
    env.step(pack00()).unwrap();
    assert!(env.unpack_mask().get(0), "the env offers the swap");
    assert_eq!(agent.act(&env), None, "the planner declines it");
}

/// With two unpacks in a row allowed, planning the chains packs more than leaving them to
/// the network (here an untrained one) on generated DATA-2 sequences.
#[test]
fn planned_chains_pack_more_than_unplanned_ones() {
    let cfg = EnvConfig {
        buffer: 12,
        ..stuck_only(2)
    };
    let seqs = generate_many(DatasetKind::Data2, cfg.dims, 4400, 16);
    let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 100, 64);
    let mut unplanned = SearchAgent::new(
        untrained(&cfg),
        Scoring::Room,
        prior.clone(),
        32,
        Vec::new(),
    )
    .with_chain_nodes(0);
    let mut planned = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new())
        .with_chain_nodes(40);
    let a = mean_uti(cfg, &mut unplanned, &seqs);
    let b = mean_uti(cfg, &mut planned, &seqs);
    println!("chains left to the network {a:.3}, planned {b:.3}");
    assert!(b > a + 0.02, "{b} vs {a}");
}

/// A value network that predicts minus the heightmap's sum (over the bin height): one
/// hidden unit carries the sum through the ReLU trunk.
fn minus_height_sum(cells: usize) -> ValueModel {
    let cfg = value::net_config(cells);
    let mut net = super::super::net::Net::new(cfg.clone(), 0);
    net.params.fill(0.0);
    let layers = cfg.layers();
    for i in 0..cells {
        net.params[layers[0].w + i * layers[0].outputs] = 1.0;
    }
    for d in &layers[1..super::super::net::N_TRUNK] {
        net.params[d.w] = 1.0;
    }
    let head = layers[super::super::net::N_TRUNK];
    net.params[head.w + cfg.head().pack_value] = -1.0;
    ValueModel::new(net)
}

/// With a value that dominates the room score, the lookahead takes the candidate whose
/// state the value rates best: here the placement that leaves the lowest heightmap.
#[test]
fn a_dominant_value_picks_the_state_it_rates_best() {
    let cfg = EnvConfig {
        buffer: 4,
        ..stuck_only(2)
    };
    let cells = cfg.dims.cells();
    let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 20, 64);
    let mut agent = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 400, Vec::new())
        .with_value(minus_height_sum(cells), 1000.0)
        .with_chain_nodes(0);
    let mut env = PackUnpackEnv::new(cfg);
    let seq = generate_many(DatasetKind::Data2, cfg.dims, 4700, 1).remove(0);
    env.reset(seq);
    agent.reset(&env);
    let mut checked = 0;
    while !env.is_done() && env.next_index() + 1 < env.expected() {
        let Some(a) = agent.act(&env) else { break };
        let cur = env.current().expect("an item to pack").item;
        let sum_after = |x: u8, y: u8, o| {
            let mut b = env.bin().clone();
            let p = b.placement_at(cur.oriented(o), o, x, y)?;
            b.place(cur, 0, p).ok()?;
            Some(b.heightmap().sum())
        };
        if env.buffer().is_empty() && env.pack_mask().count() > 1 {
            let best = env
                .pack_mask()
                .iter()
                .filter_map(|bit| match pack_action_of_bit(cfg.dims, bit) {
                    Action::Pack { x, y, o } => sum_after(x, y, o),
                    _ => None,
                })
                .min()
                .expect("feasible placements");
            let Action::Pack { x, y, o } = a else {
                panic!("a pack was expected, got {a:?}")
            };
            assert_eq!(sum_after(x, y, o), Some(best), "at step {}", env.steps());
            checked += 1;
        }
        env.step(a).unwrap();
    }
    assert!(checked >= 5, "only {checked} decisions checked");
}

/// A value that rates every state the same changes no decision, and recording writes one
/// row of features per placement the lookahead chose: heights within the bin, the
/// utilization after the placement.
#[test]
fn a_constant_value_changes_nothing_and_recording_writes_the_chosen_states() {
    let cfg = EnvConfig {
        buffer: 4,
        ..stuck_only(2)
    };
    let cells = cfg.dims.cells();
    let f = value::feature_len(cells);
    let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 20, 64);
    let mut plain = SearchAgent::new(
        untrained(&cfg),
        Scoring::Room,
        prior.clone(),
        32,
        Vec::new(),
    )
    .recording();
    let mut net = super::super::net::Net::new(value::net_config(cells), 1);
    net.params.fill(0.0);
    let head = value::net_config(cells).layers()[super::super::net::N_TRUNK];
    net.params[head.b] = 0.5;
    let mut constant = SearchAgent::new(untrained(&cfg), Scoring::Room, prior, 32, Vec::new())
        .with_value(ValueModel::new(net), 3.0);
    let mut rows = 0;
    for seq in generate_many(DatasetKind::Data2, cfg.dims, 4600, 4) {
        let mut a = PackUnpackEnv::new(cfg);
        let mut b = PackUnpackEnv::new(cfg);
        a.reset(seq.clone());
        b.reset(seq);
        plain.reset(&a);
        constant.reset(&b);
        while !a.is_done() {
            let x = plain.act(&a);
            assert_eq!(x, constant.act(&b));
            let Some(x) = x else { break };
            a.step(x).unwrap();
            b.step(x).unwrap();
            let rec = plain.take_recorded();
            assert_eq!(rec.len() % f, 0);
            if let Some(row) = rec.chunks_exact(f).last() {
                rows += 1;
                assert!(row[..cells].iter().all(|&h| (0.0..=1.0).contains(&h)));
                assert!((row[cells] - a.bin().utilization() as f32).abs() < 1e-6);
            }
        }
    }
    assert!(rows > 10, "{rows} rows");
}

/// The unpack cost moves the search along utilization against arm moves: over the same bins a
/// cost per unpack (swaps of two and the chain planner's plans) takes fewer unpacks than none,
/// and a larger cost fewer still, every action within the masks.
#[test]
fn an_unpack_cost_takes_fewer_unpacks() {
    let cfg = EnvConfig {
        swap_unpacks: 2,
        ..stuck_only(2)
    };
    let seqs = generate_many(DatasetKind::Data2, cfg.dims, 930, 12);
    let prior = ItemPrior::generated(DatasetKind::Data2, cfg.dims, 100, 64);
    let play = |cost: f32| {
        let mut agent = room_search(&cfg, &prior)
            .with_waste(WASTE_WEIGHT)
            .with_swaps(SWAP_MARGIN)
            .with_chain(Chain {
                nodes: 200,
                search: ChainSearch::Lds,
            })
            .with_unpack_cost(cost);
        play_all(cfg, &mut agent, &seqs, |_| {})
    };
    let (uti0, u0) = play(0.0);
    let (uti1, u1) = play(0.05);
    let (uti2, u2) = play(0.5);
    println!("cost 0: Uti {uti0:.3}, {u0} unpacks; 0.05: {uti1:.3}, {u1}; 0.5: {uti2:.3}, {u2}");
    assert!(u0 > 0, "the bins need unpacking");
    assert!(u1 < u0, "{u1} vs {u0}");
    // A small cost packs about as well (it never turns a plan into a dead end).
    assert!(uti1 > uti0 - 0.02, "{uti1} vs {uti0}");
    assert!(u2 < u1, "{u2} vs {u1}");
}

/// The chain planner's work cap bounds a decision: with a small cap no decision spends more
/// than the cap plus one node's expansion and the lookahead's candidates, while without it
/// some do; every action stays within the masks.
#[test]
fn the_work_cap_bounds_a_decision() {
    let cfg = stuck_only(2);
    let seqs = generate_many(DatasetKind::Data3, cfg.dims, 950, 6);
    let prior = ItemPrior::generated(DatasetKind::Data3, cfg.dims, 100, 64);
    let most = |cap: usize| {
        let mut agent = room_search(&cfg, &prior)
            .with_waste(WASTE_WEIGHT)
            .with_chain(Chain {
                nodes: 400,
                search: ChainSearch::Lds,
            })
            .with_chain_work(cap);
        let mut most = 0;
        play_all(cfg, &mut agent, &seqs, |a| most = most.max(a.last_work()));
        most
    };
    let cap = 300;
    // One expansion scores at most every placement of an item (2 units each against the
    // prior), and the lookahead its 32 candidates.
    let bound = cap + 2 * 2 * cfg.dims.cells() + 2 * 32;
    let (capped, free) = (most(cap), most(usize::MAX));
    println!("most work in a decision: {capped} with a cap of {cap}, {free} without");
    assert!(capped <= bound, "{capped} > {bound}");
    assert!(free > bound, "the bins need more than the cap ({free})");
}

/// Plays `agent` on `seqs`, every action checked by the env, `each` shown the agent after
/// every decision; the mean utilization and the unpacks in all.
fn play_all(
    cfg: EnvConfig,
    agent: &mut SearchAgent,
    seqs: &[Sequence],
    mut each: impl FnMut(&SearchAgent),
) -> (f64, u32) {
    let mut env = PackUnpackEnv::new(cfg);
    let (mut uti, mut unpacks) = (0.0, 0);
    for s in seqs {
        env.reset(s.clone());
        agent.reset(&env);
        while !env.is_done() {
            let Some(a) = agent.act(&env) else { break };
            each(agent);
            env.step(a).expect("the agent acts within the masks");
        }
        uti += env.result().uti;
        unpacks += env.unpacks();
    }
    (uti / seqs.len() as f64, unpacks)
}
