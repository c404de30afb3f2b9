#!/usr/bin/env python3
"""Golden values for SAC's three losses and their gradients, computed in float64 numpy from the
written-down maths (Haarnoja et al. 2018, with automatic entropy tuning) on small random
weights. Gradients are central finite differences, so nothing here shares code or autodiff with
vbpr: a wrong backward anywhere in vbpr's SAC update (tanh squashing, clipped log σ, the
state–action concatenation, the twin minimum) shows up as a mismatch.

Usage: sac_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, A, H = 4, 3, 2, 5               # batch, state dim, action dim, hidden width
LOG_STD_MIN, LOG_STD_MAX = -0.1, 0.05  # narrow, so that some entries are clamped
GAMMA = 0.99
TARGET_ENTROPY = -float(A)
STEP = 1e-6                           # finite-difference step


def sample(actor, s, eps):
    """a = tanh(u), u = μ + σ·ε; log π(a) with the plain log(1 − tanh²u) (vbpr uses a stable
    rewrite of it)."""
    out = mlp(actor, s)
    mu, log_std = out[:, :A], np.clip(out[:, A:], LOG_STD_MIN, LOG_STD_MAX)
    u = mu + np.exp(log_std) * eps
    gauss = -0.5 * eps ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    log_prob = (gauss - np.log(1 - np.tanh(u) ** 2)).sum(axis=1, keepdims=True)
    return np.tanh(u), log_prob


def q_pair(c, s, a):
    x = np.concatenate([s, a], axis=1)
    return mlp(c["q1"], x), mlp(c["q2"], x)


def critic_loss(critic, target, actor, batch, alpha, eps_next):
    a_next, lp_next = sample(actor, batch["next_state"], eps_next)
    t1, t2 = q_pair(target, batch["next_state"], a_next)
    y = batch["reward"] + GAMMA * batch["discount"] * (np.minimum(t1, t2) - alpha * lp_next)
    q1, q2 = q_pair(critic, batch["state"], batch["action"])
    return ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()


def actor_loss(actor, critic, state, alpha, eps):
    a, lp = sample(actor, state, eps)
    p1, p2 = q_pair(critic, state, a)
    return (alpha * lp - np.minimum(p1, p2)).mean()


def temperature_loss(log_alpha, log_prob):
    return -np.exp(log_alpha) * (log_prob + TARGET_ENTROPY).mean()


def arrays(tree):
    """Every parameter array of a nested dict/list, in a fixed order."""
    if isinstance(tree, np.ndarray):
        return [tree]
    if isinstance(tree, dict):
        return [x for k in sorted(tree) for x in arrays(tree[k])]
    return [x for t in tree for x in arrays(t)]


def numeric_grad(f, tree):
    """Central differences of f() w.r.t. every entry of every array in tree (changed in place
    and restored)."""
    return [fd(f, arr, STEP) for arr in arrays(tree)]


def to_json(tree):
    if isinstance(tree, np.ndarray):
        return tree.tolist()
    if isinstance(tree, dict):
        return {k: to_json(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [to_json(t) for t in tree]
    return tree


def grads_json(critic_like, grads):
    """Gradients laid out like the parameters: {q1: [{w, b}, …], …} or [{w, b}, …]."""
    it = iter(grads)
    def fill(tree):
        if isinstance(tree, np.ndarray):
            return next(it)
        if isinstance(tree, dict):
            return {k: fill(tree[k]) for k in sorted(tree)}
        return [fill(t) for t in tree]
    return to_json(fill(critic_like))


def case(rng, hidden_layers):
    dims = lambda d_in, d_out: [d_in] + [H] * hidden_layers + [d_out]
    actor = mlp_params(rng, dims(S, 2 * A))
    make_critic = lambda: dict(q1=mlp_params(rng, dims(S + A, 1)), q2=mlp_params(rng, dims(S + A, 1)))
    critic, target = make_critic(), make_critic()
    batch = dict(
        state=rng.randn(B, S), action=rng.uniform(-1, 1, (B, A)), reward=rng.uniform(0, 2, (B, 1)),
        discount=np.array([[1.0], [1.0], [0.0], [1.0]]), next_state=rng.randn(B, S))
    eps_next, eps = rng.randn(B, A), rng.randn(B, A)
    log_alpha = np.array([np.log(0.3)])
    alpha = float(np.exp(log_alpha[0]))

    c_loss = lambda: critic_loss(critic, target, actor, batch, alpha, eps_next)
    a_loss = lambda: actor_loss(actor, critic, batch["state"], alpha, eps)
    _, log_prob = sample(actor, batch["state"], eps)
    t_loss = lambda: temperature_loss(log_alpha[0], log_prob)
    q1, _ = q_pair(critic, batch["state"], batch["action"])
    out = mlp(actor, batch["state"])[:, A:]
    clamped = float(((out < LOG_STD_MIN) | (out > LOG_STD_MAX)).mean())
    assert 0 < clamped < 1, f"the case should clamp some log σ entries, not {clamped:.0%}"
    return dict(
        dims=dict(batch=B, state=S, action=A, hidden=H, hidden_layers=hidden_layers),
        settings=dict(log_std_min=LOG_STD_MIN, log_std_max=LOG_STD_MAX, gamma=GAMMA,
                      target_entropy=TARGET_ENTROPY, log_alpha=float(log_alpha[0])),
        actor=to_json(actor), critic=to_json(critic), target=to_json(target),
        batch=to_json(batch), noise=dict(next=eps_next.tolist(), actor=eps.tolist()),
        expected=dict(
            critic_loss=float(c_loss()), actor_loss=float(a_loss()),
            temperature_loss=float(t_loss()), q1=q1.tolist(), log_prob=log_prob.tolist(),
            critic_grad=grads_json(critic, numeric_grad(c_loss, critic)),
            actor_grad=grads_json(actor, numeric_grad(a_loss, actor)),
            temperature_grad=float(numeric_grad(t_loss, [log_alpha])[0][0])),
    )


def main(out):
    rng = np.random.RandomState(7)
    cases = [case(rng, 1), case(rng, 2)]
    with open(out, "w") as f:
        json.dump(cases, f)
    print(f"SAC golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
