#!/usr/bin/env python3
"""Writes a deterministic synthetic stand-in for the DAVIS 2017 480p videos.

    python tests/golden/make_backgrounds.py OUT_DIR [--frames N] [--quality Q]

The layout is DAVIS 2017's: OUT_DIR/JPEGImages/480p/<video>/00000.jpg,
00001.jpg, ..., one folder for each of the 60 DAVIS-2017 *training* video
names that V-D4RL's background distraction draws from (easy uses the first 4,
medium the first 8, hard all 60).  Every image is 854x480 RGB, like DAVIS 480p.
To use the real videos instead, unpack DAVIS 2017 TrainVal 480p so that the
same paths exist (DAVIS/JPEGImages/480p/bear/00000.jpg, ...) and pass that
folder (or its JPEGImages/480p subfolder) as --backgrounds / $VBPR_BACKGROUNDS.

Each video gets its own pattern, seeded by a CRC32 of its name: a two-colour
linear gradient at a random angle, a broad soft band and a handful of large
ellipses and rectangles in random colours.  Later frames of a video move the
shapes and rotate their colours, so a server that picks the wrong video, the
wrong frame (V-D4RL's static background is the first frame of the sorted
listing) or the wrong texture layout produces a large pixel difference.  The
shapes are big and the band is smooth on purpose: an 84x84 render samples the
800x800 sky texture coarsely, and fine detail would only add aliasing noise.

The images are generated with numpy and written by Pillow as baseline JPEG
with a fixed quality and 4:2:0 subsampling, so the files depend only on this
script, numpy and the Pillow/libjpeg build (golden frames in
tests/fixtures/distraction_golden/ were made from the output of this script;
see tests/golden/vd4rl_golden_frames.py).
"""

import argparse
import os
import sys
import zlib

import numpy as np

# The 60 DAVIS 2017 training videos in V-D4RL's order: the env server's list,
# the one place it is written (a level uses a prefix of it).
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', 'python'))
from vbpr_env_server import DAVIS17_TRAINING_VIDEOS  # noqa: E402  pylint: disable=wrong-import-position

WIDTH, HEIGHT = 854, 480
DEFAULT_FRAMES = 3
DEFAULT_QUALITY = 90


_GRID = []


def _grid():
  if not _GRID:
    _GRID.extend(np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64))
  return _GRID


def pattern(name, frame):
  """The (480, 854, 3) uint8 image of frame `frame` of video `name`."""
  rng = np.random.RandomState(zlib.crc32(name.encode()) & 0x7FFFFFFF)
  yy, xx = _grid()
  # Background: a gradient between two saturated colours at a random angle.
  c1 = rng.uniform(0, 255, 3)
  c2 = 255.0 - c1 * rng.uniform(0.3, 1.0, 3)
  angle = rng.uniform(0, 2 * np.pi)
  t = (np.cos(angle) * (xx - WIDTH / 2) + np.sin(angle) * (yy - HEIGHT / 2))
  t = (t - t.min()) / max(t.max() - t.min(), 1e-9)
  img = c1[None, None, :] * (1 - t[..., None]) + c2[None, None, :] * t[..., None]
  # A broad soft band across the image.
  band_angle = rng.uniform(0, np.pi)
  band_pos = rng.uniform(-150, 150)
  band_col = rng.uniform(0, 255, 3)
  d = (np.cos(band_angle) * (xx - WIDTH / 2) + np.sin(band_angle) *
       (yy - HEIGHT / 2)) - band_pos
  w = np.exp(-(d / 60.0) ** 2)[..., None]
  img = img * (1 - 0.7 * w) + band_col[None, None, :] * 0.7 * w
  # Large shapes; later frames move them and rotate their colours.
  n_shapes = rng.randint(4, 8)
  for k in range(n_shapes):
    col = rng.uniform(0, 255, 3)
    col = np.roll(col, frame)
    cx = rng.uniform(0, WIDTH) + 60.0 * frame * (1 if k % 2 else -1)
    cy = rng.uniform(0, HEIGHT) + 25.0 * frame
    rx = rng.uniform(50, 180)
    ry = rng.uniform(40, 140)
    ellipse = rng.uniform() < 0.5
    # Only the shape's bounding box needs testing.
    y0, y1 = max(int(cy - ry) - 1, 0), min(int(cy + ry) + 2, HEIGHT)
    x0, x1 = max(int(cx - rx) - 1, 0), min(int(cx + rx) + 2, WIDTH)
    if y0 >= y1 or x0 >= x1:
      continue
    sx, sy = xx[y0:y1, x0:x1], yy[y0:y1, x0:x1]
    if ellipse:
      mask = ((sx - cx) / rx) ** 2 + ((sy - cy) / ry) ** 2 <= 1.0
    else:
      mask = (np.abs(sx - cx) <= rx) & (np.abs(sy - cy) <= ry)
    img[y0:y1, x0:x1][mask] = col
  return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def write_backgrounds(out_dir, frames=DEFAULT_FRAMES, quality=DEFAULT_QUALITY,
                      videos=None):
  """Writes the synthetic videos under out_dir; returns the 480p folder."""
  from PIL import Image  # pylint: disable=import-outside-toplevel
  base = os.path.join(out_dir, 'JPEGImages', '480p')
  for name in (videos or DAVIS17_TRAINING_VIDEOS):
    folder = os.path.join(base, name)
    os.makedirs(folder, exist_ok=True)
    for f in range(frames):
      Image.fromarray(pattern(name, f), 'RGB').save(
          os.path.join(folder, '%05d.jpg' % f), format='JPEG',
          quality=quality, subsampling=2, optimize=False, progressive=False)
  return base


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
  p.add_argument('out_dir')
  p.add_argument('--frames', type=int, default=DEFAULT_FRAMES,
                 help='frames per video (default %(default)s)')
  p.add_argument('--quality', type=int, default=DEFAULT_QUALITY,
                 help='JPEG quality (default %(default)s)')
  args = p.parse_args(argv)
  if args.frames < 1:
    p.error('--frames must be >= 1')
  base = write_backgrounds(args.out_dir, args.frames, args.quality)
  print('wrote %d videos x %d frames under %s'
        % (len(DAVIS17_TRAINING_VIDEOS), args.frames, base))
  return 0


if __name__ == '__main__':
  sys.exit(main())
