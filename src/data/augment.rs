//! Random-shift augmentation (DrQ): replicate-pad by `pad` pixels, then crop back to the
//! original size at an integer offset drawn uniformly from 0..=2·pad per axis and per sample.
//! DrQ-v2 implements this with `grid_sample` on pixel centres, which is exactly an integer crop;
//! here it is an index computation, once on bytes (the batch path) and once on tensors (for
//! device-side batches). Both are tested to agree bit for bit.

use burn::tensor::{Int, Tensor, TensorData};
use rand::Rng;

/// An integer crop offset into the padded image: `dx`, `dy` in `0..=2·pad`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shift {
    pub dx: usize,
    pub dy: usize,
}

impl Shift {
    /// The offset that leaves the image unchanged.
    pub fn identity(pad: usize) -> Self {
        Shift { dx: pad, dy: pad }
    }
}

/// One shift per sample, each axis uniform in `0..=2·pad`.
pub fn sample_shifts(rng: &mut impl Rng, batch: usize, pad: usize) -> Vec<Shift> {
    (0..batch)
        .map(|_| Shift {
            dx: rng.random_range(0..=2 * pad),
            dy: rng.random_range(0..=2 * pad),
        })
        .collect()
}

/// Source index along one axis for output position `i`: the padded image is the original with
/// its edge replicated, so the crop reads `clamp(i + shift − pad)`.
#[inline]
fn source(i: usize, shift: usize, pad: usize, len: usize) -> usize {
    (i + shift).saturating_sub(pad).min(len - 1)
}

/// Shift one channel-first image (`channels × size × size` bytes) into `dst`.
pub fn random_shift_cpu(src: &[u8], dst: &mut [u8], size: usize, shift: Shift, pad: usize) {
    let plane = size * size;
    debug_assert_eq!(src.len() % plane, 0);
    debug_assert_eq!(src.len(), dst.len());
    // Columns [lo, hi) of the output read a contiguous run of the source row; the rest are edges.
    let lo = pad.saturating_sub(shift.dx).min(size);
    let hi = (size + pad).saturating_sub(shift.dx).min(size).max(lo);
    for (src_plane, dst_plane) in src.chunks_exact(plane).zip(dst.chunks_exact_mut(plane)) {
        for y in 0..size {
            let row = &src_plane[source(y, shift.dy, pad, size) * size..][..size];
            let out = &mut dst_plane[y * size..][..size];
            out[..lo].fill(row[0]);
            let start = source(lo, shift.dx, pad, size);
            out[lo..hi].copy_from_slice(&row[start..start + (hi - lo)]);
            out[hi..].fill(row[size - 1]);
        }
    }
}

/// The same shift on a batch tensor (B, C, S, S), one `Shift` per sample, as a single gather.
pub fn random_shift_tensor(x: Tensor<4>, shifts: &[Shift], pad: usize) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    assert_eq!(h, w, "random shift needs square images");
    assert_eq!(shifts.len(), b, "one shift per sample");
    let mut index = Vec::with_capacity(b * h * w);
    for s in shifts {
        for y in 0..h {
            let sy = source(y, s.dy, pad, h);
            for xx in 0..w {
                index.push((sy * w + source(xx, s.dx, pad, w)) as i32);
            }
        }
    }
    let device = x.device();
    let index = Tensor::<3, Int>::from_data(TensorData::new(index, [b, 1, h * w]), &device)
        .repeat_dim(1, c);
    x.reshape([b, c, h * w])
        .gather(2, index)
        .reshape([b, c, h, w])
}
