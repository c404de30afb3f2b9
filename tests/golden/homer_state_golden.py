#!/usr/bin/env python3
"""Golden values for HOMER on state (src/objective/homer_state.rs), computed with numpy on small
random weights: the state encoder (3 x Linear, ReLU after each, the last too) on s and on s';
FiLM on the features of s conditioned on the action, gamma = 1 + a Ws + bs, beta = a Wb + bb,
x -> gamma * x + beta; the residual block x + (relu(x Wi + bi) Wo + bo) on both; scores
S = u u'^T scaled and soft-clipped as DRIML's code does, 10 tanh(S / (sqrt(d) 10)); the loss is
InfoNCE with the matching pair on the diagonal, -mean_i log softmax(S)_ii over each row. float64
central differences of the loss (the encoder's first layer, which both halves reach, FiLM's
scale and the residual block's inner layer).

Usage: homer_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, linear, mlp, mlp_params

B, S, H, F, A = 6, 5, 7, 4, 3


def case(rng):
    enc = mlp_params(rng, [S, H, H, F])
    film_scale, film_shift = linear(rng, A, F), linear(rng, A, F)
    inner, outer = linear(rng, F, F), linear(rng, F, F)
    # Larger than unit states, so the scores spread and the softmax is not flat.
    state, next_state = 3 * rng.randn(B, S), 3 * rng.randn(B, S)
    action = rng.uniform(-1, 1, (B, A))

    def residual(x):
        return x + np.maximum(x @ inner["w"] + inner["b"], 0) @ outer["w"] + outer["b"]

    def loss():
        z, z_next = np.maximum(mlp(enc, state), 0), np.maximum(mlp(enc, next_state), 0)
        gamma = 1 + action @ film_scale["w"] + film_scale["b"]
        beta = action @ film_shift["w"] + film_shift["b"]
        u, u_next = residual(gamma * z + beta), residual(z_next)
        logits = 10 * np.tanh(u @ u_next.T / (np.sqrt(F) * 10))
        logits = logits - logits.max(1, keepdims=True)
        log_softmax = logits - np.log(np.exp(logits).sum(1, keepdims=True))
        return -np.mean(np.diag(log_softmax))

    grads = dict(encoder_w0=fd(loss, enc[0]["w"]), film_scale_w=fd(loss, film_scale["w"]),
                 residual_inner_w=fd(loss, inner["w"]))
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(encoder=tl(enc), film_scale=tl([film_scale])[0], film_shift=tl([film_shift])[0],
                residual_inner=tl([inner])[0], residual_outer=tl([outer])[0],
                state=state.tolist(), next_state=next_state.tolist(), action=action.tolist(),
                expected=dict(loss=float(loss())),
                gradients={k: v.tolist() for k, v in grads.items()})


def main(out):
    rng = np.random.RandomState(61)
    with open(out, "w") as f:
        json.dump([case(rng), case(rng)], f)
    print(f"homer-state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
