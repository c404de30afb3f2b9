#!/usr/bin/env python3
"""Golden distraction frames rendered by V-D4RL's own distracting_control code.

vbpr's env server re-implements V-D4RL's vendored Distracting Control Suite
(envs/distracting_control in github.com/conglu1997/v-d4rl).  This script
imports that code from a checkout (nothing of it is copied into vbpr), renders
the reset frame of each case and stores the frames as a fixture that
python/test_env_server.py compares vbpr's server against.

Regenerate (from the repository root):

    git clone https://github.com/conglu1997/v-d4rl /tmp/vd4rl   # any checkout
    python tests/golden/make_backgrounds.py /tmp/vbpr_bgs
    MUJOCO_GL=egl python tests/golden/vd4rl_golden_frames.py \\
        --suite /tmp/vd4rl --backgrounds /tmp/vbpr_bgs \\
        --out tests/fixtures/distraction_golden/frames.npz

`python` needs dm_control, mujoco, numpy and Pillow (the versions used are
recorded in the fixture's manifest); TensorFlow is optional (see below).

Cases (env seed 0, i.e. task_kwargs={'random': 0}, 84x84 pixels, camera 0):
for cheetah_run and walker_walk, `<task>/none` is the undistracted reset
frame and `<task>/<level>/<kinds>` for level easy/medium/hard and kinds
color, camera, background, all is the reset frame under V-D4RL's *fixed*
distraction of that level (drqbc/dmc.py's `fixed_<level>` modes: fixed=True,
the colour, camera and background seeds all int.from_bytes(b'<level>_0',
'little') % 2**31).  `all` goes through drqbc/dmc.py's own `make()` (with a
DAVIS/JPEGImages/480p link in a scratch working directory, the relative path
make() hard-codes); single kinds go through V-D4RL's `distracting_wrapper`
with only that kind's kwargs (built by V-D4RL's suite_utils).  The script also
checks that `distracting_wrapper` with `difficulty=<level>` gives the same
frame as make().  The frames are uint8 (84, 84, 3), keyed by case name; the
key `manifest` holds a JSON string (suite commit, library versions, seeds,
how the resize was done, a digest of the backgrounds used).

Run-time patches (V-D4RL's files are not modified):
  * MuJoCo 3 renamed MjModel.tex_rgb to tex_data: dm_control's MjModel wrapper
    gets a `tex_rgb` property returning the same `tex_data` view (reads and
    slice writes go through to the model).
  * drqbc/dmc.py imports envs.fb_mtenv_dmc (used only by its multitask
    modes; it needs `six`): if that import fails, an empty placeholder module
    takes its place.
  * If TensorFlow cannot be imported, a minimal `tensorflow` module is placed
    in sys.modules providing what background.py calls: tf.io.gfile.listdir
    (os.listdir), tf.image.resize, tf.cast, tf.uint8 and tf.reshape(...)
    .numpy().  tf.image.resize is emulated for the only way background.py
    uses it: TF2 defaults (bilinear, antialias=False), which is the
    ResizeBilinear kernel with half_pixel_centers=True, align_corners=False,
    computed in float32 as that kernel does (scale = in/out in float32;
    source coordinate (i + 0.5) * scale - 0.5; lower index max(floor, 0),
    upper index min(ceil, n - 1), weight = coordinate - floor; horizontal
    interpolation of the two rows, then vertical; no fused multiply-add) and
    returned as float32; tf.cast to uint8 truncates toward zero.  Checked
    bit-exact against TensorFlow 2.22 (CPU wheel) on the synthetic
    backgrounds; pass --require-tf to refuse the stand-in.
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import types

import numpy as np

TASKS = ('cheetah_run', 'walker_walk')
LEVELS = ('easy', 'medium', 'hard')
KINDS = ('color', 'camera', 'background', 'all')
SIZE = 84
ENV_SEED = 0


# --------------------------------------------------------------------------
# TensorFlow stand-in (only used when TensorFlow is not installed)
# --------------------------------------------------------------------------

def tf_resize_bilinear_f32(image, out_h, out_w):
  """TF2 tf.image.resize(image, [out_h, out_w]) (bilinear): float32 result."""
  src = np.asarray(image).astype(np.float32)
  in_h, in_w = src.shape[:2]

  def weights(n_in, n_out):
    scale = np.float32(n_in) / np.float32(n_out)
    pos = ((np.arange(n_out, dtype=np.float32) + np.float32(0.5)) * scale
           - np.float32(0.5))
    fl = np.floor(pos)
    lower = np.maximum(fl.astype(np.int64), 0)
    upper = np.minimum(np.ceil(pos).astype(np.int64), n_in - 1)
    return lower, upper, (pos - fl).astype(np.float32)

  ylo, yhi, ylerp = weights(in_h, out_h)
  xlo, xhi, xlerp = weights(in_w, out_w)
  xl = xlerp[None, :, None]
  out = np.empty((out_h, out_w) + src.shape[2:], np.float32)
  for y in range(out_h):
    top_row, bot_row = src[ylo[y]], src[yhi[y]]
    tl, tr = top_row[xlo], top_row[xhi]
    bl, br = bot_row[xlo], bot_row[xhi]
    top = tl + (tr - tl) * xl[0]
    bottom = bl + (br - bl) * xl[0]
    out[y] = top + (bottom - top) * ylerp[y]
  return out


class _FakeTensor:

  def __init__(self, array):
    self._array = np.asarray(array)

  def numpy(self):
    return self._array

  def __array__(self, dtype=None, copy=None):
    return self._array if dtype is None else self._array.astype(dtype)


def _fake_tensorflow():
  tf = types.ModuleType('tensorflow')
  tf.__vbpr_stand_in__ = True
  tf.uint8 = np.uint8
  tf.float32 = np.float32

  def resize(images, size, method='bilinear', antialias=False, **kwargs):
    if method not in ('bilinear', getattr(method, 'value', None)) or antialias \
        or kwargs:
      raise NotImplementedError('stand-in covers default bilinear only')
    arr = np.asarray(images)
    if arr.ndim != 3:
      raise NotImplementedError('stand-in covers single images only')
    return _FakeTensor(tf_resize_bilinear_f32(arr, int(size[0]), int(size[1])))

  def cast(x, dtype):
    arr = np.asarray(x)
    if dtype is np.uint8 and arr.dtype.kind == 'f':
      return _FakeTensor(np.trunc(arr).astype(np.uint8))
    return _FakeTensor(arr.astype(dtype))

  def reshape(x, shape):
    return _FakeTensor(np.reshape(np.asarray(x), shape))

  tf.image = types.SimpleNamespace(resize=resize)
  tf.cast = cast
  tf.reshape = reshape
  tf.io = types.SimpleNamespace(gfile=types.SimpleNamespace(
      listdir=lambda path: os.listdir(str(path))))
  return tf


def install_patches(require_tf):
  """Returns a description of the TensorFlow used."""
  from dm_control.mujoco.wrapper import core  # pylint: disable=import-outside-toplevel
  if not hasattr(core.MjModel, 'tex_rgb'):
    core.MjModel.tex_rgb = property(lambda self: self.tex_data)
  try:
    import tensorflow as tf  # pylint: disable=import-outside-toplevel
    return 'tensorflow %s' % tf.__version__
  except ImportError:
    if require_tf:
      raise
    sys.modules['tensorflow'] = _fake_tensorflow()
    return ('numpy stand-in for tf.image.resize (TF2 bilinear, '
            'half_pixel_centers, float32) + truncating cast')


# --------------------------------------------------------------------------
# Rendering through V-D4RL's code
# --------------------------------------------------------------------------

def _pixels(time_step):
  obs = time_step.observation
  if isinstance(obs, dict):
    frame = obs['pixels']
  else:  # dmc.make's frame stack: (3 * k, H, W); the newest frame is last
    frame = np.asarray(obs)[-3:].transpose(1, 2, 0)
  frame = np.asarray(frame)
  if frame.ndim == 4:
    frame = frame[0]
  return np.ascontiguousarray(frame, dtype=np.uint8)


def render_cases(suite_root, backgrounds, tasks, levels, kinds):
  sys.path.insert(0, os.path.join(suite_root, 'drqbc'))
  sys.path.insert(0, suite_root)
  # pylint: disable=import-outside-toplevel
  from dm_control import suite
  from envs.distracting_control import suite as dc_suite
  from envs.distracting_control import suite_utils
  try:
    import envs.fb_mtenv_dmc  # noqa: F401  (dmc.py imports it)
  except ImportError as e:
    # Only dmc.make's multitask modes use it (its copy of the old suite
    # needs `six`); an empty placeholder lets dmc.py import.
    print('note: envs.fb_mtenv_dmc not importable (%s): placeholder used' % e)
    sys.modules['envs.fb_mtenv_dmc'] = types.ModuleType('envs.fb_mtenv_dmc')
  import dmc
  # pylint: enable=import-outside-toplevel

  bg_480p = os.path.join(backgrounds, 'JPEGImages', '480p')
  if not os.path.isdir(bg_480p):
    raise SystemExit('%s has no JPEGImages/480p folder' % backgrounds)
  dataset_path = bg_480p + os.sep
  scratch = tempfile.mkdtemp(prefix='vd4rl_golden_')
  os.makedirs(os.path.join(scratch, 'DAVIS', 'JPEGImages'))
  os.symlink(os.path.abspath(bg_480p),
             os.path.join(scratch, 'DAVIS', 'JPEGImages', '480p'))
  render_kwargs = dict(height=SIZE, width=SIZE, camera_id=0)

  def base_env(domain, task):
    # As drqbc/dmc.py's make() loads it (the other wrappers do not change
    # the reset frame).
    return suite.load(domain, task, task_kwargs={'random': ENV_SEED},
                      visualize_reward=False)

  frames, seeds, params = {}, {}, {}
  cwd = os.getcwd()
  for name in tasks:
    domain, task = name.split('_', 1)
    env = dmc.make(name, 1, 2, ENV_SEED, distracting_mode=None)
    frames['%s/none' % name] = _pixels(env.reset())
    for level in levels:
      seed = dmc.get_unique_int(level)
      seeds[level] = seed
      scale = suite_utils.DIFFICULTY_SCALE[level]
      for kind in kinds:
        key = '%s/%s/%s' % (name, level, kind)
        if kind == 'all':
          os.chdir(scratch)
          try:
            env = dmc.make(name, 1, 2, ENV_SEED,
                           distracting_mode='fixed_%s' % level)
            frame = _pixels(env.reset())
            # The same through distracting_wrapper(difficulty=level).
            env2 = dc_suite.distracting_wrapper(
                base_env(domain, task), domain, difficulty=level,
                background_dataset_path=dataset_path,
                render_kwargs=dict(render_kwargs), fixed_distraction=True,
                color_seed=seed, camera_seed=seed, background_seed=seed)
            frame2 = _pixels(env2.reset())
          finally:
            os.chdir(cwd)
          if not np.array_equal(frame, frame2):
            raise SystemExit('%s: dmc.make and distracting_wrapper disagree'
                             % key)
        else:
          kw = dict(render_kwargs=dict(render_kwargs), fixed_distraction=True)
          if kind == 'color':
            kw['color_kwargs'] = suite_utils.get_color_kwargs(scale, False)
            kw['color_seed'] = seed
          elif kind == 'camera':
            kw['camera_kwargs'] = suite_utils.get_camera_kwargs(
                domain, scale, False)
            kw['camera_seed'] = seed
          else:
            bkw = suite_utils.get_background_kwargs(
                domain, suite_utils.DIFFICULTY_NUM_VIDEOS[level], False,
                dataset_path, 'train')
            kw['background_kwargs'] = bkw
            kw['background_dataset_path'] = dataset_path
            kw['background_seed'] = seed
          env = dc_suite.distracting_wrapper(base_env(domain, task), domain,
                                             **kw)
          frame = _pixels(env.reset())
          params['params/' + key] = _drawn_state(env, kind)
        frames[key] = frame
        print('%-32s mean %.2f' % (key, frame.mean()))
        sys.stdout.flush()
  return frames, seeds, params


def _drawn_state(env, kind):
  """What V-D4RL's wrapper set at the reset, read from the model / data:
  color: mat_rgba[:, :3] (nmat x 3); camera: camera 0's position relative to
  the subtree COM of body 1, then its 3x3 orientation (12 values);
  background: [skybox tex_height, CRC32 of the texture's first
  tex_width^2 * 3 bytes]."""
  import zlib  # pylint: disable=import-outside-toplevel
  physics = env.physics
  m, d = physics.model, physics.data
  if kind == 'color':
    return np.array(m.mat_rgba[:, :3], np.float64)
  if kind == 'camera':
    return np.concatenate([np.asarray(d.cam_xpos[0] - d.subtree_com[1]),
                           np.asarray(d.cam_xmat[0])]).astype(np.float64)
  w = int(m.tex_width[0])
  adr = int(m.tex_adr[0])
  crc = zlib.crc32(np.ascontiguousarray(m.tex_data[adr:adr + w * w * 3])
                   .tobytes())
  return np.array([int(m.tex_height[0]), crc], np.float64)


def backgrounds_digest(backgrounds):
  """SHA-256 over the first frame of every video (name + bytes)."""
  base = os.path.join(backgrounds, 'JPEGImages', '480p')
  h = hashlib.sha256()
  for name in sorted(os.listdir(base)):
    files = sorted(os.listdir(os.path.join(base, name)))
    if not files:
      continue
    h.update(name.encode() + b'/' + files[0].encode() + b'\0')
    with open(os.path.join(base, name, files[0]), 'rb') as f:
      h.update(f.read())
  return h.hexdigest()


def _git_commit(path):
  try:
    return subprocess.run(['git', '-C', path, 'rev-parse', 'HEAD'],
                          capture_output=True, text=True, check=True,
                          timeout=30).stdout.strip()
  except Exception:  # pylint: disable=broad-except
    return None


def main(argv=None):
  p = argparse.ArgumentParser(
      description='Render golden distraction frames with V-D4RL\'s code.')
  p.add_argument('--suite', required=True,
                 help='a checkout of github.com/conglu1997/v-d4rl')
  p.add_argument('--backgrounds', required=True,
                 help='DAVIS-layout folder (tests/golden/make_backgrounds.py)')
  p.add_argument('--out', required=True, help='output .npz')
  p.add_argument('--suite-commit', default=None,
                 help='commit of --suite when it is not a git work tree')
  p.add_argument('--tasks', default=','.join(TASKS))
  p.add_argument('--require-tf', action='store_true',
                 help='fail instead of using the numpy TensorFlow stand-in')
  args = p.parse_args(argv)
  os.environ.setdefault('MUJOCO_GL', 'egl')
  suite_root = os.path.abspath(args.suite)
  if not os.path.isfile(os.path.join(suite_root, 'envs', 'distracting_control',
                                     'background.py')):
    raise SystemExit('%s is not a v-d4rl checkout' % suite_root)
  tf_desc = install_patches(args.require_tf)
  tasks = [t for t in args.tasks.split(',') if t]
  frames, seeds, params = render_cases(suite_root, args.backgrounds, tasks,
                                       LEVELS, KINDS)

  import importlib.metadata as md  # pylint: disable=import-outside-toplevel
  import mujoco  # pylint: disable=import-outside-toplevel

  def version(pkg):
    try:
      return md.version(pkg)
    except md.PackageNotFoundError:
      return None

  manifest = {
      'suite': 'github.com/conglu1997/v-d4rl envs/distracting_control',
      'suite_commit': args.suite_commit or _git_commit(suite_root),
      'mujoco': mujoco.__version__,
      'dm_control': version('dm-control'),
      'numpy': np.__version__,
      'pillow': version('pillow'),
      'tensorflow': tf_desc,
      'env_seed': ENV_SEED,
      'size': SIZE,
      'camera_id': 0,
      'distraction': 'fixed (dmc.py fixed_<level>), reset frame',
      'level_seeds': seeds,
      'backgrounds': 'tests/golden/make_backgrounds.py (default frames/quality)',
      'backgrounds_sha256': backgrounds_digest(args.backgrounds),
      'keys': sorted(frames),
      'params': 'params/<case> for single-kind cases: the state V-D4RL set '
                '(color: mat_rgba[:, :3]; camera: cam_xpos[0] - '
                'subtree_com[1], cam_xmat[0]; background: [tex_height[0], '
                'crc32 of the first 800*800*3 bytes of the sky texture])',
  }
  os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
  np.savez_compressed(args.out, manifest=np.array(json.dumps(manifest)),
                      **frames, **params)
  print(json.dumps(manifest, indent=1))
  print('wrote %d frames to %s (%d bytes)' % (len(frames), args.out,
                                              os.path.getsize(args.out)))
  return 0


if __name__ == '__main__':
  sys.exit(main())
