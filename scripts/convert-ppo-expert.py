#!/usr/bin/env python3
"""Convert MetaDrive's PPO expert weights (.npz, from metadrive-simulator 0.4.3) to safetensors.

Usage: scripts/convert-ppo-expert.py IN.npz OUT.safetensors   (needs numpy only)
The result is committed at crates/aim-envs/assets/metadrive_ppo_expert.safetensors.
"""
import json, struct, sys
import numpy as np

src, dst = sys.argv[1], sys.argv[2]
d = np.load(src)
header, blobs, off = {}, [], 0
for key in sorted(d.files):
    name = key.removeprefix("default_policy/").replace("/", ".")
    a = np.ascontiguousarray(d[key].astype("<f4"))
    b = a.tobytes()
    header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(b)]}
    off += len(b)
    blobs.append(b)
header["__metadata__"] = {
    "source": "metadrive-simulator 0.4.3 metadrive/examples/ppo_expert/expert_weights.npz (Apache-2.0)",
    "converted_from": "metadrive_ppo_expert_weights.npz, float32, kernels [in, out]",
}
h = json.dumps(header, separators=(",", ":")).encode()
h += b" " * ((8 - len(h) % 8) % 8)
with open(dst, "wb") as f:
    f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))
