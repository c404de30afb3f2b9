"""Load what `vbpr export RUN --format safetensors --out FILE` writes into PyTorch.

    import torch, vbpr_torch
    encoder = vbpr_torch.load("bpr-0.safetensors")        # PixelEncoder, StateEncoder or StatePolicy
    features = encoder(torch.zeros(1, 9, 84, 84))         # pixels 0..255 -> (1, 256)
    policy = vbpr_torch.load("td3bc-bpr-0.safetensors")
    action = policy(torch.zeros(1, 17))                   # raw state -> action in [-1, 1]

The file's metadata says which module it is (`kind`) and its sizes; the parameter names and
layouts are PyTorch's (`nn.Conv2d`, `nn.Linear`, `nn.LayerNorm`), so `load_state_dict` takes
them as they are. `numpy_forward(path, x)` computes the same forward pass with numpy alone (what
vbpr's CI checks against vbpr's own forward, without installing torch).
"""
import json
import struct

import numpy as np


def read_safetensors(path):
    """The tensors (name -> float32 array) and metadata of a safetensors file, with numpy only."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    meta = header.pop("__metadata__", {})
    tensors = {}
    for name, t in header.items():
        assert t["dtype"] == "F32", (name, t["dtype"])
        begin, end = t["data_offsets"]
        tensors[name] = np.frombuffer(data[begin:end], dtype="<f4").reshape(t["shape"])
    return tensors, meta


def _relu(x):
    return np.maximum(x, 0.0)


def _conv2d(x, w, b, stride):
    """A valid 3x3 (any k) convolution, NCHW, as torch.nn.functional.conv2d."""
    n, c, h, wd = x.shape
    o, _, k, _ = w.shape
    oh, ow = (h - k) // stride + 1, (wd - k) // stride + 1
    cols = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(2, 3))[:, :, ::stride, ::stride]
    cols = cols[:, :, :oh, :ow]
    return np.einsum("nchwij,ocij->nohw", cols, w, optimize=True) + b[None, :, None, None]


def _final_relu(meta):
    """TD3+BC's state encoder ends in a ReLU; the rlkit one (CQL's, EDAC's) is linear there."""
    return meta.get("architecture", "td3bc") == "td3bc"


def numpy_forward(path, x):
    """The exported module's forward pass on `x` (float64 numpy), from the file alone."""
    t, meta = read_safetensors(path)
    x = np.asarray(x, dtype=np.float64)
    kind = meta["kind"]
    if kind == "pixel_encoder":
        h = x / 255.0 - 0.5
        for i in range(4):
            h = _relu(_conv2d(h, t[f"convs.{i}.weight"], t[f"convs.{i}.bias"], 2 if i == 0 else 1))
        h = h.reshape(h.shape[0], -1) @ t["trunk.weight"].T + t["trunk.bias"]
        mu, var = h.mean(-1, keepdims=True), h.var(-1, keepdims=True)
        h = (h - mu) / np.sqrt(var + float(meta["layer_norm_eps"]))
        return np.tanh(h * t["norm.weight"] + t["norm.bias"])
    h = (x - t["state_mean"]) / t["state_std"]
    prefix = "net" if kind == "state_encoder" else "layers"
    count = len([k for k in t if k.startswith(prefix + ".") and k.endswith(".weight")])
    for i in range(count):
        h = h @ t[f"{prefix}.{i}.weight"].T + t[f"{prefix}.{i}.bias"]
        if i + 1 < count or (kind == "state_encoder" and _final_relu(meta)):
            h = _relu(h)
    if kind == "state_policy":
        return np.tanh(h[:, : int(meta["action_dim"])])
    return h


def _torch_modules():
    import torch
    from torch import nn

    class PixelEncoder(nn.Module):
        """vbpr's pixel encoder: x/255 - 0.5, 4 conv 3x3 (stride 2, 1, 1, 1) with ReLU, Linear,
        LayerNorm, tanh."""

        def __init__(self, in_channels, conv_channels, feature_dim, image_size, eps=1e-5):
            super().__init__()
            c = conv_channels
            self.convs = nn.ModuleList(
                [nn.Conv2d(in_channels, c, 3, stride=2)] + [nn.Conv2d(c, c, 3) for _ in range(3)]
            )
            side = (image_size - 3) // 2 + 1 - 6
            self.trunk = nn.Linear(c * side * side, feature_dim)
            self.norm = nn.LayerNorm(feature_dim, eps=eps)

        def forward(self, pixels):
            h = pixels / 255.0 - 0.5
            for conv in self.convs:
                h = torch.relu(conv(h))
            return torch.tanh(self.norm(self.trunk(h.flatten(1))))

    class StateEncoder(nn.Module):
        """vbpr's state encoder: the dataset's normaliser, then Linear layers with ReLU between
        them, and after the last for TD3+BC's architecture (not for the rlkit one)."""

        def __init__(self, dims, final_relu=True):
            super().__init__()
            self.final_relu = final_relu
            self.register_buffer("state_mean", torch.zeros(dims[0]))
            self.register_buffer("state_std", torch.ones(dims[0]))
            self.net = nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims, dims[1:])])

        def forward(self, state):
            h = (state - self.state_mean) / self.state_std
            for i, layer in enumerate(self.net):
                h = layer(h)
                if i + 1 < len(self.net) or self.final_relu:
                    h = torch.relu(h)
            return h

    class StatePolicy(nn.Module):
        """A trained state policy: normaliser, the layers with ReLU between them, tanh of the
        first action_dim outputs (the deterministic action)."""

        def __init__(self, dims, action_dim):
            super().__init__()
            self.action_dim = action_dim
            self.register_buffer("state_mean", torch.zeros(dims[0]))
            self.register_buffer("state_std", torch.ones(dims[0]))
            self.layers = nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims, dims[1:])])

        def forward(self, state):
            h = (state - self.state_mean) / self.state_std
            for i, layer in enumerate(self.layers):
                h = layer(h)
                if i + 1 < len(self.layers):
                    h = torch.relu(h)
            return torch.tanh(h[:, : self.action_dim])

    return torch, PixelEncoder, StateEncoder, StatePolicy


def load(path):
    """The module a vbpr safetensors file holds, its weights loaded."""
    torch, PixelEncoder, StateEncoder, StatePolicy = _torch_modules()
    tensors, meta = read_safetensors(path)
    kind = meta["kind"]
    if kind == "pixel_encoder":
        m = PixelEncoder(int(meta["in_channels"]), int(meta["conv_channels"]), int(meta["feature_dim"]),
                         int(meta["image_size"]), float(meta["layer_norm_eps"]))
    else:
        prefix = "net" if kind == "state_encoder" else "layers"
        count = len([k for k in tensors if k.startswith(prefix + ".") and k.endswith(".weight")])
        dims = [tensors[f"{prefix}.0.weight"].shape[1]] + [tensors[f"{prefix}.{i}.weight"].shape[0] for i in range(count)]
        m = StateEncoder(dims, _final_relu(meta)) if kind == "state_encoder" else StatePolicy(dims, int(meta["action_dim"]))
    m.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in tensors.items()})
    return m.eval()
