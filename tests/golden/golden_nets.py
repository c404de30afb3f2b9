"""Small float64 MLPs shared by the golden-value scripts: weights (d_in, d_out) as burn's Linear
stores them, ReLU between layers, none after the last."""
import numpy as np


def linear(rng, d_in, d_out):
    return dict(w=rng.uniform(-0.5, 0.5, (d_in, d_out)), b=rng.uniform(-0.1, 0.1, d_out))


def mlp_params(rng, dims):
    return [linear(rng, a, b) for a, b in zip(dims[:-1], dims[1:])]


def mlp(layers, x):
    for i, l in enumerate(layers):
        x = x @ l["w"] + l["b"]
        if i < len(layers) - 1:
            x = np.maximum(x, 0)
    return x


def fd(f, arr, eps=1e-6):
    """float64 central differences of the scalar f() with respect to every entry of arr
    (perturbed in place and restored)."""
    g = np.zeros_like(arr)
    for idx in np.ndindex(arr.shape):
        old = arr[idx]
        arr[idx] = old + eps
        up = f()
        arr[idx] = old - eps
        down = f()
        arr[idx] = old
        g[idx] = (up - down) / (2 * eps)
    return g
