#!/usr/bin/env python3
"""dm_control environment server for the `vbpr` Rust crate.

The Rust binary spawns this script (`python -u vbpr_env_server.py`) and talks
to it over stdin/stdout with a small binary protocol.  stdout carries protocol
bytes only; everything else (logs, library warnings) goes to stderr.

Protocol (all integers/floats little-endian)
--------------------------------------------
Request  = u8 opcode, then a payload.
Response = u8 status (0 ok, 1 error), then a payload.  An error payload is
           u32 length + a one-line UTF-8 message; the server keeps serving.

  0x01 INIT   u32 len + UTF-8 JSON (see `_parse_init`).  ok payload:
              u32 len + JSON {"action_dim", "state_dim", "action_min",
              "action_max", "frame_shape": [3, H, W] or null}.
              May be sent again to replace the environment; a failed INIT
              keeps the previous environment (if any) unchanged.
  0x02 RESET  no payload.  ok payload: observation block.
  0x03 STEP   u32 A + A float32 actions in [-1, 1] (clipped, then mapped
              linearly onto the action spec bounds like dm_control's
              action_scale wrapper).  The action is applied `action_repeat`
              times (rewards summed, None -> 0; discounts multiplied; stops
              early when the episode ends).  ok payload: f64 reward,
              f64 discount, u8 last, observation block.
              STEP after the episode ended (last = 1) is an error: send RESET
              (no silent auto-reset, so a test-mode distraction is always
              redrawn at episode boundaries).
  0x04 CLOSE  ok with an empty payload, then exit 0.
  0x05 PING   ok with an empty payload.

Observation block: u8 has_frame; if 1: H*W*3 uint8 bytes, channel-first
(3, H, W); then u32 S + S float32 (the dm_control observation dict's values
flattened in the dict's order).

Exit codes: 0 clean EOF / CLOSE, 1 EOF in the middle of a request, 2 a
request that cannot be framed (absurd length), 3 dm_control not importable.

Distractions (V-D4RL / Distracting Control Suite semantics, static only)
-----------------------------------------------------------------------
See `Distractor` below for the details of each kind.
"""

import json
import math
import os
import struct
import sys
import zlib

# --------------------------------------------------------------------------
# Constants
# --------------------------------------------------------------------------

OP_INIT, OP_RESET, OP_STEP, OP_CLOSE, OP_PING = 0x01, 0x02, 0x03, 0x04, 0x05

LEVEL_SCALE = {'easy': 0.1, 'medium': 0.2, 'hard': 0.3}
LEVEL_NUM_VIDEOS = {'easy': 4, 'medium': 8, 'hard': None}
DISTRACTION_KINDS = ('color', 'camera', 'background')
CAMERA_DOMAINS = ('cheetah', 'walker', 'cartpole', 'finger', 'reacher',
                  'ball_in_cup')
# Ground-plane alpha when a background is shown (Distracting Control Suite).
OPAQUE_FLOOR_DOMAINS = ('walker', 'cheetah')
TEST_SEED_OFFSET = 1_000_003
MAX_JSON_BYTES = 16 << 20
MAX_ACTION_DIM = 1 << 16
IMAGE_EXTS = ('.jpg', '.jpeg', '.png')

DAVIS17_TRAINING_VIDEOS = [
    'bear', 'bmx-bumps', 'boat', 'boxing-fisheye', 'breakdance-flare', 'bus',
    'car-turn', 'cat-girl', 'classic-car', 'color-run', 'crossing',
    'dance-jump', 'dancing', 'disc-jockey', 'dog-agility', 'dog-gooses',
    'dogs-scale', 'drift-turn', 'drone', 'elephant', 'flamingo', 'hike',
    'hockey', 'horsejump-low', 'kid-football', 'kite-walk', 'koala',
    'lady-running', 'lindy-hop', 'longboard', 'lucia', 'mallard-fly',
    'mallard-water', 'miami-surf', 'motocross-bumps', 'motorbike',
    'night-race', 'paragliding', 'planes-water', 'rallye', 'rhino',
    'rollerblade', 'schoolgirls', 'scooter-board', 'scooter-gray', 'sheep',
    'skate-park', 'snowboard', 'soccerball', 'stroller', 'stunt', 'surf',
    'swing', 'tennis', 'tractor-sand', 'train', 'tuk-tuk', 'upside-down',
    'varanus-cage', 'walking',
]

_U8 = struct.Struct('<B')
_U32 = struct.Struct('<I')
_STEP_HEAD = struct.Struct('<BddB')   # status, reward, discount, last
_OK = b'\x00'
_HAS_FRAME = b'\x01'
_NO_FRAME = b'\x00'

np = None  # numpy, imported lazily so the PNG helpers stay importable


def _np():
  global np
  if np is None:
    import numpy
    np = numpy
  return np


def log(msg):
  sys.stderr.write('[vbpr_env_server] %s\n' % msg)
  sys.stderr.flush()


def train_seed(level):
  """Fixed seed of the single 'train' distraction of a level."""
  return int.from_bytes(('%s_0' % level).encode(), 'little') % 2**31


class RequestError(Exception):
  """An error reported to the client as status 1; the server keeps going."""


class ProtocolError(Exception):
  """The request stream cannot be framed any more; the server exits."""


# --------------------------------------------------------------------------
# Image decoding (PNG in pure Python + zlib; JPEG through Pillow if present)
# --------------------------------------------------------------------------

_PNG_SIG = b'\x89PNG\r\n\x1a\n'


def _unfilter_sequential(ftype, line, prev, bpp):
  """PNG filters 3 (Average) and 4 (Paeth), byte by byte."""
  cur = bytearray(line)
  n = len(cur)
  if ftype == 3:
    for i in range(n):
      left = cur[i - bpp] if i >= bpp else 0
      cur[i] = (cur[i] + ((left + prev[i]) >> 1)) & 0xFF
  else:
    for i in range(n):
      if i >= bpp:
        a = cur[i - bpp]
        c = prev[i - bpp]
      else:
        a = c = 0
      b = prev[i]
      p = a + b - c
      pa = p - a if p >= a else a - p
      pb = p - b if p >= b else b - p
      pc = p - c if p >= c else c - p
      if pa <= pb and pa <= pc:
        pr = a
      elif pb <= pc:
        pr = b
      else:
        pr = c
      cur[i] = (cur[i] + pr) & 0xFF
  return cur


def decode_png(data):
  """Decodes a non-interlaced 8/16-bit PNG into an (H, W, 3) uint8 array."""
  np_ = _np()
  if data[:8] != _PNG_SIG:
    raise ValueError('not a PNG file')
  pos = 8
  ihdr = None
  palette = None
  idat = []
  while pos + 8 <= len(data):
    length, ctype = struct.unpack('>I4s', data[pos:pos + 8])
    body = data[pos + 8:pos + 8 + length]
    pos += 12 + length
    if ctype == b'IHDR':
      ihdr = struct.unpack('>IIBBBBB', body)
    elif ctype == b'PLTE':
      palette = np_.frombuffer(body, dtype=np_.uint8).reshape(-1, 3)
    elif ctype == b'IDAT':
      idat.append(body)
    elif ctype == b'IEND':
      break
  if ihdr is None:
    raise ValueError('PNG has no IHDR chunk')
  width, height, depth, color, _, _, interlace = ihdr
  if interlace:
    raise ValueError('interlaced PNG is not supported')
  channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(color)
  if channels is None:
    raise ValueError('unsupported PNG colour type %d' % color)
  if depth not in (8, 16) or (color == 3 and depth != 8):
    raise ValueError('unsupported PNG bit depth %d' % depth)
  bpp = channels * depth // 8
  stride = width * bpp
  raw = zlib.decompress(b''.join(idat))
  if len(raw) < height * (stride + 1):
    raise ValueError('truncated PNG image data')
  rows = np_.frombuffer(raw, dtype=np_.uint8, count=height * (stride + 1))
  rows = rows.reshape(height, stride + 1)
  out = np_.empty((height, stride), dtype=np_.uint8)
  prev = np_.zeros(stride, dtype=np_.uint8)
  for y in range(height):
    ftype = int(rows[y, 0])
    line = rows[y, 1:]
    if ftype == 0:
      cur = line
    elif ftype == 1:
      cur = np_.cumsum(line.reshape(width, bpp), axis=0,
                       dtype=np_.uint8).reshape(-1)
    elif ftype == 2:
      cur = line + prev
    elif ftype in (3, 4):
      cur = np_.frombuffer(
          _unfilter_sequential(ftype, line.tobytes(), prev.tobytes(), bpp),
          dtype=np_.uint8)
    else:
      raise ValueError('bad PNG filter type %d' % ftype)
    out[y] = cur
    prev = out[y]
  if depth == 16:
    out = out.reshape(height, width * channels, 2)[:, :, 0]
  img = out.reshape(height, width, channels)
  if color == 3:
    if palette is None:
      raise ValueError('palette PNG without PLTE chunk')
    img = palette[np_.minimum(img[:, :, 0], len(palette) - 1)]
  elif channels in (1, 2):
    img = np_.repeat(img[:, :, :1], 3, axis=2)
  else:
    img = img[:, :, :3]
  return np_.ascontiguousarray(img, dtype=np_.uint8)


def load_image(path):
  """Loads an image file as an (H, W, 3) uint8 array."""
  np_ = _np()
  try:
    from PIL import Image  # pylint: disable=import-outside-toplevel
  except ImportError:
    Image = None
  if Image is not None:
    with Image.open(path) as im:
      return np_.asarray(im.convert('RGB'), dtype=np_.uint8)
  if path.lower().endswith('.png'):
    with open(path, 'rb') as f:
      return decode_png(f.read())
  raise RequestError('JPEG backgrounds need Pillow: pip install pillow '
                     '(cannot read %s)' % path)


def resize_bilinear(img, out_h, out_w):
  """Bilinear resize (half-pixel centres, like tf.image.resize) with numpy."""
  np_ = _np()
  in_h, in_w = img.shape[:2]
  if (in_h, in_w) == (out_h, out_w):
    return img

  def axis(n_in, n_out):
    x = (np_.arange(n_out, dtype=np_.float64) + 0.5) * (n_in / n_out) - 0.5
    x = np_.clip(x, 0.0, n_in - 1)
    i0 = np_.floor(x).astype(np_.int64)
    i1 = np_.minimum(i0 + 1, n_in - 1)
    return i0, i1, (x - i0).astype(np_.float32)

  y0, y1, wy = axis(in_h, out_h)
  x0, x1, wx = axis(in_w, out_w)
  # Horizontal pass on the (small) source rows, then the vertical pass.
  src = img.astype(np_.float32)
  left = np_.take(src, x0, axis=1)
  rows = np_.take(src, x1, axis=1)
  rows -= left
  rows *= wx[None, :, None]
  rows += left
  rows += 0.5                       # round to nearest on the final cast
  top = np_.take(rows, y0, axis=0)
  res = np_.take(rows, y1, axis=0)
  res -= top
  res *= wy[:, None, None]
  res += top
  np_.clip(res, 0, 255, out=res)
  return res.astype(np_.uint8)


# --------------------------------------------------------------------------
# Small rotation helpers
# --------------------------------------------------------------------------

def _rotation(axis, angle):
  """Rotation matrix about a unit `axis` by `angle` (Rodrigues)."""
  np_ = _np()
  x, y, z = axis
  c, s = math.cos(angle), math.sin(angle)
  t = 1.0 - c
  return np_.array([
      [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
      [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
      [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
  ])


# --------------------------------------------------------------------------
# Distractions
# --------------------------------------------------------------------------

class Distractor:
  """Static visual distractions applied to a dm_control physics model.

  Every draw consumes the same number of random numbers in the same order
  (colour: nmat*3 uniforms, camera: 4 uniforms, background: 1 uniform) no
  matter which kinds are enabled, so enabling one kind never changes what
  another kind draws.

  * colour: every material's RGB (model.mat_rgba[:, :3]) is drawn uniformly
    within +-scale of the original value (stored at load time) and clipped to
    [0, 1]; alpha unchanged.  Render-time only (read by mjv_updateScene).

  * camera: the look-at target T of the chosen camera is, as in the
    Distracting Control Suite's `get_lookat_point`, the point at distance
    d = |camera position - subtree COM of body 1 (the agent's root body)|
    along the camera's optical axis (-z of cam_xmat), all evaluated at qpos0
    on a scratch MjData (the env's own data is never touched).  The camera's
    offset o = p - T is rotated rigidly about T: first about the horizontal
    axis z x o by the vertical offset (polar angle clamped to [0, pi/2]: the
    camera stays on or above T's height plane; for a camera straight above T
    the camera's own x axis is used and no clamp is needed), then about the
    world z axis by the horizontal offset; the radius is scaled by
    U[1 - 0.5 s, 1 + 1.5 s].  The orientation gets the same rotation (so the
    camera keeps looking at T and a level camera stays level), then a roll
    about its optical axis.  Angles are U[-(pi/2) s, (pi/2) s].
    The new world pose is written into the model in every form MuJoCo uses
    (exactly what mj_setConst would compute at qpos0): cam_pos / cam_quat
    (relative to the parent body; used by mode 'fixed' and for the position
    of 'targetbody*' cameras), cam_pos0 / cam_mat0 (mode 'track') and
    cam_poscom0 / cam_mat0 (mode 'trackcom', the cheetah / walker cameras, so
    the camera keeps following the agent's COM with the shifted offset).
    Model fields persist across physics steps and resets; cam_xpos/xmat are
    recomputed by the next mj_forward / step (the change is applied before
    env.reset(), whose reset_context ends with mj_forward).

  * background: the model's skybox texture (tex_type == mjTEXTURE_SKYBOX) is
    overwritten in model.tex_data at tex_adr with the first sorted frame of
    a video folder, resized (bilinear) to tex_height x tex_width (the whole
    cube-map strip, like the Distracting Control Suite), then re-uploaded to
    the GPU with mjr_uploadTexture inside the render context.  The ground
    plane material ('grid', else the material of geom 'floor') gets alpha
    1.0 for walker/cheetah and 0.3 for the other domains.
  """

  def __init__(self, physics, domain, camera_id, scale, kinds, videos,
               background_loader, can_upload):
    np_ = _np()
    self._physics = physics
    self._model = physics.model
    self._scale = scale
    self._kinds = set(kinds)
    self._videos = videos
    self._load_background = background_loader
    self._can_upload = can_upload
    self._texture_cache = {}
    model = self._model
    self._orig_rgb = np_.array(model.mat_rgba[:, :3], dtype=np_.float64)
    self._camera_id = camera_id
    if 'camera' in self._kinds:
      self._setup_camera()
    if 'background' in self._kinds:
      self._setup_background(domain)

  # ---- camera ------------------------------------------------------------

  def _setup_camera(self):
    import mujoco  # pylint: disable=import-outside-toplevel
    np_ = _np()
    m = self._model
    c = self._camera_id
    raw_model = m.ptr
    scratch = mujoco.MjData(raw_model)
    mujoco.mj_forward(raw_model, scratch)
    pos = np_.array(scratch.cam_xpos[c], dtype=np_.float64)
    mat = np_.array(scratch.cam_xmat[c], dtype=np_.float64).reshape(3, 3)
    agent = np_.array(scratch.subtree_com[1 if m.nbody > 1 else 0])
    dist = float(np_.linalg.norm(pos - agent))
    if dist < 1e-6:
      dist = 1.0
    self._cam_target = pos + mat @ np_.array([0.0, 0.0, -dist])
    self._cam_pos_w = pos
    self._cam_mat_w = mat
    body = int(m.cam_bodyid[c])
    self._cam_body_pos = np_.array(scratch.xpos[body], dtype=np_.float64)
    self._cam_body_mat = np_.array(scratch.xmat[body],
                                   dtype=np_.float64).reshape(3, 3)
    self._cam_body_com = np_.array(scratch.subtree_com[body],
                                   dtype=np_.float64)
    del scratch

  def _camera_pose(self, dv, dh, radius_factor, roll):
    """New world pose (position, 3x3 orientation) of the camera at qpos0."""
    np_ = _np()
    target = self._cam_target
    offset = self._cam_pos_w - target
    r0 = float(np_.linalg.norm(offset))
    z = np_.array([0.0, 0.0, 1.0])
    horiz = float(math.hypot(offset[0], offset[1]))
    if horiz > 1e-9 * max(r0, 1e-9):
      polar0 = math.atan2(horiz, offset[2])
      polar1 = min(max(polar0 + dv, 0.0), max(math.pi / 2.0, polar0))
      dv_eff = polar1 - polar0
      tilt_axis = np_.cross(z, offset)
      tilt_axis /= np_.linalg.norm(tilt_axis)
    else:
      # Camera straight above (or below) the target: tilt about its own x
      # axis; either sign keeps it above the target's height plane.
      dv_eff = dv
      tilt_axis = self._cam_mat_w[:, 0] / np_.linalg.norm(
          self._cam_mat_w[:, 0])
    rot = _rotation(z, dh) @ _rotation(tilt_axis, dv_eff)
    new_pos = target + (rot @ offset) * radius_factor
    roll_mat = _rotation((0.0, 0.0, 1.0), roll)   # about the optical axis
    new_mat = rot @ self._cam_mat_w @ roll_mat
    return new_pos, new_mat

  def _apply_camera(self, dv, dh, radius_factor, roll):
    import mujoco  # pylint: disable=import-outside-toplevel
    np_ = _np()
    m = self._model
    c = self._camera_id
    pos_w, mat_w = self._camera_pose(dv, dh, radius_factor, roll)
    rb = self._cam_body_mat
    rel_mat = rb.T @ mat_w
    quat = np_.zeros(4)
    mujoco.mju_mat2Quat(quat, np_.ascontiguousarray(rel_mat).reshape(-1))
    m.cam_pos[c] = rb.T @ (pos_w - self._cam_body_pos)
    m.cam_quat[c] = quat
    m.cam_pos0[c] = pos_w - self._cam_body_pos
    m.cam_poscom0[c] = pos_w - self._cam_body_com
    m.cam_mat0[c] = mat_w.reshape(-1)

  # ---- background --------------------------------------------------------

  def _setup_background(self, domain):
    import mujoco  # pylint: disable=import-outside-toplevel
    np_ = _np()
    m = self._model
    sky = [i for i in range(m.ntex)
           if int(m.tex_type[i]) == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX)]
    if not sky:
      raise RequestError('background distraction: the %s model has no skybox '
                         'texture' % domain)
    self._sky = sky[0]
    self._sky_h = int(m.tex_height[self._sky])
    self._sky_w = int(m.tex_width[self._sky])
    self._sky_c = int(m.tex_nchannel[self._sky])
    self._sky_adr = int(m.tex_adr[self._sky])
    self._sky_size = self._sky_h * self._sky_w * self._sky_c
    alpha = 1.0 if domain in OPAQUE_FLOOR_DOMAINS else 0.3
    mat_id = -1
    try:
      mat_id = m.name2id('grid', 'material')
    except Exception:  # pylint: disable=broad-except
      try:
        geom = m.name2id('floor', 'geom')
        mat_id = int(m.geom_matid[geom])
        if mat_id < 0:
          m.geom_rgba[geom, 3] = alpha
      except Exception:  # pylint: disable=broad-except
        log('background: no ground plane found in %s' % domain)
    if mat_id >= 0:
      m.mat_rgba[mat_id, 3] = alpha

  def _sky_texture(self, index):
    np_ = _np()
    tex = self._texture_cache.get(index)
    if tex is None:
      img = self._load_background(index)
      img = resize_bilinear(img, self._sky_h, self._sky_w)
      if self._sky_c == 4:
        img = np_.concatenate(
            [img, np_.full(img.shape[:2] + (1,), 255, np_.uint8)], axis=2)
      elif self._sky_c != 3:
        raise RequestError('skybox texture has %d channels' % self._sky_c)
      tex = np_.ascontiguousarray(img).reshape(-1)
      if len(self._texture_cache) >= 8:
        self._texture_cache.pop(next(iter(self._texture_cache)))
      self._texture_cache[index] = tex
    return tex

  def _apply_background(self, index):
    import mujoco  # pylint: disable=import-outside-toplevel
    m = self._model
    m.tex_data[self._sky_adr:self._sky_adr + self._sky_size] = (
        self._sky_texture(index))
    if self._can_upload:
      physics = self._physics
      contexts = physics.contexts
      with contexts.gl.make_current() as ctx:
        ctx.call(mujoco.mjr_uploadTexture, m.ptr, contexts.mujoco.ptr,
                 self._sky)

  # ---- draw --------------------------------------------------------------

  def draw_and_apply(self, rng):
    np_ = _np()
    s = self._scale
    nmat = self._orig_rgb.shape[0]
    delta = rng.uniform(-s, s, size=(nmat, 3))
    cam = rng.uniform(-1.0, 1.0, size=4)
    u_bg = rng.uniform()
    if 'color' in self._kinds and nmat:
      self._model.mat_rgba[:, :3] = np_.clip(self._orig_rgb + delta, 0.0, 1.0)
    if 'camera' in self._kinds:
      half = math.pi / 2.0 * s
      dv, dh, roll = cam[0] * half, cam[1] * half, cam[3] * half
      # radius factor uniform in [1 - 0.5 s, 1 + 1.5 s]
      radius = (1.0 - 0.5 * s) + (cam[2] + 1.0) / 2.0 * (2.0 * s)
      self._apply_camera(dv, dh, radius, roll)
    if 'background' in self._kinds:
      n = len(self._videos)
      self._apply_background(min(int(u_bg * n), n - 1))


def find_background_videos(root, level):
  """Returns [(video name, first frame path)] candidates for a level."""
  base = os.path.join(root, 'JPEGImages', '480p')
  if not os.path.isdir(base):
    base = root
  if not os.path.isdir(base):
    raise RequestError('backgrounds folder %s does not exist' % root)
  frames = {}
  for name in sorted(os.listdir(base)):
    folder = os.path.join(base, name)
    if not os.path.isdir(folder):
      continue
    images = sorted(f for f in os.listdir(folder)
                    if f.lower().endswith(IMAGE_EXTS))
    if images:
      frames[name] = os.path.join(folder, images[0])
  if not frames:
    raise RequestError('no image folders (with .jpg/.png files) found in %s'
                       % base)
  n = LEVEL_NUM_VIDEOS[level]
  davis = DAVIS17_TRAINING_VIDEOS[:n] if n else DAVIS17_TRAINING_VIDEOS
  if all(v in frames for v in davis):
    names = davis
  else:
    names = sorted(frames)
    names = names[:n] if n else names
  return [(v, frames[v]) for v in names]


# --------------------------------------------------------------------------
# Environment wrapper
# --------------------------------------------------------------------------

def _get(cfg, key, default, kind, what=None):
  value = cfg.get(key, default)
  if value is None and default is None:
    return None
  if kind is int:
    if isinstance(value, bool) or not isinstance(value, int):
      raise RequestError('INIT: "%s" must be an integer, got %r'
                         % (what or key, value))
  elif kind is bool:
    if not isinstance(value, bool):
      raise RequestError('INIT: "%s" must be true or false, got %r'
                         % (what or key, value))
  elif kind is str:
    if not isinstance(value, str):
      raise RequestError('INIT: "%s" must be a string, got %r'
                         % (what or key, value))
  return value


class Env:
  """One dm_control environment plus its protocol state."""

  def __init__(self, cfg, suite, mujoco):
    np_ = _np()
    if not isinstance(cfg, dict):
      raise RequestError('INIT: the JSON must be an object')
    domain = _get(cfg, 'domain', None, str)
    task = _get(cfg, 'task', None, str)
    if domain is None or task is None:
      raise RequestError('INIT: "domain" and "task" are required')
    if (domain, task) not in suite.ALL_TASKS:
      if domain not in {d for d, _ in suite.ALL_TASKS}:
        raise RequestError('unknown domain %s' % domain)
      raise RequestError('unknown task %s_%s' % (domain, task))
    seed = cfg.get('seed', 0)
    if seed is not None:
      seed = _get(cfg, 'seed', 0, int)
    if seed is not None and not 0 <= seed < 2**32:
      raise RequestError('INIT: "seed" must be in [0, 2^32), got %d' % seed)
    self.height = _get(cfg, 'height', 84, int)
    self.width = _get(cfg, 'width', 84, int)
    if not (1 <= self.height <= 8192 and 1 <= self.width <= 8192):
      raise RequestError('INIT: bad frame size %dx%d'
                         % (self.height, self.width))
    camera = cfg.get('camera', 0)
    if isinstance(camera, bool) or not isinstance(camera, (int, str)):
      raise RequestError('INIT: "camera" must be an integer or a name')
    self.action_repeat = _get(cfg, 'action_repeat', 1, int)
    if self.action_repeat < 1:
      raise RequestError('INIT: "action_repeat" must be >= 1')
    self.render = _get(cfg, 'render', True, bool)

    dcfg = cfg.get('distraction')
    if dcfg is None:
      dcfg = {'mode': 'none'}
    if not isinstance(dcfg, dict):
      raise RequestError('INIT: "distraction" must be an object')
    mode = _get(dcfg, 'mode', 'none', str, 'distraction.mode')
    if mode not in ('none', 'train', 'test'):
      raise RequestError('unknown distraction mode %s (none, train, test)'
                         % mode)
    level = _get(dcfg, 'level', 'easy', str, 'distraction.level')
    if level not in LEVEL_SCALE:
      raise RequestError('unknown distraction level %s (easy, medium, hard)'
                         % level)
    kinds = dcfg.get('kinds', list(DISTRACTION_KINDS))
    if not isinstance(kinds, list) or not all(
        isinstance(k, str) for k in kinds):
      raise RequestError('INIT: "distraction.kinds" must be a list of names')
    for k in kinds:
      if k not in DISTRACTION_KINDS:
        raise RequestError('unknown distraction kind %s (color, camera, '
                           'background)' % k)
    dseed = _get(dcfg, 'seed', None, int, 'distraction.seed')
    bg_dir = dcfg.get('backgrounds_dir')
    if bg_dir is not None and not isinstance(bg_dir, str):
      raise RequestError('INIT: "distraction.backgrounds_dir" must be a '
                         'string or null')
    if mode == 'none':
      kinds = []

    if 'camera' in kinds and domain not in CAMERA_DOMAINS:
      raise RequestError('camera distraction is not supported for domain %s'
                         % domain)
    videos = None
    if 'background' in kinds:
      if not bg_dir:
        raise RequestError('background distraction needs --backgrounds DIR '
                           'or $VBPR_BACKGROUNDS (a folder of image folders)')
      videos = find_background_videos(bg_dir, level)

    try:
      env = suite.load(domain, task, task_kwargs={'random': seed},
                       visualize_reward=False)
    except Exception as e:  # pylint: disable=broad-except
      raise RequestError('loading %s_%s failed: %s' % (domain, task, e))
    self.env = env
    self.physics = env.physics
    model = self.physics.model

    if isinstance(camera, str):
      try:
        camera = model.name2id(camera, 'camera')
      except Exception:  # pylint: disable=broad-except
        raise RequestError('unknown camera %s for domain %s'
                           % (cfg['camera'], domain))
    if not -1 <= camera < model.ncam:
      raise RequestError('camera %d out of range: %s has cameras -1..%d'
                         % (camera, domain, model.ncam - 1))
    if 'camera' in kinds and camera < 0:
      raise RequestError('camera distraction needs a fixed camera (>= 0)')
    self.camera = camera

    spec = env.action_spec()
    self.action_dim = int(np_.prod(spec.shape))
    self.action_min = np_.broadcast_to(
        np_.asarray(spec.minimum, dtype=np_.float64),
        spec.shape).reshape(-1).copy()
    self.action_max = np_.broadcast_to(
        np_.asarray(spec.maximum, dtype=np_.float64),
        spec.shape).reshape(-1).copy()
    self.action_scale = (self.action_max - self.action_min) / 2.0
    self.action_shape = spec.shape
    self.state_dim = int(sum(int(np_.prod(s.shape))
                             for s in env.observation_spec().values()))

    if self.render:
      g = model.vis.global_
      g.offwidth = max(int(g.offwidth), self.width)
      g.offheight = max(int(g.offheight), self.height)
      try:
        self.physics.contexts  # create the GL + MuJoCo render contexts now
      except Exception as e:  # pylint: disable=broad-except
        raise RequestError('cannot create a render context (MUJOCO_GL=%s): %s; '
                           'run scripts/setup.sh (egl needs libegl1 libegl-mesa0 '
                           'libgl1-mesa-dri libopengl0; osmesa needs libosmesa6)'
                           % (os.environ.get('MUJOCO_GL'), e))

    self.mode = mode
    self.distractor = None
    self.rng = None
    if kinds:
      bg_images = {}

      def loader(index):
        img = bg_images.get(index)
        if img is None:
          name, path = videos[index]
          try:
            img = load_image(path)
          except RequestError:
            raise
          except Exception as e:  # pylint: disable=broad-except
            raise RequestError('cannot read background %s: %s' % (path, e))
          bg_images[index] = img
        return img

      if videos:
        # Decode every candidate now so a bad folder fails INIT, not RESET.
        for i in range(len(videos)):
          loader(i)
      self.distractor = Distractor(
          self.physics, domain, camera, LEVEL_SCALE[level], kinds, videos,
          loader, self.render)
      if mode == 'train':
        rng = np_.random.RandomState(
            train_seed(level) if dseed is None else dseed % 2**32)
        self.distractor.draw_and_apply(rng)
      else:
        base = dseed if dseed is not None else (
            None if seed is None else seed + TEST_SEED_OFFSET)
        self.rng = np_.random.RandomState(
            None if base is None else base % 2**32)
    self.started = False
    self.ended = False
    self.info = json.dumps({
        'action_dim': self.action_dim,
        'state_dim': self.state_dim,
        'action_min': self.action_min.tolist(),
        'action_max': self.action_max.tolist(),
        'frame_shape': [3, self.height, self.width] if self.render else None,
    }).encode()
    log('INIT %s_%s seed=%s %dx%d camera=%d repeat=%d render=%s '
        'distraction=%s/%s %s' % (domain, task, seed, self.height,
                                  self.width, camera, self.action_repeat,
                                  self.render, mode, level, kinds))

  def close(self):
    try:
      self.physics.free()
    except Exception:  # pylint: disable=broad-except
      pass

  def _obs_block(self, observation):
    np_ = _np()
    state = np_.concatenate(
        [np_.asarray(v, dtype=np_.float32).reshape(-1)
         for v in observation.values()]) if observation else np_.zeros(
             0, np_.float32)
    parts = []
    if self.render:
      frame = self.physics.render(height=self.height, width=self.width,
                                  camera_id=self.camera)
      parts.append(_HAS_FRAME)
      parts.append(np_.ascontiguousarray(frame.transpose(2, 0, 1)).tobytes())
    else:
      parts.append(_NO_FRAME)
    parts.append(_U32.pack(state.shape[0]))
    parts.append(state.tobytes())
    return parts

  def reset(self):
    if self.distractor is not None and self.mode == 'test':
      self.distractor.draw_and_apply(self.rng)
    ts = self.env.reset()
    self.started = True
    self.ended = False
    return b''.join([_OK] + self._obs_block(ts.observation))

  def step(self, payload):
    np_ = _np()
    if not self.started:
      raise RequestError('STEP before RESET')
    if self.ended:
      raise RequestError('STEP after the episode ended: send RESET')
    n = len(payload) // 4
    if n != self.action_dim:
      raise RequestError('expected %d actions, got %d' % (self.action_dim, n))
    a = np_.frombuffer(payload, dtype='<f4').astype(np_.float64)
    if not np_.all(np_.isfinite(a)):
      raise RequestError('action contains NaN or infinite values')
    np_.clip(a, -1.0, 1.0, out=a)
    action = (self.action_min + self.action_scale * (a + 1.0)).reshape(
        self.action_shape)
    reward = 0.0
    discount = 1.0
    env = self.env
    ts = None
    for _ in range(self.action_repeat):
      ts = env.step(action)
      if ts.reward is not None:
        reward += float(ts.reward)
      if ts.discount is not None:
        discount *= float(ts.discount)
      if ts.last():
        break
    last = ts.last()
    self.ended = last
    head = _STEP_HEAD.pack(0, reward, discount, 1 if last else 0)
    return b''.join([head] + self._obs_block(ts.observation))


# --------------------------------------------------------------------------
# Server loop
# --------------------------------------------------------------------------

class Server:

  def __init__(self, inp, out, suite, mujoco):
    self._in = inp
    self._out = out
    self._suite = suite
    self._mujoco = mujoco
    self.env = None

  def _read_exact(self, n, at_boundary=False):
    """Reads exactly n bytes; None on clean EOF at a request boundary."""
    if n == 0:
      return b''
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
      k = self._in.readinto(view[got:])
      if not k:
        if got == 0 and at_boundary:
          return None
        raise EOFError('stdin closed in the middle of a request '
                       '(%d of %d bytes)' % (got, n))
      got += k
    return bytes(buf)

  def _write(self, data):
    view = memoryview(data)
    while view:
      k = self._out.write(view)
      if k is None:
        continue
      view = view[k:]

  def _error(self, msg):
    msg = ' '.join(str(msg).split()) or 'error'
    body = msg.encode('utf-8', 'replace')
    self._write(b'\x01' + _U32.pack(len(body)) + body)

  def _need_env(self):
    if self.env is None:
      raise RequestError('no environment: send INIT first')
    return self.env

  def serve(self):
    read = self._read_exact
    while True:
      op = read(1, at_boundary=True)
      if op is None:
        return 0
      op = op[0]
      try:
        if op == OP_STEP:
          n = _U32.unpack(read(4))[0]
          if n > MAX_ACTION_DIM:
            raise ProtocolError('STEP with %d actions: request stream is '
                                'out of sync' % n)
          payload = read(4 * n)
          self._write(self._need_env().step(payload))
        elif op == OP_PING:
          self._write(_OK)
        elif op == OP_RESET:
          self._write(self._need_env().reset())
        elif op == OP_INIT:
          n = _U32.unpack(read(4))[0]
          if n > MAX_JSON_BYTES:
            raise ProtocolError('INIT JSON of %d bytes: request stream is out '
                                'of sync' % n)
          text = read(n)
          try:
            cfg = json.loads(text.decode('utf-8'))
          except (UnicodeDecodeError, ValueError) as e:
            raise RequestError('INIT: bad JSON: %s' % e)
          new_env = Env(cfg, self._suite, self._mujoco)
          old, self.env = self.env, new_env
          if old is not None:
            old.close()
          self._write(_OK + _U32.pack(len(new_env.info)) + new_env.info)
        elif op == OP_CLOSE:
          self._write(_OK)
          return 0
        else:
          raise RequestError('unknown opcode 0x%02x' % op)
      except RequestError as e:
        self._error(e)
      except ProtocolError as e:
        self._error(e)
        log(str(e))
        return 2
      except (EOFError, BrokenPipeError):
        raise
      except Exception as e:  # pylint: disable=broad-except
        import traceback  # pylint: disable=import-outside-toplevel
        traceback.print_exc(file=sys.stderr)
        self._error('%s: %s' % (type(e).__name__, e))


def main():
  # Keep the protocol channel private: anything printed to fd 1 by
  # dm_control / absl / MuJoCo lands on stderr instead.
  proto_out = os.fdopen(os.dup(1), 'wb', 0)
  os.dup2(2, 1)
  proto_in = os.fdopen(os.dup(0), 'rb', 0)
  os.environ.setdefault('MUJOCO_GL', 'egl')
  try:
    import numpy  # pylint: disable=import-outside-toplevel,unused-import
    import mujoco  # pylint: disable=import-outside-toplevel
    from dm_control import suite  # pylint: disable=import-outside-toplevel
  except ImportError as e:
    sys.stderr.write('dm_control is not installed in this Python: run '
                     'scripts/setup.sh (%s: %s)\n' % (type(e).__name__, e))
    sys.stderr.flush()
    os._exit(3)
  except Exception as e:  # pylint: disable=broad-except
    # dm_control imports fail this way when MUJOCO_GL names a missing GL.
    sys.stderr.write('cannot load dm_control with MUJOCO_GL=%s: run scripts/setup.sh '
                     '(egl needs libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0; '
                     'osmesa needs libosmesa6) (%s: %s)\n'
                     % (os.environ.get('MUJOCO_GL'), type(e).__name__, e))
    sys.stderr.flush()
    os._exit(3)
  _np()
  server = Server(proto_in, proto_out, suite, mujoco)
  code = 0
  try:
    code = server.serve()
  except EOFError as e:
    log(str(e))
    code = 1
  except BrokenPipeError:
    code = 0
  except KeyboardInterrupt:
    code = 1
  if server.env is not None:
    server.env.close()
  try:
    proto_out.close()
  except Exception:  # pylint: disable=broad-except
    pass
  sys.stderr.flush()
  # Skip interpreter teardown: dm_control's render-thread atexit hooks can
  # print spurious tracebacks when the executor is already shut down.
  os._exit(code)


if __name__ == '__main__':
  main()
