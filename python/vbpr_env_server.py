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

  0x01 INIT   u32 len + UTF-8 JSON (see `Env`; {"gymnasium": id, "seed": s}
              loads a Gymnasium MuJoCo environment instead, see `GymEnv`).
              ok payload:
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

Heartbeat: while it starts (imports) and while it loads an environment
(INIT), the server writes the line HEARTBEAT to stderr every second; idle,
waiting for a request, it is silent (vbpr kills a first INIT that hears no
heartbeat for $VBPR_ENV_HEARTBEAT_TIMEOUT seconds).

Exit codes: 0 clean EOF / CLOSE, 1 EOF in the middle of a request, 2 a
request that cannot be framed (absurd length), 3 dm_control not importable.

Distractions (V-D4RL's Distracting Control Suite, static only)
---------------------------------------------------------------
Draw for draw V-D4RL's vendored envs/distracting_control with dynamic=False:
'train' is its fixed_<level> mode (drawn at the first reset, then kept),
'test' a new draw at every reset.  See `Distractor` for each kind; the frames
are checked against V-D4RL's own code by python/test_env_server.py
(tests/fixtures/distraction_golden, tests/golden/vd4rl_golden_frames.py).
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
# Domains V-D4RL's vendored distracting_control moves the camera of and draws
# backgrounds behind; it refuses both for the others (humanoid among them), and
# so does this server. Colour works on every domain.
CAMERA_DOMAINS = ('cheetah', 'walker', 'cartpole', 'finger', 'reacher',
                  'ball_in_cup')
# Ground-plane alpha when a background is shown (Distracting Control Suite):
# 1.0 for these, 0.0 for reacher, 0.3 for the others.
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


HEARTBEAT = 'vbpr-env-server: alive'


class Heartbeat:
  """Writes HEARTBEAT to stderr every `period` seconds while the server is busy starting or
  loading an environment, so that vbpr tells a slow start (a loaded machine, a first import)
  from a wedged one (silence: killed after $VBPR_ENV_HEARTBEAT_TIMEOUT). Idle, waiting for a
  request, it is silent: a server that never gets or never reads its INIT is found too."""

  def __init__(self, period=1.0):
    import threading  # pylint: disable=import-outside-toplevel
    self._busy = threading.Event()
    self._period = period
    self.busy()
    threading.Thread(target=self._run, daemon=True).start()

  def busy(self):
    self._busy.set()

  def idle(self):
    self._busy.clear()

  def _run(self):
    import time  # pylint: disable=import-outside-toplevel
    while True:
      self._busy.wait()
      try:
        sys.stderr.write(HEARTBEAT + '\n')
        sys.stderr.flush()
      except (OSError, ValueError):
        return
      time.sleep(self._period)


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
  """Bilinear resize as TensorFlow 2's default tf.image.resize + uint8 cast.

  That is TF's ResizeBilinear kernel with half-pixel centres (no antialias,
  no corner alignment), evaluated in float32 in the kernel's order: for each
  output index i the source coordinate is (i + 0.5) * (n_in / n_out) - 0.5,
  the two neighbours are max(floor, 0) and min(ceil, n_in - 1) and the weight
  is the coordinate minus its floor; rows are interpolated horizontally, then
  the two rows vertically.  The float result is truncated to uint8 (what
  tf.cast does), not rounded.  V-D4RL's background distraction resizes the
  video frame this way; the result is bit-identical to TF 2.22's CPU kernel.
  """
  np_ = _np()
  in_h, in_w = img.shape[:2]
  if (in_h, in_w) == (out_h, out_w):
    return img   # V-D4RL skips the resize too (TF would return the same)
  f32 = np_.float32

  def taps(n_in, n_out):
    scale = f32(n_in) / f32(n_out)
    pos = (np_.arange(n_out, dtype=f32) + f32(0.5)) * scale - f32(0.5)
    low = np_.floor(pos)
    i0 = np_.maximum(low.astype(np_.int64), 0)
    i1 = np_.minimum(np_.ceil(pos).astype(np_.int64), n_in - 1)
    return i0, i1, (pos - low).astype(f32)

  y0, y1, wy = taps(in_h, out_h)
  x0, x1, wx = taps(in_w, out_w)
  # Horizontal pass on the source rows that are used, then the vertical one;
  # each step is one float32 operation, as in the kernel (no fused ops).
  rows_used = np_.unique(np_.concatenate([y0, y1]))
  src = img[rows_used].astype(f32)
  left = np_.take(src, x0, axis=1)
  right = np_.take(src, x1, axis=1)
  rows = left + (right - left) * wx[None, :, None]
  where = np_.searchsorted(rows_used, np_.arange(in_h))
  top = rows[where[y0]]
  bottom = rows[where[y1]]
  out = top + (bottom - top) * wy[:, None, None]
  return out.astype(np_.uint8)   # values lie in [0, 255]: a truncating cast


# --------------------------------------------------------------------------
# Small rotation helpers
# --------------------------------------------------------------------------

def _axis_rotation(axis, cos_t, sin_t):
  """Rodrigues' matrix for `axis` (used as given, not renormalised)."""
  np_ = _np()
  x, y, z = axis
  t = 1.0 - cos_t
  return np_.array([
      [cos_t + x * x * t, x * y * t - z * sin_t, x * z * t + y * sin_t],
      [y * x * t + z * sin_t, cos_t + y * y * t, y * z * t - x * sin_t],
      [z * x * t - y * sin_t, z * y * t + x * sin_t, cos_t + z * z * t],
  ])


def _rotation(axis, angle):
  """Rotation matrix about a unit `axis` by `angle`."""
  return _axis_rotation(axis, math.cos(angle), math.sin(angle))


def _to_spherical(v):
  """(radius, azimuth from +x, polar angle from +z) of a 3-vector."""
  x, y, z = float(v[0]), float(v[1]), float(v[2])
  return (math.sqrt(x * x + y * y + z * z), math.atan2(y, x),
          math.atan2(math.sqrt(x * x + y * y), z))


def _from_spherical(r, azimuth, polar):
  np_ = _np()
  return np_.array([r * math.sin(polar) * math.cos(azimuth),
                    r * math.sin(polar) * math.sin(azimuth),
                    r * math.cos(polar)])


def _look_at_level(target, eye):
  """Camera frame at `eye` whose optical axis (-z) points at `target`, with
  its x axis horizontal (no roll): a pitch about x, then a yaw about world z.
  Like the Distracting Control Suite, the yaw is measured with atan2(dx, dy),
  so the frame flips when the camera passes over the target's vertical."""
  np_ = _np()
  d = np_.asarray(target, np_.float64) - eye
  d = d / math.sqrt(float(d @ d))
  yaw = math.atan2(d[0], d[1])
  pitch = math.atan2(d[2], math.sqrt(d[0] * d[0] + d[1] * d[1])) + math.pi / 2
  return _rotation((0.0, 0.0, 1.0), -yaw) @ _rotation((1.0, 0.0, 0.0), pitch)


def _look_at_shortest(target, eye):
  """Camera frame at `eye` looking at `target` by the shortest rotation of
  the default view direction (0, 0, -1) (rolls freely; used for reacher's
  overhead camera).  As in the Distracting Control Suite, the rotation axis
  is divided by (|axis| + 1e-4), so the matrix is very slightly non-unitary."""
  np_ = _np()
  d = np_.asarray(target, np_.float64) - eye
  d = d / math.sqrt(float(d @ d))
  down = np_.array([0.0, 0.0, -1.0])
  axis = np_.cross(down, d)
  sin_t = math.sqrt(float(axis @ axis))
  cos_t = float(d @ down)
  axis = axis / (sin_t + 1e-4)
  return _axis_rotation(axis, cos_t, sin_t)


# --------------------------------------------------------------------------
# Distractions
# --------------------------------------------------------------------------

class Distractor:
  """Static visual distractions, draw for draw those of V-D4RL's vendored
  Distracting Control Suite (envs/distracting_control with `dynamic=False`).

  Random numbers.  Each kind has its own numpy RandomState, and all of them
  start from the same seed (train: V-D4RL's level seed, int.from_bytes(
  b'<level>_0', 'little') % 2**31, or the INIT's distraction seed; test: see
  Env).  A kind that is switched off therefore changes nothing the others
  draw.  `draw()` runs right after the environment's reset: once in train
  mode (the first reset; V-D4RL's `fixed=True`) and at every reset in test
  mode.  Each call takes from each stream exactly what V-D4RL's wrapper takes
  when it (re)starts that kind, in the same order; the kinds' order does not
  matter, their streams being separate.  So the first draw of a seed is
  V-D4RL's draw for that seed.  (V-D4RL's static wrappers also advance the
  colour and camera streams at every step, and the camera's at every reset,
  with a zero-variance random walk; vbpr skips those no-op draws, so a
  test-mode episode's distraction does not depend on how long the earlier
  episodes ran.  V-D4RL's own non-fixed modes are unseeded.)

  * colour (stream 1): the original RGB of every material c (model.mat_rgba,
    read before the first draw) gives a box [max(c - s, 0), min(c + s, 1)]
    (computed in the model's float32); one uniform u in [0, 1) per material
    and channel (nmat x 3 values, row by row) sets lo + u * (hi - lo), so
    the colour is uniform inside the box, not a clipped symmetric draw.
    Alpha is kept.  A model field: it persists until the next draw.

  * camera (stream 2), for the rendered camera: at the draw, the camera's
    current world position, relative to the subtree centre of mass of body 1
    (the agent) unless the camera's mode is 'fixed' (then relative to the
    world origin), is written in spherical form (radius r0, azimuth h0 from
    +x, polar angle v0 from +z).  Draws, in order: azimuth U[h0 - d, h0 + d],
    polar U[v0 - d, v0 + d], radius U[r0 (1 - s/2), r0 (1 + 3s/2)] and roll
    U[-d, d], with d = (pi/2) s; for every domain but reacher the angle
    boxes are first cut to polar in [0, pi/2] and azimuth in [-pi, 0] (the
    sample is uniform in the cut box).  Then three normals and two more
    uniforms that V-D4RL draws for its (static: zero) velocities.  The pose
    goes once through Cartesian coordinates and back and is clipped to the
    boxes (as V-D4RL's first update does; this only matters when a sampled
    polar angle is negative, e.g. reacher).  The camera is then placed at
    that offset from the agent's current centre of mass (from the origin for
    'fixed' cameras) and turned to look at the camera's undistorted look-at
    point: along its undistorted optical axis, at its undistorted distance
    from the agent (for 'fixed' cameras that point is frozen at the draw).
    The frame has no roll (pitch, then yaw; reacher: shortest rotation),
    then the roll is applied about the optical axis.  `apply_camera()` writes
    this pose into data.cam_xpos / cam_xmat after every reset and every
    step, i.e. after MuJoCo computed the undistorted pose and before the
    frame is rendered, which is how V-D4RL applies it.

  * background (stream 3): one integer in [0, n) picks the video from the
    level's candidates (`find_background_videos`: the first 4 / 8 / all 60
    DAVIS-2017 training videos), then two more (the start frame among the
    one static frame, which takes no random numbers, and a playback direction)
    as V-D4RL draws them.  The video's first frame (sorted file names) is
    resized to one square cube face (tex_width x tex_width = 800 x 800 for
    dm_control) with TensorFlow's bilinear semantics (`resize_bilinear`).
    The skybox texture's height is set to its width, so MuJoCo shows that
    one face on all six sides of the cube; the frame is written at the start
    of model.tex_data and uploaded with mjr_uploadTexture.  The ground plane
    (material 'grid', else the material of geom 'floor') gets alpha 1.0 for
    walker and cheetah, 0.0 for reacher and 0.3 for the other domains.
    (V-D4RL uses texture 0 and height 800; vbpr takes the model's skybox
    texture and its width, which are the same in every dm_control domain.)
  """

  def __init__(self, physics, domain, camera_id, scale, kinds, videos,
               background_loader, can_upload, seed):
    np_ = _np()
    self._physics = physics
    self._model = physics.model
    self._scale = scale
    self._kinds = set(kinds)
    self._videos = videos
    self._load_background = background_loader
    self._can_upload = can_upload
    self._texture_cache = {}
    self._camera_id = camera_id
    self._cam = None
    self.drawn = False
    seed = None if seed is None else seed % 2**32
    self._streams = {k: np_.random.RandomState(seed) for k in self._kinds}
    # Kept in the model's precision (float32), as V-D4RL computes the box.
    self._orig_rgb = np_.array(self._model.mat_rgba[:, :3])
    # Cut the camera's angle box to the upper quadrant (all but reacher).
    self._upper_quadrant = domain != 'reacher'
    if 'background' in self._kinds:
      self._setup_background(domain)

  # ---- draws -------------------------------------------------------------

  def draw(self):
    """Draws a new distraction (call right after the environment's reset)."""
    if 'background' in self._kinds:
      self._draw_background()
    if 'camera' in self._kinds:
      self._draw_camera()
    if 'color' in self._kinds:
      self._draw_color()
    self.drawn = True

  def _draw_color(self):
    np_ = _np()
    s = self._scale
    lo = np_.clip(self._orig_rgb - s, 0.0, 1.0)
    hi = np_.clip(self._orig_rgb + s, 0.0, 1.0)
    u = self._streams['color'].uniform(size=lo.shape)
    rgb = lo + u * (hi - lo)
    self._model.mat_rgba[:, :3] = rgb

  # ---- camera ------------------------------------------------------------

  def _look_point(self):
    """Where the undistorted camera looks: along its optical axis, at its
    distance from the agent's centre of mass (current data)."""
    np_ = _np()
    d = self._physics.data
    c = self._camera_id
    pos = np_.array(d.cam_xpos[c], dtype=np_.float64)
    mat = np_.array(d.cam_xmat[c], dtype=np_.float64).reshape(3, 3)
    dist = float(np_.linalg.norm(pos - d.subtree_com[self._agent_body()]))
    return mat @ np_.array([0.0, 0.0, -dist]) + pos

  def _agent_body(self):
    return 1 if self._model.nbody > 1 else 0

  def _draw_camera(self):
    np_ = _np()
    import mujoco  # pylint: disable=import-outside-toplevel
    d = self._physics.data
    c = self._camera_id
    s = self._scale
    follow = int(self._model.cam_mode[c]) != int(
        mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
    start = np_.array(d.cam_xpos[c], dtype=np_.float64)
    if follow:
      start = start - d.subtree_com[self._agent_body()]
    r0, h0, v0 = _to_spherical(start)
    delta = math.pi / 2 * s
    h_lo, h_hi = h0 - delta, h0 + delta
    v_lo, v_hi = v0 - delta, v0 + delta
    if self._upper_quadrant:
      v_lo, v_hi = max(v_lo, 0.0), min(v_hi, math.pi / 2.0)
      h_lo, h_hi = max(h_lo, -math.pi), min(h_hi, 0.0)
    zoom_in, zoom_out = 0.5 * s, 1.5 * s
    r_lo, r_hi = max(r0 - r0 * zoom_in, 0.0), r0 + r0 * zoom_out
    rng = self._streams['camera']
    h = rng.uniform(h_lo, h_hi)
    v = rng.uniform(v_lo, v_hi)
    r = rng.uniform(r_lo, r_hi)
    roll = rng.uniform(-delta, delta)
    # V-D4RL's start velocities: a direction and two speeds, zero when static.
    rng.randn(3)
    rng.uniform(0.0, 0.0)
    rng.uniform(-0.0, 0.0)
    r2, h2, v2 = _to_spherical(_from_spherical(r, h, v))
    r2 = min(max(r2, r_lo), r_hi)
    h2 = min(max(h2, h_lo), h_hi)
    v2 = min(max(v2, v_lo), v_hi)
    self._cam = {
        'follow': follow,
        'offset': _from_spherical(r2, h2, v2),
        'roll': _rotation((0.0, 0.0, 1.0), roll),
        'look': None if follow else self._look_point(),
        'look_at': _look_at_level if self._upper_quadrant else
                   _look_at_shortest,
    }

  def apply_camera(self):
    """Writes the distracted camera pose into the current data (call after
    every reset and step, before rendering)."""
    cam = self._cam
    if cam is None:
      return
    d = self._physics.data
    c = self._camera_id
    if cam['follow']:
      look = self._look_point()
      pos = cam['offset'] + d.subtree_com[self._agent_body()]
    else:
      look = cam['look']
      pos = cam['offset'].copy()
    mat = cam['look_at'](look, pos) @ cam['roll']
    d.cam_xpos[c] = pos
    d.cam_xmat[c] = mat.reshape(-1)

  # ---- background --------------------------------------------------------

  def _setup_background(self, domain):
    import mujoco  # pylint: disable=import-outside-toplevel
    m = self._model
    sky = [i for i in range(m.ntex)
           if int(m.tex_type[i]) == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX)]
    if not sky:
      raise RequestError('background distraction: the %s model has no skybox '
                         'texture' % domain)
    self._sky = sky[0]
    face = int(m.tex_width[self._sky])
    # One square image: MuJoCo then repeats it on all six cube faces.
    m.tex_height[self._sky] = face
    self._sky_face = face
    self._sky_c = int(m.tex_nchannel[self._sky])
    self._sky_adr = int(m.tex_adr[self._sky])
    self._sky_size = face * face * self._sky_c
    if domain == 'reacher':
      alpha = 0.0
    elif domain in OPAQUE_FLOOR_DOMAINS:
      alpha = 1.0
    else:
      alpha = 0.3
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
      img = resize_bilinear(img, self._sky_face, self._sky_face)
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

  def _draw_background(self):
    rng = self._streams['background']
    index = int(rng.choice(len(self._videos)))
    rng.choice(1)   # start frame among the single static frame (no draw)
    rng.choice(2)   # playback direction (unused when static)
    self._apply_background(index)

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


def find_background_videos(root, level):
  """Returns [(video name, first frame path)], the candidates of a level.

  `root` is a DAVIS 2017 folder (root/JPEGImages/480p/<video>/*.jpg) or the
  480p folder itself.  As in V-D4RL, the candidates are the first 4 (easy),
  8 (medium) or all 60 (hard) DAVIS-2017 training videos in V-D4RL's order,
  and a video's static frame is the first image in sorted file-name order.
  A folder holding none of those names (your own images) is used instead
  with its sub-folders in sorted order, cut to the same counts; one holding
  only some of the level's DAVIS videos is an error, since silently swapping
  in other videos would break V-D4RL parity.
  """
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
  missing = [v for v in davis if v not in frames]
  if not missing:
    names = davis
  elif len(missing) < len(davis):
    raise RequestError(
        'backgrounds folder %s has %d of the %d DAVIS-2017 training videos '
        'that %s needs; missing (or without images): %s'
        % (base, len(davis) - len(missing), len(davis), level,
           ', '.join(missing[:8]) + (' ...' if len(missing) > 8 else '')))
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


def _step_action(env, payload):
  """A STEP's actions, checked against the env's protocol state and mapped from [-1, 1]
  (clipped) linearly onto its bounds (`action_min`, `action_scale`): flat float64."""
  np_ = _np()
  if not env.started:
    raise RequestError('STEP before RESET')
  if env.ended:
    raise RequestError('STEP after the episode ended: send RESET')
  n = len(payload) // 4
  if n != env.action_dim:
    raise RequestError('expected %d actions, got %d' % (env.action_dim, n))
  a = np_.frombuffer(payload, dtype='<f4').astype(np_.float64)
  if not np_.all(np_.isfinite(a)):
    raise RequestError('action contains NaN or infinite values')
  np_.clip(a, -1.0, 1.0, out=a)
  return env.action_min + env.action_scale * (a + 1.0)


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
    if seed is not None and not 0 <= seed < 2**64:
      raise RequestError('INIT: "seed" must be in [0, 2^64), got %d' % seed)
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

    for kind in ('camera', 'background'):
      if kind in kinds and domain not in CAMERA_DOMAINS:
        raise RequestError('%s distraction is not supported for domain %s '
                           '(as in V-D4RL)' % (kind, domain))
    videos = None
    if 'background' in kinds:
      if not bg_dir:
        raise RequestError('background distraction needs --backgrounds DIR '
                           'or $VBPR_BACKGROUNDS (a folder of image folders)')
      videos = find_background_videos(bg_dir, level)

    # Seeds below 2^32 seed dm_control exactly as V-D4RL does (RandomState(seed));
    # vbpr's larger, purpose-tagged seeds (src/rng.rs) seed it with both 32-bit words.
    random = seed
    if seed is not None and seed >= 2**32:
      random = _np().random.RandomState([seed & 0xFFFFFFFF, seed >> 32])
    try:
      env = suite.load(domain, task, task_kwargs={'random': random},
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
      # train: one distraction from the level's fixed seed (or the INIT's
      # distraction seed), drawn at the first reset and kept.  test: a new
      # one at every reset; the streams start from the distraction seed, else
      # from the env seed + TEST_SEED_OFFSET (a null env seed: OS entropy).
      if mode == 'train':
        dist_seed = train_seed(level) if dseed is None else dseed
      else:
        dist_seed = dseed if dseed is not None else (
            None if seed is None else (seed + TEST_SEED_OFFSET) % 2**32)
      self.distractor = Distractor(
          self.physics, domain, camera, LEVEL_SCALE[level], kinds, videos,
          loader, self.render, dist_seed)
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
    ts = self.env.reset()
    dis = self.distractor
    if dis is not None:
      # After the reset, like V-D4RL's wrappers: the camera draw reads the
      # reset state's camera pose.
      if self.mode == 'test' or not dis.drawn:
        dis.draw()
      dis.apply_camera()
    self.started = True
    self.ended = False
    return b''.join([_OK] + self._obs_block(ts.observation))

  def step(self, payload):
    action = _step_action(self, payload).reshape(self.action_shape)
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
    if self.distractor is not None:
      self.distractor.apply_camera()
    last = ts.last()
    self.ended = last
    head = _STEP_HEAD.pack(0, reward, discount, 1 if last else 0)
    return b''.join([head] + self._obs_block(ts.observation))


class GymEnv:
  """One Gymnasium MuJoCo environment (HalfCheetah-v5, Hopper-v5, Walker2d-v5:
  the BPR paper's D4RL half) behind the same protocol: state only (no frame),
  actions in [-1, 1] mapped linearly onto the action space's bounds, discount 0
  when the episode terminated (unhealthy), 1 otherwise, last = terminated or
  truncated (the 1000-step limit).  The environment's RNG is seeded once, at
  the first RESET after INIT, from "seed"; later resets continue it, as
  Gymnasium's own seeding does."""

  IDS = ('HalfCheetah-v5', 'Hopper-v5', 'Walker2d-v5')

  def __init__(self, cfg):
    np_ = _np()
    env_id = _get(cfg, 'gymnasium', None, str)
    if env_id not in self.IDS:
      raise RequestError('unknown Gymnasium environment %s (one of %s)'
                         % (env_id, ', '.join(self.IDS)))
    try:
      import gymnasium  # pylint: disable=import-outside-toplevel
    except ImportError as e:
      raise RequestError('gymnasium is not installed in this Python: run '
                         'scripts/setup.sh (%s)' % e)
    seed = _get(cfg, 'seed', 0, int)
    if not 0 <= seed < 2**32:
      raise RequestError('INIT: "seed" must be in [0, 2^32), got %d' % seed)
    self.seed = seed
    self.env = gymnasium.make(env_id)
    space = self.env.action_space
    self.action_min = np_.asarray(space.low, dtype=np_.float64)
    self.action_scale = (np_.asarray(space.high, dtype=np_.float64)
                         - self.action_min) / 2.0
    self.action_dim = int(np_.prod(space.shape))
    state_dim = int(np_.prod(self.env.observation_space.shape))
    self.started = False
    self.ended = False
    self.seeded = False
    self.info = json.dumps({
        'action_dim': self.action_dim, 'state_dim': state_dim,
        'action_min': self.action_min.tolist(),
        'action_max': np_.asarray(space.high).tolist(), 'frame_shape': None,
    }).encode()
    log('INIT gymnasium %s seed=%d' % (env_id, seed))

  def close(self):
    try:
      self.env.close()
    except Exception:  # pylint: disable=broad-except
      pass

  @staticmethod
  def _obs_block(obs):
    np_ = _np()
    state = np_.asarray(obs, dtype=np_.float32).reshape(-1)
    return [_NO_FRAME, _U32.pack(state.shape[0]), state.tobytes()]

  def reset(self):
    if self.seeded:
      obs, _ = self.env.reset()
    else:
      obs, _ = self.env.reset(seed=self.seed)
      self.seeded = True
    self.started = True
    self.ended = False
    return b''.join([_OK] + self._obs_block(obs))

  def step(self, payload):
    action = _step_action(self, payload)
    obs, reward, terminated, truncated, _ = self.env.step(action)
    self.ended = bool(terminated or truncated)
    head = _STEP_HEAD.pack(0, float(reward), 0.0 if terminated else 1.0,
                           1 if self.ended else 0)
    return b''.join([head] + self._obs_block(obs))


# --------------------------------------------------------------------------
# Server loop
# --------------------------------------------------------------------------

class Server:

  def __init__(self, inp, out, suite, mujoco, heartbeat=None):
    self._in = inp
    self._out = out
    self._suite = suite
    self._mujoco = mujoco
    self._heartbeat = heartbeat
    self.env = None

  def _beating(self, on):
    if self._heartbeat is not None:
      (self._heartbeat.busy if on else self._heartbeat.idle)()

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
      self._beating(False)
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
          self._beating(True)
          n = _U32.unpack(read(4))[0]
          if n > MAX_JSON_BYTES:
            raise ProtocolError('INIT JSON of %d bytes: request stream is out '
                                'of sync' % n)
          text = read(n)
          try:
            cfg = json.loads(text.decode('utf-8'))
          except (UnicodeDecodeError, ValueError) as e:
            raise RequestError('INIT: bad JSON: %s' % e)
          if isinstance(cfg, dict) and 'gymnasium' in cfg:
            new_env = GymEnv(cfg)
          else:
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
  # A cluster signals every process of a job (SLURM's scancel and time limit reach this server
  # beside vbpr): vbpr decides when an episode in progress ends and then closes the server
  # (CLOSE, or EOF on stdin when vbpr is gone), so SIGTERM and SIGINT must not end it first.
  import signal  # pylint: disable=import-outside-toplevel
  signal.signal(signal.SIGTERM, signal.SIG_IGN)
  signal.signal(signal.SIGINT, signal.SIG_IGN)
  # Alive from here on while it imports (seconds on a loaded machine) until it waits for INIT.
  heartbeat = Heartbeat()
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
  server = Server(proto_in, proto_out, suite, mujoco, heartbeat)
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
