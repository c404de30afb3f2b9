#!/usr/bin/env python3
"""Golden values for SGI's pretraining loss (src/objective/sgi.rs), computed with numpy from
the BPR paper's SGI pseudocode and the choices written in sgi.rs's header, on small random
weights and features: the forward (self-prediction) error, the inverse-model error, the
potential-based goal reward and the goal-conditioned twin critic's TD loss.

Usage: sgi_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import linear, mlp, mlp_params

B, D, H, RH, A = 5, 6, 7, 8, 3   # batch, feature dim, hidden, RL hidden, action dim
SIGMA, CLIP, GAMMA = 0.2, 0.3, 0.99
BOUND = 1 - 1e-6


def exp_distance(x, g):
    return np.exp(-np.linalg.norm(x - g, axis=1, keepdims=True) / np.sqrt(x.shape[1]))


def film(p, x, c):
    return (1 + c @ p["scale"]["w"] + p["scale"]["b"]) * x + (c @ p["shift"]["w"] + p["shift"]["b"])


def residual(p, x):
    h = np.maximum(x @ p["inner"]["w"] + p["inner"]["b"], 0)
    return x + h @ p["outer"]["w"] + p["outer"]["b"]


def goal_conditioner(p, z, g):
    return residual(p["residual"], film(p["film"], z, g))


def predictor(layers, x):  # ReLU between layers, tanh after the last (BPR's predictor shape)
    return np.tanh(mlp(layers, x))


def critic(c, h, a):
    x = np.concatenate([h, a], axis=1)
    return mlp(c["q1"], x), mlp(c["q2"], x)


def case(rng):
    z = np.tanh(rng.randn(B, D))
    z_next, goal = np.tanh(rng.randn(B, D)), np.tanh(rng.randn(B, D))
    action = rng.uniform(-1, 1, (B, A))
    noise = rng.randn(B, A)
    forward_net = mlp_params(rng, [D + A, H, H])
    prediction = mlp_params(rng, [H, D])
    inverse = mlp_params(rng, [2 * D, H, H, A])
    cond = dict(film=dict(scale=linear(rng, D, D), shift=linear(rng, D, D)),
                residual=dict(inner=linear(rng, D, D), outer=linear(rng, D, D)))
    heads = lambda: dict(q1=mlp_params(rng, [D + A, RH, RH, 1]), q2=mlp_params(rng, [D + A, RH, RH, 1]))
    crit, target = heads(), heads()
    actor = mlp_params(rng, [D, RH, RH, A])

    pred_next = mlp(prediction, np.maximum(mlp(forward_net, np.concatenate([z, action], 1)), 0))
    forward = np.linalg.norm(z_next - pred_next, axis=1).mean()
    a_hat = predictor(inverse, np.concatenate([z, z_next], 1))
    backward = np.linalg.norm(action - a_hat, axis=1).mean()
    reward = exp_distance(z_next, goal) - exp_distance(z, goal)
    z_g = goal_conditioner(cond, z, goal)
    z_next_g = goal_conditioner(cond, z_next, goal)
    next_action = np.clip(np.tanh(mlp(actor, z_next_g)) + np.clip(noise * SIGMA, -CLIP, CLIP), -BOUND, BOUND)
    t1, t2 = critic(target, z_next_g, next_action)
    y = reward + GAMMA * np.minimum(t1, t2)
    q1, q2 = critic(crit, z_g, action)
    td = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()

    layers = lambda ls: [dict(w=l["w"].tolist(), b=l["b"].tolist()) for l in ls]
    lin = lambda l: dict(w=l["w"].tolist(), b=l["b"].tolist())
    return dict(
        z=z.tolist(), z_next=z_next.tolist(), goal=goal.tolist(), action=action.tolist(),
        noise=noise.tolist(),
        forward_net=layers(forward_net), prediction=layers(prediction), inverse=layers(inverse),
        goal_conditioner=dict(film=dict(scale=lin(cond["film"]["scale"]), shift=lin(cond["film"]["shift"])),
                              residual=dict(inner=lin(cond["residual"]["inner"]), outer=lin(cond["residual"]["outer"]))),
        critic=dict(q1=layers(crit["q1"]), q2=layers(crit["q2"])),
        target=dict(q1=layers(target["q1"]), q2=layers(target["q2"])),
        actor=layers(actor),
        expected=dict(reward=reward.ravel().tolist(), forward=float(forward), backward=float(backward),
                      td=float(td), total=float(td + forward + backward)),
    )


def main(out):
    rng = np.random.RandomState(2022)
    with open(out, "w") as f:
        json.dump([case(rng) for _ in range(3)], f)


if __name__ == "__main__":
    main(sys.argv[1])
