//! Simulated runs for the end-to-end tests.
#![allow(dead_code)]

use controller::config::ControllerConfig;
use planner::dataset::{generate_many, DatasetKind, Sequence};
use planner::geometry::BinDims;
use planner::mdp::{EnvConfig, UnpackRule};
use planner::spec::PolicySpec;
use planner::Rule;
use sim_hw::cell::session::SimRunSpec;
use sim_hw::cell::SimCellConfig;

pub fn env(buffer: usize) -> EnvConfig {
    EnvConfig {
        dims: BinDims::STANDARD,
        rule: Rule::Code,
        rotation: false,
        buffer,
        heuristic_masks: false,
        min_item_side: 1,
        ..EnvConfig::default()
    }
}

/// `bins` generated DATA-1 sequences (seed `seed`), each cut to at most `max_items`.
pub fn manifests(bins: usize, seed: u64, max_items: usize) -> Vec<Sequence> {
    generate_many(DatasetKind::Data1, BinDims::STANDARD, seed, bins)
        .into_iter()
        .map(|mut s| {
            s.truncate(max_items);
            s
        })
        .collect()
}

pub fn spec_for(m: Vec<Sequence>, seed: u64, buffer: usize) -> SimRunSpec {
    let controller = ControllerConfig::sim_default(BinDims::STANDARD, buffer);
    SimRunSpec {
        cell: SimCellConfig::new(controller.geometry.clone(), m),
        controller,
        policy: PolicySpec::Heuristic {
            name: "first-fit".into(),
            unpack: if buffer > 0 {
                UnpackRule::Greedy
            } else {
                UnpackRule::None
            },
        },
        seed,
        env: env(buffer),
        faults: Vec::new(),
        max_ticks: 2_000_000,
    }
}

pub fn spec(bins: usize, seed: u64, buffer: usize, max_items: usize) -> SimRunSpec {
    spec_for(manifests(bins, seed, max_items), seed, buffer)
}
