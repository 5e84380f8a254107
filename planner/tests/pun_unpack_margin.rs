//! The network alone's unpack margin (`PunAgent::with_unpack_margin`): while the current item
//! could be packed, the agent unpacks only when its unpack critic beats its pack critic by more
//! than the margin; an item that fits nowhere is still unpacked for.

use planner::dataset::{self, DatasetKind};
use planner::mdp::{Action, EnvConfig, PackUnpackEnv};
use planner::pun::agent::{choose_branch_with_margin, AgentError, PunAgent};
use planner::pun::loss::Branch;
use planner::pun::net::Net;
use planner::pun::train::TrainConfig;

#[test]
fn the_margin_is_a_threshold_on_the_critics_difference() {
    // (pack valid, unpack valid, V_p, V_u, margin, branch): with both valid, unpack only above
    // the margin (below it, pack); with one valid, the margin does not matter.
    let cases = [
        (true, true, 0.70, 0.72, 0.01, Some(Branch::Unpack)),
        (true, true, 0.70, 0.705, 0.01, Some(Branch::Pack)),
        (true, true, 0.70, 0.70, 0.0, Some(Branch::Pack)),
        (true, true, 0.70, 0.709, 0.01, Some(Branch::Pack)),
        (false, true, 0.9, 0.1, 0.5, Some(Branch::Unpack)),
        (true, false, 0.1, 0.9, 0.0, Some(Branch::Pack)),
        (false, false, 0.0, 0.0, 0.0, None),
    ];
    for (pv, uv, vp, vu, m, want) in cases {
        assert_eq!(
            choose_branch_with_margin(pv, uv, vp, vu, m),
            want,
            "{pv} {uv} {vp} {vu} {m}"
        );
    }
}

/// Plays `n` DATA-1 sequences; returns (unpacks while the pack mask was not empty, unpacks
/// while it was, packed items).
fn play(net: &Net, cfg: EnvConfig, margin: f32, n: usize) -> (usize, usize, usize) {
    let mut agent = PunAgent::native(net.clone(), cfg.dims, cfg.rotation)
        .expect("agent")
        .with_unpack_margin(margin)
        .expect("margin");
    let mut env = PackUnpackEnv::new(cfg);
    let (mut free, mut stuck, mut packed) = (0, 0, 0);
    for seq in dataset::generate_many(DatasetKind::Data1, cfg.dims, 77_000, n) {
        env.reset(seq);
        let mut steps = 0;
        while !env.is_done() && steps < 2_000 {
            steps += 1;
            let could_pack = !env.pack_mask().is_empty();
            let Some(d) = agent.decide(&env).expect("decide") else {
                break;
            };
            match d.action {
                Action::Unpack { .. } if could_pack => free += 1,
                Action::Unpack { .. } => stuck += 1,
                Action::Pack { .. } => packed += 1,
            }
            env.step(d.action).expect("a masked action was taken");
        }
    }
    (free, stuck, packed)
}

#[test]
fn a_margin_above_the_critics_gap_stops_unpacking_while_the_item_fits() {
    // Unpacks are offered in every state with an uncovered item, and the unpack critic's bias
    // is raised by 0.5 so that it beats the pack critic nearly everywhere.
    let cfg = EnvConfig {
        buffer: 4,
        unpack_when_stuck: false,
        ..EnvConfig::default()
    }
    .unpack_limits(2, 1);
    let ncfg = TrainConfig::new(DatasetKind::Data1, cfg, 0, 1).net_config();
    let mut net = Net::new(ncfg.clone(), 11);
    let head = ncfg.head();
    let fused = ncfg.layers()[planner::pun::net::N_TRUNK];
    net.params[fused.b + head.unpack_value] += 0.5;
    let (free0, _, packed0) = play(&net, cfg, 0.0, 6);
    assert!(
        free0 > 10,
        "with no margin the agent should unpack around packable items: {free0} unpacks, {packed0} packs"
    );
    let (free, _, packed) = play(&net, cfg, 100.0, 6);
    assert_eq!(free, 0, "a margin of 100 still unpacked {free} times");
    assert!(packed > packed0 / 2, "{packed} packs against {packed0}");
}

#[test]
fn a_bad_margin_is_refused() {
    let cfg = EnvConfig {
        buffer: 4,
        ..EnvConfig::default()
    };
    let net = Net::new(
        TrainConfig::new(DatasetKind::Data1, cfg, 0, 1).net_config(),
        3,
    );
    for bad in [-0.01, f32::NAN, f32::INFINITY] {
        let r = PunAgent::native(net.clone(), cfg.dims, cfg.rotation)
            .expect("agent")
            .with_unpack_margin(bad);
        assert!(matches!(r, Err(AgentError::UnpackMargin(_))), "{bad}");
    }
}
