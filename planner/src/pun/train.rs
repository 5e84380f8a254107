//! A2C training of PUN (paper §4.1) on generated sequences.
//!
//! `n_envs` environments step one after another in one thread (so a run is a pure function of
//! its seed). Each update collects `n_steps` transitions per environment, computes n-step returns
//! `R_t = r_t + γ·R_{t+1}` (cut at episode ends, bootstrapped with the value of the behaviour
//! branch of the last state), and takes one Adam step on the two-branch loss of [`super::loss`]:
//! pack samples train the pack actor and critic, unpack samples the unpack ones, both train the
//! trunk. With the final-volume reward the final utilization is paid at the last step and
//! reaches earlier steps through the discounted returns. Positions are sampled from the masked policy; the branch is the one with the higher
//! value, except that with probability `branch_eps` the other valid branch is taken (so that the
//! critic of a branch that starts out under-valued still gets samples).
//!
//! Training sequences come from seeds `TRAIN_SEED_BASE + (seed << 32) + k`, the held-back
//! evaluation sequences from `HELD_OUT_SEED ..`, both disjoint from the seeds `0..` that
//! `cell eval` generates its DATA-1 test set from.
//!
//! A trainer can also start from a trained network ([`Trainer::with_state`]; `cell train
//! --init`): its derived planes are fed as the agent computes them (`Inputs`).
//!
//! Why one long file (about 780 lines with its test): the A2C loop, its rollouts and held-back
//! evaluation share one state and read best in order.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::mdp::{
    run_episode, Action, Agent, EnvConfig, HeuristicAgent, PackUnpackEnv, RewardKind, UnpackRule,
};
use crate::world::dataset::{self, DatasetKind, Sequence};
use crate::world::metrics::{EpisodeResult, Summary};

use super::agent::{adapt_observation_with, choose_branch, model_buffer, sample_index, PunAgent};
use super::features::{DerivedSets, UnpackView};
use super::loss::{a2c_loss, masked_softmax, ActionSpace, Branch, LossCoefs, LossStats, Sample};
use super::net::{backward, Net, NetConfig, Workspace, N_TRUNK};
use super::optim::Adam;

/// First seed of the training sequences.
pub const TRAIN_SEED_BASE: u64 = 1 << 40;
/// First seed of the held-back evaluation sequences used during training.
pub const HELD_OUT_SEED: u64 = 1_000_000;

/// Hyper-parameters of a run.
#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub dataset: DatasetKind,
    /// If not empty, training sequence `k` is drawn from `mix[k % mix.len()]` instead of
    /// `dataset` (one model for several distributions).
    pub mix: Vec<DatasetKind>,
    pub env: EnvConfig,
    pub hidden: [usize; N_TRUNK],
    pub n_envs: usize,
    pub n_steps: usize,
    pub gamma: f32,
    pub lr: f32,
    pub lr_final: f32,
    pub coefs: LossCoefs,
    pub max_grad_norm: f32,
    pub branch_eps: f32,
    pub seed: u64,
    /// Environment steps of the whole run (the learning rate decays linearly over them).
    pub total_steps: u64,
    /// Behaviour cloning before reinforcement: for this many environment steps the actions come
    /// from a heuristic teacher with greedy unpacking ([`teacher_for`]) and the actor learns to
    /// imitate them (cross-entropy) while the critics learn the teacher's returns.
    pub imitate_steps: u64,
    /// Teacher heuristic per dataset (`None`: [`default_teacher`]).
    pub teacher: Option<String>,
}

impl TrainConfig {
    pub fn new(dataset: DatasetKind, env: EnvConfig, seed: u64, total_steps: u64) -> Self {
        TrainConfig {
            dataset,
            mix: Vec::new(),
            env,
            hidden: NetConfig::DEFAULT_HIDDEN,
            n_envs: 10,
            n_steps: 5,
            gamma: 0.95,
            lr: 1e-3,
            lr_final: 1e-4,
            coefs: LossCoefs::default(),
            max_grad_norm: 0.5,
            branch_eps: 0.05,
            seed,
            total_steps,
            imitate_steps: 0,
            teacher: None,
        }
    }

    pub fn net_config(&self) -> NetConfig {
        let space = self.space();
        NetConfig {
            obs_len: crate::mdp::obs_len(self.env.dims, self.env.buffer),
            hidden: self.hidden,
            pack_actions: space.pack_actions(),
            unpack_actions: space.unpack_actions(),
            conv: None,
            derived: 0,
        }
    }

    pub fn space(&self) -> ActionSpace {
        ActionSpace {
            cells: self.env.dims.cells(),
            orientations: if self.env.rotation { 2 } else { 1 },
        }
    }
}

/// Counters of a run (saved in checkpoints).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub updates: u64,
    pub env_steps: u64,
    pub episodes: u64,
    /// Next training-sequence index.
    pub next_seq: u64,
    /// Word position of the sampling RNG (decimal, a u128).
    pub rng_word_pos: String,
    /// Actions the environment refused (a mask violation; always 0).
    #[serde(default)]
    pub refused: u64,
}

/// Figures of one update.
#[derive(Clone, Copy, Debug, Default)]
pub struct UpdateStats {
    pub loss: LossStats,
    pub grad_norm: f32,
    pub lr: f32,
    pub pack_samples: usize,
    pub unpack_samples: usize,
}

/// A training run in progress.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub net: Net,
    pub adam: Adam,
    pub progress: Progress,
    envs: Vec<PackUnpackEnv>,
    /// Teachers of the imitation phase, one per environment (built lazily).
    teachers: Vec<HeuristicAgent>,
    rng: ChaCha8Rng,
    ws: Workspace,
    obs: Vec<f32>,
    samples: Vec<Sample>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    g_out: Vec<f32>,
    grad: Vec<f32>,
    probs: Vec<f32>,
    /// Results of the episodes finished since the last call to [`Trainer::take_finished`].
    finished: Vec<EpisodeResult>,
    /// How the environments' observations become the network's inputs.
    inputs: Inputs,
}

/// The network's input layout, when it differs from the environment's observation: a network
/// that also sees derived planes ([`super::features`]; a distilled network fine-tuned here), or
/// one built for another buffer capacity.
struct Inputs {
    model_b: usize,
    derived: usize,
    /// The state's items, for a network with unpack planes.
    view: Option<Box<UnpackView>>,
    env_obs: Vec<f32>,
}

impl Inputs {
    fn of(net: &Net, env: &EnvConfig) -> Inputs {
        let derived = net.cfg.derived;
        let unpack_planes = DerivedSets::of(derived).is_some_and(|s| s.unpack > 0);
        Inputs {
            model_b: model_buffer(&net.cfg, env.dims).unwrap_or(env.buffer),
            derived,
            view: unpack_planes.then(Box::default),
            env_obs: Vec::new(),
        }
    }

    /// Writes the network's input for `env`'s state into `out` (`net.cfg.obs_len` values).
    fn observe(&mut self, env: &PackUnpackEnv, out: &mut [f32]) {
        if self.derived == 0 && self.model_b == env.config().buffer {
            env.observe(out);
            return;
        }
        self.env_obs.resize(env.obs_len(), 0.0);
        env.observe(&mut self.env_obs);
        if let Some(v) = self.view.as_mut() {
            v.fill(env.bin(), env.unpack_mask());
        }
        adapt_observation_with(
            &self.env_obs,
            env.config().dims,
            env.config().buffer,
            self.model_b,
            self.derived,
            self.view.as_deref(),
            out,
        );
    }
}

impl Trainer {
    pub fn new(cfg: TrainConfig) -> Trainer {
        let net = Net::new(cfg.net_config(), cfg.seed);
        let adam = Adam::new(net.params.len());
        Trainer::with_state(cfg, net, adam, Progress::default())
    }

    /// A trainer resuming from saved parameters, optimizer and counters. The environments start
    /// fresh episodes from `progress.next_seq`.
    pub fn with_state(cfg: TrainConfig, net: Net, adam: Adam, mut progress: Progress) -> Trainer {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x005e_ed0f_70a1);
        if let Ok(pos) = progress.rng_word_pos.parse::<u128>() {
            rng.set_word_pos(pos);
        }
        let mut envs = Vec::with_capacity(cfg.n_envs);
        for _ in 0..cfg.n_envs {
            let mut env = PackUnpackEnv::new(cfg.env);
            env.reset(train_sequence(&cfg, progress.next_seq));
            progress.next_seq += 1;
            envs.push(env);
        }
        let n = net.params.len();
        let inputs = Inputs::of(&net, &cfg.env);
        Trainer {
            cfg,
            net,
            adam,
            progress,
            envs,
            teachers: Vec::new(),
            rng,
            ws: Workspace::new(),
            obs: Vec::new(),
            samples: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
            g_out: Vec::new(),
            grad: vec![0.0; n],
            probs: Vec::new(),
            finished: Vec::new(),
            inputs,
        }
    }

    /// The learning rate at the current step (linear decay to `lr_final`).
    pub fn lr(&self) -> f32 {
        let f =
            (self.progress.env_steps as f64 / self.cfg.total_steps.max(1) as f64).min(1.0) as f32;
        self.cfg.lr + (self.cfg.lr_final - self.cfg.lr) * f
    }

    /// Episodes finished since the last call.
    pub fn take_finished(&mut self) -> Vec<EpisodeResult> {
        std::mem::take(&mut self.finished)
    }

    /// Whether the next update belongs to the imitation phase.
    pub fn imitating(&self) -> bool {
        self.progress.env_steps < self.cfg.imitate_steps
    }

    /// One rollout of `n_steps` per environment and one gradient step: imitation while
    /// [`Trainer::imitating`], A2C after.
    pub fn update(&mut self) -> UpdateStats {
        if self.imitating() {
            self.imitate_update()
        } else {
            self.a2c_update()
        }
    }

    fn ensure_teachers(&mut self) {
        if self.teachers.len() == self.envs.len() {
            return;
        }
        self.teachers.clear();
        for (e, env) in self.envs.iter().enumerate() {
            let kind = sequence_kind(&self.cfg, env_seq_index(&self.progress, self.envs.len(), e));
            let mut t = teacher_for(&self.cfg, kind);
            t.reset(env);
            self.teachers.push(t);
        }
    }

    /// Behaviour cloning: the teacher acts; each sample's actor term is the cross-entropy of the
    /// teacher's action (advantage fixed at 1) and its critic term the n-step return. Where both
    /// branches were valid and the teacher packed, an extra critic-only sample pulls the unpack
    /// value `margin` below the return, so that arg-max branch selection follows the teacher.
    fn imitate_update(&mut self) -> UpdateStats {
        self.ensure_teachers();
        let cfg = self.cfg.clone();
        let ncfg = self.net.cfg.clone();
        let space = cfg.space();
        let d = cfg.env.dims;
        let (ne, ns, ol) = (cfg.n_envs, cfg.n_steps, ncfg.obs_len);
        self.obs.resize(ns * ne * ol, 0.0);
        self.samples.clear();
        self.rewards.clear();
        self.dones.clear();
        let mut valid_row = vec![true; ns * ne];
        // (row, the unpack mask) of rows that also get a critic-only unpack sample.
        let mut both: Vec<(usize, crate::world::heightmap::CellMask)> = Vec::new();
        for t in 0..ns {
            for e in 0..ne {
                let i = t * ne + e;
                let env = &mut self.envs[e];
                self.inputs
                    .observe(env, &mut self.obs[i * ol..(i + 1) * ol]);
                let act = if env.is_done() {
                    None
                } else {
                    self.teachers[e].act(env)
                };
                let Some(a) = act else {
                    valid_row[i] = false;
                    self.samples.push(dummy_sample());
                    self.rewards.push(0.0);
                    self.dones.push(true);
                    self.finished.push(env.result());
                    self.progress.episodes += 1;
                    let k = self.progress.next_seq;
                    env.reset(train_sequence(&cfg, k));
                    self.progress.next_seq += 1;
                    self.teachers[e] = teacher_for(&cfg, sequence_kind(&cfg, k));
                    self.teachers[e].reset(env);
                    continue;
                };
                let (branch, bit, mask) = match a {
                    Action::Pack { x, y, o } => (
                        Branch::Pack,
                        crate::world::feasibility::action_index(o, d.index(x as usize, y as usize)),
                        *env.pack_mask(),
                    ),
                    Action::Unpack { x, y } => (
                        Branch::Unpack,
                        d.index(x as usize, y as usize),
                        *env.unpack_mask(),
                    ),
                };
                if branch == Branch::Pack && !env.unpack_mask().is_empty() {
                    both.push((i, *env.unpack_mask()));
                }
                let (r, done, started) =
                    apply(env, a, &cfg, &mut self.progress, &mut self.finished);
                self.samples.push(Sample {
                    branch,
                    action: space.logit(branch, bit),
                    ret: 0.0,
                    adv: 1.0,
                    mask,
                });
                if let Some(k) = started {
                    self.teachers[e] = teacher_for(&cfg, sequence_kind(&cfg, k));
                    self.teachers[e].reset(env);
                }
                self.rewards.push(r);
                self.dones.push(done);
            }
        }
        let boot = self.bootstrap_values();
        self.fill_returns(&boot, &valid_row);
        let mut x = Vec::with_capacity(self.obs.len());
        let mut samples = Vec::with_capacity(self.samples.len() + both.len());
        for (i, s) in self.samples.iter().enumerate() {
            if valid_row[i] {
                x.extend_from_slice(&self.obs[i * ol..(i + 1) * ol]);
                samples.push(s.clone());
            }
        }
        for (i, umask) in &both {
            x.extend_from_slice(&self.obs[i * ol..(i + 1) * ol]);
            samples.push(Sample {
                branch: Branch::Unpack,
                action: umask.first().unwrap_or(0),
                ret: self.samples[*i].ret - IMITATION_BRANCH_MARGIN,
                adv: 0.0,
                mask: *umask,
            });
        }
        let coefs = LossCoefs {
            entropy: 0.0,
            ..cfg.coefs
        };
        self.gradient_step(&x, samples, coefs, false)
    }

    /// Values of the states after a rollout, for bootstrapping (the higher valid branch).
    fn bootstrap_values(&mut self) -> Vec<f32> {
        let ncfg = self.net.cfg.clone();
        let head = ncfg.head();
        let (ne, ol) = (self.cfg.n_envs, ncfg.obs_len);
        let mut boot = vec![0.0f32; ne];
        let mut last = vec![0.0f32; ne * ol];
        for (e, env) in self.envs.iter().enumerate() {
            self.inputs.observe(env, &mut last[e * ol..(e + 1) * ol]);
        }
        let out = super::net::forward(&ncfg, &self.net.params, &last, ne, &mut self.ws);
        for (e, env) in self.envs.iter().enumerate() {
            let row = &out[e * head.width..(e + 1) * head.width];
            let b = choose_branch(
                !env.pack_mask().is_empty(),
                !env.unpack_mask().is_empty(),
                row[head.pack_value],
                row[head.unpack_value],
            );
            boot[e] = match b {
                Some(Branch::Pack) => row[head.pack_value],
                Some(Branch::Unpack) => row[head.unpack_value],
                None => 0.0,
            };
        }
        boot
    }

    /// n-step returns of the rollout rows (step-major), cut at episode ends.
    fn fill_returns(&mut self, boot: &[f32], valid_row: &[bool]) {
        let ne = self.cfg.n_envs;
        let ns = self.cfg.n_steps;
        for (e, &b) in boot.iter().enumerate() {
            let mut ret = b;
            for t in (0..ns).rev() {
                let i = t * ne + e;
                if self.dones[i] {
                    ret = 0.0;
                }
                ret = self.rewards[i] + self.cfg.gamma * ret;
                if !valid_row[i] {
                    ret = 0.0;
                }
                self.samples[i].ret = ret;
            }
        }
    }

    /// One A2C rollout of `n_steps` per environment and one gradient step.
    fn a2c_update(&mut self) -> UpdateStats {
        let cfg = self.cfg.clone();
        let ncfg = self.net.cfg.clone();
        let head = ncfg.head();
        let space = cfg.space();
        let (ne, ns, ol) = (cfg.n_envs, cfg.n_steps, ncfg.obs_len);
        // Rows are step-major: row t·ne + e.
        self.obs.resize(ns * ne * ol, 0.0);
        self.samples.clear();
        self.rewards.clear();
        self.dones.clear();
        let mut valid_row = vec![true; ns * ne];
        for t in 0..ns {
            let rows = &mut self.obs[t * ne * ol..(t + 1) * ne * ol];
            for (e, env) in self.envs.iter().enumerate() {
                self.inputs.observe(env, &mut rows[e * ol..(e + 1) * ol]);
            }
            let out = super::net::forward(&ncfg, &self.net.params, rows, ne, &mut self.ws).to_vec();
            for e in 0..ne {
                let env = &mut self.envs[e];
                let row = &out[e * head.width..(e + 1) * head.width];
                let pv = !env.pack_mask().is_empty();
                let uv = !env.unpack_mask().is_empty();
                let mut branch =
                    choose_branch(pv, uv, row[head.pack_value], row[head.unpack_value]);
                if pv && uv && self.rng.random::<f32>() < cfg.branch_eps {
                    branch = branch.map(|b| match b {
                        Branch::Pack => Branch::Unpack,
                        Branch::Unpack => Branch::Pack,
                    });
                }
                let Some(branch) = branch else {
                    // A state with nothing to do: end it and start the next sequence.
                    valid_row[t * ne + e] = false;
                    self.samples.push(dummy_sample());
                    self.rewards.push(0.0);
                    self.dones.push(true);
                    self.finished.push(env.result());
                    self.progress.episodes += 1;
                    env.reset(train_sequence(&cfg, self.progress.next_seq));
                    self.progress.next_seq += 1;
                    continue;
                };
                let (range, mask) = match branch {
                    Branch::Pack => (head.pack.clone(), *env.pack_mask()),
                    Branch::Unpack => (head.unpack.clone(), *env.unpack_mask()),
                };
                let logits = &row[range];
                self.probs.resize(logits.len(), 0.0);
                masked_softmax(logits, &space, branch, &mask, &mut self.probs);
                let action = sample_index(&self.probs, &mut self.rng);
                let bit = space.bit(branch, action);
                let a = match branch {
                    Branch::Pack => crate::mdp::pack_action_of_bit(cfg.env.dims, bit),
                    Branch::Unpack => crate::mdp::unpack_action_of_bit(cfg.env.dims, bit),
                };
                let (r, done, _) = apply(env, a, &cfg, &mut self.progress, &mut self.finished);
                self.samples.push(Sample {
                    branch,
                    action,
                    ret: 0.0,
                    adv: 0.0,
                    mask,
                });
                self.rewards.push(r);
                self.dones.push(done);
            }
        }
        let boot = self.bootstrap_values();
        self.fill_returns(&boot, &valid_row);
        // Keep only the rows that are real samples.
        let mut x = Vec::with_capacity(self.obs.len());
        let mut samples = Vec::with_capacity(self.samples.len());
        for (i, s) in self.samples.iter().enumerate() {
            if valid_row[i] {
                x.extend_from_slice(&self.obs[i * ol..(i + 1) * ol]);
                samples.push(s.clone());
            }
        }
        self.gradient_step(&x, samples, cfg.coefs, true)
    }

    /// Forward on the kept rows, the two-branch loss, backward and one Adam step. With
    /// `advantage`, each sample's advantage is its return minus its branch's value; otherwise
    /// the samples' advantages are used as given.
    fn gradient_step(
        &mut self,
        x: &[f32],
        mut samples: Vec<Sample>,
        coefs: LossCoefs,
        advantage: bool,
    ) -> UpdateStats {
        let ncfg = self.net.cfg.clone();
        let head = ncfg.head();
        let space = self.cfg.space();
        let n = samples.len();
        let lr = self.lr();
        if n == 0 {
            self.progress.updates += 1;
            self.progress.rng_word_pos = self.rng.get_word_pos().to_string();
            return UpdateStats {
                lr,
                ..Default::default()
            };
        }
        let out = super::net::forward(&ncfg, &self.net.params, x, n, &mut self.ws).to_vec();
        if advantage {
            for (i, s) in samples.iter_mut().enumerate() {
                let v = match s.branch {
                    Branch::Pack => out[i * head.width + head.pack_value],
                    Branch::Unpack => out[i * head.width + head.unpack_value],
                };
                s.adv = s.ret - v;
            }
        }
        self.g_out.resize(out.len(), 0.0);
        let loss = a2c_loss(
            &head,
            &space,
            coefs,
            &out,
            &samples,
            &mut self.g_out,
            &mut self.probs,
        );
        self.grad.fill(0.0);
        backward(
            &ncfg,
            &self.net.params,
            &mut self.ws,
            &self.g_out,
            &mut self.grad,
        );
        let grad_norm = self.adam.step(
            &mut self.net.params,
            &mut self.grad,
            lr,
            self.cfg.max_grad_norm,
        );
        self.progress.updates += 1;
        self.progress.rng_word_pos = self.rng.get_word_pos().to_string();
        let pack_samples = samples.iter().filter(|s| s.branch == Branch::Pack).count();
        UpdateStats {
            loss,
            grad_norm,
            lr,
            pack_samples,
            unpack_samples: n - pack_samples,
        }
    }

    /// Greedy (arg-max) evaluation of the current network on `seqs`.
    pub fn evaluate(&self, seqs: &[Sequence]) -> Summary {
        evaluate_net(&self.net, self.cfg.env, seqs)
    }
}

/// Applies `a` to `env` and counts it; at the episode's end records the result and starts the
/// next training sequence on `env`. Returns the reward (the final utilization at the end under
/// [`RewardKind::FinalVolume`]), whether the episode ended, and the index of the sequence
/// started if one was.
fn apply(
    env: &mut PackUnpackEnv,
    a: Action,
    cfg: &TrainConfig,
    progress: &mut Progress,
    finished: &mut Vec<EpisodeResult>,
) -> (f32, bool, Option<u64>) {
    let (mut r, done) = match env.step(a) {
        Ok(o) => (o.reward, o.done),
        Err(err) => {
            log::warn!("training env refused {a:?}: {err}");
            progress.refused += 1;
            (0.0, true)
        }
    };
    progress.env_steps += 1;
    if !done {
        return (r, false, None);
    }
    let res = env.result();
    if cfg.env.reward == RewardKind::FinalVolume {
        r = res.uti as f32;
    }
    finished.push(res);
    progress.episodes += 1;
    let k = progress.next_seq;
    env.reset(train_sequence(cfg, k));
    progress.next_seq += 1;
    (r, true, Some(k))
}

fn dummy_sample() -> Sample {
    Sample {
        branch: Branch::Pack,
        action: 0,
        ret: 0.0,
        adv: 0.0,
        mask: crate::world::heightmap::CellMask::new(),
    }
}

/// How far below the teacher's return the imitation phase pulls the value of the branch the
/// teacher did not take.
pub const IMITATION_BRANCH_MARGIN: f32 = 0.05;

/// The distribution of training sequence `k`.
pub fn sequence_kind(cfg: &TrainConfig, k: u64) -> DatasetKind {
    if cfg.mix.is_empty() {
        cfg.dataset
    } else {
        cfg.mix[(k % cfg.mix.len() as u64) as usize]
    }
}

/// Index of the training sequence environment `e` is on when the trainer starts or resumes
/// (environment `e` took sequence `next_seq − n_envs + e`).
fn env_seq_index(p: &Progress, n_envs: usize, e: usize) -> u64 {
    p.next_seq.saturating_sub(n_envs as u64) + e as u64
}

/// The heuristic that does best with greedy unpacking at B = 12 on each distribution
/// (`cell eval --unpack greedy --buffer 12`): HM on DATA-1, Floor Building on DATA-2, EMS on
/// DATA-3 and RS.
pub fn default_teacher(kind: DatasetKind) -> &'static str {
    match kind {
        DatasetKind::Data1 => "hm",
        DatasetKind::Data2 => "floor",
        DatasetKind::Data3 | DatasetKind::Rs => "ems",
    }
}

/// The imitation teacher of a sequence of `kind`: the configured (or default) heuristic with
/// greedy unpacking.
pub fn teacher_for(cfg: &TrainConfig, kind: DatasetKind) -> HeuristicAgent {
    let name = cfg.teacher.as_deref().unwrap_or(default_teacher(kind));
    let policy = crate::heuristics::by_name(name, cfg.seed, kind.min_side())
        .or_else(|| crate::heuristics::by_name(default_teacher(kind), cfg.seed, kind.min_side()))
        .unwrap_or_else(|| Box::new(crate::heuristics::FirstFit));
    HeuristicAgent::new(policy, UnpackRule::Greedy, cfg.seed)
}

/// Training sequence `k` of a run.
pub fn train_sequence(cfg: &TrainConfig, k: u64) -> Sequence {
    let kind = sequence_kind(cfg, k);
    dataset::generate(
        kind,
        cfg.env.dims,
        TRAIN_SEED_BASE
            .wrapping_add(cfg.seed.wrapping_shl(32))
            .wrapping_add(k),
    )
}

/// The held-back evaluation sequences used while training.
pub fn held_out(kind: DatasetKind, env: &EnvConfig, n: usize) -> Vec<Sequence> {
    dataset::generate_many(kind, env.dims, HELD_OUT_SEED, n)
}

/// Arg-max evaluation of `net` (run natively) on `seqs`, one episode after another.
pub fn evaluate_net(net: &Net, env_cfg: EnvConfig, seqs: &[Sequence]) -> Summary {
    let mut agent = match PunAgent::native(net.clone(), env_cfg.dims, env_cfg.rotation) {
        Ok(a) => a,
        Err(e) => {
            log::error!("cannot evaluate: {e}");
            return Summary::default();
        }
    };
    let mut env = PackUnpackEnv::new(env_cfg);
    let results: Vec<EpisodeResult> = seqs
        .iter()
        .map(|s| {
            env.reset(s.clone());
            run_episode(&mut env, &mut agent)
        })
        .collect();
    Summary::of(&results)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::dataset::DatasetKind;

    /// A network that reads derived planes (placement and unpack planes, with random weights so
    /// its critics depend on them) trains on the same inputs the agent plays it on: at every
    /// state of a few episodes, the trainer's input gives the agent's critic values.
    #[test]
    fn a_network_with_derived_planes_trains_on_the_agents_inputs() {
        let env = EnvConfig {
            reward: RewardKind::FinalVolume,
            unpack_when_stuck: true,
            heuristic_masks: false,
            ..EnvConfig::dataset(DatasetKind::Data2, 4)
        };
        let mut cfg = TrainConfig::new(DatasetKind::Data2, env, 3, 2_000);
        cfg.hidden = [32, 32, 32, 32, 32];
        cfg.gamma = 1.0;
        let derived = DerivedSets {
            orientations: 1,
            unpack: 1,
        }
        .len();
        let mut ncfg = cfg.net_config();
        ncfg.derived = derived;
        ncfg.obs_len += derived * env.dims.cells();
        let net = Net::new(ncfg.clone(), 5);
        let adam = Adam::new(net.params.len());
        let mut t = Trainer::with_state(cfg.clone(), net, adam, Progress::default());
        let mut agent = PunAgent::native(t.net.clone(), env.dims, false).expect("agent");
        let mut input = vec![0.0; ncfg.obs_len];
        let mut ws = Workspace::new();
        let head = ncfg.head();
        let (mut states, mut with_unpacks) = (0, 0);
        for seq in held_out(DatasetKind::Data2, &env, 3) {
            let mut e = PackUnpackEnv::new(env);
            e.reset(seq);
            while let Some(d) = agent.decide(&e).expect("decide") {
                t.inputs.observe(&e, &mut input);
                let out = t.net.forward(&input, 1, &mut ws);
                assert_eq!(out[head.pack_value], d.pack_value);
                assert_eq!(out[head.unpack_value], d.unpack_value);
                states += 1;
                with_unpacks += usize::from(!e.unpack_mask().is_empty());
                if e.step(d.action).map_or(true, |o| o.done) {
                    break;
                }
            }
        }
        assert!(
            states > 30 && with_unpacks > 0,
            "{states} states, {with_unpacks} with unpacks"
        );
        // And it trains: updates move the parameters and never take a masked action.
        let before = t.net.params.clone();
        while t.progress.env_steps < cfg.total_steps {
            t.update();
        }
        assert_eq!(t.progress.refused, 0);
        assert_ne!(t.net.params, before);
    }
}
