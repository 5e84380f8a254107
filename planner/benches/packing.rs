//! Hot paths of the packing world: the feasibility mask of one item, a whole EMS episode, one
//! MDP step with both masks, and a whole MDP episode.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use planner::dataset::{generate, generate_many, DatasetKind};
use planner::episode::{run_pack_only, PackSettings};
use planner::heuristics;
use planner::mdp::{run_episode, EnvConfig, HeuristicAgent, PackUnpackEnv, UnpackRule};
use planner::{BinDims, FeasibilityMask, Item, Rule};

fn half_packed() -> planner::Bin {
    let seq = generate(DatasetKind::Data1, BinDims::STANDARD, 11);
    let half = seq[..seq.len() / 2].to_vec();
    let mut p = heuristics::by_name("dbl", 0, 1).expect("dbl");
    run_pack_only(p.as_mut(), &half, PackSettings::default()).1
}

fn bench_mask(c: &mut Criterion) {
    let bin = half_packed();
    let mut m = FeasibilityMask::default();
    c.bench_function("feasibility mask 10x10, item 3x2x2, code rule", |b| {
        b.iter(|| {
            m.compute(
                black_box(bin.heightmap()),
                black_box(Item::new(3, 2, 2)),
                Rule::Code,
                false,
            );
            black_box(m.mask.count())
        })
    });
    c.bench_function("feasibility mask 10x10, item 3x2x2, rotation", |b| {
        b.iter(|| {
            m.compute(
                black_box(bin.heightmap()),
                black_box(Item::new(3, 2, 2)),
                Rule::Code,
                true,
            );
            black_box(m.mask.count())
        })
    });
}

fn bench_ems_episode(c: &mut Criterion) {
    let seqs = generate_many(DatasetKind::Data2, BinDims::STANDARD, 0, 64);
    let mut k = 0;
    c.bench_function("EMS episode, DATA-2", |b| {
        b.iter(|| {
            k = (k + 1) % seqs.len();
            let mut p = heuristics::by_name("ems", 0, 2).expect("ems");
            black_box(run_pack_only(p.as_mut(), &seqs[k], PackSettings::default()).0)
        })
    });
}

fn bench_mdp(c: &mut Criterion) {
    let seqs = generate_many(DatasetKind::Data1, BinDims::STANDARD, 0, 64);
    let cfg = EnvConfig {
        buffer: 12,
        ..EnvConfig::default()
    };
    let mut env = PackUnpackEnv::new(cfg);
    let mut k = 0;
    c.bench_function("MDP episode, DATA-1, B=12, masks, first-fit+greedy", |b| {
        b.iter(|| {
            k = (k + 1) % seqs.len();
            env.reset(seqs[k].clone());
            let mut agent = HeuristicAgent::new(
                heuristics::by_name("first-fit", 0, 1).expect("ff"),
                UnpackRule::Greedy,
                0,
            );
            black_box(run_episode(&mut env, &mut agent))
        })
    });
    // One step with both masks: re-run a recorded episode's first actions.
    let seq = seqs[3].clone();
    c.bench_function("MDP step (pack + both masks), DATA-1, B=12", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            let mut done = 0;
            while done < iters {
                env.reset(seq.clone());
                let t = std::time::Instant::now();
                while !env.is_done() && done < iters {
                    let Some(bit) = env.pack_mask().first() else {
                        break;
                    };
                    let a = planner::mdp::pack_action_of_bit(cfg.dims, bit);
                    black_box(env.step(a).ok());
                    done += 1;
                }
                total += t.elapsed();
            }
            total
        })
    });
}

criterion_group!(benches, bench_mask, bench_ems_episode, bench_mdp);
criterion_main!(benches);
