//! PUN benchmarks: decision latency through tract (f32 and int8, and PUN with the lookahead,
//! with p50/p99 printed),
//! environment steps per second as the trainer drives them, and samples per second of the
//! A2C update.
//!
//! Uses `models/pun.onnx` (and its int8 twin) when present, else a freshly initialised
//! network of the default shape exported on the spot.

use criterion::{criterion_group, criterion_main, Criterion};
use planner::dataset::{self, DatasetKind};
use planner::mdp::{Agent, EnvConfig, PackUnpackEnv};
use planner::pun::agent::PunAgent;
use planner::pun::net::{Net, NetConfig};
use planner::pun::onnx::{export_f32, export_int8, Calibration};
use planner::pun::search::{Chain, ChainSearch, ItemPrior, Scoring, SearchAgent};
use planner::pun::train::{TrainConfig, Trainer};
use planner::pun::value::ValueFile;
use std::hint::black_box;
use std::time::{Duration, Instant};

fn env_cfg() -> EnvConfig {
    EnvConfig {
        buffer: 12,
        ..EnvConfig::default()
    }
}

fn models() -> (Vec<u8>, Vec<u8>, &'static str) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    if let (Ok(f), Ok(q)) = (
        std::fs::read(dir.join("pun.onnx")),
        std::fs::read(dir.join("pun-int8.onnx")),
    ) {
        return (f, q, "shipped");
    }
    let tc = TrainConfig::new(DatasetKind::Data1, env_cfg(), 0, 1);
    let net = Net::new(tc.net_config(), 0);
    let states: Vec<f32> = vec![0.5; net.cfg.obs_len * 4];
    let calib = Calibration::from_states(&net, &states);
    (export_f32(&net), export_int8(&net, &calib), "untrained")
}

/// A set of mid-episode environments to decide on.
fn states(n: usize) -> Vec<PackUnpackEnv> {
    let cfg = env_cfg();
    dataset::generate_many(DatasetKind::Data1, cfg.dims, 5_000, n)
        .into_iter()
        .enumerate()
        .map(|(k, seq)| {
            let mut env = PackUnpackEnv::new(cfg);
            env.reset(seq);
            let mut fill = planner::pun::agent::PunAgent::native(
                Net::new(
                    NetConfig {
                        obs_len: env.obs_len(),
                        hidden: [8; 5],
                        pack_actions: 100,
                        unpack_actions: 100,
                        conv: None,
                        derived: 0,
                    },
                    k as u64,
                ),
                cfg.dims,
                false,
            )
            .expect("agent");
            for _ in 0..(k % 15) {
                let Ok(Some(d)) = fill.decide(&env) else {
                    break;
                };
                if env.step(d.action).is_err() || env.is_done() {
                    break;
                }
            }
            env
        })
        .filter(|e| !e.is_done())
        .collect()
}

fn percentiles(name: &str, agent: &mut PunAgent, envs: &[PackUnpackEnv]) {
    percentiles_of(name, envs, |env| {
        black_box(agent.decide(env).ok());
    })
}

fn percentiles_of(name: &str, envs: &[PackUnpackEnv], mut decide: impl FnMut(&PackUnpackEnv)) {
    let mut t = Vec::with_capacity(2000);
    for i in 0..2000 {
        let env = &envs[i % envs.len()];
        let s = Instant::now();
        decide(env);
        t.push(s.elapsed());
    }
    t.sort();
    let p = |q: f64| t[((t.len() as f64 * q) as usize).min(t.len() - 1)];
    println!(
        "{name}: decision latency p50 {:?} p99 {:?} (2000 decisions)",
        p(0.5),
        p(0.99)
    );
}

fn bench_decisions(c: &mut Criterion) {
    let (f32m, int8m, origin) = models();
    let cfg = env_cfg();
    let envs = states(40);
    let mut f = PunAgent::from_onnx(&f32m, cfg.dims, false).expect("f32 model");
    let mut q = PunAgent::from_onnx(&int8m, cfg.dims, false).expect("int8 model");
    println!("models: {origin}");
    percentiles("tract f32", &mut f, &envs);
    percentiles("tract int8", &mut q, &envs);
    // PUN with the lookahead (pun-search's defaults: 32 candidates, the DATA-1 prior).
    let mut search = SearchAgent::new(
        PunAgent::from_onnx(&f32m, cfg.dims, false).expect("f32 model"),
        Scoring::Room,
        ItemPrior::generated(DatasetKind::Data1, cfg.dims, 300, 64),
        32,
        Vec::new(),
    );
    percentiles_of("pun-search (tract f32)", &envs, |env| {
        black_box(search.act(env));
    });
    whole_episodes();
    let mut g = c.benchmark_group("pun_decision");
    g.measurement_time(Duration::from_secs(3));
    let mut i = 0;
    g.bench_function("tract_f32", |b| {
        b.iter(|| {
            i += 1;
            black_box(f.decide(&envs[i % envs.len()]).ok())
        })
    });
    g.bench_function("tract_int8", |b| {
        b.iter(|| {
            i += 1;
            black_box(q.decide(&envs[i % envs.len()]).ok())
        })
    });
    g.finish();
}

/// pun-search as `cell eval` plays it (the dataset's model, stuck-only unpacking two deep, at
/// most 2 unpacks per item, B = 12, and the defaults at B = 2): every decision of 60 generated
/// bins timed, and apart those the chain planner takes (an item in the buffer, or the current one
/// stuck); on DATA-2 with the shipped learned value (`models/pun-data2.pval`, the default) and
/// without it, with swaps of one and of two items, and with the cut sets' chain budget, side by
/// side; on DATA-3 its defaults.
fn whole_episodes() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let base = EnvConfig {
        buffer: 12,
        heuristic_masks: false,
        unpack_when_stuck: true,
        unpack_depth: 2,
        max_unpacks_per_item: 2,
        min_item_side: 2,
        ..EnvConfig::default()
    };
    let dfs100 = Chain {
        nodes: planner::pun::search::CHAIN_NODES,
        search: ChainSearch::Dfs,
    };
    let cut = planner::pun::search::default_chain(DatasetKind::Data2);
    // (label, dataset, with the value, swaps, chain, buffer)
    let variants = [
        ("room only", DatasetKind::Data2, false, 0, dfs100, 12),
        ("with the value", DatasetKind::Data2, true, 0, dfs100, 12),
        (
            "with the value and swaps",
            DatasetKind::Data2,
            true,
            1,
            dfs100,
            12,
        ),
        (
            "with the value and swaps of two",
            DatasetKind::Data2,
            true,
            2,
            dfs100,
            12,
        ),
        (
            "the DATA-2 defaults: swaps of two, chain 400 by discrepancy",
            DatasetKind::Data2,
            true,
            2,
            cut,
            12,
        ),
        (
            "the DATA-2 defaults with a buffer of 2 (the cell's slots)",
            DatasetKind::Data2,
            true,
            2,
            cut,
            2,
        ),
        (
            "the DATA-3 defaults",
            DatasetKind::Data3,
            true,
            2,
            planner::pun::search::default_chain(DatasetKind::Data3),
            12,
        ),
    ];
    for (label, kind, with_value, swaps, chain, buffer) in variants {
        let Ok(bytes) = std::fs::read(dir.join(format!("pun-{}.onnx", kind.name()))) else {
            println!(
                "pun-search whole episodes: models/pun-{}.onnx missing, skipped",
                kind.name()
            );
            continue;
        };
        let cfg = EnvConfig {
            swap_unpacks: swaps,
            buffer,
            ..base
        };
        let value = with_value
            .then(|| std::fs::read(dir.join(format!("pun-{}.pval", kind.name()))).ok())
            .flatten()
            .and_then(|b| ValueFile::model_from_bytes(&b, cfg.dims.cells()).ok());
        let mut agent = SearchAgent::new(
            PunAgent::from_onnx(&bytes, cfg.dims, false).expect("the dataset's model"),
            Scoring::Room,
            ItemPrior::generated(kind, cfg.dims, 300, 64),
            32,
            Vec::new(),
        )
        .with_waste(planner::pun::search::default_waste(kind))
        .with_chain(chain);
        if let Some(v) = value {
            agent = agent.with_value(v, planner::pun::search::VALUE_WEIGHT);
        }
        if swaps > 0 {
            agent = agent.with_swaps(planner::pun::search::default_swap_margin(kind));
        }
        let mut all = Vec::new();
        let mut chains = Vec::new();
        let mut env = PackUnpackEnv::new(cfg);
        for seq in dataset::generate_many(kind, cfg.dims, 6_000, 60) {
            env.reset(seq);
            agent.reset(&env);
            while !env.is_done() {
                let chain = !env.buffer().is_empty() || env.pack_mask().is_empty();
                let s = Instant::now();
                let a = agent.act(&env);
                let t = s.elapsed();
                all.push(t);
                if chain {
                    chains.push(t);
                }
                match a {
                    Some(a) if env.step(a).is_ok() => {}
                    _ => break,
                }
            }
        }
        for (name, mut t) in [("every decision", all), ("chain decisions", chains)] {
            t.sort();
            let p = |q: f64| t[((t.len() as f64 * q) as usize).min(t.len().saturating_sub(1))];
            if t.is_empty() {
                continue;
            }
            println!(
                "pun-search ({label}) whole {} episodes, {name}: p50 {:?} p99 {:?} max {:?} ({} decisions)",
                kind.name(),
                p(0.5),
                p(0.99),
                t[t.len() - 1],
                t.len()
            );
        }
    }
}

fn bench_training(c: &mut Criterion) {
    let mut tc = TrainConfig::new(DatasetKind::Data1, env_cfg(), 0, 10_000_000);
    tc.lr = 1e-3;
    let mut t = Trainer::new(tc.clone());
    let per_update = (tc.n_envs * tc.n_steps) as u64;
    let mut g = c.benchmark_group("pun_training");
    g.measurement_time(Duration::from_secs(5));
    g.sample_size(20);
    g.throughput(criterion::Throughput::Elements(per_update));
    g.bench_function("update_samples", |b| b.iter(|| black_box(t.update())));
    g.finish();
    // Environment steps alone (masks included), as the trainer drives them, random valid actions.
    let cfg = env_cfg();
    let seqs = dataset::generate_many(DatasetKind::Data1, cfg.dims, 9_000, 64);
    let mut env = PackUnpackEnv::new(cfg);
    let mut g = c.benchmark_group("pun_env");
    g.measurement_time(Duration::from_secs(3));
    g.throughput(criterion::Throughput::Elements(1));
    let mut k = 0usize;
    env.reset(seqs[0].clone());
    g.bench_function("env_step", |b| {
        b.iter(|| {
            if env.is_done() {
                k += 1;
                env.reset(seqs[k % seqs.len()].clone());
            }
            let bit = env
                .pack_mask()
                .first()
                .map(|b| planner::mdp::pack_action_of_bit(cfg.dims, b))
                .or_else(|| {
                    env.unpack_mask()
                        .first()
                        .map(|b| planner::mdp::unpack_action_of_bit(cfg.dims, b))
                });
            match bit {
                Some(a) => black_box(env.step(a).ok()),
                None => {
                    k += 1;
                    env.reset(seqs[k % seqs.len()].clone());
                    None
                }
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench_decisions, bench_training);
criterion_main!(benches);
