"""vbpr_torch's PyTorch modules against its numpy twin (which tests/export.rs checks against
vbpr's own forward): each kind of file `vbpr export` writes, built here with random weights in
the same layout, loads with `vbpr_torch.load` and computes what `numpy_forward` computes.

Runs where torch is installed; the test venv has none (PyPI's Linux wheel brings ~2.5 GB of CUDA
libraries), so there it is skipped and .ci/run says so.
"""
import importlib.util
import json
import os
import struct
import sys
import tempfile
import unittest

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import vbpr_torch  # noqa: E402

HAS_TORCH = importlib.util.find_spec("torch") is not None


def write_safetensors(path, tensors, meta):
    """safetensors as `vbpr export` writes it: u64 header length, JSON header, f32 data."""
    header, data = {}, b""
    for name, value in tensors.items():
        raw = np.ascontiguousarray(value, dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(value.shape),
                        "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    header["__metadata__"] = {k: str(v) for k, v in meta.items()}
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + data)


def linears(rng, prefix, dims):
    out = {}
    for i, (a, b) in enumerate(zip(dims, dims[1:])):
        out[f"{prefix}.{i}.weight"] = rng.normal(0, 1 / np.sqrt(a), (b, a))
        out[f"{prefix}.{i}.bias"] = rng.normal(0, 0.1, b)
    return out


@unittest.skipUnless(HAS_TORCH, "torch is not installed")
class TorchModulesMatchNumpy(unittest.TestCase):
    def check(self, tensors, meta, x):
        import torch
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "m.safetensors")
            write_safetensors(path, tensors, meta)
            want = vbpr_torch.numpy_forward(path, x)
            with torch.no_grad():
                got = vbpr_torch.load(path)(torch.tensor(x, dtype=torch.float32)).numpy()
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)

    def test_state_encoders_both_architectures(self):
        rng = np.random.default_rng(0)
        for arch, dims in [("td3bc", [5, 8, 8, 6]), ("rlkit", [5, 8, 6])]:
            t = linears(rng, "net", dims)
            t["state_mean"], t["state_std"] = rng.normal(size=5), rng.uniform(0.5, 2, 5)
            self.check(t, {"kind": "state_encoder", "architecture": arch},
                       rng.normal(size=(4, 5)))

    def test_state_policy_takes_tanh_of_the_first_action_dim_outputs(self):
        rng = np.random.default_rng(1)
        t = linears(rng, "layers", [5, 8, 6])
        t["state_mean"], t["state_std"] = rng.normal(size=5), rng.uniform(0.5, 2, 5)
        self.check(t, {"kind": "state_policy", "action_dim": 3}, rng.normal(size=(4, 5)))

    def test_pixel_encoder(self):
        rng = np.random.default_rng(2)
        c, k, size, feat = 3, 4, 16, 6
        t = {}
        for i in range(4):
            t[f"convs.{i}.weight"] = rng.normal(0, 0.3, (k, c if i == 0 else k, 3, 3))
            t[f"convs.{i}.bias"] = rng.normal(0, 0.1, k)
        side = (size - 3) // 2 + 1 - 6
        t["trunk.weight"] = rng.normal(0, 0.3, (feat, k * side * side))
        t["trunk.bias"] = rng.normal(0, 0.1, feat)
        t["norm.weight"], t["norm.bias"] = rng.uniform(0.5, 1.5, feat), rng.normal(0, 0.1, feat)
        meta = {"kind": "pixel_encoder", "in_channels": c, "conv_channels": k,
                "feature_dim": feat, "image_size": size, "layer_norm_eps": 1e-5}
        self.check(t, meta, rng.integers(0, 256, (2, c, size, size)).astype(np.float64))


if __name__ == "__main__":
    unittest.main()
