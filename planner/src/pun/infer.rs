//! PUN inference through tract: one optimized plan per model and one reusable state, so a
//! decision costs one `run` (tract allocates a bounded, constant amount per run).

use std::sync::Arc;

use tract_onnx::prelude::*;

use super::net::NetConfig;
use super::onnx;
use super::qops;

/// Which integer kernels an int8 model's products run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Int8Path {
    /// The fused u8 × i8 ops of [`qops`] in place of our export's int8 chains (the default).
    Fused,
    /// tract's own `MatMulInteger` / `ConvInteger` kernels (for the benchmark's comparison).
    Tract,
}

/// Errors of loading or running a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read model {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("model has no PUN configuration in its metadata (not exported by planner::pun)")]
    NoConfig,
    #[error("tract cannot load or run the model: {0}")]
    Tract(String),
    #[error("observation has {got} values, the model expects {want}")]
    ObsLen { got: usize, want: usize },
    #[error("model output {name} has {got} values, expected {want}")]
    Output {
        name: &'static str,
        got: usize,
        want: usize,
    },
}

fn tract_err(e: impl std::fmt::Display) -> ModelError {
    ModelError::Tract(format!("{e:#}"))
}

/// The four head outputs of one observation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HeadOutputs {
    pub pack_logits: Vec<f32>,
    pub pack_value: f32,
    pub unpack_logits: Vec<f32>,
    pub unpack_value: f32,
}

/// A PUN model (f32 or int8) loaded into tract.
pub struct TractNet {
    cfg: NetConfig,
    plan: Arc<TypedSimplePlan>,
    state: TypedSimpleState,
    out: HeadOutputs,
    quantized: bool,
}

impl std::fmt::Debug for TractNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TractNet")
            .field("cfg", &self.cfg)
            .field("quantized", &self.quantized)
            .finish()
    }
}

impl TractNet {
    /// Loads, optimizes and plans an exported model.
    pub fn from_bytes(bytes: &[u8]) -> Result<TractNet, ModelError> {
        TractNet::from_bytes_with(bytes, Int8Path::Fused)
    }

    /// Loads a model with the int8 products on `path` (f32 models are the same either way).
    pub fn from_bytes_with(bytes: &[u8], path: Int8Path) -> Result<TractNet, ModelError> {
        let cfg = onnx::config_of(bytes).ok_or(ModelError::NoConfig)?;
        let typed = optimized_model_with(bytes, path)?;
        let quantized = typed.nodes().iter().any(|n| {
            n.op_is::<qops::PunQDense>()
                || n.op_is::<qops::PunQConv>()
                || n.outputs
                    .iter()
                    .any(|o| o.fact.datum_type == i32::datum_type())
        });
        let plan = typed.into_runnable().map_err(tract_err)?;
        let state = TypedSimpleState::new(&plan).map_err(tract_err)?;
        Ok(TractNet {
            out: HeadOutputs {
                pack_logits: vec![0.0; cfg.pack_actions],
                unpack_logits: vec![0.0; cfg.unpack_actions],
                ..Default::default()
            },
            cfg,
            plan,
            state,
            quantized,
        })
    }

    pub fn from_path(path: &std::path::Path) -> Result<TractNet, ModelError> {
        let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        TractNet::from_bytes(&bytes)
    }

    pub fn config(&self) -> &NetConfig {
        &self.cfg
    }

    /// Whether the optimized graph computes integer products (an int8 model).
    pub fn is_quantized(&self) -> bool {
        self.quantized
    }

    /// Runs one observation; the outputs stay valid until the next call.
    pub fn run(&mut self, obs: &[f32]) -> Result<&HeadOutputs, ModelError> {
        if obs.len() != self.cfg.obs_len {
            return Err(ModelError::ObsLen {
                got: obs.len(),
                want: self.cfg.obs_len,
            });
        }
        let input = Tensor::from_shape(&[1, obs.len()], obs).map_err(tract_err)?;
        let outs = self.state.run(tvec![input.into()]).map_err(tract_err)?;
        let want = [self.cfg.pack_actions, 1, self.cfg.unpack_actions, 1];
        for (k, t) in outs.iter().enumerate().take(4) {
            let view = t.try_as_plain_ram().map_err(tract_err)?;
            let s = view.as_slice::<f32>().map_err(tract_err)?;
            if s.len() != want[k] {
                return Err(ModelError::Output {
                    name: onnx::OUTPUTS[k],
                    got: s.len(),
                    want: want[k],
                });
            }
            match k {
                0 => self.out.pack_logits.copy_from_slice(s),
                1 => self.out.pack_value = s[0],
                2 => self.out.unpack_logits.copy_from_slice(s),
                _ => self.out.unpack_value = s[0],
            }
        }
        if outs.len() < 4 {
            return Err(ModelError::Tract(format!(
                "model has {} outputs, expected 4",
                outs.len()
            )));
        }
        Ok(&self.out)
    }

    /// Times every node of the plan: `reps` runs of `obs`, each node's median wall time per run,
    /// in plan order (tract's own evaluation, one node after another). For the model card's
    /// profile of f32 against int8; not for the control loop.
    pub fn profile(&mut self, obs: &[f32], reps: usize) -> Result<Vec<NodeTime>, ModelError> {
        if obs.len() != self.cfg.obs_len {
            return Err(ModelError::ObsLen {
                got: obs.len(),
                want: self.cfg.obs_len,
            });
        }
        let n = self.plan.model().nodes().len();
        let mut samples: Vec<Vec<u64>> = vec![Vec::with_capacity(reps); n];
        let input = Tensor::from_shape(&[1, obs.len()], obs).map_err(tract_err)?;
        for _ in 0..reps.max(1) {
            let mut run_ns = vec![0u64; n];
            self.state
                .run_plan_with_eval(tvec![input.clone().into()], |ctx, st, node, inputs| {
                    let t = std::time::Instant::now();
                    let r = tract_onnx::tract_core::plan::eval(ctx, st, node, inputs);
                    run_ns[node.id] += t.elapsed().as_nanos() as u64;
                    r
                })
                .map_err(tract_err)?;
            for (k, ns) in run_ns.into_iter().enumerate() {
                samples[k].push(ns);
            }
        }
        let model = self.plan.model();
        let mut out = Vec::new();
        for &id in self.plan.order_without_consts() {
            let node = &model.nodes()[id];
            let s = &mut samples[id];
            s.sort_unstable();
            out.push(NodeTime {
                name: node.name.clone(),
                op: node.op().name().to_string(),
                info: node.op().info().map(|v| v.join("; ")).unwrap_or_default(),
                median_ns: s.get(s.len() / 2).copied().unwrap_or(0),
            });
        }
        Ok(out)
    }

    /// The plan's model (for inspection in tests and benches).
    pub fn model(&self) -> &TypedModel {
        self.plan.model()
    }
}

/// One node of a [`TractNet::profile`].
#[derive(Clone, Debug)]
pub struct NodeTime {
    pub name: String,
    pub op: String,
    /// What tract says of the op (for a matrix product: the kernel it picked).
    pub info: String,
    pub median_ns: u64,
}

/// The optimized typed model of ONNX bytes (int8 products on the fused ops).
pub fn optimized_model(bytes: &[u8]) -> Result<TypedModel, ModelError> {
    optimized_model_with(bytes, Int8Path::Fused)
}

/// The optimized typed model of ONNX bytes, the int8 products on `path`.
pub fn optimized_model_with(bytes: &[u8], path: Int8Path) -> Result<TypedModel, ModelError> {
    let onnx = qops::onnx_with_qops();
    let mut proto = onnx
        .proto_model_for_read(&mut &bytes[..])
        .map_err(tract_err)?;
    if path == Int8Path::Fused {
        if let Some(g) = proto.graph.as_mut() {
            let fused = qops::fuse_int8(g);
            if fused > 0 {
                log::debug!("int8 model: {fused} layers on the fused u8×i8 ops");
            }
        }
    }
    onnx.model_for_proto_model(&proto)
        .and_then(|m| m.into_optimized())
        .map_err(tract_err)
}

/// Names of the ops of an optimized model with their output datum types, one per node (for
/// checking that an int8 model really multiplies integers).
pub fn describe_ops(model: &TypedModel) -> Vec<(String, String)> {
    model
        .nodes()
        .iter()
        .map(|n| {
            let types: Vec<String> = n
                .outputs
                .iter()
                .map(|o| format!("{:?}", o.fact.datum_type))
                .collect();
            (n.op().name().to_string(), types.join(","))
        })
        .collect()
}
