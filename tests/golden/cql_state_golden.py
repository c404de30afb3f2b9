#!/usr/bin/env python3
"""Golden values for CQL on state (src/agent/state/cql.rs), computed with numpy from the
written-down maths of the code the BPR authors ran — their rlkit copy in offline_bpr
`d4rl/baseline_plus_BPR/CQL_BPR_pretrain/` as `CQL_original/run_on_149.sh` launches it — so a
departure from the authors fails them:
- the policy (`rlkit/torch/sac/policies.py` TanhGaussianPolicy): log sigma clamped to
  [LOG_SIG_MIN, LOG_SIG_MAX] = [-5, 2] (policies.py:10-11); log_prob of given actions with the
  mean clamped to [MEAN_MIN, MEAN_MAX] = [-9, 9] and atanh's two sides clamped at 1e-6;
- log pi (`rlkit/torch/distributions.py` TanhNormal.log_prob, :43-44): Normal(mean, std).log_prob
  of the pre-tanh value minus log(1 - tanh(u)^2 + 1e-6), not the exact log-determinant;
- the trainer (`rlkit/torch/sac/cql.py` CQLTrainer, min_q_version 3 = CQL(H), deterministic
  backup): the launch scripts' fixed weight --min_q_weight=5.0 with --lagrange_thresh=-1.0 (no
  alpha'), and, in a third case, the argparse default's Lagrange version (weight 1, threshold 5).
Checked on small random weights: the policy's loss in both phases (behaviour cloning by
likelihood, then climbing min Q with the critic held), the alpha loss, each Q's TD + CQL(H)
regulariser, the regularisers themselves, the alpha' loss (Lagrange case), and float64 central
differences of the Q1 loss (Q1's first layer), the policy loss (policy's first layer, critic
held) and the alpha' loss (log alpha'). In the second case the policy's log-sigma outputs sit
near -8, where the [-5, 2] clamp decides every log pi (upstream rlkit's -20 would not clamp).
These check the loss functions on given parameters; the update's order (the policy's loss on
the Qs after their step, no cloning from update 0) is the Rust test
cql_state_policy_steps_last_on_the_stepped_qs_without_cloning, the initialisation
cql_state_nets_start_as_the_authors_rlkit_builds_them.

Usage: cql_state_golden.py OUT.json
"""
import json
import sys

import numpy as np

from golden_nets import fd, mlp, mlp_params

B, S, A, H, N = 4, 3, 2, 5, 3
GAMMA, TEMP = 0.99, 1.0
LOG_SIG_MIN, LOG_SIG_MAX = -5.0, 2.0
MEAN_MIN, MEAN_MAX = -9.0, 9.0
TANH_EPS = 1e-6
HALF_LOG_2PI = 0.5 * np.log(2 * np.pi)


def dist(pol, s):
    out = mlp(pol, s)
    return out[:, :A], np.clip(out[:, A:], LOG_SIG_MIN, LOG_SIG_MAX)


def normal_log_prob(z, mean, log_std):
    return -((z - mean) ** 2) / (2 * np.exp(2 * log_std)) - log_std - HALF_LOG_2PI


def sample(pol, s, eps):
    # TanhNormal.rsample: z = mean + std * eps; log_prob(tanh(z), pre_tanh_value=z).
    mean, log_std = dist(pol, s)
    z = mean + np.exp(log_std) * eps
    a = np.tanh(z)
    logp = (normal_log_prob(z, mean, log_std) - np.log(1 - a * a + TANH_EPS)).sum(1, keepdims=True)
    return a, logp


def log_prob(pol, s, a):
    mean, log_std = dist(pol, s)
    mean = np.clip(mean, MEAN_MIN, MEAN_MAX)
    u = 0.5 * np.log(np.maximum(1 + a, 1e-6) / np.maximum(1 - a, 1e-6))
    return (normal_log_prob(u, mean, log_std) - np.log(1 - a ** 2 + TANH_EPS)).sum(1, keepdims=True)


def q(c, s, a):
    x = np.concatenate([s, a], 1)
    return mlp(c["q1"], x), mlp(c["q2"], x)


def lse(x):
    m = x.max(1, keepdims=True)
    return m + np.log(np.exp(x - m).sum(1, keepdims=True))


def case(rng, lagrange, w, thresh, log_std_shift=0.0):
    pol = mlp_params(rng, [S, H, H, 2 * A])
    pol[-1]["b"][A:] += log_std_shift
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
        return lse(cat / TEMP).mean() * w * TEMP - qpred.mean() * w

    ap0 = float(np.clip(np.exp(log_ap[0]), 0, 1e6))

    def qf_loss(i):
        qpred = q(crit, s, a)[i]
        reg = ap0 * (cql(i) - thresh) if lagrange else cql(i)
        return ((qpred - y) ** 2).mean() + reg

    def ap_loss():
        ap = np.clip(np.exp(log_ap[0]), 0, 1e6)
        return -0.5 * (ap * (cql(0) - thresh) + ap * (cql(1) - thresh))

    grads = dict(qf1_w0=fd(lambda: qf_loss(0), crit["q1"][0]["w"]),
                 policy_w0=fd(lambda: policy_loss(False), pol[0]["w"]),
                 policy_bc_w0=fd(lambda: policy_loss(True), pol[0]["w"]))
    if lagrange:
        grads["log_alpha_prime"] = fd(ap_loss, log_ap)
    expected = dict(policy=float(policy_loss(False)), policy_bc=float(policy_loss(True)),
                    alpha_loss=float(alpha_loss), qf1=float(qf_loss(0)), qf2=float(qf_loss(1)),
                    cql1=float(cql(0)), cql2=float(cql(1)))
    if lagrange:
        expected["alpha_prime"] = float(ap_loss())
    tl = lambda ls: [{k: v.tolist() for k, v in l.items()} for l in ls]
    return dict(
        policy=tl(pol), critic=dict(q1=tl(crit["q1"]), q2=tl(crit["q2"])),
        critic_target=dict(q1=tl(targ["q1"]), q2=tl(targ["q2"])),
        batch={k: v.tolist() for k, v in batch.items()},
        noise={k: v.tolist() for k, v in noise.items()},
        alpha=alpha, log_alpha=log_alpha, log_alpha_prime=float(log_ap[0]),
        settings=dict(num_random=N, hidden_layers=2, lagrange=lagrange, min_q_weight=w,
                      lagrange_thresh=thresh),
        expected=expected,
        gradients={k: np.asarray(v).tolist() for k, v in grads.items()},
    )


def main(out):
    rng = np.random.RandomState(53)
    with open(out, "w") as f:
        # The launch scripts' fixed weight 5; the same with log sigma at the clamp; the
        # argparse default's Lagrange version.
        cases = [case(rng, False, 5.0, 5.0), case(rng, False, 5.0, 5.0, log_std_shift=-8.0),
                 case(rng, True, 1.0, 5.0)]
        json.dump(cases, f)
    print(f"CQL state golden values written to {out}")


if __name__ == "__main__":
    main(sys.argv[1])
