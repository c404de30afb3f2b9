#!/usr/bin/env python3
"""Golden values for BPR on state (src/objective/bpr_state.rs), computed with numpy from the
written-down maths of the BPR authors' code on small random weights, for both of their encoders:
TD3_BC_pretrain.py's ("td3bc": 3 x Linear with ReLU after each, the last too; predictor 3 x
Linear) and the CQL/EDAC code's rlkit Mlp ("rlkit": 2 x Linear with ReLU between, a linear output;
predictor 4 x Linear), each predictor with ReLU between its layers and tanh on the output, loss = mean over batch and components of (y/max(|y|, 1e-12) - a/max(|a|, 1e-12))^2
(torch's F.normalize then F.mse_loss); one action row is zero (its normalised target is the zero
vector); and float64 central differences of the loss.

Usage: bpr_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, H, F, A = 6, 5, 7, 4, 3


def normalize(x):
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def case(rng, arch):
    rlkit = arch == "rlkit"
    enc = mlp_params(rng, [S, H, F] if rlkit else [S, H, H, F])
    pred = mlp_params(rng, [F, H, H, H, A] if rlkit else [F, H, H, A])
    state = rng.randn(B, S)
    action = rng.uniform(-1, 1, (B, A))
    action[2] = 0.0

    def loss():
        z = mlp(enc, state) if rlkit else np.maximum(mlp(enc, state), 0)
        y = np.tanh(mlp(pred, z))
        return ((normalize(y) - normalize(action)) ** 2).mean()

    grads = dict(encoder_w0=fd(loss, enc[0]["w"]), encoder_wlast=fd(loss, enc[-1]["w"]),
                 predictor_w2=fd(loss, pred[2]["w"]))
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(arch=arch, encoder=tl(enc), predictor=tl(pred), state=state.tolist(), action=action.tolist(),
                expected=dict(loss=float(loss())),
                gradients={k: v.tolist() for k, v in grads.items()})


def main(out):
    rng = np.random.RandomState(47)
    with open(out, "w") as f:
        json.dump([case(rng, "td3bc"), case(rng, "td3bc"), case(rng, "rlkit")], f)
    print(f"BPR state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
