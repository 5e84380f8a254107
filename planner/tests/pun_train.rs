//! Training smoke run: a short deterministic A2C run improves the arg-max policy over its
//! initial parameters, and neither training nor evaluation ever takes a masked action.

use planner::dataset::DatasetKind;
use planner::feasibility::action_index;
use planner::mdp::{Action, EnvConfig, PackUnpackEnv, RewardKind};
use planner::pun::agent::PunAgent;
use planner::pun::train::{evaluate_net, held_out, TrainConfig, Trainer};

fn config() -> TrainConfig {
    let env = EnvConfig {
        buffer: 12,
        min_item_side: 1,
        reward: RewardKind::WastedSpaceDelta,
        ..EnvConfig::default()
    };
    let mut cfg = TrainConfig::new(DatasetKind::Data1, env, 1, 30_000);
    cfg.hidden = [64, 64, 64, 32, 32];
    cfg.lr = 3e-3;
    cfg.lr_final = 1e-3;
    cfg
}

#[test]
fn short_training_improves_over_the_initial_policy() {
    let cfg = config();
    let held = held_out(DatasetKind::Data1, &cfg.env, 40);
    let mut t = Trainer::new(cfg.clone());
    let before = t.evaluate(&held);
    while t.progress.env_steps < cfg.total_steps {
        t.update();
    }
    let after = t.evaluate(&held);
    eprintln!(
        "held-out Uti {:.3} -> {:.3} after {} env steps ({} episodes)",
        before.uti, after.uti, t.progress.env_steps, t.progress.episodes
    );
    assert_eq!(t.progress.refused, 0, "training took a masked action");
    assert!(
        after.uti > before.uti + 0.05,
        "no improvement: {:.3} -> {:.3}",
        before.uti,
        after.uti
    );
    // Deterministic: the same seed gives the same parameters.
    let mut t2 = Trainer::new(cfg);
    for _ in 0..5 {
        t2.update();
    }
    let mut t3 = Trainer::new(config());
    for _ in 0..5 {
        t3.update();
    }
    assert_eq!(t2.net.params, t3.net.params);
    assert_eq!(
        evaluate_net(&t2.net, t2.cfg.env, &held[..5]),
        evaluate_net(&t3.net, t3.cfg.env, &held[..5])
    );
}

#[test]
fn decisions_respect_the_masks() {
    let cfg = config();
    let mut t = Trainer::new(cfg.clone());
    for _ in 0..20 {
        t.update();
    }
    for sampling in [false, true] {
        let mut agent = PunAgent::native(t.net.clone(), cfg.env.dims, false).expect("agent");
        if sampling {
            agent = agent.with_sampling(9);
        }
        let mut env = PackUnpackEnv::new(cfg.env);
        let d = cfg.env.dims;
        let mut unpacks = 0;
        for seq in held_out(DatasetKind::Data1, &cfg.env, 15) {
            env.reset(seq);
            while let Some(dec) = agent.decide(&env).expect("decide") {
                let ok = match dec.action {
                    Action::Pack { x, y, o } => env
                        .pack_mask()
                        .get(action_index(o, d.index(x as usize, y as usize))),
                    Action::Unpack { x, y } => {
                        unpacks += 1;
                        env.unpack_mask().get(d.index(x as usize, y as usize))
                    }
                };
                assert!(ok, "masked action {:?}", dec.action);
                env.step(dec.action)
                    .expect("the env accepts a masked-valid action");
                if env.is_done() {
                    break;
                }
            }
        }
        eprintln!("sampling {sampling}: {unpacks} unpacks");
        // Both branches were exercised: the unpack decisions, too, went through the mask check.
        assert!(unpacks > 0, "sampling {sampling}: no unpack decided");
    }
}

/// Share of the teacher's decisions on `seqs` (states visited by the teacher itself, with at
/// least two valid actions) that the network's arg-max takes too.
fn teacher_agreement(
    net: &planner::pun::net::Net,
    cfg: &TrainConfig,
    seqs: &[planner::dataset::Sequence],
) -> f64 {
    use planner::mdp::Agent;
    let mut agent = PunAgent::native(net.clone(), cfg.env.dims, cfg.env.rotation).expect("agent");
    let mut env = PackUnpackEnv::new(cfg.env);
    let (mut same, mut total) = (0usize, 0usize);
    for s in seqs {
        env.reset(s.clone());
        let mut teacher = planner::pun::train::teacher_for(cfg, cfg.dataset);
        teacher.reset(&env);
        agent.reset(&env);
        while !env.is_done() {
            let Some(a) = teacher.act(&env) else { break };
            let choices = env.pack_mask().count() + env.unpack_mask().count();
            let student = agent.act(&env);
            if choices >= 2 {
                same += usize::from(student == Some(a));
                total += 1;
            }
            env.step(a).expect("teacher action is valid");
        }
    }
    same as f64 / total.max(1) as f64
}

#[test]
fn imitation_follows_the_teacher() {
    let env = EnvConfig {
        buffer: 4,
        min_item_side: 2,
        reward: RewardKind::Volume,
        heuristic_masks: false,
        unpack_when_stuck: true,
        ..EnvConfig::default()
    };
    let mut cfg = TrainConfig::new(DatasetKind::Data2, env, 3, 20_000);
    cfg.hidden = [64, 64, 64, 32, 32];
    cfg.lr = 3e-3;
    cfg.lr_final = 1e-3;
    cfg.imitate_steps = 20_000;
    let held = held_out(DatasetKind::Data2, &cfg.env, 10);
    let mut t = Trainer::new(cfg.clone());
    let before = teacher_agreement(&t.net, &cfg, &held);
    let uti_before = t.evaluate(&held).uti;
    while t.imitating() {
        t.update();
    }
    let after = teacher_agreement(&t.net, &cfg, &held);
    let uti_after = t.evaluate(&held).uti;
    eprintln!(
        "agreement with the floor teacher {before:.3} -> {after:.3}; held-out Uti {uti_before:.3} -> {uti_after:.3}"
    );
    assert_eq!(t.progress.refused, 0, "the teacher took a masked action");
    assert!(after > before, "agreement {before:.3} -> {after:.3}");
    assert!(
        uti_after > uti_before + 0.05,
        "held-out Uti {uti_before:.3} -> {uti_after:.3}"
    );
}
