#!/usr/bin/env python3
"""Golden values for the agents' losses, computed with numpy from the written-down maths of
DrQ+BC, DrQ+CQL and BC (V-D4RL's drqv2.py / cql.py / bcagent.py), on small random weights.

Usage: agent_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, linear, mlp, mlp_params

B, F, H, A, K = 5, 6, 8, 3, 4   # batch, feature dim, hidden, action dim, CQL samples
SIGMA, CLIP, ALPHA = 0.4, 0.3, 2.5
MIN_Q_WEIGHT, TEMP = 10.0, 1.0
BOUND = 1 - 1e-6


def trunk(p, x):
    if p is None:
        return x
    y = x @ p["w"] + p["b"]
    mu = y.mean(axis=1, keepdims=True)
    var = y.var(axis=1, keepdims=True)
    return np.tanh((y - mu) / np.sqrt(var + 1e-5))  # LayerNorm with gamma 1, beta 0


def actor_mean(actor, h):
    return np.tanh(mlp(actor["policy"], trunk(actor["trunk"], h)))


def sample(mean, noise):
    return np.clip(mean + np.clip(noise * SIGMA, -CLIP, CLIP), -BOUND, BOUND)


def critic(c, h, a):
    x = np.concatenate([trunk(c["trunk"], h), a], axis=1)
    return mlp(c["q1"], x), mlp(c["q2"], x)


def logsumexp(x):
    m = x.max(axis=1, keepdims=True)
    return np.log(np.exp(x - m).sum(axis=1, keepdims=True)) + m


def case(rng, trunk_dim):
    head_in = trunk_dim or F
    def heads():
        t = linear(rng, F, trunk_dim) if trunk_dim else None
        return t
    actor = dict(trunk=heads(), policy=mlp_params(rng, [head_in, H, H, A]))
    def make_critic():
        return dict(trunk=heads(), q1=mlp_params(rng, [head_in + A, H, H, 1]), q2=mlp_params(rng, [head_in + A, H, H, 1]))
    crit, target = make_critic(), make_critic()
    batch = dict(
        features=rng.randn(B, F), next_features=rng.randn(B, F),
        action=rng.uniform(-1, 1, (B, A)), reward=rng.uniform(0, 2, (B, 1)), discount=np.full((B, 1), 0.99 ** 3))
    noise = dict(next=rng.randn(B, A), actor=rng.randn(B, A), random_actions=rng.uniform(-1, 1, (B * K, A)),
                 current=rng.randn(B * K, A), next_cql=rng.randn(B * K, A))
    h, hn = batch["features"], batch["next_features"]

    # DrQ+BC critic.
    a_next = sample(actor_mean(actor, hn), noise["next"])
    t1, t2 = critic(target, hn, a_next)
    y = batch["reward"] + batch["discount"] * np.minimum(t1, t2)
    q1, q2 = critic(crit, h, batch["action"])
    td = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    # DrQ+BC actor.
    a_hat = sample(actor_mean(actor, h), noise["actor"])
    p1, p2 = critic(crit, h, a_hat)
    qmin = np.minimum(p1, p2)
    lam = ALPHA / np.abs(qmin).mean()
    actor_bc = -lam * qmin.mean() + ((a_hat - batch["action"]) ** 2).mean()
    # CQL: every action scored at h.
    h_rep = np.repeat(h, K, axis=0)
    hn_rep = np.repeat(hn, K, axis=0)
    a_curr = sample(actor_mean(actor, h_rep), noise["current"])
    a_nxt = sample(actor_mean(actor, hn_rep), noise["next_cql"])
    r1, r2 = critic(crit, h_rep, noise["random_actions"])
    n1, n2 = critic(crit, h_rep, a_nxt)
    c1, c2 = critic(crit, h_rep, a_curr)
    def penalty(rand, data, nxt, cur):
        cat = np.concatenate([rand.reshape(B, K), data, nxt.reshape(B, K), cur.reshape(B, K)], axis=1)
        return MIN_Q_WEIGHT * (TEMP * logsumexp(cat / TEMP).mean() - data.mean())
    cql = td + penalty(r1, q1, n1, c1) + penalty(r2, q2, n2, c2)
    actor_cql = -qmin.mean()
    bc = ((a_hat - batch["action"]) ** 2).mean()

    # Gradients by float64 central differences, with the maths' stop-gradients: the TD target y
    # and lambda are held at their values (computed above); the critic is fixed in the actor loss.
    hh = h.copy()
    def td_at():
        c1, c2 = critic(crit, hh, batch["action"])
        return ((c1 - y) ** 2).mean() + ((c2 - y) ** 2).mean()
    def actor_at(lam_fixed):
        a_s = sample(actor_mean(actor, h), noise["actor"])
        s1, s2 = critic(crit, h, a_s)
        m = np.minimum(s1, s2)
        lam_used = lam if lam_fixed else ALPHA / np.abs(m).mean()
        return -lam_used * m.mean() + ((a_s - batch["action"]) ** 2).mean()
    def cql_at():
        c1, c2 = critic(crit, h, batch["action"])
        t = ((c1 - y) ** 2).mean() + ((c2 - y) ** 2).mean()
        rr1, rr2 = critic(crit, h_rep, noise["random_actions"])
        nn1, nn2 = critic(crit, h_rep, a_nxt)
        cc1, cc2 = critic(crit, h_rep, a_curr)
        return t + penalty(rr1, c1, nn1, cc1) + penalty(rr2, c2, nn2, cc2)
    def cql_features_at():
        # The policy's sampled actions are data to the critic loss (detached), and y is fixed.
        c1, c2 = critic(crit, hh, batch["action"])
        t = ((c1 - y) ** 2).mean() + ((c2 - y) ** 2).mean()
        hr = np.repeat(hh, K, axis=0)
        rr1, rr2 = critic(crit, hr, noise["random_actions"])
        nn1, nn2 = critic(crit, hr, a_nxt)
        cc1, cc2 = critic(crit, hr, a_curr)
        return t + penalty(rr1, c1, nn1, cc1) + penalty(rr2, c2, nn2, cc2)
    def bc_at():
        a_s = sample(actor_mean(actor, hh), noise["actor"])
        return ((a_s - batch["action"]) ** 2).mean()
    gradients = dict(
        critic_q1_w0=fd(td_at, crit["q1"][0]["w"]),
        critic_features=fd(td_at, hh),
        actor_policy_wlast=fd(lambda: actor_at(True), actor["policy"][-1]["w"]),
        # The same with lambda differentiated: what a missing detach would give.
        actor_policy_wlast_lambda_tracked=fd(lambda: actor_at(False), actor["policy"][-1]["w"]),
        cql_q1_w0=fd(cql_at, crit["q1"][0]["w"]),
        # What trains a scratch DrQ+CQL encoder: the CQL loss's gradient to the features.
        cql_features=fd(cql_features_at, hh),
        bc_features=fd(bc_at, hh),
        bc_policy_w0=fd(bc_at, actor["policy"][0]["w"]),
    )

    tolist = lambda d: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}
    def layers(ls):
        return [tolist(l) for l in ls]
    def heads_json(c):
        out = {k: layers(v) for k, v in c.items() if k != "trunk"}
        out["trunk"] = tolist(c["trunk"]) if c["trunk"] is not None else None
        return out
    return dict(
        dims=dict(batch=B, features=F, hidden=H, action=A, samples=K, trunk=trunk_dim),
        settings=dict(sigma=SIGMA, clip=CLIP, alpha=ALPHA, min_q_weight=MIN_Q_WEIGHT, temperature=TEMP),
        actor=heads_json(actor), critic=heads_json(crit), target=heads_json(target),
        batch=tolist(batch), noise=tolist(noise), gradients=tolist(gradients),
        expected=dict(drqbc_critic=float(td), drqbc_actor=float(actor_bc), drqbc_lambda=float(lam),
                      drqcql_critic=float(cql), drqcql_actor=float(actor_cql), bc_actor=float(bc),
                      q1_mean=float(q1.mean())),
    )


def main(out):
    rng = np.random.RandomState(2024)
    cases = [case(rng, None), case(rng, 4)]
    with open(out, "w") as f:
        json.dump(cases, f)
    print(f"agent golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
