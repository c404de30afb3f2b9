#!/usr/bin/env python3
"""PyTorch twin of vbpr's updates, for a side-by-side speed comparison.

Every model here is written from the facts in vbpr's sources and the reference notes
(shared/REFERENCE-vd4rl-bpr.md, sections 2 and 5): same layer sizes, same losses, same
optimisers (Adam, lr 3e-4, eps 1e-8), same batch shapes. Nothing here is needed by vbpr itself
or by its CI; run it from its own venv:

    python3 -m venv ~/.cache/vbpr/torch-venv
    ~/.cache/vbpr/torch-venv/bin/pip install -r scripts/torch_requirements.txt
    ~/.cache/vbpr/torch-venv/bin/python scripts/torch_bench.py --batch-sizes 32,256 --threads 2

Each timed update includes batch assembly as vbpr does it: sample rows from a synthetic uint8
frame store (numpy), stack frames, n-step rewards, convert to torch, random-shift augmentation
and float conversion. One JSON line per bench × batch size goes to stdout, a table to stderr.

Benches:
  bpr                         BPR pretraining: shift(obs) → conv+Linear(39200→256)+LN+tanh →
                              predictor 256-256-A tanh; loss mean ‖n(pred) − n(a)‖²; one Adam.
  drqbc_scratch               DrQ+BC from scratch (V-D4RL baseline), n = 3: encoder trained by the
                              critic; actor/critic with 50-d trunks; three Adams; Polyak target.
  drqbc_frozen_shift          DrQ+BC on a frozen BPR encoder (vbpr `--freeze all`): encoder forward
                              under no_grad on shifted obs/next obs; heads on 256-d, no trunks.
  drqbc_frozen_shift_release  as the BPR release code: frozen conv stack, heads with trunks, critic
                              loss backpropagated into the encoder, its grads never applied.
  drqbc_cached                DrQ+BC heads on a precomputed (N, 256) feature table (no encoder, no
                              pixels, no augmentation).
  drqcql                      DrQ+CQL from scratch, n = 1, CQL(H) w = 10, 10 samples per kind; the
                              39200-d features are repeated ×10 before the trunks (as V-D4RL/vbpr).
  drqcql_trunk_once           (opt-in) same maths, but each trunk runs once on B rows and its 50-d
                              output is repeated: what the CQL update costs without the redundancy.
  bc                          BC from scratch: conv stack + actor with trunk, MSE(sample, a); two Adams.
  batch                       batch assembly alone (DrQ+BC's: obs and next obs, n = 3, both shifted,
                              float, on the device).
  td3bc_state, bpr_state,     (opt-in) the D4RL half's updates on 17-d states / 6-d actions; each
  cql_state, edac_state       setup's docstring says what it runs.
"""

import argparse
import copy
import math
import gc
import json
import os
import random
import resource
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

DEFAULT_BENCHES = (
    "bpr,drqbc_scratch,drqbc_frozen_shift,drqbc_frozen_shift_release,drqbc_cached,drqcql,bc,batch"
)
ALL_BENCHES = DEFAULT_BENCHES.split(",") + ["drqcql_trunk_once", "td3bc_state", "bpr_state", "cql_state",
                                          "edac_state"]

FRAME_STACK = 3
IMAGE = 84
PAD = 4
ACTION_DIM = 6
GAMMA = 0.99
LR = 3e-4
EPS = 1e-8
TAU = 0.01
SIGMA = 0.2  # constant σ (vbpr/V-D4RL schedule it; the cost does not depend on its value)
SIGMA_CLIP = 0.3
ALPHA = 2.5
HIDDEN = 1024
TRUNK = 50
FEATURE = 256
BPR_HIDDEN = 256
CQL_WEIGHT = 10.0
CQL_TEMP = 1.0
CQL_SAMPLES = 10


# --------------------------------------------------------------------------------------------
# Data: a synthetic frame store with V-D4RL's indexing (one 3-channel frame per row)
# --------------------------------------------------------------------------------------------


class FrameStore:
    """`episodes` episodes of `rows` rows each; row 0 of an episode is the reset frame (no
    action). A sample at row i: obs = frames i−3..i−1, next obs = frames i+n−3..i+n−1 (both
    clamped to the episode's first row), action = a[i], reward = Σ_k γ^k r[i+k], discount =
    γ^n · Π d[i+k]. Valid i: offsets 1..rows−n inside an episode."""

    def __init__(self, rng, episodes=8, rows=501, action_dim=ACTION_DIM, size=IMAGE):
        n = episodes * rows
        self.size = size
        self.rows = n
        self.frames = rng.integers(0, 256, size=(n, 3, size, size), dtype=np.uint8)
        self.actions = rng.uniform(-1.0, 1.0, size=(n, action_dim)).astype(np.float32)
        self.rewards = rng.uniform(0.0, 1.0, size=n).astype(np.float32)
        self.discounts = np.ones(n, dtype=np.float32)
        self.ep_start = np.repeat(np.arange(episodes) * rows, rows)
        self.ep_rows = rows
        self.episodes = episodes
        self._valid = {}
        self._stack = np.arange(-FRAME_STACK, 0)

    def valid(self, nstep):
        if nstep not in self._valid:
            offs = np.arange(1, self.ep_rows - nstep + 1)
            self._valid[nstep] = (np.arange(self.episodes)[:, None] * self.ep_rows + offs).ravel()
        return self._valid[nstep]

    def stack(self, ends, starts):
        """(B, 9, S, S) uint8: frames ends−3..ends−1, clamped to `starts`."""
        idx = np.maximum(ends[:, None] + self._stack, starts[:, None])
        return self.frames[idx].reshape(len(ends), 3 * FRAME_STACK, self.size, self.size)

    def sample(self, rng, batch, nstep, obs=True, next_obs=True):
        valid = self.valid(nstep)
        rows = valid[rng.integers(0, len(valid), size=batch)]
        starts = self.ep_start[rows]
        k = rows[:, None] + np.arange(nstep)
        powers = GAMMA ** np.arange(nstep, dtype=np.float32)
        out = {
            "rows": rows,
            "action": self.actions[rows],
            "reward": (self.rewards[k] * powers).sum(1, dtype=np.float32)[:, None],
            "discount": (np.prod(self.discounts[k], axis=1) * GAMMA**nstep).astype(np.float32)[:, None],
        }
        if obs:
            out["obs"] = self.stack(rows, starts)
        if next_obs:
            out["next_obs"] = self.stack(rows + nstep, starts)
        return out


# --------------------------------------------------------------------------------------------
# Random shift (DrQ): replicate-pad 4, integer crop at a per-sample offset uniform in 0..8
# --------------------------------------------------------------------------------------------


class RandomShift:
    """Shifts a uint8 (B, C, S, S) batch. Methods:
    gather      one torch.gather over the flattened image with per-sample source indices
                clamp(i + shift − pad) (no padded copy); on the batch's device.
    slice       torch replicate pad to S+2p, then a Python loop of per-sample slice copies.
    numpy       numpy edge pad + as_strided window view + one fancy index, on the host before
                the upload (the fastest on CPU: ~3× faster than `gather` at B = 256).
    grid_sample DrQ-v2's formulation on floats (bilinear grid_sample at integer offsets).
    """

    def __init__(self, method, device, pad=PAD, size=IMAGE):
        self.method = method
        self.device = device
        self.pad = pad
        self.size = size
        self.base = torch.arange(size, device=device)

    def numpy_shift(self, x, rng):
        """Edge-pad into a fresh (B, C, S+2p, S+2p) array (five slice copies), view it as
        (B, C, 2p+1, 2p+1, S, S) windows with as_strided, and pick each sample's window with one
        fancy index (no Python loop over the batch)."""
        b, c, s, _ = x.shape
        p = self.pad
        xp = np.empty((b, c, s + 2 * p, s + 2 * p), dtype=x.dtype)
        xp[:, :, p : p + s, p : p + s] = x
        xp[:, :, p : p + s, :p] = x[:, :, :, :1]
        xp[:, :, p : p + s, p + s :] = x[:, :, :, -1:]
        xp[:, :, :p, :] = xp[:, :, p : p + 1, :]
        xp[:, :, p + s :, :] = xp[:, :, p + s - 1 : p + s, :]
        sb, sc, sh, sw = xp.strides
        windows = np.lib.stride_tricks.as_strided(
            xp, (b, c, 2 * p + 1, 2 * p + 1, s, s), (sb, sc, sh, sw, sh, sw), writeable=False
        )
        off = rng.integers(0, 2 * p + 1, size=(b, 2))
        return windows[np.arange(b), :, off[:, 0], off[:, 1]]

    def __call__(self, x):
        b, c, s, _ = x.shape
        p = self.pad
        if self.method == "gather":
            off = torch.randint(0, 2 * p + 1, (2, b, 1), device=x.device)
            ys = (self.base + off[0] - p).clamp_(0, s - 1)
            xs = (self.base + off[1] - p).clamp_(0, s - 1)
            idx = (ys[:, :, None] * s + xs[:, None, :]).view(b, 1, s * s).expand(b, c, s * s)
            return x.reshape(b, c, s * s).gather(2, idx).view(b, c, s, s)
        if self.method == "slice":
            padded = F.pad(x, (p, p, p, p), mode="replicate")
            off = torch.randint(0, 2 * p + 1, (b, 2)).tolist()
            out = torch.empty_like(x)
            for i, (dy, dx) in enumerate(off):
                out[i].copy_(padded[i, :, dy : dy + s, dx : dx + s])
            return out
        if self.method == "grid_sample":
            x = F.pad(x.float(), (p, p, p, p), mode="replicate")
            eps = 1.0 / (s + 2 * p)
            ar = torch.linspace(-1.0 + eps, 1.0 - eps, s + 2 * p, device=x.device)[:s]
            ar = ar.unsqueeze(0).repeat(s, 1).unsqueeze(2)
            grid = torch.cat([ar, ar.transpose(1, 0)], dim=2).unsqueeze(0).repeat(b, 1, 1, 1)
            shift = torch.randint(0, 2 * p + 1, (b, 1, 1, 2), device=x.device).float()
            grid = grid + shift * (2.0 / (s + 2 * p))
            return F.grid_sample(x, grid, padding_mode="zeros", align_corners=False)
        raise ValueError(self.method)


class Batcher:
    """Batch assembly: numpy sampling + stacking, upload, shift, float."""

    def __init__(self, store, device, aug_method, rng):
        self.store = store
        self.device = device
        self.rng = rng
        self.aug = RandomShift(aug_method, device)

    def pixels(self, x, augment):
        if augment and self.aug.method == "numpy":
            x = self.aug.numpy_shift(x, self.rng)
        t = torch.from_numpy(x).to(self.device)
        if augment and self.aug.method != "numpy":
            t = self.aug(t)
        return t.float()

    def vec(self, x):
        return torch.from_numpy(x).to(self.device)

    def __call__(self, batch, nstep, obs=True, next_obs=True, augment=True):
        s = self.store.sample(self.rng, batch, nstep, obs=obs, next_obs=next_obs)
        out = {k: self.vec(s[k]) for k in ("action", "reward", "discount")}
        out["rows"] = s["rows"]
        if obs:
            out["obs"] = self.pixels(s["obs"], augment)
        if next_obs:
            out["next_obs"] = self.pixels(s["next_obs"], augment)
        return out


# --------------------------------------------------------------------------------------------
# Networks (DrQ-v2 layout, orthogonal init)
# --------------------------------------------------------------------------------------------


def drq_init(m):
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        m.bias.data.fill_(0.0)
    elif isinstance(m, nn.Conv2d):
        nn.init.orthogonal_(m.weight.data, nn.init.calculate_gain("relu"))
        m.bias.data.fill_(0.0)


class ConvStack(nn.Module):
    """obs/255 − 0.5 → Conv(9→32, s2) → 3× Conv(32→32) with ReLU → flatten (39200 at 84 px)."""

    def __init__(self, channels=3 * FRAME_STACK, width=32):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(channels, width, 3, stride=2), nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=1), nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=1), nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=1), nn.ReLU(),
        )
        self.repr_dim = width * ((IMAGE - 3) // 2 + 1 - 6) ** 2

    def forward(self, pixels):
        return self.net(pixels.div(255.0).sub_(0.5)).flatten(1)


class Trunk(nn.Module):
    def __init__(self, d_in, d_out):
        super().__init__()
        self.linear = nn.Linear(d_in, d_out)
        self.norm = nn.LayerNorm(d_out)

    def forward(self, x):
        return torch.tanh(self.norm(self.linear(x)))


class BprEncoder(nn.Module):
    """BPR's encoder (vbpr's paper layout): conv stack → Linear(39200→256) → LayerNorm → tanh."""

    def __init__(self):
        super().__init__()
        self.conv = ConvStack()
        self.head = Trunk(self.conv.repr_dim, FEATURE)

    def forward(self, pixels):
        return self.head(self.conv(pixels))


def mlp(d_in, hidden, d_out):
    return nn.Sequential(
        nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, d_out),
    )


class Actor(nn.Module):
    def __init__(self, d_in, trunk, action_dim=ACTION_DIM):
        super().__init__()
        self.trunk = Trunk(d_in, trunk) if trunk else nn.Identity()
        self.policy = mlp(trunk or d_in, HIDDEN, action_dim)

    def mean(self, h, trunked=False):
        return torch.tanh(self.policy(h if trunked else self.trunk(h)))


class Critic(nn.Module):
    def __init__(self, d_in, trunk, action_dim=ACTION_DIM):
        super().__init__()
        self.trunk = Trunk(d_in, trunk) if trunk else nn.Identity()
        d = (trunk or d_in) + action_dim
        self.q1 = mlp(d, HIDDEN, 1)
        self.q2 = mlp(d, HIDDEN, 1)

    def heads(self, z, a):
        x = torch.cat([z, a], dim=1)
        return self.q1(x), self.q2(x)

    def forward(self, h, a):
        return self.heads(self.trunk(h), a)


def sample_action(mean, sigma=SIGMA, clip=SIGMA_CLIP):
    """Truncated-normal sample: μ + clamp(σ·ε, ±clip), clamped to ±(1−1e-6) straight-through."""
    x = mean + (torch.randn_like(mean) * sigma).clamp_(-clip, clip)
    bound = 1.0 - 1e-6
    return x + (x.detach().clamp(-bound, bound) - x.detach())


def adam(params):
    return torch.optim.Adam(params, lr=LR, eps=EPS)


def polyak(target, online, tau=TAU):
    with torch.no_grad():
        tp = [p for p in target.parameters()]
        op = [p for p in online.parameters()]
        torch._foreach_lerp_(tp, op, tau)


def make_target(critic):
    target = copy.deepcopy(critic)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


# --------------------------------------------------------------------------------------------
# Updates
# --------------------------------------------------------------------------------------------


def bpr_setup(store, batcher, device, batch):
    enc = BprEncoder().to(device)
    pred = nn.Sequential(
        nn.Linear(FEATURE, BPR_HIDDEN), nn.ReLU(), nn.Linear(BPR_HIDDEN, BPR_HIDDEN), nn.ReLU(),
        nn.Linear(BPR_HIDDEN, ACTION_DIM), nn.Tanh(),
    ).to(device)
    enc.apply(drq_init)
    pred.apply(drq_init)
    opt = adam(list(enc.parameters()) + list(pred.parameters()))

    def step():
        b = batcher(batch, 1, next_obs=False)
        p = pred(enc(b["obs"]))
        loss = (F.normalize(p, p=2, dim=1) - F.normalize(b["action"], p=2, dim=1)).pow(2).sum(1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss

    return step


class DrqAgent:
    """Encoder (or none) + actor + twin critic + target, for DrQ+BC and DrQ+CQL."""

    def __init__(self, device, encoder, feat_dim, trunk, train_encoder, grad_into_encoder):
        self.encoder = encoder
        self.actor = Actor(feat_dim, trunk).to(device)
        self.critic = Critic(feat_dim, trunk).to(device)
        self.actor.apply(drq_init)
        self.critic.apply(drq_init)
        self.target = make_target(self.critic)
        self.actor_opt = adam(self.actor.parameters())
        self.critic_opt = adam(self.critic.parameters())
        self.train_encoder = train_encoder
        self.grad_into_encoder = grad_into_encoder
        self.encoder_opt = adam(encoder.parameters()) if train_encoder else None
        if encoder is not None and not grad_into_encoder:
            for p in encoder.parameters():
                p.requires_grad_(False)
            encoder.eval()

    def encode(self, b):
        if self.grad_into_encoder:
            h = self.encoder(b["obs"])
        else:
            with torch.no_grad():
                h = self.encoder(b["obs"])
        with torch.no_grad():
            hn = self.encoder(b["next_obs"])
        return h, hn

    def td_target(self, hn, b):
        with torch.no_grad():
            an = sample_action(self.actor.mean(hn))
            t1, t2 = self.target(hn, an)
            return b["reward"] + b["discount"] * torch.min(t1, t2)

    def critic_step(self, loss):
        if self.train_encoder:
            self.encoder_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        # Release variant: grads flow into the encoder and accumulate there (its zero_grad and
        # step are commented out in the BPR release code).
        loss.backward()
        self.critic_opt.step()
        if self.train_encoder:
            self.encoder_opt.step()

    def actor_step(self, loss):
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()


def drqbc_update(agent, h, hn, b):
    y = agent.td_target(hn, b)
    q1, q2 = agent.critic(h, b["action"])
    agent.critic_step(F.mse_loss(q1, y) + F.mse_loss(q2, y))
    hd = h.detach()
    a_hat = sample_action(agent.actor.mean(hd))
    q1, q2 = agent.critic(hd, a_hat)
    q = torch.min(q1, q2)
    lam = ALPHA / q.abs().mean().detach()
    agent.actor_step(-lam * q.mean() + F.mse_loss(a_hat, b["action"]))
    polyak(agent.target, agent.critic)


def drqbc_setup(kind):
    def setup(store, batcher, device, batch):
        nstep = 3
        if kind == "scratch":
            enc = ConvStack().to(device)
            enc.apply(drq_init)
            agent = DrqAgent(device, enc, enc.repr_dim, TRUNK, True, True)
        elif kind == "frozen_shift":
            enc = BprEncoder().to(device)
            enc.apply(drq_init)
            agent = DrqAgent(device, enc, FEATURE, None, False, False)
        elif kind == "frozen_shift_release":
            enc = ConvStack().to(device)
            enc.apply(drq_init)
            agent = DrqAgent(device, enc, enc.repr_dim, TRUNK, False, True)
        elif kind == "cached":
            agent = DrqAgent(device, None, FEATURE, None, False, False)
            g = torch.Generator().manual_seed(1)
            table = torch.rand(store.rows + 1, FEATURE, generator=g).mul_(2).sub_(1).to(device)
        else:
            raise ValueError(kind)

        def step():
            if kind == "cached":
                b = batcher(batch, nstep, obs=False, next_obs=False)
                rows = torch.from_numpy(b["rows"]).to(device)
                h, hn = table[rows], table[rows + nstep]
            else:
                b = batcher(batch, nstep)
                h, hn = agent.encode(b)
            drqbc_update(agent, h, hn, b)

        return step

    return setup


def repeat_rows(x, k):
    return x.repeat_interleave(k, dim=0)


def drqcql_setup(trunk_once):
    def setup(store, batcher, device, batch):
        nstep = 1
        enc = ConvStack().to(device)
        enc.apply(drq_init)
        agent = DrqAgent(device, enc, enc.repr_dim, TRUNK, True, True)
        k = CQL_SAMPLES

        def penalty(q_rand, q_data, q_next, q_curr):
            cat = torch.cat([q_rand.view(batch, k), q_data, q_next.view(batch, k), q_curr.view(batch, k)], 1)
            lse = torch.logsumexp(cat / CQL_TEMP, dim=1).mean() * CQL_TEMP
            return CQL_WEIGHT * (lse - q_data.mean())

        def step():
            b = batcher(batch, nstep)
            h, hn = agent.encode(b)
            a = b["action"]
            y = agent.td_target(hn, b)
            critic, actor = agent.critic, agent.actor
            a_rand = torch.empty(batch * k, ACTION_DIM, device=device).uniform_(-1.0, 1.0)
            if trunk_once:
                z = critic.trunk(h)
                q1, q2 = critic.heads(z, a)
                z_rep = repeat_rows(z, k)
                with torch.no_grad():
                    a_curr = sample_action(repeat_rows(actor.mean(h.detach()), k))
                    a_next = sample_action(repeat_rows(actor.mean(hn), k))
                r1, r2 = critic.heads(z_rep, a_rand)
                n1, n2 = critic.heads(z_rep, a_next)
                c1, c2 = critic.heads(z_rep, a_curr)
            else:
                q1, q2 = critic(h, a)
                h_rep = repeat_rows(h, k)
                with torch.no_grad():
                    a_curr = sample_action(actor.mean(h_rep))
                    a_next = sample_action(actor.mean(repeat_rows(hn, k)))
                r1, r2 = critic(h_rep, a_rand)
                n1, n2 = critic(h_rep, a_next)
                c1, c2 = critic(h_rep, a_curr)
            loss = (
                F.mse_loss(q1, y) + F.mse_loss(q2, y)
                + penalty(r1, q1, n1, c1) + penalty(r2, q2, n2, c2)
            )
            agent.critic_step(loss)
            hd = h.detach()
            a_hat = sample_action(actor.mean(hd))
            q1, q2 = critic(hd, a_hat)
            agent.actor_step(-torch.min(q1, q2).mean())
            polyak(agent.target, critic)

        return step

    return setup


def bc_setup(store, batcher, device, batch):
    enc = ConvStack().to(device)
    actor = Actor(enc.repr_dim, TRUNK).to(device)
    enc.apply(drq_init)
    actor.apply(drq_init)
    enc_opt, actor_opt = adam(enc.parameters()), adam(actor.parameters())

    def step():
        b = batcher(batch, 3, next_obs=False)
        loss = F.mse_loss(sample_action(actor.mean(enc(b["obs"]))), b["action"])
        enc_opt.zero_grad(set_to_none=True)
        actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        actor_opt.step()
        enc_opt.step()

    return step


def batch_setup(store, batcher, device, batch):
    def step():
        return batcher(batch, 3)

    return step


def td3bc_state_setup(store, batcher, device, batch):
    """TD3+BC on state as Fujimoto & Gu's TD3_BC code (which the BPR authors' TD3_BC_BPR builds
    on) runs one `train` call: 2x256 actor and twin critic with PyTorch's default init, target
    copies, policy noise 0.2 clipped at 0.5, the actor and the Polyak steps (tau 0.005) every 2nd
    critic update, lambda = 2.5 / mean|Q| detached. Halfcheetah's shapes (17-d states, 6-d
    actions); batches drawn uniformly from a synthetic table of 100k transitions on the device,
    as its replay buffer does."""
    sd, ad, n = 17, 6, 100_000
    g = torch.Generator(device="cpu").manual_seed(0)
    table = {k: torch.rand(n, d, generator=g).mul_(2).sub_(1).to(device)
             for k, d in (("s", sd), ("a", ad), ("r", 1), ("s2", sd))}
    not_done = torch.ones(n, 1, device=device)

    class Actor(nn.Module):
        def __init__(self):
            super().__init__()
            self.l1, self.l2, self.l3 = nn.Linear(sd, 256), nn.Linear(256, 256), nn.Linear(256, ad)

        def forward(self, s):
            return torch.tanh(self.l3(F.relu(self.l2(F.relu(self.l1(s))))))

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.q1 = nn.Sequential(nn.Linear(sd + ad, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))
            self.q2 = nn.Sequential(nn.Linear(sd + ad, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))

        def forward(self, s, a):
            sa = torch.cat([s, a], 1)
            return self.q1(sa), self.q2(sa)

    actor, critic = Actor().to(device), Critic().to(device)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=3e-4)
    it = [0]

    def step():
        it[0] += 1
        idx = torch.randint(0, n, (batch,), device=device)
        s, a, r, s2, nd = table["s"][idx], table["a"][idx], table["r"][idx], table["s2"][idx], not_done[idx]
        with torch.no_grad():
            noise = (torch.randn_like(a) * 0.2).clamp(-0.5, 0.5)
            a2 = (actor_t(s2) + noise).clamp(-1.0, 1.0)
            t1, t2 = critic_t(s2, a2)
            y = r + nd * 0.99 * torch.min(t1, t2)
        q1, q2 = critic(s, a)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()
        if it[0] % 2 == 0:
            pi = actor(s)
            q = critic(s, pi)[0]
            lmbda = 2.5 / q.abs().mean().detach()
            actor_loss = -lmbda * q.mean() + F.mse_loss(pi, a)
            actor_opt.zero_grad()
            actor_loss.backward()
            actor_opt.step()
            with torch.no_grad():
                for p, tp in zip(critic.parameters(), critic_t.parameters()):
                    tp.data.copy_(0.005 * p.data + 0.995 * tp.data)
                for p, tp in zip(actor.parameters(), actor_t.parameters()):
                    tp.data.copy_(0.005 * p.data + 0.995 * tp.data)

    return step


def bpr_state_setup(store, batcher, device, batch):
    """BPR on state as the BPR authors' TD3_BC_pretrain.py trains it for its first 100k
    updates: encoder Linear(17, 256)-ReLU-Linear(256, 256)-ReLU-Linear(256, 256)-ReLU, predictor
    Linear(256, 256)-ReLU-Linear(256, 256)-ReLU-Linear(256, 6)-tanh, one Adam (3e-4) on both,
    loss F.mse_loss(F.normalize(pred), F.normalize(a)). Halfcheetah's shapes, batches drawn
    uniformly from a synthetic table of 100k transitions on the device."""
    sd, ad, n = 17, 6, 100_000
    g = torch.Generator(device="cpu").manual_seed(0)
    states = torch.rand(n, sd, generator=g).mul_(2).sub_(1).to(device)
    actions = torch.rand(n, ad, generator=g).mul_(2).sub_(1).to(device)
    encoder = nn.Sequential(nn.Linear(sd, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                            nn.Linear(256, 256), nn.ReLU()).to(device)
    predictor = nn.Sequential(nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                              nn.Linear(256, ad), nn.Tanh()).to(device)
    opt = torch.optim.Adam(list(encoder.parameters()) + list(predictor.parameters()), lr=3e-4)

    def step():
        idx = torch.randint(0, n, (batch,), device=device)
        s, a = states[idx], actions[idx]
        pred = F.normalize(predictor(encoder(s)), dim=1, p=2)
        loss = F.mse_loss(pred, F.normalize(a, dim=1, p=2))
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step


def cql_state_setup(store, batcher, device, batch):
    """CQL on state as the BPR authors' rlkit CQLTrainer runs it (cql_mujoco_new.py defaults):
    tanh-Gaussian policy and twin Q-functions with 3x256 hidden layers, automatic entropy,
    CQL(H) with 10 uniform / 10 policy-at-s / 10 policy-at-s' actions per state, Lagrange
    alpha' (threshold 5), deterministic backup, Polyak 5e-3 every update, policy 1e-4, Q 3e-4.
    The update after the 40k behaviour-cloning updates (the policy climbs min Q). Halfcheetah's
    shapes; batches drawn uniformly from a synthetic table of 100k transitions on the device."""
    sd, ad, n, N = 17, 6, 100_000, 10
    g = torch.Generator(device="cpu").manual_seed(0)
    table = {k: torch.rand(n, d, generator=g).mul_(2).sub_(1).to(device)
             for k, d in (("s", sd), ("a", ad), ("r", 1), ("s2", sd))}

    def mlp(i, o):
        return nn.Sequential(nn.Linear(i, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                             nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, o)).to(device)

    policy, q1, q2 = mlp(sd, 2 * ad), mlp(sd + ad, 1), mlp(sd + ad, 1)
    t1, t2 = copy.deepcopy(q1), copy.deepcopy(q2)
    log_alpha = torch.zeros(1, requires_grad=True, device=device)
    log_alpha_prime = torch.zeros(1, requires_grad=True, device=device)
    opt_pi = torch.optim.Adam(policy.parameters(), lr=1e-4)
    opt_q1 = torch.optim.Adam(q1.parameters(), lr=3e-4)
    opt_q2 = torch.optim.Adam(q2.parameters(), lr=3e-4)
    opt_a = torch.optim.Adam([log_alpha], lr=3e-4)
    opt_ap = torch.optim.Adam([log_alpha_prime], lr=3e-4)

    def sample(s):
        out = policy(s)
        mean, log_std = out[:, :ad], out[:, ad:].clamp(-20, 2)
        eps = torch.randn_like(mean)
        u = mean + log_std.exp() * eps
        logp = (-0.5 * eps ** 2 - log_std - 0.5 * math.log(2 * math.pi)
                - 2 * (math.log(2) - u - F.softplus(-2 * u))).sum(1, keepdim=True)
        return torch.tanh(u), logp

    def q(net, s, a):
        return net(torch.cat([s, a], 1))

    def step():
        idx = torch.randint(0, n, (batch,), device=device)
        s, a, r, s2 = table["s"][idx], table["a"][idx], table["r"][idx], table["s2"][idx]
        new_a, logp = sample(s)
        alpha_loss = -(log_alpha * (logp + ad).detach()).mean()
        opt_a.zero_grad(); alpha_loss.backward(); opt_a.step()
        alpha = log_alpha.exp().detach()
        policy_loss = (alpha * logp - torch.min(q(q1, s, new_a), q(q2, s, new_a))).mean()
        q1p, q2p = q(q1, s, a), q(q2, s, a)
        with torch.no_grad():
            na, _ = sample(s2)
            y = r + 0.99 * torch.min(q(t1, s2, na), q(t2, s2, na))
        s_rep = s.unsqueeze(1).repeat(1, N, 1).view(-1, sd)
        s2_rep = s2.unsqueeze(1).repeat(1, N, 1).view(-1, sd)
        rand_a = torch.empty(batch * N, ad, device=device).uniform_(-1, 1)
        with torch.no_grad():
            ca, clp = sample(s_rep)
            nca, nlp = sample(s2_rep)
        losses = []
        for net, qp in ((q1, q1p), (q2, q2p)):
            cat = torch.cat([q(net, s_rep, rand_a).view(batch, N) - ad * math.log(0.5),
                             q(net, s_rep, nca).view(batch, N) - nlp.view(batch, N),
                             q(net, s_rep, ca).view(batch, N) - clp.view(batch, N)], 1)
            cql = torch.logsumexp(cat, 1).mean() - qp.mean()
            losses.append((F.mse_loss(qp, y), cql))
        ap = log_alpha_prime.exp().clamp(0, 1e6)
        ap_loss = -0.5 * (ap * (losses[0][1].detach() - 5.0) + ap * (losses[1][1].detach() - 5.0))
        opt_ap.zero_grad(); ap_loss.backward(); opt_ap.step()
        apd = ap.detach()
        qf1 = losses[0][0] + apd * (losses[0][1] - 5.0)
        qf2 = losses[1][0] + apd * (losses[1][1] - 5.0)
        opt_pi.zero_grad(); policy_loss.backward(); opt_pi.step()
        opt_q1.zero_grad(); qf1.backward(); opt_q1.step()
        opt_q2.zero_grad(); qf2.backward(); opt_q2.step()
        with torch.no_grad():
            for net, tn in ((q1, t1), (q2, t2)):
                for p, tp in zip(net.parameters(), tn.parameters()):
                    tp.data.mul_(0.995).add_(0.005 * p.data)

    return step


def edac_state_setup(store, batcher, device, batch):
    """EDAC on state as the BPR authors' lifelong_rl SACTrainer runs it (scripts/sac.py
    defaults, halfcheetah-medium-expert's N = 10, eta = 5): tanh-Gaussian policy (3x256) and
    N Q-functions (3x256) as one ensemble of batched (N, B, .) @ (N, ., .) products, the
    ensemble-gradient diversity term by autograd.grad(create_graph=True) (PyTorch's double
    backward), soft TD target with min over the ensemble, automatic entropy, Polyak 5e-3 every
    update, Adam 3e-4 for all. Halfcheetah's shapes; batches from a synthetic table of 100k
    transitions on the device."""
    sd, ad, n, N, eta = 17, 6, 100_000, 10, 5.0
    g = torch.Generator(device="cpu").manual_seed(0)
    table = {k: torch.rand(n, d, generator=g).mul_(2).sub_(1).to(device)
             for k, d in (("s", sd), ("a", ad), ("r", 1), ("s2", sd))}

    class Ensemble(nn.Module):
        def __init__(self):
            super().__init__()
            dims = [sd + ad, 256, 256, 256, 1]
            self.w = nn.ParameterList([nn.Parameter(torch.randn(N, i, o, device=device) / math.sqrt(i))
                                       for i, o in zip(dims[:-1], dims[1:])])
            self.b = nn.ParameterList([nn.Parameter(torch.zeros(N, 1, o, device=device))
                                       for o in dims[1:]])

        def forward(self, s, a):
            h = torch.cat([s, a], -1)
            if h.dim() == 2:
                h = h.unsqueeze(0).repeat(N, 1, 1)
            for i, (w, b) in enumerate(zip(self.w, self.b)):
                h = h @ w + b
                if i < len(self.w) - 1:
                    h = F.relu(h)
            return h

    policy = nn.Sequential(nn.Linear(sd, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                           nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 2 * ad)).to(device)
    qfs = Ensemble()
    target = copy.deepcopy(qfs)
    log_alpha = torch.zeros(1, requires_grad=True, device=device)
    opt_pi = torch.optim.Adam(policy.parameters(), lr=3e-4)
    opt_q = torch.optim.Adam(qfs.parameters(), lr=3e-4)
    opt_a = torch.optim.Adam([log_alpha], lr=3e-4)

    def sample(s):
        out = policy(s)
        mean, log_std = out[:, :ad], out[:, ad:].clamp(-5, 2)
        eps = torch.randn_like(mean)
        u = mean + log_std.exp() * eps
        logp = (-0.5 * eps ** 2 - log_std - 0.5 * math.log(2 * math.pi)
                - 2 * (math.log(2) - u - F.softplus(-2 * u))).sum(1, keepdim=True)
        return torch.tanh(u), logp

    def step():
        idx = torch.randint(0, n, (batch,), device=device)
        s, a, r, s2 = table["s"][idx], table["a"][idx], table["r"][idx], table["s2"][idx]
        new_a, logp = sample(s)
        alpha_loss = -(log_alpha * (logp + ad).detach()).mean()
        alpha = log_alpha.exp()
        policy_loss = (alpha * logp - qfs(s, new_a).min(0)[0]).mean()
        with torch.no_grad():
            na, nlp = sample(s2)
            y = r + 0.99 * (target(s2, na).min(0)[0] - alpha * nlp)
        a_tile = a.unsqueeze(0).repeat(N, 1, 1).requires_grad_(True)
        q_pred = qfs(s.unsqueeze(0).repeat(N, 1, 1), a_tile)
        td = ((q_pred - y.unsqueeze(0)) ** 2).mean(dim=(1, 2)).sum()
        grads, = torch.autograd.grad(q_pred.sum(), a_tile, retain_graph=True, create_graph=True)
        grads = grads / (torch.norm(grads, p=2, dim=2).unsqueeze(-1) + 1e-10)
        grads = grads.transpose(0, 1)
        cos = torch.einsum("bik,bjk->bij", grads, grads)
        mask = 1 - torch.eye(N, device=device).unsqueeze(0)
        diversity = (cos * mask).sum(dim=(1, 2)).mean() / (N - 1)
        opt_a.zero_grad(); alpha_loss.backward(); opt_a.step()
        opt_pi.zero_grad(); policy_loss.backward(); opt_pi.step()
        opt_q.zero_grad(); (td + eta * diversity).backward(); opt_q.step()
        with torch.no_grad():
            for p, tp in zip(qfs.parameters(), target.parameters()):
                tp.data.mul_(0.995).add_(0.005 * p.data)

    return step


SETUPS = {
    "td3bc_state": td3bc_state_setup,
    "cql_state": cql_state_setup,
    "edac_state": edac_state_setup,
    "bpr_state": bpr_state_setup,
    "bpr": bpr_setup,
    "drqbc_scratch": drqbc_setup("scratch"),
    "drqbc_frozen_shift": drqbc_setup("frozen_shift"),
    "drqbc_frozen_shift_release": drqbc_setup("frozen_shift_release"),
    "drqbc_cached": drqbc_setup("cached"),
    "drqcql": drqcql_setup(False),
    "drqcql_trunk_once": drqcql_setup(True),
    "bc": bc_setup,
    "batch": batch_setup,
}


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def current_rss_mb():
    try:
        import psutil

        return psutil.Process().memory_info().rss / 2**20
    except ImportError:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def seed_all(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def run_one(name, batch, args, store, device, aug):
    seed_all(args.seed)
    rng = np.random.default_rng(args.seed)
    batcher = Batcher(store, device, aug, rng)
    gc.collect()
    peak_before = peak_rss_mb()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    step = SETUPS[name](store, batcher, device, batch)
    for _ in range(args.warmup):
        step()
    sync(device)
    t0 = time.perf_counter()
    for _ in range(args.steps):
        step()
    sync(device)
    dt = time.perf_counter() - t0
    peak = peak_rss_mb()
    rec = {
        "bench": name,
        "impl": "pytorch",
        "torch": torch.__version__,
        "device": device_name(device),
        "threads": torch.get_num_threads(),
        # The ISA ATen's own CPU kernels run (ATEN_CPU_CAPABILITY caps it), and the caps set on
        # the libraries under it (oneDNN for convolutions, MKL for GEMM), which ATen's ignores.
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", "default"),
        "mkl_enable_instructions": os.environ.get("MKL_ENABLE_INSTRUCTIONS", "default"),
        "batch_size": batch,
        "updates_per_s": args.steps / dt,
        "ms_per_update": dt / args.steps * 1e3,
        "peak_rss_mb": round(peak, 1),
        "peak_rss_increase_mb": round(peak - peak_before, 1),
        "rss_mb": round(current_rss_mb(), 1),
        "steps": args.steps,
        "warmup": args.warmup,
        "aug": aug,
        "host_cpus": os.cpu_count(),
    }
    if device.type == "cuda":
        rec["cuda_peak_allocated_mb"] = round(torch.cuda.max_memory_allocated(device) / 2**20, 1)
    del step, batcher
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()
    return rec


def device_name(device):
    if device.type == "cuda":
        return "cuda:" + torch.cuda.get_device_name(device)
    return "cpu"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--benches", default=DEFAULT_BENCHES, help="comma list from: " + ",".join(ALL_BENCHES))
    ap.add_argument("--batch-sizes", default="32,256")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--aug", default="auto", choices=["auto", "gather", "slice", "numpy", "grid_sample"],
        help="random-shift implementation (auto: numpy on CPU, gather on CUDA)",
    )
    ap.add_argument("--episodes", type=int, default=8, help="synthetic episodes of 501 rows")
    args = ap.parse_args()

    benches = [b for b in args.benches.split(",") if b]
    for b in benches:
        if b not in SETUPS:
            ap.error(f"unknown bench {b!r}; choose from {','.join(ALL_BENCHES)}")
    sizes = [int(s) for s in args.batch_sizes.split(",") if s]
    if args.steps < 1:
        ap.error("--steps must be ≥ 1")
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            ap.error("--device cuda but torch.cuda.is_available() is False")
        torch.backends.cudnn.benchmark = True
    aug = args.aug
    if aug == "auto":
        aug = "gather" if device.type == "cuda" else "numpy"
    if aug == "numpy" and device.type == "cuda":
        print("note: --aug numpy shifts on the host before the upload", file=sys.stderr)

    seed_all(args.seed)
    store = FrameStore(np.random.default_rng(args.seed), episodes=args.episodes)
    print(
        f"torch {torch.__version__}, numpy {np.__version__}, device {device_name(device)}, "
        f"threads {torch.get_num_threads()}, aug {aug}, store {store.rows} rows "
        f"({store.frames.nbytes / 2**20:.1f} MiB frames), warmup {args.warmup}, steps {args.steps}",
        file=sys.stderr,
    )
    load = os.getloadavg()[0]
    if device.type == "cpu" and load > 0.5:
        print(
            f"warning: load average {load:.1f} on {os.cpu_count()} CPUs before starting; torch's "
            "OpenMP threads slow down badly when they share cores (seen here: 38 ms → 690 ms "
            "per update with 2 threads beside a 2-core build), so time on an idle machine",
            file=sys.stderr,
        )
    results = []
    for name in benches:
        for bs in sizes:
            rec = run_one(name, bs, args, store, device, aug)
            results.append(rec)
            print(json.dumps(rec), flush=True)

    head = f"{'bench':<28} {'B':>5} {'updates/s':>10} {'ms/update':>10} {'peak RSS MB':>12} {'Δpeak MB':>9}"
    print(head, file=sys.stderr)
    print("-" * len(head), file=sys.stderr)
    for r in results:
        print(
            f"{r['bench']:<28} {r['batch_size']:>5} {r['updates_per_s']:>10.2f} {r['ms_per_update']:>10.1f} "
            f"{r['peak_rss_mb']:>12.0f} {r['peak_rss_increase_mb']:>9.0f}",
            file=sys.stderr,
        )
    print(
        "peak RSS is process-wide and monotone (getrusage); Δpeak = its rise during that bench, "
        "0 when an earlier bench already peaked higher",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
