//! Model files: arbitrary bytes as an ONNX model, through the native import, the metadata the
//! cell reads (network shape, MDP settings) and tract's loader, as `cell eval --model` and the
//! planner thread load them.
#![no_main]

use libfuzzer_sys::fuzz_target;
use planner::pun::infer::TractNet;
use planner::pun::onnx;

fuzz_target!(|data: &[u8]| {
    let _ = onnx::config_of(data);
    let _ = onnx::env_of(data);
    if let Ok(net) = onnx::import_f32(data) {
        assert_eq!(net.params.len(), net.cfg.n_params());
    }
    let _ = TractNet::from_bytes(data);
});
