//! The encoder's convolution stack on the CPU, forward and backward, as plain slice kernels.
//!
//! Why not burn's `conv2d` on flex: profiled on the BPR update, it converts NCHW ↔ NHWC on every
//! call, computes the weight gradient as a convolution with a 39×39 "kernel" and the input
//! gradient through a transposed convolution, and allocates large buffers per op. Here the four
//! 3×3 convolutions (stride 2, then three of stride 1, ReLU after each) run one sample at a time
//! in NHWC, straight on `cpu_gemm`'s strided kernel — no im2col: in NHWC the three taps of a
//! kernel row are 3·C contiguous floats, so output row y of a layer is, for each kernel row ky,
//! one product of a strided view of input row y·s + ky with the matching rows of the weights.
//! The weight gradient is the same views transposed times the output gradient; the input
//! gradient (stride 1) is a convolution of the zero-padded output gradient with the flipped,
//! transposed kernel. Samples are split into fixed chunks of `CHUNK` and the chunks' weight
//! gradients summed in chunk order, so the result does not depend on the number of threads.
//!
//! Layouts at the boundary are burn's: pixels (B, C, S, S) row-major NCHW holding raw values
//! 0..255 (the `x/255 − 0.5` scaling is done here), weights (C_out, C_in, 3, 3), features
//! (B, C·S'·S') in NCHW flatten order — the same numbers as `Conv2d` + `relu` + `flatten`.

use super::cpu_gemm::{gemm_acc, Strided};
use rayon::prelude::*;

/// Samples per parallel task (fixed, so reductions are deterministic).
const CHUNK: usize = 4;

/// Shapes of the stack: input channels and side, conv channels, strides of the layers.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StackShape {
    pub in_channels: usize,
    pub image_size: usize,
    pub channels: usize,
    pub strides: Vec<usize>,
}

impl StackShape {
    /// Side of the input of layer `l` (l = layers gives the output side).
    pub fn side(&self, l: usize) -> usize {
        self.strides[..l]
            .iter()
            .fold(self.image_size, |s, &st| (s - 3) / st + 1)
    }
    pub fn cin(&self, l: usize) -> usize {
        if l == 0 {
            self.in_channels
        } else {
            self.channels
        }
    }
    pub fn layers(&self) -> usize {
        self.strides.len()
    }
    /// Floats of one sample's output of layer `l` (NHWC).
    fn act_len(&self, l: usize) -> usize {
        self.side(l + 1).pow(2) * self.channels
    }
    /// Length of one sample's flattened features.
    pub fn feature_len(&self) -> usize {
        self.act_len(self.layers() - 1)
    }
    fn weight_len(&self, l: usize) -> usize {
        9 * self.cin(l) * self.channels
    }
}

/// Buffers of the sizes the stack keeps needing, kept between updates: a fresh 25 MB allocation
/// per update would be faulted in page by page as the kernels first write it (measured: as
/// long as the convolutions themselves at batch 32).
static POOL: std::sync::Mutex<Vec<Vec<f32>>> = std::sync::Mutex::new(Vec::new());

/// A zeroed-or-stale f32 buffer of length `len` from the pool (callers overwrite it whole).
fn take_buffer(len: usize) -> Buffer {
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let v = match pool.iter().position(|b| b.capacity() >= len) {
        Some(i) => {
            let mut v = pool.swap_remove(i);
            v.resize(len, 0.0);
            v.truncate(len);
            v
        }
        None => vec![0f32; len],
    };
    Buffer(v)
}

/// A pooled buffer: returned to the pool when dropped (bounded, so memory stays near one
/// update's worth).
pub struct Buffer(Vec<f32>);

impl std::ops::Deref for Buffer {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl std::ops::DerefMut for Buffer {
    fn deref_mut(&mut self) -> &mut Vec<f32> {
        &mut self.0
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        let v = std::mem::take(&mut self.0);
        let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
        if pool.len() < 16 {
            pool.push(v);
        }
    }
}

thread_local! {
    /// Per-thread scratch planes, reused across calls.
    static SCRATCH: std::cell::RefCell<Option<(StackShape, Scratch)>> =
        const { std::cell::RefCell::new(None) };
}

/// Run `f` with this thread's scratch for `shape`.
fn with_scratch<T>(shape: &StackShape, f: impl FnOnce(&mut Scratch) -> T) -> T {
    SCRATCH.with(|cell| {
        let mut slot = cell.borrow_mut();
        if slot.as_ref().is_none_or(|(s, _)| s != shape) {
            *slot = Some((shape.clone(), Scratch::new(shape)));
        }
        f(&mut slot.as_mut().expect("set above").1)
    })
}

/// Per-layer weight and bias gradients (burn's layouts).
pub type StackGrads = (Vec<Vec<f32>>, Vec<Vec<f32>>);

/// The forward pass's outputs: features (B, feature_len) in NCHW-flatten order, and every
/// layer's post-ReLU activations (NHWC, all samples), kept for the backward pass.
pub struct StackForward {
    pub features: Vec<f32>,
    pub activations: Vec<Buffer>,
}

/// Conv weights (C_out, C_in, 3, 3) → the GEMM's right operand: row (ky·3 + kx)·C_in + ci,
/// column co.
pub fn weight_matrix(w: &[f32], cin: usize, cout: usize) -> Vec<f32> {
    let k = 9 * cin;
    let mut m = vec![0f32; k * cout];
    for co in 0..cout {
        for ci in 0..cin {
            for t in 0..9 {
                m[(t * cin + ci) * cout + co] = w[(co * cin + ci) * 9 + t];
            }
        }
    }
    m
}

/// The inverse layout change, for weight gradients: (9·C_in, C_out) → (C_out, C_in, 3, 3).
fn weight_from_matrix(m: &[f32], cin: usize, cout: usize) -> Vec<f32> {
    let mut w = vec![0f32; m.len()];
    for co in 0..cout {
        for ci in 0..cin {
            for t in 0..9 {
                w[(co * cin + ci) * 9 + t] = m[(t * cin + ci) * cout + co];
            }
        }
    }
    w
}

/// One sample's pixels (C, S, S) as `x/255 − 0.5` in NHWC (S, S, C).
fn normalized_nhwc(pixels: &[f32], c: usize, s: usize, out: &mut [f32]) {
    for ch in 0..c {
        let plane = &pixels[ch * s * s..][..s * s];
        for (p, &v) in plane.iter().enumerate() {
            out[p * c + ch] = v / 255.0 - 0.5;
        }
    }
}

/// The same from raw bytes (the value as f32, then the same arithmetic).
fn normalized_nhwc_bytes(pixels: &[u8], c: usize, s: usize, out: &mut [f32]) {
    for ch in 0..c {
        let plane = &pixels[ch * s * s..][..s * s];
        for (p, &v) in plane.iter().enumerate() {
            out[p * c + ch] = v as f32 / 255.0 - 0.5;
        }
    }
}

/// The stack's features of raw pixel bytes (B, C, S, S) when no gradient is wanted (frozen
/// encoders, evaluation, ζ): no activations are kept, each sample runs through two per-thread
/// planes, and the bytes are converted as they are read.
pub fn infer(shape: &StackShape, pixels: &[u8], weights: &[&[f32]], biases: &[&[f32]]) -> Vec<f32> {
    let (c0, s0) = (shape.in_channels, shape.image_size);
    let sample_in = c0 * s0 * s0;
    let batch = pixels.len() / sample_in;
    assert_eq!(batch * sample_in, pixels.len(), "pixels are (B, C, S, S)");
    let cout = shape.channels;
    let layers = shape.layers();
    let wm: Vec<Vec<f32>> = (0..layers)
        .map(|l| weight_matrix(weights[l], shape.cin(l), cout))
        .collect();
    let side = shape.side(layers);
    let plane = side * side;
    let flen = shape.feature_len();
    let mut features = vec![0f32; batch * flen];
    features
        .par_chunks_mut(flen)
        .enumerate()
        .for_each(|(j, f)| {
            with_scratch(shape, |scratch| {
                let px = &pixels[j * sample_in..][..sample_in];
                normalized_nhwc_bytes(px, c0, s0, &mut scratch.a);
                // Layer l reads `a` and writes `b`, then the two swap.
                for l in 0..layers {
                    let (side_in, side_out) = (shape.side(l), shape.side(l + 1));
                    let len = shape.act_len(l);
                    let (input, out) = (&scratch.a, &mut scratch.b[..len]);
                    for row in out.chunks_exact_mut(cout) {
                        row.copy_from_slice(biases[l]);
                    }
                    let (cin, stride) = (shape.cin(l), shape.strides[l]);
                    conv_acc(input, side_in, cin, stride, &wm[l], cout, out, side_out);
                    out.iter_mut().for_each(|v| *v = v.max(0.0));
                    std::mem::swap(&mut scratch.a, &mut scratch.b);
                }
                let last = &scratch.a[..flen];
                for p in 0..plane {
                    for ch in 0..cout {
                        f[ch * plane + p] = last[p * cout + ch];
                    }
                }
            })
        });
    features
}

/// Output rows of one valid 3×3 convolution (no bias, no ReLU): out (side_out² × cout, NHWC)
/// += conv(x) with x NHWC (side_in² × cin) and `wm` the (9·cin × cout) weight matrix.
#[allow(clippy::too_many_arguments)]
pub fn conv_acc(
    x: &[f32],
    side_in: usize,
    cin: usize,
    stride: usize,
    wm: &[f32],
    cout: usize,
    out: &mut [f32],
    side_out: usize,
) {
    let run = 3 * cin;
    for oy in 0..side_out {
        let orow = &mut out[oy * side_out * cout..][..side_out * cout];
        for ky in 0..3 {
            let start = (oy * stride + ky) * side_in * cin;
            let a = Strided {
                data: &x[start..],
                rs: stride * cin,
                cs: 1,
            };
            gemm_acc(
                orow,
                cout,
                a,
                &wm[ky * run * cout..],
                cout,
                side_out,
                cout,
                run,
            );
        }
    }
}

/// dW (9·cin × cout) += Σ over output pixels of the input taps ⊗ g, g the gradient of the
/// layer's pre-activation output (side_out² × cout).
#[allow(clippy::too_many_arguments)]
pub fn weight_grad_acc(
    x: &[f32],
    side_in: usize,
    cin: usize,
    stride: usize,
    g: &[f32],
    cout: usize,
    side_out: usize,
    dw: &mut [f32],
) {
    let run = 3 * cin;
    for ky in 0..3 {
        let dwk = &mut dw[ky * run * cout..][..run * cout];
        for oy in 0..side_out {
            let start = (oy * stride + ky) * side_in * cin;
            // A(i = tap j, q = output column x) = input[(y·s + ky, x·s) + j].
            let a = Strided {
                data: &x[start..],
                rs: 1,
                cs: stride * cin,
            };
            let grow = &g[oy * side_out * cout..][..side_out * cout];
            gemm_acc(dwk, cout, a, grow, cout, run, cout, side_out);
        }
    }
}

/// The weight matrix of the input gradient of a stride-1 layer: W'[(ky', kx', co), ci] =
/// W[(2 − ky', 2 − kx', ci), co], so that dx = conv(pad₂(g), W').
fn flipped_weight_matrix(wm: &[f32], cin: usize, cout: usize) -> Vec<f32> {
    let mut f = vec![0f32; wm.len()];
    for t in 0..9 {
        for ci in 0..cin {
            for co in 0..cout {
                f[((8 - t) * cout + co) * cin + ci] = wm[(t * cin + ci) * cout + co];
            }
        }
    }
    f
}

/// Per-thread scratch: the normalised input (NHWC), a zero-padded output gradient, and the
/// gradient passed down to the layer below.
struct Scratch {
    a: Vec<f32>,
    padded: Vec<f32>,
    b: Vec<f32>,
}

impl Scratch {
    fn new(shape: &StackShape) -> Self {
        let plane = (0..=shape.layers())
            .map(|l| shape.side(l).pow(2) * shape.cin(l).max(shape.channels))
            .max()
            .unwrap_or(0);
        let padded = (1..=shape.layers())
            .map(|l| (shape.side(l) + 4).pow(2) * shape.channels)
            .max()
            .unwrap_or(0);
        Scratch {
            a: vec![0.0; plane],
            padded: vec![0.0; padded],
            b: vec![0.0; plane],
        }
    }
}

/// Forward pass of the stack on a batch of raw pixels (B, C, S, S).
pub fn forward(
    shape: &StackShape,
    pixels: &[f32],
    weights: &[&[f32]],
    biases: &[&[f32]],
) -> StackForward {
    let (c0, s0) = (shape.in_channels, shape.image_size);
    let sample_in = c0 * s0 * s0;
    let batch = pixels.len() / sample_in;
    assert_eq!(batch * sample_in, pixels.len(), "pixels are (B, C, S, S)");
    let cout = shape.channels;
    let wm: Vec<Vec<f32>> = (0..shape.layers())
        .map(|l| weight_matrix(weights[l], shape.cin(l), cout))
        .collect();
    let mut activations: Vec<Buffer> = (0..shape.layers())
        .map(|l| take_buffer(batch * shape.act_len(l)))
        .collect();
    let lens: Vec<usize> = (0..shape.layers()).map(|l| shape.act_len(l)).collect();
    {
        // Chunks of samples, each with its own slice of every layer's activations.
        let mut per_layer: Vec<Vec<&mut [f32]>> = activations
            .iter_mut()
            .zip(&lens)
            .map(|(a, &len)| a.chunks_mut(CHUNK * len).collect())
            .collect();
        let mut chunks: Vec<Vec<&mut [f32]>> = (0..batch.div_ceil(CHUNK))
            .map(|_| Vec::with_capacity(shape.layers()))
            .collect();
        for layer in per_layer.iter_mut() {
            for (c, slice) in layer.drain(..).enumerate() {
                chunks[c].push(slice);
            }
        }
        chunks
            .into_par_iter()
            .enumerate()
            .for_each(|(c, mut acts)| {
                with_scratch(shape, |scratch| {
                    let first = c * CHUNK;
                    let n = (batch - first).min(CHUNK);
                    for j in 0..n {
                        let px = &pixels[(first + j) * sample_in..][..sample_in];
                        normalized_nhwc(px, c0, s0, &mut scratch.a);
                        for l in 0..shape.layers() {
                            let (side_in, side_out) = (shape.side(l), shape.side(l + 1));
                            let cin = shape.cin(l);
                            let (below, this) = acts.split_at_mut(l);
                            let input: &[f32] = if l == 0 {
                                &scratch.a
                            } else {
                                &below[l - 1][j * lens[l - 1]..][..lens[l - 1]]
                            };
                            let out = &mut this[0][j * lens[l]..][..lens[l]];
                            for row in out.chunks_exact_mut(cout) {
                                row.copy_from_slice(biases[l]);
                            }
                            let stride = shape.strides[l];
                            conv_acc(input, side_in, cin, stride, &wm[l], cout, out, side_out);
                            out.iter_mut().for_each(|v| *v = v.max(0.0));
                        }
                    }
                })
            });
    }
    // Features in NCHW-flatten order, as `flatten(1, 3)` of an NCHW map gives them.
    let last = activations.last().expect("at least one layer");
    let side = shape.side(shape.layers());
    let plane = side * side;
    let flen = shape.feature_len();
    let mut features = vec![0f32; batch * flen];
    features
        .par_chunks_mut(flen)
        .zip(last.par_chunks(flen))
        .for_each(|(f, a)| {
            for p in 0..plane {
                for ch in 0..cout {
                    f[ch * plane + p] = a[p * cout + ch];
                }
            }
        });
    StackForward {
        features,
        activations,
    }
}

/// Gradients of the weights (C_out, C_in, 3, 3) and biases of every layer, given the forward
/// pass and the gradient of the features (B, feature_len, NCHW-flatten order). The pixels get
/// no gradient (they are data).
pub fn backward(
    shape: &StackShape,
    pixels: &[f32],
    weights: &[&[f32]],
    fwd: &StackForward,
    grad_features: &[f32],
) -> StackGrads {
    let (c0, s0) = (shape.in_channels, shape.image_size);
    let sample_in = c0 * s0 * s0;
    let batch = pixels.len() / sample_in;
    let layers = shape.layers();
    let cout = shape.channels;
    let flen = shape.feature_len();
    assert_eq!(grad_features.len(), batch * flen);
    // The input gradient of layer l > 0 is a stride-1 convolution with the flipped kernel.
    let flipped: Vec<Vec<f32>> = (0..layers)
        .map(|l| {
            let wm = weight_matrix(weights[l], shape.cin(l), cout);
            if l > 0 {
                assert_eq!(
                    shape.strides[l], 1,
                    "input gradients need stride 1 above layer 0"
                );
                flipped_weight_matrix(&wm, shape.cin(l), cout)
            } else {
                Vec::new()
            }
        })
        .collect();
    let lens: Vec<usize> = (0..layers).map(|l| shape.act_len(l)).collect();
    let side_last = shape.side(layers);
    let plane_last = side_last * side_last;
    // One partial (dW as GEMM matrices, db) per chunk, summed in chunk order afterwards.
    let partials: Vec<StackGrads> = (0..batch.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            with_scratch(shape, |scratch| {
                let mut dw: Vec<Vec<f32>> = (0..layers)
                    .map(|l| vec![0f32; shape.weight_len(l)])
                    .collect();
                let mut db: Vec<Vec<f32>> = (0..layers).map(|_| vec![0f32; cout]).collect();
                let first = c * CHUNK;
                let n = (batch - first).min(CHUNK);
                let mut g = vec![0f32; lens.iter().copied().max().unwrap_or(0)];
                for j in 0..n {
                    let s = first + j;
                    // Gradient of the last layer's output, back to NHWC.
                    let gf = &grad_features[s * flen..][..flen];
                    for p in 0..plane_last {
                        for ch in 0..cout {
                            g[p * cout + ch] = gf[ch * plane_last + p];
                        }
                    }
                    for l in (0..layers).rev() {
                        let (side_in, side_out) = (shape.side(l), shape.side(l + 1));
                        let cin = shape.cin(l);
                        let act = &fwd.activations[l][s * lens[l]..][..lens[l]];
                        let gl = &mut g[..lens[l]];
                        // Through the ReLU: zero where the output was clamped.
                        for (gv, &a) in gl.iter_mut().zip(act) {
                            if a <= 0.0 {
                                *gv = 0.0;
                            }
                        }
                        for row in gl.chunks_exact(cout) {
                            for (d, v) in db[l].iter_mut().zip(row) {
                                *d += v;
                            }
                        }
                        let input: &[f32] = if l == 0 {
                            let px = &pixels[s * sample_in..][..sample_in];
                            normalized_nhwc(px, c0, s0, &mut scratch.a);
                            &scratch.a
                        } else {
                            &fwd.activations[l - 1][s * lens[l - 1]..][..lens[l - 1]]
                        };
                        let stride = shape.strides[l];
                        weight_grad_acc(
                            input, side_in, cin, stride, gl, cout, side_out, &mut dw[l],
                        );
                        if l > 0 {
                            // dx = conv(pad₂(g), W'): g in the middle of a zeroed frame of 2.
                            let side_p = side_out + 4;
                            let padded = &mut scratch.padded[..side_p * side_p * cout];
                            padded.fill(0.0);
                            for y in 0..side_out {
                                let dst = ((y + 2) * side_p + 2) * cout;
                                padded[dst..dst + side_out * cout]
                                    .copy_from_slice(&gl[y * side_out * cout..][..side_out * cout]);
                            }
                            let dx = &mut scratch.b[..lens[l - 1]];
                            dx.fill(0.0);
                            conv_acc(padded, side_p, cout, 1, &flipped[l], cin, dx, side_in);
                            g[..lens[l - 1]].copy_from_slice(dx);
                        }
                    }
                }
                (dw, db)
            })
        })
        .collect();
    let mut dw: Vec<Vec<f32>> = (0..layers)
        .map(|l| vec![0f32; shape.weight_len(l)])
        .collect();
    let mut db: Vec<Vec<f32>> = (0..layers).map(|_| vec![0f32; cout]).collect();
    for (pw, pb) in &partials {
        for l in 0..layers {
            dw[l].iter_mut().zip(&pw[l]).for_each(|(a, b)| *a += b);
            db[l].iter_mut().zip(&pb[l]).for_each(|(a, b)| *a += b);
        }
    }
    let dw = (0..layers)
        .map(|l| weight_from_matrix(&dw[l], shape.cin(l), cout))
        .collect();
    (dw, db)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Direct (naive) NCHW reference of the stack's forward pass in f64.
    fn naive_forward(
        shape: &StackShape,
        pixels: &[f32],
        w: &[Vec<f64>],
        b: &[Vec<f64>],
    ) -> Vec<f64> {
        let (c0, s0) = (shape.in_channels, shape.image_size);
        let batch = pixels.len() / (c0 * s0 * s0);
        let mut out = Vec::new();
        for s in 0..batch {
            let mut x: Vec<f64> = pixels[s * c0 * s0 * s0..][..c0 * s0 * s0]
                .iter()
                .map(|&v| v as f64 / 255.0 - 0.5)
                .collect();
            for l in 0..shape.layers() {
                let (si, so, cin, co, st) = (
                    shape.side(l),
                    shape.side(l + 1),
                    shape.cin(l),
                    shape.channels,
                    shape.strides[l],
                );
                let mut y = vec![0f64; co * so * so];
                for o in 0..co {
                    for oy in 0..so {
                        for ox in 0..so {
                            let mut acc = b[l][o];
                            for i in 0..cin {
                                for ky in 0..3 {
                                    for kx in 0..3 {
                                        acc += w[l][((o * cin + i) * 3 + ky) * 3 + kx]
                                            * x[(i * si + oy * st + ky) * si + ox * st + kx];
                                    }
                                }
                            }
                            y[(o * so + oy) * so + ox] = acc.max(0.0);
                        }
                    }
                }
                x = y;
            }
            out.extend(x);
        }
        out
    }

    fn f64s(v: &[Vec<f32>]) -> Vec<Vec<f64>> {
        v.iter()
            .map(|x| x.iter().map(|&y| y as f64).collect())
            .collect()
    }

    type Setup = (StackShape, Vec<f32>, Vec<Vec<f32>>, Vec<Vec<f32>>);

    fn setup(batch: usize) -> Setup {
        let shape = StackShape {
            in_channels: 3,
            image_size: 13,
            channels: 4,
            strides: vec![2, 1, 1],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pixels: Vec<f32> = (0..batch * 3 * 13 * 13)
            .map(|_| rng.random_range(0..256) as f32)
            .collect();
        let w: Vec<Vec<f32>> = (0..3)
            .map(|l| {
                (0..9 * shape.cin(l) * 4)
                    .map(|_| rng.random_range(-0.5f32..0.5))
                    .collect()
            })
            .collect();
        let b: Vec<Vec<f32>> = (0..3)
            .map(|_| (0..4).map(|_| rng.random_range(-0.1f32..0.2)).collect())
            .collect();
        (shape, pixels, w, b)
    }

    #[test]
    fn forward_matches_a_direct_convolution() {
        let (shape, pixels, w, b) = setup(6);
        let wr: Vec<&[f32]> = w.iter().map(|v| v.as_slice()).collect();
        let br: Vec<&[f32]> = b.iter().map(|v| v.as_slice()).collect();
        let fwd = forward(&shape, &pixels, &wr, &br);
        let want = naive_forward(&shape, &pixels, &f64s(&w), &f64s(&b));
        assert_eq!(fwd.features.len(), want.len());
        for (g, w) in fwd.features.iter().zip(&want) {
            assert!((*g as f64 - w).abs() < 1e-4 * (1.0 + w.abs()), "{g} vs {w}");
        }
    }

    #[test]
    fn backward_matches_finite_differences_of_a_linear_readout() {
        // L = Σ r ⊙ features for a fixed random r; dL/dθ by central differences in f64.
        let (shape, pixels, w, b) = setup(5);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let flen = shape.feature_len();
        let r: Vec<f64> = (0..5 * flen).map(|_| rng.random_range(-1.0..1.0)).collect();
        let loss = |w: &[Vec<f64>], b: &[Vec<f64>]| -> f64 {
            naive_forward(&shape, &pixels, w, b)
                .iter()
                .zip(&r)
                .map(|(f, r)| f * r)
                .sum()
        };
        let wr: Vec<&[f32]> = w.iter().map(|v| v.as_slice()).collect();
        let br: Vec<&[f32]> = b.iter().map(|v| v.as_slice()).collect();
        let fwd = forward(&shape, &pixels, &wr, &br);
        let rf: Vec<f32> = r.iter().map(|&v| v as f32).collect();
        let (dw, db) = backward(&shape, &pixels, &wr, &fwd, &rf);
        // A small step in f64: few ReLUs change sides within ±h.
        let h = 1e-6;
        let (w, b) = (f64s(&w), f64s(&b));
        for l in 0..3 {
            for idx in (0..w[l].len()).step_by(7) {
                let (mut wp, mut wm) = (w.clone(), w.clone());
                wp[l][idx] += h;
                wm[l][idx] -= h;
                let fd = (loss(&wp, &b) - loss(&wm, &b)) / (2.0 * h);
                let got = dw[l][idx] as f64;
                assert!(
                    (got - fd).abs() < 1e-3 * (1.0 + fd.abs()),
                    "dW{l}[{idx}]: {got} vs {fd}"
                );
            }
            for idx in 0..4 {
                let (mut bp, mut bm) = (b.clone(), b.clone());
                bp[l][idx] += h;
                bm[l][idx] -= h;
                let fd = (loss(&w, &bp) - loss(&w, &bm)) / (2.0 * h);
                let got = db[l][idx] as f64;
                assert!(
                    (got - fd).abs() < 1e-3 * (1.0 + fd.abs()),
                    "db{l}[{idx}]: {got} vs {fd}"
                );
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let (shape, pixels, w, b) = setup(11);
        let wr: Vec<&[f32]> = w.iter().map(|v| v.as_slice()).collect();
        let br: Vec<&[f32]> = b.iter().map(|v| v.as_slice()).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let fwd = forward(&shape, &pixels, &wr, &br);
                let g: Vec<f32> = fwd.features.iter().map(|v| v * 0.5 - 0.1).collect();
                let (dw, db) = backward(&shape, &pixels, &wr, &fwd, &g);
                (fwd.features, dw, db)
            })
        };
        assert_eq!(run(1), run(3));
    }
}
