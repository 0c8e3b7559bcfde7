#!/usr/bin/env python3
"""Checks `aim expert export --sb3` against stable-baselines3 itself (run by hand, not in CI).

    target/sb3-venv/bin/python scripts/sb3-check-export.py EXPERT.safetensors EXPORT.zip

EXPERT.safetensors is an aim expert file (an MLP with a linear mean); EXPORT.zip what
`aim expert export --env ID --expert EXPERT.safetensors --sb3 EXPORT.zip` wrote. The expert's
MLP is evaluated here in numpy, from the safetensors file alone, and compared with
`PPO.load(EXPORT.zip).predict(obs, deterministic=True)` and the policy's Gaussian on random
observations. Needs stable-baselines3 and torch (scripts/sb3-fixtures.sh makes such a venv).
Exits 1 on a difference above 1e-5.
"""
import json
import struct
import sys

import numpy as np
import torch
from stable_baselines3 import PPO


def read_safetensors(path):
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    body = raw[8 + n :]
    tensors = {}
    for name, t in header.items():
        assert t["dtype"] == "F32", (name, t["dtype"])
        a, b = t["data_offsets"]
        tensors[name] = np.frombuffer(body[a:b], dtype="<f4").reshape(t["shape"])
    return tensors, meta


def main():
    expert_path, zip_path = sys.argv[1], sys.argv[2]
    tensors, meta = read_safetensors(expert_path)
    info = json.loads(meta["meta"])
    act = {"relu": lambda x: np.maximum(x, 0.0), "tanh": np.tanh}[info.get("activation", "relu")]
    assert info.get("mean_output", "tanh") == "linear", "export takes linear-mean experts"
    layers = sorted({int(k[1:].split(".")[0]) for k in tensors if k.startswith("l") and k[1].isdigit()})
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, size=(200, info["obs_dim"])).astype(np.float32)
    obs[:20] *= 3.0  # some means beyond the bounds: the clip is exercised
    x = obs.astype(np.float64)
    for i in layers:
        x = x @ tensors[f"l{i}.weight"].T.astype(np.float64) + tensors[f"l{i}.bias"]
        if i != layers[-1]:
            x = act(x)
    mean = x
    ours = np.clip(mean, -1.0, 1.0)

    model = PPO.load(zip_path, device="cpu")
    theirs, _ = model.predict(obs, deterministic=True)
    with torch.no_grad():
        dist = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0])
        sb3_mean = dist.distribution.mean.numpy()
        sb3_log_std = model.policy.log_std.numpy()
    d_action = float(np.abs(theirs - ours).max())
    d_mean = float(np.abs(sb3_mean - mean).max())
    d_log_std = float(np.abs(sb3_log_std - tensors["log_std"]).max())
    clipped = int((np.abs(mean) > 1.0).any(axis=1).sum())
    print(json.dumps({"cases": len(obs), "clipped": clipped, "max_action_diff": d_action, "max_mean_diff": d_mean, "max_log_std_diff": d_log_std,
                      "sb3_class": type(model.policy).__name__, "net_arch": str(model.policy.net_arch), "activation": str(model.policy.activation_fn)}))
    sys.exit(0 if max(d_action, d_mean, d_log_std) <= 1e-5 else 1)


if __name__ == "__main__":
    main()
