"""Runs an ONNX model with onnxruntime on observations from a raw f32 file.

usage: ort_run.py MODEL OBS.f32 OBS_LEN OUT.f32
Writes, per observation, pack_logits, pack_value, unpack_logits, unpack_value concatenated.
"""
import sys

import numpy as np
import onnxruntime as ort

model, obs_path, obs_len, out_path = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
obs = np.fromfile(obs_path, dtype="<f4").reshape(-1, obs_len)
sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
names = ["pack_logits", "pack_value", "unpack_logits", "unpack_value"]
rows = []
for o in obs:
    outs = sess.run(names, {"obs": o.reshape(1, obs_len)})
    rows.append(np.concatenate([x.reshape(-1) for x in outs]))
np.concatenate(rows).astype("<f4").tofile(out_path)
print(f"onnxruntime {ort.__version__}: {len(rows)} observations")
