#!/usr/bin/env python3
"""Golden values for CQL on state (src/agent/state/cql.rs), computed with numpy from the
written-down maths of the rlkit CQLTrainer the BPR authors run (CQL(H), deterministic backup,
Lagrange version), on small random weights: the policy's loss in both phases (behaviour cloning
by likelihood, then climbing min Q with the critic held), the alpha loss, each Q's TD + CQL(H)
regulariser with alpha' held, the regularisers themselves, the alpha' loss, and float64 central
differences of the Q1 loss (Q1's first layer), the policy loss (policy's first layer, critic
held) and the alpha' loss (log alpha'). These check the loss functions on given parameters; the
update's order (the policy's loss on the Qs after their step, no cloning from update 0) is the
Rust test cql_state_policy_steps_last_on_the_stepped_qs_without_cloning.

Usage: cql_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, A, H, N = 4, 3, 2, 5, 3
GAMMA, W, TEMP, THRESH = 0.99, 1.0, 1.0, 5.0
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
HALF_LOG_2PI = 0.5 * np.log(2 * np.pi)


def dist(pol, s):
    out = mlp(pol, s)
    return out[:, :A], np.clip(out[:, A:], LOG_STD_MIN, LOG_STD_MAX)


def sample(pol, s, eps):
    mean, log_std = dist(pol, s)
    u = mean + np.exp(log_std) * eps
    log_det = 2 * (np.log(2) - u - np.log1p(np.exp(-2 * u)))
    logp = (-0.5 * eps ** 2 - log_std - HALF_LOG_2PI - log_det).sum(1, keepdims=True)
    return np.tanh(u), logp


def log_prob(pol, s, a):
    mean, log_std = dist(pol, s)
    u = 0.5 * np.log(np.maximum(1 + a, 1e-6) / np.maximum(1 - a, 1e-6))
    z = (u - mean) / np.exp(log_std)
    return (-0.5 * z ** 2 - log_std - HALF_LOG_2PI - np.log(1 - a ** 2 + 1e-6)).sum(1, keepdims=True)


def q(c, s, a):
    x = np.concatenate([s, a], 1)
    return mlp(c["q1"], x), mlp(c["q2"], x)


def lse(x):
    m = x.max(1, keepdims=True)
    return m + np.log(np.exp(x - m).sum(1, keepdims=True))


def case(rng):
    pol = mlp_params(rng, [S, H, H, 2 * A])
    crit = dict(q1=mlp_params(rng, [S + A, H, H, 1]), q2=mlp_params(rng, [S + A, H, H, 1]))
    targ = dict(q1=mlp_params(rng, [S + A, H, H, 1]), q2=mlp_params(rng, [S + A, H, H, 1]))
    batch = dict(state=rng.randn(B, S), action=rng.uniform(-0.95, 0.95, (B, A)),
                 reward=rng.randn(B, 1), next_state=rng.randn(B, S),
                 not_done=(rng.rand(B, 1) > 0.3).astype(np.float64))
    noise = dict(pi=rng.randn(B, A), next=rng.randn(B, A),
                 random_actions=rng.uniform(-1, 1, (B * N, A)),
                 curr=rng.randn(B * N, A), next_curr=rng.randn(B * N, A))
    alpha = float(np.exp(rng.uniform(-1, 0.5)))
    log_alpha = float(rng.uniform(-0.5, 0.5))
    log_ap = np.array([float(rng.uniform(-0.5, 0.5))])
    s, a = batch["state"], batch["action"]

    def policy_loss(bc):
        new_a, logp = sample(pol, s, noise["pi"])
        if bc:
            return (alpha * logp - log_prob(pol, s, a)).mean()
        q1, q2 = q(crit, s, new_a)
        return (alpha * logp - np.minimum(q1, q2)).mean()

    _, logp0 = sample(pol, s, noise["pi"])
    alpha_loss = -(log_alpha * (logp0 - A)).mean()
    next_a, _ = sample(pol, batch["next_state"], noise["next"])
    t1, t2 = q(targ, batch["next_state"], next_a)
    y = batch["reward"] + batch["not_done"] * GAMMA * np.minimum(t1, t2)
    s_rep = np.repeat(s, N, axis=0)
    ns_rep = np.repeat(batch["next_state"], N, axis=0)
    curr, curr_lp = sample(pol, s_rep, noise["curr"])
    nxt, nxt_lp = sample(pol, ns_rep, noise["next_curr"])

    def cql(i):
        k = "q1" if i == 0 else "q2"
        qpred = q(crit, s, a)[i]
        r = q(crit, s_rep, noise["random_actions"])[i] - A * np.log(0.5)
        c = q(crit, s_rep, curr)[i] - curr_lp
        n = q(crit, s_rep, nxt)[i] - nxt_lp
        cat = np.concatenate([r.reshape(B, N), n.reshape(B, N), c.reshape(B, N)], 1)
        return lse(cat / TEMP).mean() * W * TEMP - qpred.mean() * W

    ap0 = float(np.clip(np.exp(log_ap[0]), 0, 1e6))

    def qf_loss(i):
        qpred = q(crit, s, a)[i]
        return ((qpred - y) ** 2).mean() + ap0 * (cql(i) - THRESH)

    def ap_loss():
        ap = np.clip(np.exp(log_ap[0]), 0, 1e6)
        return -0.5 * (ap * (cql(0) - THRESH) + ap * (cql(1) - THRESH))

    grads = dict(qf1_w0=fd(lambda: qf_loss(0), crit["q1"][0]["w"]),
                 policy_w0=fd(lambda: policy_loss(False), pol[0]["w"]),
                 policy_bc_w0=fd(lambda: policy_loss(True), pol[0]["w"]),
                 log_alpha_prime=fd(ap_loss, log_ap))
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(
        policy=tl(pol), critic=dict(q1=tl(crit["q1"]), q2=tl(crit["q2"])),
        critic_target=dict(q1=tl(targ["q1"]), q2=tl(targ["q2"])),
        batch={k: v.tolist() for k, v in batch.items()},
        noise={k: v.tolist() for k, v in noise.items()},
        alpha=alpha, log_alpha=log_alpha, log_alpha_prime=float(log_ap[0]),
        settings=dict(num_random=N, hidden_layers=2),
        expected=dict(policy=float(policy_loss(False)), policy_bc=float(policy_loss(True)),
                      alpha_loss=float(alpha_loss), qf1=float(qf_loss(0)), qf2=float(qf_loss(1)),
                      cql1=float(cql(0)), cql2=float(cql(1)), alpha_prime=float(ap_loss())),
        gradients={k: np.asarray(v).tolist() for k, v in grads.items()},
    )


def main(out):
    rng = np.random.RandomState(53)
    with open(out, "w") as f:
        json.dump([case(rng), case(rng)], f)
    print(f"CQL state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
