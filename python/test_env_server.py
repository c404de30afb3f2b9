#!/usr/bin/env python3
"""End-to-end check of vbpr_env_server.py through a subprocess.

Run with the project's venv Python (no pytest needed):

    MUJOCO_GL=egl ~/.cache/vbpr/venv/bin/python python/test_env_server.py

Exits non-zero if any check fails.  Prints "N passed, M failed" at the end.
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
import zlib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SERVER = os.path.join(HERE, 'vbpr_env_server.py')
sys.path.insert(0, HERE)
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
    self.log_path = log_path or tempfile.mktemp(prefix='vbpr_srv_',
                                                suffix='.log')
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
    self._log.close()
    return rc

  def kill(self):
    if self.proc.poll() is None:
      self.proc.kill()
      self.proc.wait()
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


def test_eof():
  c = Client()
  c.proc.stdin.close()
  rc = c.proc.wait(timeout=30)
  c._log.close()
  check('clean EOF exits 0', rc == 0, 'rc=%s' % rc)


def main():
  t_start = time.time()
  bg_root = tempfile.mkdtemp(prefix='vbpr_bg_')
  try:
    make_backgrounds(bg_root, n=5)
    acts = actions(10, 6)
    test_png_decoder()
    res = test_basic(acts)
    if res is not None:
      frames, rewards, states = res
      test_direct_dm_control(acts, frames, rewards, states)
      test_state_only(acts, rewards, states)
      test_distractions(acts, frames, rewards, bg_root)
    test_eof()
  finally:
    shutil.rmtree(bg_root, ignore_errors=True)
  for k, v in TIMINGS.items():
    print('TIMING %s: %.2f ms' % (k, v * 1e3))
  passed = sum(1 for _, ok in RESULTS if ok)
  failed = len(RESULTS) - passed
  print('total %.1f s' % (time.time() - t_start))
  print('%d passed, %d failed' % (passed, failed))
  sys.exit(1 if failed else 0)


if __name__ == '__main__':
  main()
