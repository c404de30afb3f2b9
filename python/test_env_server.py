#!/usr/bin/env python3
"""End-to-end check of vbpr_env_server.py through a subprocess.

Run with the project's venv Python (no pytest needed), either as a script

    MUJOCO_GL=egl ~/.cache/vbpr/venv/bin/python python/test_env_server.py

(exits non-zero if any check fails; prints "N passed, M failed" at the end)
or through unittest, one test per group of checks:

    MUJOCO_GL=egl ~/.cache/vbpr/venv/bin/python -m unittest python/test_env_server.py -v

The distraction checks compare the server's reset frames with golden frames
rendered by V-D4RL's own Distracting Control Suite code
(tests/fixtures/distraction_golden/frames.npz, made by
tests/golden/vd4rl_golden_frames.py) on synthetic DAVIS-layout backgrounds that
tests/golden/make_backgrounds.py writes into a temporary folder.
"""

import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import traceback
import unittest
import zlib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SERVER = os.path.join(HERE, 'vbpr_env_server.py')
SCRIPTS = os.path.join(ROOT, 'tests', 'golden')
GOLDEN = os.path.join(ROOT, 'tests', 'fixtures', 'distraction_golden',
                      'frames.npz')
sys.path.insert(0, HERE)
sys.path.insert(0, SCRIPTS)
import vbpr_env_server as srv  # noqa: E402  (PNG helpers, constants)

os.environ.setdefault('MUJOCO_GL', 'egl')

RESULTS = []
TIMINGS = {}


def check(name, cond, detail=''):
  RESULTS.append((name, bool(cond)))
  print('%s %s%s' % ('PASS' if cond else 'FAIL', name,
                     (': ' + detail) if detail and not cond else ''))
  sys.stdout.flush()


class ServerError(Exception):
  pass


class Client:
  """Minimal protocol client (mirrors what the Rust side does)."""

  def __init__(self, log_path=None):
    # The server's stderr, kept only when something failed: a clean close()
    # removes a log this client made (an error message names it).
    self._own_log = log_path is None
    if self._own_log:
      fd, log_path = tempfile.mkstemp(prefix='vbpr_srv_', suffix='.log')
      os.close(fd)
    self.log_path = log_path
    self._log = open(self.log_path, 'wb')
    self.proc = subprocess.Popen(
        [sys.executable, '-u', SERVER], stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=self._log, bufsize=0)
    self.frame_shape = None

  def _read(self, n):
    buf = b''
    while len(buf) < n:
      chunk = self.proc.stdout.read(n - len(buf))
      if not chunk:
        raise EOFError('server closed stdout (log: %s)' % self.log_path)
      buf += chunk
    return buf

  def _send(self, data):
    self.proc.stdin.write(data)
    self.proc.stdin.flush()

  def _status(self):
    status = self._read(1)[0]
    if status == 1:
      n = struct.unpack('<I', self._read(4))[0]
      raise ServerError(self._read(n).decode())
    if status != 0:
      raise AssertionError('bad status byte %d' % status)

  def _obs(self):
    has_frame = self._read(1)[0]
    frame = None
    if has_frame:
      c, h, w = self.frame_shape
      frame = np.frombuffer(self._read(c * h * w), np.uint8).reshape(c, h, w)
    s = struct.unpack('<I', self._read(4))[0]
    state = np.frombuffer(self._read(4 * s), '<f4')
    return frame, state

  def init(self, cfg):
    body = json.dumps(cfg).encode()
    self._send(b'\x01' + struct.pack('<I', len(body)) + body)
    self._status()
    n = struct.unpack('<I', self._read(4))[0]
    info = json.loads(self._read(n).decode())
    self.frame_shape = info['frame_shape']
    return info

  def init_raw(self, body):
    self._send(b'\x01' + struct.pack('<I', len(body)) + body)
    self._status()
    n = struct.unpack('<I', self._read(4))[0]
    return json.loads(self._read(n).decode())

  def reset(self):
    self._send(b'\x02')
    self._status()
    return self._obs()

  def step(self, action):
    a = np.asarray(action, '<f4')
    self._send(b'\x03' + struct.pack('<I', a.size) + a.tobytes())
    self._status()
    reward, discount, last = struct.unpack('<ddB', self._read(17))
    frame, state = self._obs()
    return reward, discount, bool(last), frame, state

  def ping(self):
    self._send(b'\x05')
    self._status()

  def close(self):
    self._send(b'\x04')
    self._status()
    rc = self.proc.wait(timeout=30)
    self._close_pipes()
    if rc == 0 and self._own_log:
      os.remove(self.log_path)
    return rc

  def kill(self):
    if self.proc.poll() is None:
      self.proc.kill()
      self.proc.wait()
    self._close_pipes()

  def _close_pipes(self):
    for pipe in (self.proc.stdin, self.proc.stdout):
      try:
        pipe.close()
      except OSError:
        pass
    self._log.close()


def cfg(domain='cheetah', task='run', seed=0, render=True, mode='none',
        level='easy', kinds=('color', 'camera', 'background'), bg=None,
        dseed=None, repeat=2, size=84):
  c = {'domain': domain, 'task': task, 'seed': seed, 'height': size,
       'width': size, 'camera': 0, 'action_repeat': repeat, 'render': render}
  if mode != 'none' or bg:
    c['distraction'] = {'mode': mode, 'level': level, 'kinds': list(kinds),
                        'backgrounds_dir': bg, 'seed': dseed}
  return c


def actions(n, dim, seed=123):
  rng = np.random.RandomState(seed)
  return rng.uniform(-1.2, 1.2, size=(n, dim)).astype(np.float32)


def rollout(client, acts):
  frames, rewards, states, discounts = [], [], [], []
  f, s = client.reset()
  frames.append(f)
  states.append(s)
  for a in acts:
    r, d, last, f, s = client.step(a)
    frames.append(f)
    rewards.append(r)
    discounts.append(d)
    states.append(s)
  return frames, rewards, states, discounts


def expect_error(client, fn, substring, name):
  try:
    fn()
  except ServerError as e:
    check(name, substring in str(e), 'message %r lacks %r' % (str(e),
                                                              substring))
    return
  check(name, False, 'no error raised')


# --------------------------------------------------------------------------
# PNG helpers for generated backgrounds
# --------------------------------------------------------------------------

def _paeth(a, b, c):
  p = a + b - c
  pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
  if pa <= pb and pa <= pc:
    return a
  return b if pb <= pc else c


def encode_png(img, filters=(0, 1, 2, 3, 4), rgba=False):
  """Encodes (H, W, 3) uint8; cycles row filters to exercise the decoder."""
  h, w, _ = img.shape
  if rgba:
    img = np.concatenate([img, np.full((h, w, 1), 200, np.uint8)], axis=2)
  bpp = img.shape[2]
  rows = [bytes(img[y].reshape(-1)) for y in range(h)]
  out = bytearray()
  prev = bytes(w * bpp)
  for y, row in enumerate(rows):
    ft = filters[y % len(filters)]
    line = bytearray(len(row))
    for i, x in enumerate(row):
      a = row[i - bpp] if i >= bpp else 0
      b = prev[i]
      c = prev[i - bpp] if i >= bpp else 0
      pred = (0, a, b, (a + b) >> 1, _paeth(a, b, c))[ft]
      line[i] = (x - pred) & 0xFF
    out.append(ft)
    out += line
    prev = row

  def chunk(t, data):
    return (struct.pack('>I', len(data)) + t + data +
            struct.pack('>I', zlib.crc32(t + data) & 0xFFFFFFFF))

  ihdr = struct.pack('>IIBBBBB', w, h, 8, 6 if rgba else 2, 0, 0, 0)
  return (srv._PNG_SIG + chunk(b'IHDR', ihdr) +
          chunk(b'IDAT', zlib.compress(bytes(out))) + chunk(b'IEND', b''))


def make_backgrounds(root, n=5, davis_layout=False):
  base = os.path.join(root, 'JPEGImages', '480p') if davis_layout else root
  rng = np.random.RandomState(7)
  for k in range(n):
    folder = os.path.join(base, 'video%02d' % k)
    os.makedirs(folder, exist_ok=True)
    h, w = 36, 64
    img = np.zeros((h, w, 3), np.uint8)
    colour = rng.randint(0, 256, size=3)
    img[:] = colour
    img[::6, :] = 255 - colour          # stripes so the image is not flat
    img[:, ::8] = (colour // 2)
    # frame 00000 is the one the server must use; 00001 is a decoy
    with open(os.path.join(folder, '00000.png'), 'wb') as f:
      f.write(encode_png(img, filters=(0, 1, 2, 3, 4)))
    with open(os.path.join(folder, '00001.png'), 'wb') as f:
      f.write(encode_png(np.zeros_like(img), filters=(0,)))
  return root


# --------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------

SKY_ROWS = slice(0, 8)   # cheetah side camera: top rows show only the sky


def test_png_decoder():
  rng = np.random.RandomState(0)
  img = rng.randint(0, 256, size=(13, 17, 3)).astype(np.uint8)
  for rgba in (False, True):
    dec = srv.decode_png(encode_png(img, rgba=rgba))
    check('png decoder round trip (all filters, rgba=%s)' % rgba,
          np.array_equal(dec, img))
  r = srv.resize_bilinear(img, 40, 9)
  check('bilinear resize shape', r.shape == (40, 9, 3) and r.dtype == np.uint8)


def test_basic(acts):
  c = Client()
  try:
    c.ping()
    check('ping before init', True)
    expect_error(c, c.reset, 'INIT', 'reset before init -> error')
    info = c.init(cfg())
    check('init info', info['action_dim'] == 6 and info['state_dim'] == 17 and
          info['frame_shape'] == [3, 84, 84] and
          info['action_min'] == [-1.0] * 6 and info['action_max'] == [1.0] * 6,
          str(info))
    expect_error(c, lambda: c.step(acts[0]), 'RESET', 'step before reset')
    t0 = time.time()
    frames, rewards, states, disc = rollout(c, acts)
    TIMINGS['rendered step+reset (none)'] = (time.time() - t0) / (len(acts) + 1)
    check('frame shape/dtype', frames[0].shape == (3, 84, 84) and
          frames[0].dtype == np.uint8)
    check('state length', all(s.shape == (17,) for s in states))
    check('discounts are 1 mid-episode', all(d == 1.0 for d in disc))

    # Same seed through a re-INIT of the same process -> identical.
    c.init(cfg())
    frames2, rewards2, states2, _ = rollout(c, acts)
    check('re-INIT same seed: identical frames',
          all(np.array_equal(a, b) for a, b in zip(frames, frames2)))
    check('re-INIT same seed: identical rewards/states',
          rewards == rewards2 and
          all(np.array_equal(a, b) for a, b in zip(states, states2)))

    # Errors keep the server alive.
    expect_error(c, lambda: c.step(np.zeros(5)), 'expected 6 actions, got 5',
                 'wrong action length')
    bad = np.zeros(6, np.float32)
    bad[2] = np.nan
    expect_error(c, lambda: c.step(bad), 'NaN', 'NaN action')
    expect_error(c, lambda: c.init(cfg(task='fly')), 'unknown task cheetah_fly',
                 'unknown task')
    expect_error(c, lambda: c.init(cfg(domain='nope')), 'unknown domain nope',
                 'unknown domain')
    expect_error(c, lambda: c.init_raw(b'{"domain": "cheetah", '), 'bad JSON',
                 'bad JSON')
    expect_error(c, lambda: c.init(cfg(domain='humanoid', task='walk',
                                       mode='train', kinds=['camera'])),
                 'camera distraction is not supported for domain humanoid',
                 'humanoid camera distraction -> error')
    expect_error(c, lambda: c.init(cfg(domain='humanoid', task='walk',
                                       mode='train', kinds=['background'])),
                 'background distraction is not supported for domain humanoid',
                 'humanoid background distraction -> error (as V-D4RL)')
    expect_error(c, lambda: c.init(cfg(mode='train', kinds=['background'])),
                 'background distraction needs', 'background without dir')
    # A failed INIT keeps the previous env: stepping still works.
    r = c.step(acts[0])
    check('server still serves after errors', len(r) == 5)

    # PING round trip.
    n = 1000
    t0 = time.perf_counter()
    for _ in range(n):
      c.ping()
    TIMINGS['ping round trip'] = (time.perf_counter() - t0) / n
    print('PING: %.1f us per round trip over %d pings' %
          (TIMINGS['ping round trip'] * 1e6, n))
    rc = c.close()
    check('CLOSE exits 0', rc == 0, 'rc=%s' % rc)
  except Exception:
    traceback.print_exc()
    check('basic protocol (exception, see traceback)', False)
    c.kill()
    return None
  return frames, rewards, states


def test_direct_dm_control(acts, frames, rewards, states):
  """Reference run in this process with dm_control itself."""
  from dm_control import suite
  env = suite.load('cheetah', 'run', task_kwargs={'random': 0},
                   visualize_reward=False)
  spec = env.action_spec()
  ts = env.reset()
  s0 = np.concatenate([np.asarray(v, np.float32).ravel()
                       for v in ts.observation.values()])
  check('reset state equals direct dm_control', np.array_equal(s0, states[0]))
  f0 = env.physics.render(height=84, width=84, camera_id=0).transpose(2, 0, 1)
  check('reset frame equals direct physics.render (channel-first)',
        np.array_equal(f0, frames[0]),
        'max abs diff %d' % np.abs(f0.astype(int) - frames[0]).max())
  ok_r, ok_s = True, True
  for i, a in enumerate(acts):
    x = np.clip(a.astype(np.float64), -1, 1)
    act = spec.minimum + (spec.maximum - spec.minimum) / 2.0 * (x + 1.0)
    total = 0.0
    for _ in range(2):
      ts = env.step(act)
      total += ts.reward
    s = np.concatenate([np.asarray(v, np.float32).ravel()
                        for v in ts.observation.values()])
    ok_r &= abs(total - rewards[i]) < 1e-12
    ok_s &= np.array_equal(s, states[i + 1])
  check('reward = sum over 2 repeated physics steps (direct dm_control)', ok_r,
        'server %s' % rewards)
  check('states equal direct dm_control', ok_s)


def test_state_only(acts, rewards, states):
  c = Client()
  try:
    info = c.init(cfg(render=False))
    check('render false: frame_shape null', info['frame_shape'] is None)
    f, s, = c.reset()
    rs = []
    t0 = time.time()
    for a in acts:
      r, d, last, f2, s2 = c.step(a)
      rs.append(r)
    TIMINGS['state-only step'] = (time.time() - t0) / len(acts)
    check('render false: no frame, same rewards', f is None and f2 is None and
          rs == rewards and np.array_equal(s2, states[-1]))
    # Episode end: cheetah has 1000 steps = 500 actions with repeat 2.
    c.init(cfg(render=False, repeat=7))
    c.reset()
    n, last, d = 0, False, None
    while not last:
      _, d, last, _, _ = c.step(np.zeros(6))
      n += 1
    check('episode ends after ceil(1000/7) steps with last=1',
          n == 143 and d == 1.0, 'n=%d discount=%s' % (n, d))
    expect_error(c, lambda: c.step(np.zeros(6)), 'RESET',
                 'step after last -> error')
    c.reset()
    c.step(np.zeros(6))
    check('reset after episode end works', True)
    c.close()
  except Exception:
    traceback.print_exc()
    check('state-only (exception)', False)
    c.kill()


def test_gymnasium():
  """Gymnasium MuJoCo envs (the D4RL half): state only, the same returns as
  Gymnasium driven directly with the same seed and actions, termination with
  discount 0 (Hopper falls under zero torque), determinism per seed."""
  import gymnasium
  c = Client()
  try:
    info = c.init({'gymnasium': 'HalfCheetah-v5', 'seed': 3})
    check('gymnasium: 17-d state, 6 actions, no frame',
          info['state_dim'] == 17 and info['action_dim'] == 6
          and info['frame_shape'] is None)
    rng = np.random.RandomState(0)
    acts = rng.uniform(-1, 1, (20, 6)).astype(np.float32)
    f, s0 = c.reset()
    got = [c.step(a)[0] for a in acts]
    env = gymnasium.make('HalfCheetah-v5')
    o, _ = env.reset(seed=3)
    want = [float(env.step(a.astype(np.float64))[1]) for a in acts]
    check('gymnasium: same observation and rewards as Gymnasium itself',
          f is None and np.array_equal(s0, o.astype(np.float32))
          and np.allclose(got, want, rtol=0, atol=1e-9), '%s vs %s' % (got[:3], want[:3]))
    c.init({'gymnasium': 'Hopper-v5', 'seed': 0})
    c.reset()
    n, last, d = 0, False, None
    while not last:
      _, d, last, _, _ = c.step(np.zeros(3))
      n += 1
    check('gymnasium: Hopper terminates under zero torque with discount 0',
          n < 1000 and d == 0.0, 'n=%d discount=%s' % (n, d))
    expect_error(c, lambda: c.init({'gymnasium': 'Ant-v5'}),
                 'unknown Gymnasium environment Ant-v5', 'unknown gym env')
    c.close()
  except Exception:
    traceback.print_exc()
    check('gymnasium (exception)', False)
    c.kill()


def test_distractions(acts, none_frames, none_rewards, bg_root):
  short = acts[:3]
  a = Client()
  b = Client()
  try:
    # --- train:easy colour + camera -----------------------------------
    tcfg = cfg(mode='train', kinds=['color', 'camera'])
    a.init(tcfg)
    b.init(tcfg)
    t0 = time.time()
    fa1, ra1, _, _ = rollout(a, short)
    TIMINGS['rendered step+reset (train colour+camera)'] = (
        (time.time() - t0) / (len(short) + 1))
    fb1, rb1, _, _ = rollout(b, short)
    fa2, _ = a.reset()
    fb2, _ = b.reset()
    check('train:easy identical across two server processes',
          all(np.array_equal(x, y) for x, y in zip(fa1 + [fa2], fb1 + [fb2])))
    check('train:easy sky identical across resets',
          np.array_equal(fa1[0][:, SKY_ROWS], fa2[:, SKY_ROWS]))
    check('train:easy differs from none (same physics state)',
          not np.array_equal(fa1[0], none_frames[0]))
    check('train: rewards identical to none (pixel-only)',
          ra1 == none_rewards[:len(short)])

    # none: sanity, sky rows are state independent across resets
    b.init(cfg())
    n1, _ = b.reset()
    n2, _ = b.reset()
    check('none: sky rows identical across resets (sanity)',
          np.array_equal(n1[:, SKY_ROWS], n2[:, SKY_ROWS]))
    check('train:easy sky differs from none sky',
          not np.array_equal(n1[:, SKY_ROWS], fa1[0][:, SKY_ROWS]))

    # --- test:easy -------------------------------------------------------
    a.init(cfg(mode='test', kinds=['color', 'camera']))
    e1, re1, _, _ = rollout(a, short)
    e2, _ = a.reset()
    e3, _ = a.reset()
    check('test:easy differs from none at episode 1 (same physics state)',
          not np.array_equal(e1[0], none_frames[0]))
    check('test:easy differs from train:easy',
          not np.array_equal(e1[0], fa1[0]))
    check('test:easy sky differs between resets',
          not np.array_equal(e1[0][:, SKY_ROWS], e2[:, SKY_ROWS]) and
          not np.array_equal(e2[:, SKY_ROWS], e3[:, SKY_ROWS]))
    check('test: rewards identical to none (pixel-only)',
          re1 == none_rewards[:len(short)])
    b.init(cfg(mode='test', kinds=['color', 'camera']))
    g1, _ = b.reset()
    g2, _ = b.reset()
    check('test:easy reproducible across processes',
          np.array_equal(g1, e1[0]) and np.array_equal(g2, e2))
    b.init(cfg(mode='test', kinds=['color', 'camera'], dseed=99))
    h1, _ = b.reset()
    check('test:easy distraction seed changes the draw',
          not np.array_equal(h1, e1[0]))

    # --- colour only: camera unchanged -> sky unchanged -------------------
    b.init(cfg(mode='train', kinds=['color']))
    c1, _ = b.reset()
    check('colour only: frame differs from none, sky unchanged',
          not np.array_equal(c1, none_frames[0]) and
          np.array_equal(c1[:, SKY_ROWS], n1[:, SKY_ROWS]))

    # --- background --------------------------------------------------------
    b.init(cfg(mode='train', kinds=['background'], bg=bg_root))
    t0 = time.time()
    fbg, rbg, _, _ = rollout(b, short)
    TIMINGS['rendered step+reset (train background)'] = (
        (time.time() - t0) / (len(short) + 1))
    diff = np.abs(fbg[0].astype(int) - none_frames[0]).mean()
    sky_diff = np.abs(fbg[0][:, SKY_ROWS].astype(int) -
                      n1[:, SKY_ROWS]).mean()
    check('background visibly changes the frame',
          diff > 10 and sky_diff > 20,
          'mean abs diff %.1f, sky %.1f' % (diff, sky_diff))
    check('background: rewards identical to none',
          rbg == none_rewards[:len(short)])
    b.init(cfg(mode='test', kinds=['color', 'camera', 'background'],
               bg=bg_root))
    skies = []
    for _ in range(4):
      f, _ = b.reset()
      skies.append(f[:, SKY_ROWS].copy())
    check('test:easy all kinds: sky differs between resets',
          len({s.tobytes() for s in skies}) == 4)

    # DAVIS layout + JPEG without Pillow.
    davis = tempfile.mkdtemp(prefix='vbpr_davis_')
    try:
      make_backgrounds(davis, n=2, davis_layout=True)
      b.init(cfg(mode='train', kinds=['background'], bg=davis))
      f, _ = b.reset()
      check('DAVIS layout (JPEGImages/480p) accepted',
            not np.array_equal(f, none_frames[0]))
      jpg_dir = os.path.join(davis, 'JPEGImages', '480p', 'bear')
      os.makedirs(jpg_dir)
      with open(os.path.join(jpg_dir, '00000.jpg'), 'wb') as fh:
        fh.write(b'\xff\xd8\xff\xe0 not really a jpeg')
      for name in srv.DAVIS17_TRAINING_VIDEOS[1:4]:
        os.makedirs(os.path.join(davis, 'JPEGImages', '480p', name))
        shutil.copy(os.path.join(jpg_dir, '00000.jpg'),
                    os.path.join(davis, 'JPEGImages', '480p', name))
      try:
        import PIL  # noqa: F401
        has_pil = True
      except ImportError:
        has_pil = False
      if not has_pil:
        expect_error(b, lambda: b.init(cfg(mode='train', kinds=['background'],
                                           bg=davis)),
                     'JPEG backgrounds need Pillow', 'JPEG without Pillow')
      else:
        expect_error(b, lambda: b.init(cfg(mode='train', kinds=['background'],
                                           bg=davis)),
                     'cannot read background', 'broken JPEG -> error')
    finally:
      shutil.rmtree(davis, ignore_errors=True)
    b.ping()
    check('alive after background errors', True)
    a.close()
    b.close()
  except Exception:
    traceback.print_exc()
    check('distractions (exception)', False)
    a.kill()
    b.kill()


# --------------------------------------------------------------------------
# V-D4RL parity of the distractions
# --------------------------------------------------------------------------

# A case passes when the mean absolute difference (over all pixels and
# channels) is below this and at least GOLDEN_MIN_FRACTION of the pixels
# are within GOLDEN_WITHIN levels in every channel.
GOLDEN_MAX_MEAN_DIFF = 2.0
GOLDEN_WITHIN = 8
GOLDEN_MIN_FRACTION = 0.95
ALL_KINDS = ['color', 'camera', 'background']


def make_davis_backgrounds(root):
  """The synthetic DAVIS-layout videos the golden frames were made with."""
  import make_backgrounds  # pylint: disable=import-outside-toplevel
  make_backgrounds.write_backgrounds(root, frames=2)
  return root


def golden_case_cfg(key, davis, size):
  """INIT config of a golden key: '<domain>_<task>/none' or
  '<domain>_<task>/<level>/<color|camera|background|all>'."""
  parts = key.split('/')
  domain, task = parts[0].split('_', 1)
  if parts[1] == 'none':
    return cfg(domain, task, size=size)
  level, kind = parts[1], parts[2]
  kinds = ALL_KINDS if kind == 'all' else [kind]
  return cfg(domain, task, mode='train', level=level, kinds=kinds, bg=davis,
             size=size)


def frame_agreement(frame, golden):
  """(mean abs diff, fraction of pixels within GOLDEN_WITHIN) of two HWC
  uint8 frames."""
  d = np.abs(frame.astype(np.int32) - golden.astype(np.int32))
  return float(d.mean()), float((d.max(axis=2) <= GOLDEN_WITHIN).mean())


def golden_frame_keys(data):
  return sorted(k for k in data.files
                if k != 'manifest' and not k.startswith('params/'))


def same_backgrounds(davis, manifest):
  """Whether `davis` holds byte-identical first frames to the fixture's."""
  try:
    import vd4rl_golden_frames  # pylint: disable=import-outside-toplevel
    return (vd4rl_golden_frames.backgrounds_digest(davis) ==
            manifest.get('backgrounds_sha256'))
  except Exception as e:  # pylint: disable=broad-except
    print('note: cannot compare background digests: %s' % e)
    return False


def test_background_video_list(davis):
  """V-D4RL's candidate videos per level, and no silent substitutes."""
  for level, n in (('easy', 4), ('medium', 8), ('hard', 60)):
    vids = srv.find_background_videos(davis, level)
    check('backgrounds %s: the first %d DAVIS-2017 training videos, frame '
          '00000' % (level, n),
          [v for v, _ in vids] == srv.DAVIS17_TRAINING_VIDEOS[:n] and
          all(p.endswith(os.path.join(v, '00000.jpg')) for v, p in vids))
  part = tempfile.mkdtemp(prefix='vbpr_part_')
  try:
    base = os.path.join(davis, 'JPEGImages', '480p')
    for v in srv.DAVIS17_TRAINING_VIDEOS[:3]:
      shutil.copytree(os.path.join(base, v), os.path.join(part, v))
    try:
      srv.find_background_videos(part, 'easy')
      check('backgrounds: 3 of the 4 easy DAVIS videos -> error', False,
            'no error')
    except srv.RequestError as e:
      check('backgrounds: 3 of the 4 easy DAVIS videos -> error',
            'missing' in str(e) and 'boxing-fisheye' in str(e), str(e))
  finally:
    shutil.rmtree(part, ignore_errors=True)


def test_vd4rl_golden_params(davis):
  """The state each kind sets at the reset, against what V-D4RL's wrappers
  set (fixture keys params/<case>): exact up to float round-off, no
  rendering involved."""
  data = np.load(GOLDEN)
  manifest = json.loads(str(data['manifest']))
  exact_bg = same_backgrounds(davis, manifest)
  for pkey in sorted(k for k in data.files if k.startswith('params/')):
    key = pkey[len('params/'):]
    want = data[pkey]
    (domain_task, level, kind) = key.split('/')
    domain, task = domain_task.split('_', 1)
    if kind == 'background' and not exact_bg:
      print('  skip %s: backgrounds not byte-identical to the fixture\'s' % key)
      continue
    env = None
    try:
      env = _inprocess_env(domain=domain, task=task, mode='train',
                           level=level, kinds=[kind], bg=davis)
      env.reset()
      m, d = env.physics.model, env.physics.data
      if kind == 'color':
        got = np.array(m.mat_rgba[:, :3], np.float64)
        err = float(np.abs(got - want).max())
        check('V-D4RL colour draw %s' % key, err <= 1e-12,
              'max abs diff %.3g' % err)
      elif kind == 'camera':
        got = np.concatenate([d.cam_xpos[0] - d.subtree_com[1],
                              d.cam_xmat[0]])
        err = float(np.abs(got - want).max())
        check('V-D4RL camera pose %s' % key, err <= 1e-9,
              'max abs diff %.3g' % err)
      else:
        w, adr = int(m.tex_width[0]), int(m.tex_adr[0])
        crc = zlib.crc32(np.ascontiguousarray(
            m.tex_data[adr:adr + w * w * 3]).tobytes())
        check('V-D4RL sky texture %s' % key,
              int(m.tex_height[0]) == int(want[0]) and crc == int(want[1]),
              'tex_height %d (want %d), crc %d (want %d)'
              % (int(m.tex_height[0]), int(want[0]), crc, int(want[1])))
    except Exception:  # pylint: disable=broad-except
      traceback.print_exc()
      check('V-D4RL state %s (exception)' % key, False)
    finally:
      if env is not None:
        env.close()


def test_vd4rl_golden(davis):
  """train:<level> reset frames against V-D4RL's own code, case by case."""
  data = np.load(GOLDEN)
  manifest = json.loads(str(data['manifest']))
  if not same_backgrounds(davis, manifest):
    print('note: the synthetic backgrounds differ from the ones the golden '
          'frames were made with (Pillow %s there); small JPEG differences '
          'are within the tolerance' % manifest.get('pillow'))
  size = int(manifest.get('size', 84))
  c = Client()
  try:
    for key in golden_frame_keys(data):
      golden = data[key]
      try:
        c.init(golden_case_cfg(key, davis, size))
        f, _ = c.reset()
      except ServerError as e:
        check('V-D4RL golden %s' % key, False, 'server error: %s' % e)
        continue
      mad, within = frame_agreement(f.transpose(1, 2, 0), golden)
      print('  %-30s mean abs diff %6.3f, %5.1f%% of pixels within %d'
            % (key, mad, 100 * within, GOLDEN_WITHIN))
      check('V-D4RL golden %s' % key,
            mad < GOLDEN_MAX_MEAN_DIFF and within >= GOLDEN_MIN_FRACTION,
            'mean abs diff %.2f (limit %.1f), %.1f%% of pixels within %d '
            'levels (need %.0f%%)' % (mad, GOLDEN_MAX_MEAN_DIFF, 100 * within,
                                      GOLDEN_WITHIN, 100 * GOLDEN_MIN_FRACTION))
    c.close()
  except Exception:
    traceback.print_exc()
    check('V-D4RL golden frames (exception)', False)
    c.kill()


def _inprocess_env(**kw):
  """The server's Env in this process, to read its model / data directly."""
  from dm_control import suite  # pylint: disable=import-outside-toplevel
  import mujoco  # pylint: disable=import-outside-toplevel
  return srv.Env(cfg(**kw), suite, mujoco)


def _step(env, action):
  env.step(np.asarray(action, '<f4').tobytes())


def _distraction_state(env):
  """What a distraction changes: material colours, the sky texture and the
  camera's pose relative to the agent's centre of mass."""
  m, d = env.physics.model, env.physics.data
  return {
      'rgb': np.array(m.mat_rgba[:, :3]),
      'sky': (tuple(int(h) for h in m.tex_height),
              zlib.crc32(np.ascontiguousarray(m.tex_data).tobytes())),
      'cam_offset': np.array(d.cam_xpos[0] - d.subtree_com[1]),
      'cam_xmat': np.array(d.cam_xmat[0]),
  }


def _same_state(a, b):
  return (np.array_equal(a['rgb'], b['rgb']) and a['sky'] == b['sky'] and
          np.allclose(a['cam_offset'], b['cam_offset'], rtol=0, atol=1e-9) and
          np.allclose(a['cam_xmat'], b['cam_xmat'], rtol=0, atol=1e-9))


def _kinds_differ(a, b):
  return {
      'color': not np.array_equal(a['rgb'], b['rgb']),
      'background': a['sky'] != b['sky'],
      'camera': (np.abs(a['cam_offset'] - b['cam_offset']).max() > 1e-3 and
                 np.abs(a['cam_xmat'] - b['cam_xmat']).max() > 1e-3),
  }


def _all_differ(a, b):
  return all(_kinds_differ(a, b).values())


def test_distraction_static_and_streams(davis, acts):
  """Static within an episode, fixed in train mode, new per test episode,
  and one independent stream per kind."""
  envs = []
  try:
    for level in ('medium', 'hard'):
      for domain, task in (('cheetah', 'run'), ('walker', 'walk')):
        name = '%s_%s %s' % (domain, task, level)
        dim = 6
        # --- train: static over steps and identical after a new reset ----
        env = _inprocess_env(domain=domain, task=task, mode='train',
                             level=level, bg=davis)
        envs.append(env)
        env.reset()
        s0 = _distraction_state(env)
        clean = _inprocess_env(domain=domain, task=task)
        envs.append(clean)
        clean.reset()
        c0 = _distraction_state(clean)
        check('train %s: every kind changes the scene' % name,
              _all_differ(s0, c0))
        ok = True
        for a in acts[:8]:
          _step(env, a[:dim])
          ok &= _same_state(s0, _distraction_state(env))
        check('train %s: distraction static over 8 steps' % name, ok)
        env.reset()
        check('train %s: same distraction after the next reset' % name,
              _same_state(s0, _distraction_state(env)))
        # --- test: static within an episode, new at every reset ----------
        env = _inprocess_env(domain=domain, task=task, mode='test',
                             level=level, bg=davis)
        envs.append(env)
        episodes = []
        ok = True
        for _ in range(3):
          env.reset()
          e0 = _distraction_state(env)
          for a in acts[:4]:
            _step(env, a[:dim])
            ok &= _same_state(e0, _distraction_state(env))
          episodes.append(e0)
        check('test %s: distraction static within each episode' % name, ok)
        pairs = [_kinds_differ(episodes[i], episodes[j])
                 for i, j in ((0, 1), (1, 2), (0, 2))]
        # Colour and camera are continuous draws: new every episode.  The
        # video is one of 8 / 60, so two episodes may share one by chance.
        check('test %s: colour and camera change every episode, the '
              'background at least once in 3' % name,
              all(p['color'] and p['camera'] for p in pairs) and
              any(p['background'] for p in pairs), str(pairs))
        for e in envs:
          e.close()
        envs = []

    # --- kinds draw from independent streams -----------------------------
    for mode in ('train', 'test'):
      full = _inprocess_env(mode=mode, level='hard', bg=davis)
      envs.append(full)
      singles = {k: _inprocess_env(mode=mode, level='hard', kinds=[k],
                                   bg=davis) for k in ALL_KINDS}
      envs.extend(singles.values())
      ok = {k: True for k in ALL_KINDS}
      for _ in range(2):
        full.reset()
        f = _distraction_state(full)
        for k, e in singles.items():
          e.reset()
          s = _distraction_state(e)
          if k == 'color':
            ok[k] &= np.array_equal(s['rgb'], f['rgb'])
          elif k == 'camera':
            ok[k] &= (np.array_equal(s['cam_offset'], f['cam_offset']) and
                      np.array_equal(s['cam_xmat'], f['cam_xmat']))
          else:
            ok[k] &= s['sky'] == f['sky']
      for k in ALL_KINDS:
        check('%s:hard %s alone draws what it draws with all kinds' % (mode, k),
              ok[k])
      for e in envs:
        e.close()
      envs = []
  except Exception:
    traceback.print_exc()
    check('distraction state checks (exception)', False)
  finally:
    for e in envs:
      e.close()

  # Through the server: the sky rows of a cheetah frame (camera orientation
  # + background only) stay the same over the steps of an episode.
  c = Client()
  try:
    for mode in ('train', 'test'):
      for level in ('medium', 'hard'):
        c.init(cfg(mode=mode, level=level, bg=davis))
        f0, _ = c.reset()
        same = True
        for a in acts[:6]:
          f = c.step(a)[3]
          same &= np.array_equal(f[:, SKY_ROWS], f0[:, SKY_ROWS])
        f1, _ = c.reset()
        check('%s:%s sky rows unchanged over the steps of an episode'
              % (mode, level), same)
        changed = not np.array_equal(f1[:, SKY_ROWS], f0[:, SKY_ROWS])
        check('%s:%s sky rows %s at the next reset'
              % (mode, level, 'change' if mode == 'test' else 'stay'),
              changed == (mode == 'test'))
    c.close()
  except Exception:
    traceback.print_exc()
    check('static distraction frames (exception)', False)
    c.kill()


def test_eof():
  c = Client()
  c.proc.stdin.close()
  rc = c.proc.wait(timeout=30)
  c._close_pipes()
  check('clean EOF exits 0', rc == 0, 'rc=%s' % rc)


def test_signals_are_vbprs():
  """SIGTERM and SIGINT (what a cluster sends every process of a job) leave the server
  answering: vbpr ends it, after the episode in progress."""
  import signal
  c = Client()
  try:
    c.init({'gymnasium': 'HalfCheetah-v5', 'seed': 3})
    c.reset()
    c.proc.send_signal(signal.SIGTERM)
    c.proc.send_signal(signal.SIGINT)
    time.sleep(0.3)
    check('SIGTERM and SIGINT: still running', c.proc.poll() is None, 'rc=%s' % c.proc.poll())
    r = c.step(np.zeros(6))[0]
    check('SIGTERM and SIGINT: still answering', isinstance(r, float))
    c.close()
  except Exception:
    traceback.print_exc()
    check('signals (exception)', False)
    c.kill()


def _run_group(fn, *args):
  """Runs one group of checks; returns (its result, names of failed checks)."""
  start = len(RESULTS)
  out = fn(*args)
  return out, [name for name, ok in RESULTS[start:] if not ok]


class EnvServerTest(unittest.TestCase):
  """unittest entry point: one test per group of checks, in file order."""

  @classmethod
  def setUpClass(cls):
    cls.tmp = tempfile.mkdtemp(prefix='vbpr_test_')
    cls.bg_root = make_backgrounds(os.path.join(cls.tmp, 'png'), n=5)
    cls.davis = make_davis_backgrounds(os.path.join(cls.tmp, 'davis'))
    cls.acts = actions(10, 6)
    cls.basic, cls.basic_failed = _run_group(test_basic, cls.acts)

  @classmethod
  def tearDownClass(cls):
    shutil.rmtree(cls.tmp, ignore_errors=True)

  def _group(self, fn, *args):
    _, failed = _run_group(fn, *args)
    self.assertEqual(failed, [], 'failed checks: %s' % failed)

  def _need_basic(self):
    if self.basic is None:
      self.skipTest('the basic protocol run failed')
    return self.basic

  def test_1_png_decoder(self):
    self._group(test_png_decoder)

  def test_2_protocol(self):
    self.assertEqual(self.basic_failed, [],
                     'failed checks: %s' % self.basic_failed)

  def test_3_direct_dm_control(self):
    frames, rewards, states = self._need_basic()
    self._group(test_direct_dm_control, self.acts, frames, rewards, states)

  def test_4_state_only(self):
    _, rewards, states = self._need_basic()
    self._group(test_state_only, self.acts, rewards, states)

  def test_5_distractions(self):
    frames, rewards, _ = self._need_basic()
    self._group(test_distractions, self.acts, frames, rewards, self.bg_root)

  def test_6_vd4rl_golden(self):
    self._group(test_vd4rl_golden, self.davis)

  def test_6a_background_video_list(self):
    self._group(test_background_video_list, self.davis)

  def test_6b_vd4rl_golden_params(self):
    self._group(test_vd4rl_golden_params, self.davis)

  def test_7_distraction_static_and_streams(self):
    self._group(test_distraction_static_and_streams, self.davis, self.acts)

  def test_8_eof(self):
    self._group(test_eof)

  def test_9_gymnasium(self):
    self._group(test_gymnasium)

  def test_9a_signals_are_vbprs(self):
    self._group(test_signals_are_vbprs)


def main():
  t_start = time.time()
  bg_root = tempfile.mkdtemp(prefix='vbpr_bg_')
  davis = tempfile.mkdtemp(prefix='vbpr_davis_')
  try:
    make_backgrounds(bg_root, n=5)
    make_davis_backgrounds(davis)
    acts = actions(10, 6)
    test_png_decoder()
    res = test_basic(acts)
    if res is not None:
      frames, rewards, states = res
      test_direct_dm_control(acts, frames, rewards, states)
      test_state_only(acts, rewards, states)
      test_distractions(acts, frames, rewards, bg_root)
    test_background_video_list(davis)
    test_vd4rl_golden(davis)
    test_vd4rl_golden_params(davis)
    test_distraction_static_and_streams(davis, acts)
    test_eof()
  finally:
    shutil.rmtree(bg_root, ignore_errors=True)
    shutil.rmtree(davis, ignore_errors=True)
  for k, v in TIMINGS.items():
    print('TIMING %s: %.2f ms' % (k, v * 1e3))
  passed = sum(1 for _, ok in RESULTS if ok)
  failed = len(RESULTS) - passed
  print('total %.1f s' % (time.time() - t_start))
  print('%d passed, %d failed' % (passed, failed))
  sys.exit(1 if failed else 0)


if __name__ == '__main__':
  main()
