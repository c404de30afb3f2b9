#!/usr/bin/env python3
"""Golden values for EDAC on state (src/agent/state/edac.rs), computed with numpy from the
written-down maths of the lifelong_rl SACTrainer the BPR authors run (offline_bpr
`d4rl/baseline_plus_BPR/EDAC_BPR/`: its TanhGaussianPolicy's log sigma clamp [-5, 2] and
TanhNormal's log pi with log(1 - tanh(u)^2 + 1e-6)), on small random weights:
the policy loss (critic held), the alpha loss, the ensemble's summed TD loss with the soft
target (min over the target ensemble minus alpha log pi), the ensemble-gradient diversity term,
and float64 central differences of the critic's total loss (TD + eta * diversity) with respect to
every weight of the ensemble, of the policy loss (policy's first layer) and of the alpha loss.

Nothing here uses the closed-form action gradient vbpr computes: grad_a Q_i is itself taken by
central differences of Q in the action (exact up to rounding for a ReLU network away from its
kinks), so the diversity term's weight gradients are differences of differences — the
independent check of vbpr's double-backward substitute.

Usage: edac_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, A, H, N = 4, 3, 2, 5, 3
GAMMA, ETA = 0.99, 2.0
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
TANH_EPS = 1e-6
HALF_LOG_2PI = 0.5 * np.log(2 * np.pi)
INNER = 1e-4  # grad_a Q by central differences: piecewise linear, so any small step is exact


def ensemble_params(rng, dims):
    return [dict(w=rng.uniform(-0.5, 0.5, (N, i, o)), b=rng.uniform(-0.1, 0.1, (N, 1, o)))
            for i, o in zip(dims[:-1], dims[1:])]


def ensemble(layers, s, a):
    h = np.repeat(np.concatenate([s, a], 1)[None], N, axis=0)
    for i, l in enumerate(layers):
        h = h @ l["w"] + l["b"]
        if i < len(layers) - 1:
            h = np.maximum(h, 0)
    return h  # (N, B, 1)


def action_grads(layers, s, a):
    g = np.zeros((N,) + a.shape)
    for k in range(a.shape[1]):
        e = np.zeros_like(a)
        e[:, k] = INNER
        g[:, :, k] = (ensemble(layers, s, a + e) - ensemble(layers, s, a - e))[:, :, 0] / (2 * INNER)
    return g


def diversity(layers, s, a):
    g = action_grads(layers, s, a)
    g = g / (np.linalg.norm(g, axis=2, keepdims=True) + 1e-10)
    g = g.transpose(1, 0, 2)  # (B, N, A)
    cos = np.einsum("bik,bjk->bij", g, g) * (1 - np.eye(N))[None]
    return cos.sum(axis=(1, 2)).mean() / (N - 1)


def sample(pol, s, eps):
    out = mlp(pol, s)
    mean, log_std = out[:, :A], np.clip(out[:, A:], LOG_STD_MIN, LOG_STD_MAX)
    # lifelong_rl's TanhNormal (lifelong_rl/torch/distributions.py:168-170): the Normal's
    # log-density of the pre-tanh value minus log(1 - tanh(u)^2 + 1e-6).
    u = mean + np.exp(log_std) * eps
    a = np.tanh(u)
    logp = (-0.5 * eps ** 2 - log_std - HALF_LOG_2PI - np.log(1 - a * a + TANH_EPS)).sum(1, keepdims=True)
    return a, logp


def case(rng):
    pol = mlp_params(rng, [S, H, H, 2 * A])
    crit = ensemble_params(rng, [S + A, H, H, 1])
    targ = ensemble_params(rng, [S + A, H, H, 1])
    batch = dict(state=rng.randn(B, S), action=rng.uniform(-0.95, 0.95, (B, A)),
                 reward=rng.randn(B, 1), next_state=rng.randn(B, S),
                 not_done=(rng.rand(B, 1) > 0.3).astype(np.float64))
    noise = dict(pi=rng.randn(B, A), next=rng.randn(B, A))
    log_alpha = np.array([float(rng.uniform(-0.5, 0.5))])
    alpha = float(np.exp(log_alpha[0]))
    s, a = batch["state"], batch["action"]

    def policy_loss():
        new_a, logp = sample(pol, s, noise["pi"])
        return (alpha * logp - ensemble(crit, s, new_a).min(0)).mean()

    def alpha_loss():
        _, logp = sample(pol, s, noise["pi"])
        return -(log_alpha[0] * (logp - A)).mean()

    next_a, next_logp = sample(pol, batch["next_state"], noise["next"])
    soft = ensemble(targ, batch["next_state"], next_a).min(0) - alpha * next_logp
    y = batch["reward"] + batch["not_done"] * GAMMA * soft

    def td():
        return ((ensemble(crit, s, a) - y[None]) ** 2).mean(axis=(1, 2)).sum()

    def critic_loss():
        return td() + ETA * diversity(crit, s, a)

    grads = {f"critic_w{l}": fd(critic_loss, crit[l]["w"], eps=1e-5) for l in range(len(crit))}
    grads["critic_b0"] = fd(critic_loss, crit[0]["b"], eps=1e-5)
    grads["policy_w0"] = fd(policy_loss, pol[0]["w"])
    grads["log_alpha"] = fd(alpha_loss, log_alpha)
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(
        policy=tl(pol), critic=tl(crit), critic_target=tl(targ),
        batch={k: v.tolist() for k, v in batch.items()},
        noise={k: v.tolist() for k, v in noise.items()},
        log_alpha=float(log_alpha[0]), settings=dict(eta=ETA, num_critics=N, hidden_layers=2),
        expected=dict(policy=float(policy_loss()), alpha_loss=float(alpha_loss()), td=float(td()),
                      diversity=float(diversity(crit, s, a)), critic=float(critic_loss())),
        gradients={k: np.asarray(v).tolist() for k, v in grads.items()},
    )


def main(out):
    rng = np.random.RandomState(71)
    with open(out, "w") as f:
        json.dump([case(rng), case(rng)], f)
    print(f"EDAC state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
