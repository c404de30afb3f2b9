#!/usr/bin/env python3
"""Write vbpr's test fixtures with h5py and numpy: independent writers of the exact V-D4RL
layouts (84px HDF5 shards, 64px npz episodes), bad inputs, and golden values for the numerics.

Usage: make_fixtures.py OUT_DIR

Writes OUT_DIR/manifest.json describing every fixture and the values the Rust readers must
return. Deterministic: same numpy version -> same files.
"""
import json
import os
import shutil
import sys

import h5py
import numpy as np

GAMMA = 0.99


def frame_checks(frames):
    """Per-row sum and position-weighted sum of a (N, ...) uint8 array (catches permutations)."""
    flat = frames.reshape(frames.shape[0], -1).astype(np.int64)
    weights = (np.arange(flat.shape[1], dtype=np.int64) % 251) + 1
    return flat.sum(axis=1).tolist(), (flat * weights).sum(axis=1).tolist()


def episode_step_types(rows):
    st = np.ones(rows, dtype=np.int64)
    st[0], st[-1] = 0, 2
    return st


def random_episodes(rng, n_episodes, rows, size, action_dim):
    frames, actions, rewards, discounts, step_types = [], [], [], [], []
    for _ in range(n_episodes):
        frames.append(rng.randint(0, 256, size=(rows, 3, size, size)).astype(np.uint8))
        a = rng.uniform(-1, 1, size=(rows, action_dim)).astype(np.float32)
        a[0] = 0.0  # the reset row carries no action
        actions.append(a)
        r = rng.uniform(0, 1, size=rows)
        r[0] = 0.0
        rewards.append(r)
        discounts.append(np.ones(rows))
        step_types.append(episode_step_types(rows))
    return [np.concatenate(x) for x in (frames, actions, rewards, discounts, step_types)]


def write_hdf5(path, observation, action, reward, discount, step_type, skip=(), overrides=None):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    data = dict(observation=observation, action=action, reward=reward, discount=discount, step_type=step_type)
    data.update(overrides or {})
    with h5py.File(path, "w") as f:
        for key, value in data.items():
            if key in skip:
                continue
            # V-D4RL's shards are gzip-compressed and chunked.
            f.create_dataset(key, data=value, compression="gzip", compression_opts=4)


def stripes_episodes(rng, n_episodes, rows, size, action_dim):
    """Learnable data: frame t shows action_dim vertical stripes of random brightness; the
    action at row t+1 is that brightness pattern mapped to [-1, 1]."""
    frames, actions, rewards, discounts, step_types = [], [], [], [], []
    cols = np.minimum(np.arange(size) * action_dim // size, action_dim - 1)
    for _ in range(n_episodes):
        hi = rng.randint(156, 256, size=(rows, action_dim))
        lo = rng.randint(0, 100, size=(rows, action_dim))
        levels = np.where(rng.rand(rows, action_dim) < 0.5, lo, hi)
        img = levels[:, cols]  # (rows, size) brightness per column
        f = np.broadcast_to(img[:, None, None, :], (rows, 3, size, size)).astype(np.uint8).copy()
        a = np.zeros((rows, action_dim), dtype=np.float32)
        a[1:] = levels[:-1] / 127.5 - 1.0
        frames.append(f)
        actions.append(a)
        rewards.append(np.concatenate([[0.0], a[1:].mean(axis=1) + 1.0]))
        discounts.append(np.ones(rows))
        step_types.append(episode_step_types(rows))
    return [np.concatenate(x) for x in (frames, actions, rewards, discounts, step_types)]


def write_npz_episode(path, image, action, reward, discount, skip=(), extra=None):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    t = image.shape[0]
    data = dict(
        image=image,
        action=action,
        reward=reward,
        discount=discount,
        is_first=np.arange(t) == 0,
        is_last=np.arange(t) == t - 1,
        is_terminal=np.zeros(t, dtype=bool),
    )
    data.update(extra or {})
    for key in skip:
        data.pop(key)
    np.savez_compressed(path, **data)


def golden(rng):
    # BPR loss: mean over the batch of ||y/|y| - a/|a|||^2, zero vectors normalised to zero.
    pred = rng.uniform(-1, 1, size=(8, 6)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(8, 6)).astype(np.float32)
    act[3] = 0.0  # zero-norm action: its normalised vector is the zero vector

    def normalize(x):
        n = np.sqrt((x.astype(np.float64) ** 2).sum(axis=1, keepdims=True))
        return x / np.maximum(n, 1e-12)

    loss = float(((normalize(pred) - normalize(act)) ** 2).sum(axis=1).mean())

    # Effective dimension (srank, Kumar et al.): min k with sum_{i<=k} s_i >= (1-eps) sum s_i.
    basis = rng.randn(5, 16)
    z = (rng.randn(64, 5) @ basis + 0.01 * rng.randn(64, 16)).astype(np.float32)
    s = np.linalg.svd(z.astype(np.float64), compute_uv=False)

    def srank(eps):
        c = np.cumsum(s)
        return int(np.searchsorted(c, (1 - eps) * c[-1] - 1e-12) + 1)

    # The paper's zeta: #eigenvalues of (Psi/sqrt(n))^T (Psi/sqrt(n)) above 0.01, on a 256 x 1024
    # matrix shaped like critic features (a decaying spectrum that straddles the threshold).
    n, d = 256, 1024
    u = rng.randn(n, 64) * (0.5 ** (np.arange(64) / 6.0))
    psi = (u @ rng.randn(64, d) / np.sqrt(d) + 0.001 * rng.randn(n, d)).astype(np.float32)
    lam = np.linalg.eigvalsh((psi.astype(np.float64) / np.sqrt(n)).T @ (psi.astype(np.float64) / np.sqrt(n)))
    s_psi = np.linalg.svd(psi.astype(np.float64), compute_uv=False)
    c_psi = np.cumsum(s_psi)
    paper = dict(
        psi=psi.reshape(-1).tolist(), rows=n, cols=d,
        zeta_001=int((lam > 0.01).sum()), zeta_0003=int((lam > 0.003).sum()),
        srank_001=int(np.searchsorted(c_psi, 0.99 * c_psi[-1] - 1e-12) + 1),
    )

    # Adam as torch.optim.Adam computes it (lr 3e-4, betas 0.9/0.999, eps 1e-8), in float64:
    # 3 steps on a 4x3 weight and a 3 bias with given gradients, some tiny (1e-7), where eps
    # decides the step size (with burn's default eps 1e-5 those entries barely move).
    w0, b0 = rng.randn(4, 3), rng.randn(3)
    gw = [rng.randn(4, 3) * 10.0 ** rng.randint(-7, 1, size=(4, 3)) for _ in range(3)]
    gb = [rng.randn(3) * 1e-7 for _ in range(3)]

    def torch_adam(p, grads, lr=3e-4, b1=0.9, b2=0.999, eps=1e-8):
        p, m, v = p.astype(np.float64).copy(), np.zeros_like(p), np.zeros_like(p)
        for t, g in enumerate(grads, start=1):
            m = b1 * m + (1 - b1) * g
            v = b2 * v + (1 - b2) * g * g
            denom = np.sqrt(v) / np.sqrt(1 - b2 ** t) + eps
            p = p - lr / (1 - b1 ** t) * m / denom
        return p

    adam = dict(
        w0=w0.tolist(), b0=b0.tolist(), gw=[g.tolist() for g in gw], gb=[g.tolist() for g in gb],
        w=torch_adam(w0, gw).tolist(), b=torch_adam(b0, gb).tolist(),
        b_eps_1e5=torch_adam(b0, gb, eps=1e-5).tolist(),
    )

    # The baselines' losses (BPR paper appendix): inverse = mean ||a - a_hat||_2; CURL = CE of
    # (z_a W z_pos^T - rowmax) against the diagonal; InfoNCE = -mean diag log_softmax(u u_k^T / 0.1).
    def log_softmax(x):
        x = x - x.max(axis=1, keepdims=True)
        return x - np.log(np.exp(x).sum(axis=1, keepdims=True))

    a = rng.uniform(-1, 1, size=(6, 4)); a_hat = rng.uniform(-1, 1, size=(6, 4))
    z_a, z_pos, w = rng.randn(6, 5) * 0.5, rng.randn(6, 5) * 0.5, rng.rand(5, 5)
    logits = z_a @ w @ z_pos.T
    logits = logits - logits.max(axis=1, keepdims=True)
    u, u_k = np.tanh(rng.randn(6, 5)), np.tanh(rng.randn(6, 5))
    objectives = dict(
        action=a.tolist(), predicted=a_hat.tolist(),
        inverse=float(np.linalg.norm(a - a_hat, axis=1).mean()),
        z_a=z_a.tolist(), z_pos=z_pos.tolist(), w=w.tolist(),
        curl=float(-np.diag(log_softmax(logits)).mean()),
        u=u.tolist(), u_k=u_k.tolist(),
        infonce=float(-np.diag(log_softmax(u @ u_k.T / 0.1)).mean()),
        # DRIML's scoring: dot products / sqrt(d), soft-clipped to 10 * tanh(x / 10).
        infonce_driml=float(-np.diag(log_softmax(10 * np.tanh(u @ u_k.T / np.sqrt(u.shape[1]) / 10))).mean()),
    )

    # Random shift: replicate-pad 4, crop at (dy, dx).
    img = rng.randint(0, 256, size=(2, 12, 12)).astype(np.uint8)
    shifts = [[0, 0], [8, 8], [3, 5], [4, 4], [8, 0]]
    padded = np.pad(img, ((0, 0), (4, 4), (4, 4)), mode="edge")
    shifted = [padded[:, dy:dy + 12, dx:dx + 12].reshape(-1).tolist() for dx, dy in shifts]
    return dict(
        bpr=dict(pred=pred.tolist(), action=act.tolist(), loss=loss),
        zeta=dict(z=z.tolist(), singular_values=s.tolist(), srank_001=srank(0.01), srank_01=srank(0.1),
                  paper_zeta=paper),
        adam=adam,
        objectives=objectives,
        shift=dict(image=img.reshape(-1).tolist(), size=12, channels=2, pad=4, shifts_dx_dy=shifts, expected=shifted),
    )


def main(out):
    if os.path.exists(out):
        shutil.rmtree(out)
    rng = np.random.RandomState(1234)
    manifest = dict(gamma=GAMMA, shards={}, bad=[], datasets={})

    # 84px HDF5, two shards with the dtype variants V-D4RL's writers produce.
    d84 = os.path.join(out, "data", "main", "cheetah_run", "medium", "84px")
    for k, (n_eps, rows) in enumerate([(2, 11), (1, 9)]):
        obs, act, rew, dis, st = random_episodes(rng, n_eps, rows, 84, 6)
        path = os.path.join(d84, f"{k}_cheetah_run_medium.hdf5")
        if k == 0:
            write_hdf5(path, obs, act, rew, dis, st)  # float64 reward/discount, int64 step_type
        else:
            write_hdf5(path, obs, act, rew.astype(np.float32), dis.astype(np.float32), st.astype(np.float64))
        sums, wsums = frame_checks(obs)
        manifest["shards"][path] = dict(
            rows=int(obs.shape[0]), episodes=[[i * rows, rows] for i in range(n_eps)],
            action=act.tolist(), reward=rew.astype(np.float32).tolist(), frame_sum=sums, frame_wsum=wsums)
    manifest["datasets"]["hdf5"] = dict(name="cheetah_run_medium", dir=d84, transitions_nstep3=2 * (11 - 3) + (9 - 3))

    # 64px npz episodes (with an extra proprio key, as some V-D4RL folders have).
    d64 = os.path.join(out, "data", "main", "walker_walk", "medium", "64px")
    for k in range(2):
        rows = 10 + k
        image = rng.randint(0, 256, size=(rows, 64, 64, 3)).astype(np.uint8)
        act = rng.uniform(-1, 1, size=(rows, 6)).astype(np.float32)
        act[0] = 0
        rew = rng.uniform(0, 1, size=rows).astype(np.float32)
        path = os.path.join(d64, f"20220101T00000{k}-ep{k}-{rows}.npz")
        write_npz_episode(path, image, act, rew, np.ones(rows, dtype=np.float32), extra=dict(height=rng.rand(rows)))
        chw = image.transpose(0, 3, 1, 2)
        sums, wsums = frame_checks(chw)
        manifest["shards"][path] = dict(rows=rows, episodes=[[0, rows]], action=act.tolist(),
                                        reward=rew.tolist(), frame_sum=sums, frame_wsum=wsums)
    manifest["datasets"]["npz"] = dict(name="walker_walk_medium_64px", dir=d64)

    # Learnable dataset for the pretraining tests.
    dl = os.path.join(out, "data", "main", "cheetah_run", "medium_expert", "84px")
    for k in range(2):
        obs, act, rew, dis, st = stripes_episodes(rng, 3, 41, 84, 6)
        write_hdf5(os.path.join(dl, f"{k}_cheetah_run_medium_expert.hdf5"), obs, act, rew, dis, st)
    manifest["datasets"]["learnable"] = dict(name="cheetah_run_medium_expert", dir=dl)

    # Cut shards, as V-D4RL's split_hdf5_shards.py makes them (np.array_split by rows): one file of
    # 5 episodes whose last has no LAST row (a collection cut short), the same rows in 12 shards,
    # and the 12 without their first shard (the next one starts mid-episode).
    lens = [25, 25, 25, 25, 20]
    obs, act, rew, dis, st = random_episodes(rng, 5, 25, 84, 6)
    keep = np.ones(len(st), dtype=bool)
    keep[-5:] = False  # the last episode ends after 20 rows, on a MID row
    obs, act, rew, dis, st = obs[keep], act[keep], rew[keep], dis[keep], st[keep]
    assert st[-1] == 1
    base = os.path.join(out, "data", "cut")
    whole_dir, cut_dir, orphan_dir = (os.path.join(base, n) for n in ("whole", "cut", "orphan"))
    write_hdf5(os.path.join(whole_dir, "0_cheetah_run_medium.hdf5"), obs, act, rew, dis, st)
    pieces = [np.array_split(x, 12) for x in (obs, act, rew, dis, st)]
    for k in range(12):
        for d in (cut_dir, orphan_dir) if k > 0 else (cut_dir,):
            write_hdf5(os.path.join(d, f"{k}_cheetah_run_medium.hdf5"), *(p[k] for p in pieces))
    assert pieces[4][1][0] == 1, "shard 1 starts mid-episode"
    manifest["datasets"]["cut"] = dict(whole_dir=whole_dir, cut_dir=cut_dir, orphan_dir=orphan_dir,
                                       episode_lens=lens, transitions_nstep3=sum(l - 3 for l in lens))

    # Bad inputs, one directory each, with the words the error must contain.
    def bad(case, expect, writer):
        d = os.path.join(out, "bad", case)
        os.makedirs(d, exist_ok=True)
        path = writer(d)
        manifest["bad"].append(dict(case=case, dir=d, file=path, expect=expect))

    def good_arrays():
        return random_episodes(np.random.RandomState(7), 2, 8, 84, 6)

    def h5(skip=(), **overrides):
        def w(d):
            obs, act, rew, dis, st = good_arrays()
            p = os.path.join(d, "0.hdf5")
            write_hdf5(p, obs, act, rew, dis, st, skip=skip, overrides=overrides)
            return p
        return w

    obs, act, rew, dis, st = good_arrays()
    bad("missing_key", "missing dataset 'reward'", h5(skip=("reward",)))
    bad("wrong_shape", "'observation' has shape", h5(observation=obs.transpose(0, 2, 3, 1).copy()))
    bad("wrong_dtype", "'observation' has dtype", h5(observation=obs.astype(np.float32)))
    bad("mismatched_lengths", "'action' has shape", h5(action=act[:-1]))
    rew_nan = rew.copy(); rew_nan[5] = np.nan
    bad("nan_reward", "non-finite", h5(reward=rew_nan))
    act_inf = act.copy(); act_inf[3, 2] = np.inf
    bad("inf_action", "non-finite", h5(action=act_inf))
    # (A file that ends mid-episode is fine, a cut shard; an episode running into a FIRST is not.)
    st_nolast = st.copy(); st_nolast[7] = 1
    assert st_nolast[8] == 0
    bad("no_last_row", "has no last row", h5(step_type=st_nolast))
    st_bad = st.copy(); st_bad[4] = 7
    bad("bad_step_type", "step_type 7", h5(step_type=st_bad))

    def truncated(d):
        p = os.path.join(d, "0.hdf5")
        h5()(d)
        size = os.path.getsize(p)
        with open(p, "r+b") as f:
            f.truncate(size // 2)
        return p
    bad("truncated", "0.hdf5", truncated)

    def garbage(d):
        p = os.path.join(d, "0.hdf5")
        with open(p, "wb") as f:
            f.write(np.random.RandomState(3).bytes(4096))
        return p
    bad("not_hdf5", "not a readable HDF5 file", garbage)

    def empty(d):
        with open(os.path.join(d, "README.txt"), "w") as f:
            f.write("no shards here\n")
        return d
    bad("no_shards", "no shard files", empty)

    def npz_missing(d):
        p = os.path.join(d, "ep-10.npz")
        write_npz_episode(p, np.zeros((10, 64, 64, 3), np.uint8), np.zeros((10, 6), np.float32),
                          np.zeros(10, np.float32), np.ones(10, np.float32), skip=("is_last",))
        return p
    bad("npz_missing_key", "missing array 'is_last'", npz_missing)

    def npz_truncated(d):
        p = os.path.join(d, "ep-10.npz")
        write_npz_episode(p, np.random.RandomState(5).randint(0, 256, (10, 64, 64, 3)).astype(np.uint8),
                          np.ones((10, 6), np.float32), np.zeros(10, np.float32), np.ones(10, np.float32))
        size = os.path.getsize(p)
        with open(p, "r+b") as f:
            f.truncate(size // 2)
        return p
    bad("npz_truncated", "ep-10.npz", npz_truncated)

    def zero_actions(d):
        obs, act, rew, dis, st = good_arrays()
        p = os.path.join(d, "0.hdf5")
        write_hdf5(p, obs, np.zeros_like(act), rew, dis, st)
        return p
    manifest["zero_actions"] = None
    bad("zero_norm_actions", "zero norm", zero_actions)

    def npz_nan_reward(d):
        p = os.path.join(d, "ep-10.npz")
        r = np.zeros(10, np.float32); r[4] = np.nan
        write_npz_episode(p, np.zeros((10, 64, 64, 3), np.uint8), np.ones((10, 6), np.float32),
                          r, np.ones(10, np.float32))
        return p
    bad("npz_nan_reward", "non-finite", npz_nan_reward)

    def mismatched_frames(d):
        obs, act, rew, dis, st = good_arrays()
        write_hdf5(os.path.join(d, "0.hdf5"), obs, act, rew, dis, st)
        p = os.path.join(d, "1.hdf5")
        write_hdf5(p, obs[:, :, :64, :64].copy(), act, rew, dis, st)
        return p
    bad("mismatched_frame_shapes", "differ from", mismatched_frames)

    def short_episodes(d):
        obs, act, rew, dis, st = random_episodes(np.random.RandomState(9), 3, 3, 84, 6)
        p = os.path.join(d, "0.hdf5")
        write_hdf5(p, obs, act, rew, dis, st)
        return p
    bad("episodes_shorter_than_nstep", "long enough for a 3-step sample", short_episodes)

    manifest["golden"] = golden(rng)
    manifest["state"] = state_fixtures(os.path.join(out, "state"))
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f)
    print(f"fixtures written to {out}")


def qlearning_transitions(obs, act, rew, terminals, timeouts=None, max_steps=1000):
    """The transitions d4rl.qlearning_dataset builds (terminate_on_end=False), written from its
    documented semantics: next = the following row, a row at a timeout (or, without timeouts,
    the max_steps-th step of an episode) dropped, a terminal row kept with done = 1."""
    out = dict(observations=[], actions=[], rewards=[], next_observations=[], terminals=[], dropped=[])
    step = 0
    for i in range(len(rew) - 1):
        final = bool(timeouts[i]) if timeouts is not None else step == max_steps - 1
        if final:
            step = 0
            out["dropped"].append(i)
            continue
        if terminals[i]:
            step = 0
        out["observations"].append(obs[i].tolist())
        out["actions"].append(act[i].tolist())
        out["rewards"].append(float(np.float32(rew[i])))
        out["next_observations"].append(obs[i + 1].tolist())
        out["terminals"].append(1.0 if terminals[i] else 0.0)
        step += 1
    return out


def state_fixtures(root):
    """D4RL files and a Minari dataset written with h5py, with the transitions a reader must
    return, and bad files."""
    rng = np.random.RandomState(77)
    man = dict(d4rl_root=os.path.join(root, "d4rl"), bad=[])
    # A D4RL file: an episode cut by a timeout (row 9), one ended by a terminal (row 16), and a
    # last one running to the end of the file. Bools as h5py writes them, next_observations
    # present but unlike the next row (qlearning_dataset ignores it: a reader that took it
    # would fail the transitions).
    n, d, a = 25, 3, 2
    obs = rng.randn(n, d).astype(np.float32)
    act = rng.uniform(-1, 1, (n, a)).astype(np.float32)
    rew = rng.randn(n).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[9] = True
    terminals[16] = True
    path = os.path.join(man["d4rl_root"], "halfcheetah_medium_expert-v2.hdf5")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with h5py.File(path, "w") as f:
        f["observations"], f["actions"], f["rewards"] = obs, act, rew
        f["terminals"], f["timeouts"] = terminals, timeouts
        f["next_observations"] = np.roll(obs, -1, axis=0) + 1000.0
        f["infos/qpos"] = rng.randn(n, 2)
    man["d4rl"] = dict(name="halfcheetah-medium-expert-v2", path=path, obs_dim=d, action_dim=a,
                       expected=qlearning_transitions(obs, act, rew, terminals, timeouts),
                       episode_returns=[float(rew[:10].astype(np.float64).sum()),
                                        float(rew[10:17].astype(np.float64).sum()),
                                        float(rew[17:].astype(np.float64).sum())])
    # Without timeouts: qlearning_dataset cuts every 1000 steps (and a terminal restarts the
    # count one step late, as its counter does).
    n2 = 1006
    obs2 = rng.randn(n2, 2).astype(np.float32)
    act2 = rng.uniform(-1, 1, (n2, 1)).astype(np.float32)
    rew2 = rng.randn(n2).astype(np.float32)
    term2 = np.zeros(n2, dtype=bool)
    term2[3] = True
    path2 = os.path.join(man["d4rl_root"], "hopper_medium-v2.hdf5")
    with h5py.File(path2, "w") as f:
        f["observations"], f["actions"], f["rewards"], f["terminals"] = obs2, act2, rew2, term2
        f["next_observations"] = np.roll(obs2, -1, axis=0) - 1000.0
    exp2 = qlearning_transitions(obs2, act2, rew2, term2)
    man["d4rl_no_timeouts"] = dict(path=path2, transitions=len(exp2["rewards"]), dropped=exp2["dropped"],
                                   expected=exp2,
                                   first_next=exp2["next_observations"][0])
    # Minari, as Minari 0.5 writes it: a root group that tracks creation order, 11 episodes
    # (so that episode_10 sorts before episode_2 by name and after episode_9 by number), each
    # array chunked with an unlimited first axis, an infos group per episode, the episode
    # attributes and the whole metadata.json.
    mdir = os.path.join(root, "minari", "mujoco", "halfcheetah", "expert-v0")
    mfile = os.path.join(mdir, "data", "main_data.hdf5")
    os.makedirs(os.path.dirname(mfile), exist_ok=True)
    expected = dict(observations=[], actions=[], rewards=[], next_observations=[], terminals=[])
    returns = []
    lengths = [5, 7, 3, 4, 6, 2, 5, 3, 4, 2, 6]

    def growable(g, key, values):
        g.create_dataset(key, data=values, maxshape=(None,) + values.shape[1:], chunks=True)

    with h5py.File(mfile, "w", track_order=True) as f:
        for e, t in enumerate(lengths):
            o = rng.randn(t + 1, d).astype(np.float64)
            ac = rng.uniform(-1, 1, (t, a)).astype(np.float32)
            r = rng.randn(t).astype(np.float64)
            term = np.zeros(t, dtype=bool)
            trunc = np.zeros(t, dtype=bool)
            (term if e % 2 == 0 else trunc)[-1] = True
            g = f.create_group(f"episode_{e}", track_order=True)
            for key, values in [("observations", o), ("actions", ac), ("rewards", r),
                                ("terminations", term), ("truncations", trunc)]:
                growable(g, key, values)
            infos = g.create_group("infos")
            growable(infos, "x_position", rng.randn(t + 1))
            growable(infos, "reward_run", rng.randn(t + 1))
            g.attrs["id"] = e
            g.attrs["total_steps"] = t
            g.attrs["seed"] = 1000 + e
            expected["observations"] += o[:-1].astype(np.float32).tolist()
            expected["next_observations"] += o[1:].astype(np.float32).tolist()
            expected["actions"] += ac.tolist()
            expected["rewards"] += r.astype(np.float32).tolist()
            expected["terminals"] += term.astype(np.float64).tolist()
            returns.append(float(r.sum()))
        f.attrs["total_episodes"] = len(lengths)
        f.attrs["total_steps"] = sum(lengths)
    env_spec = dict(id="HalfCheetah-v5", entry_point="gymnasium.envs.mujoco.half_cheetah_v5:HalfCheetahEnv",
                    reward_threshold=4800.0, nondeterministic=False, max_episode_steps=1000,
                    order_enforce=True, disable_env_checker=False, kwargs={}, additional_wrappers=[],
                    vector_entry_point=None)
    box = lambda n: json.dumps(dict(type="Box", dtype="float64", shape=[n], low=[-1e308] * n, high=[1e308] * n))
    with open(os.path.join(mdir, "data", "metadata.json"), "w") as f:
        json.dump(dict(dataset_id="mujoco/halfcheetah/expert-v0", total_episodes=len(lengths),
                       total_steps=sum(lengths), data_format="hdf5", env_spec=json.dumps(env_spec),
                       eval_env_spec=json.dumps(env_spec), algorithm_name="SAC", author=["vbpr fixtures"],
                       author_email=["none"], code_permalink="none", minari_version="0.5.4",
                       ref_min_score=-100.0, ref_max_score=900.0, num_episodes_average_score=100,
                       dataset_size=0.1, description="a fixture", requirements=["mujoco>=3"],
                       observation_space=box(d), action_space=box(a)), f)
    man["minari"] = dict(root=os.path.join(root, "minari"), id="mujoco/halfcheetah/expert-v0",
                         expected=expected, episode_returns=returns, env="HalfCheetah-v5",
                         reference=[-100.0, 900.0], transitions=sum(lengths), episodes=len(lengths))
    # Bad D4RL files, each with the text its error must contain.
    def bad(case, expect, fill):
        p = os.path.join(root, "bad", case, "walker2d_medium-v2.hdf5")
        os.makedirs(os.path.dirname(p), exist_ok=True)
        with h5py.File(p, "w") as f:
            f["observations"] = obs
            f["terminals"] = terminals
            fill(f)
        man["bad"].append(dict(case=case, path=p, expect=expect))
    bad("missing_actions", "'actions'", lambda f: f.__setitem__("rewards", rew))
    bad("nan_reward", "non-finite", lambda f: (f.__setitem__("actions", act),
                                               f.__setitem__("rewards", np.where(np.arange(n) == 4, np.nan, rew))))
    bad("short_actions", "expected 25 rows", lambda f: (f.__setitem__("actions", act[:-3]),
                                                        f.__setitem__("rewards", rew)))
    trunc = os.path.join(root, "bad", "truncated", "walker2d_medium-v2.hdf5")
    os.makedirs(os.path.dirname(trunc), exist_ok=True)
    with open(path, "rb") as src:
        data = src.read()
    with open(trunc, "wb") as dst:
        dst.write(data[: len(data) // 3])
    man["bad"].append(dict(case="truncated", path=trunc, expect="walker2d_medium-v2.hdf5"))
    return man


if __name__ == "__main__":
    main(sys.argv[1])
