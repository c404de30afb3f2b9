#!/usr/bin/env python3
"""Golden values for TD3+BC on state (src/agent/state/td3bc.rs), computed with numpy from the
written-down maths of Fujimoto & Gu's TD3+BC on small random weights: the critic's TD loss with
target policy smoothing (noise 0.2·eps clipped at 0.5, the next action clipped to [-1, 1], min
of the twin targets, (1 - done) masking), the actor's loss (-lambda·mean Q1(s, pi(s)) + MSE(pi,
a) with lambda = alpha / mean|Q| held fixed), and float64 central differences of both losses.

Usage: td3bc_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, H, A = 6, 4, 7, 2
GAMMA, NOISE, NOISE_CLIP, ALPHA = 0.99, 0.2, 0.5, 2.5


def actor(p, s):
    return np.tanh(mlp(p, s))


def critic(c, s, a):
    x = np.concatenate([s, a], axis=1)
    return mlp(c["q1"], x), mlp(c["q2"], x)


def case(rng):
    pi = mlp_params(rng, [S, H, H, A])
    pi_t = mlp_params(rng, [S, H, H, A])
    crit = dict(q1=mlp_params(rng, [S + A, H, H, 1]), q2=mlp_params(rng, [S + A, H, H, 1]))
    crit_t = dict(q1=mlp_params(rng, [S + A, H, H, 1]), q2=mlp_params(rng, [S + A, H, H, 1]))
    batch = dict(state=rng.randn(B, S), action=rng.uniform(-1, 1, (B, A)),
                 reward=rng.randn(B, 1), next_state=rng.randn(B, S),
                 not_done=(rng.rand(B, 1) > 0.3).astype(np.float64))
    # Large enough that some smoothing noise is clipped and some next actions hit the bounds.
    noise = rng.randn(B, A) * 2.0
    smoothing = np.clip(noise * NOISE, -NOISE_CLIP, NOISE_CLIP)
    a2 = np.clip(actor(pi_t, batch["next_state"]) + smoothing, -1.0, 1.0)
    t1, t2 = critic(crit_t, batch["next_state"], a2)
    y = batch["reward"] + batch["not_done"] * GAMMA * np.minimum(t1, t2)

    def critic_loss():
        q1, q2 = critic(crit, batch["state"], batch["action"])
        return ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()

    p0 = actor(pi, batch["state"])
    q0 = critic(crit, batch["state"], p0)[0]
    lam = ALPHA / np.abs(q0).mean()

    def actor_loss():
        p = actor(pi, batch["state"])
        q = critic(crit, batch["state"], p)[0]
        return -lam * q.mean() + ((p - batch["action"]) ** 2).mean()

    grads = dict(critic_q1_w0=fd(critic_loss, crit["q1"][0]["w"]),
                 critic_q2_w2=fd(critic_loss, crit["q2"][2]["w"]),
                 actor_w0=fd(actor_loss, pi[0]["w"]),
                 actor_w2=fd(actor_loss, pi[2]["w"]))
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(
        actor=tl(pi), actor_target=tl(pi_t),
        critic=dict(q1=tl(crit["q1"]), q2=tl(crit["q2"])),
        critic_target=dict(q1=tl(crit_t["q1"]), q2=tl(crit_t["q2"])),
        batch={k: v.tolist() for k, v in batch.items()}, noise=noise.tolist(),
        expected=dict(critic_loss=float(critic_loss()), actor_loss=float(actor_loss())),
        gradients={k: v.tolist() for k, v in grads.items()},
    )


def main(out):
    rng = np.random.RandomState(31)
    with open(out, "w") as f:
        json.dump([case(rng), case(rng)], f)
    print(f"TD3+BC state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
