#!/usr/bin/env python3
"""Golden values for the inverse model on state (src/objective/inverse_state.rs), computed with
numpy on small random weights: the state encoder (3 x Linear, ReLU after each, the last too) on
s and on s', the head (3 x Linear, ReLU between, tanh on the output) on [phi(s), phi(s')],
loss = mean over the batch of the Euclidean distance ||a - a_hat||; float64 central differences
of the loss (the encoder's first and last layers, which both halves of the pair reach, and the
head's first).

Usage: inverse_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, H, F, A = 6, 5, 7, 4, 3


def case(rng):
    enc = mlp_params(rng, [S, H, H, F])
    head = mlp_params(rng, [2 * F, H, H, A])
    state, next_state = rng.randn(B, S), rng.randn(B, S)
    action = rng.uniform(-1, 1, (B, A))

    def loss():
        z = np.concatenate([np.maximum(mlp(enc, state), 0), np.maximum(mlp(enc, next_state), 0)], 1)
        a_hat = np.tanh(mlp(head, z))
        return np.sqrt(((action - a_hat) ** 2).sum(1)).mean()

    grads = dict(encoder_w0=fd(loss, enc[0]["w"]), encoder_w2=fd(loss, enc[2]["w"]),
                 head_w0=fd(loss, head[0]["w"]))
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(encoder=tl(enc), head=tl(head), state=state.tolist(),
                next_state=next_state.tolist(), action=action.tolist(),
                expected=dict(loss=float(loss())),
                gradients={k: v.tolist() for k, v in grads.items()})


def main(out):
    rng = np.random.RandomState(59)
    with open(out, "w") as f:
        json.dump([case(rng), case(rng)], f)
    print(f"inverse-state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
