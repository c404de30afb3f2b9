//! The encoder's four convolutions as one differentiable burn operation on the CPU backend.
//!
//! `conv_features` below is what the encoder calls. On flex it runs the slice kernels of
//! `cpu_conv` through a backend extension with a hand-written backward (weights and biases get
//! gradients; the pixels are data and get none). On any other backend it is the same stack
//! written with burn's `conv2d` and `relu`, differentiated by burn — the reference the flex path
//! is tested against.

use super::cpu_conv::{self, StackForward, StackShape};
use crate::device::flex_tensor;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Dispatch, ExtensionType, Flex};
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Tensor, TensorData};
use std::sync::Arc;

/// The stack's inputs: raw pixels (B, C, S, S) and each layer's weight and bias.
#[derive(ExtensionType)]
pub struct StackInputs<B: burn::backend::Backend> {
    pub pixels: FloatTensor<B>,
    pub w0: FloatTensor<B>,
    pub b0: FloatTensor<B>,
    pub w1: FloatTensor<B>,
    pub b1: FloatTensor<B>,
    pub w2: FloatTensor<B>,
    pub b2: FloatTensor<B>,
    pub w3: FloatTensor<B>,
    pub b3: FloatTensor<B>,
}

#[backend_extension(Flex, Autodiff)]
pub trait ConvStackOps: burn::backend::Backend {
    /// DrQ-v2's conv stack on raw pixel values: `x/255 − 0.5`, Conv 3×3 stride 2, three Conv 3×3
    /// stride 1, ReLU after each, flattened (B, C·S'·S').
    fn drq_conv_stack(#[extension_type] inputs: StackInputs<Self>) -> FloatTensor<Self>;
}

const STRIDES: [usize; 4] = [2, 1, 1, 1];

fn contiguous_f32(t: &FlexTensor) -> FlexTensor {
    let t = t.to_contiguous();
    assert!(
        t.as_slice::<f32>().is_some(),
        "the conv stack takes float32 tensors"
    );
    t
}

fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("contiguous float32")
}

/// Everything the backward pass needs, shared (not copied) with the graph.
#[derive(Clone)]
struct Saved(Arc<(StackShape, FlexTensor, Vec<FlexTensor>, StackForward)>);

impl std::fmt::Debug for Saved {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "conv stack state {:?}", self.0 .0)
    }
}

struct Prepared {
    shape: StackShape,
    batch: usize,
    pixels: FlexTensor,
    params: Vec<FlexTensor>,
}

fn prepare(pixels: &FlexTensor, params: [&FlexTensor; 8]) -> Prepared {
    let pixels = contiguous_f32(pixels);
    let dims = pixels.layout().shape().to_vec();
    let [batch, c, h, w] = dims[..] else {
        panic!("conv stack input must be (B, C, S, S), got {dims:?}")
    };
    assert_eq!(h, w, "the conv stack takes square images");
    let params: Vec<FlexTensor> = params.into_iter().map(contiguous_f32).collect();
    let channels = params[0].layout().shape().to_vec()[0];
    Prepared {
        shape: StackShape {
            in_channels: c,
            image_size: h,
            channels,
            strides: STRIDES.to_vec(),
        },
        batch,
        pixels,
        params,
    }
}

fn run_forward(p: &Prepared) -> StackForward {
    let weights: Vec<&[f32]> = p.params.iter().step_by(2).map(slice).collect();
    let biases: Vec<&[f32]> = p.params.iter().skip(1).step_by(2).map(slice).collect();
    cpu_conv::forward(&p.shape, slice(&p.pixels), &weights, &biases)
}

fn features_tensor(p: &Prepared, fwd: &StackForward) -> FlexTensor {
    flex_tensor(fwd.features.clone(), &[p.batch, p.shape.feature_len()])
}

impl ConvStackOps for Flex {
    fn drq_conv_stack(i: StackInputs<Self>) -> FloatTensor<Self> {
        let p = prepare(
            &i.pixels,
            [&i.w0, &i.b0, &i.w1, &i.b1, &i.w2, &i.b2, &i.w3, &i.b3],
        );
        let fwd = run_forward(&p);
        flex_tensor(fwd.features, &[p.batch, p.shape.feature_len()])
    }
}

#[derive(Debug)]
struct StackBackward;

impl Backward<Flex, 9> for StackBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 9>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = contiguous_f32(&grads.consume::<Flex>(&ops.node));
        let (shape, pixels, params, fwd) = &*ops.state.0;
        let weights: Vec<&[f32]> = params.iter().step_by(2).map(slice).collect();
        let (dw, db) = cpu_conv::backward(shape, slice(pixels), &weights, fwd, slice(&grad));
        // Parents: [pixels, w0, b0, w1, b1, w2, b2, w3, b3]; the pixels get no gradient.
        for (l, (w, b)) in dw.into_iter().zip(db).enumerate() {
            if let Some(node) = &ops.parents[1 + 2 * l] {
                let dims = params[2 * l].layout().shape().to_vec();
                grads.register::<Flex>(node.id, flex_tensor(w, &dims));
            }
            if let Some(node) = &ops.parents[2 + 2 * l] {
                let n = b.len();
                grads.register::<Flex>(node.id, flex_tensor(b, &[n]));
            }
        }
    }
}

impl<C: CheckpointStrategy> ConvStackOps for Autodiff<Flex, C> {
    fn drq_conv_stack(i: StackInputs<Self>) -> FloatTensor<Self> {
        let nodes = [
            i.pixels.node(),
            i.w0.node(),
            i.b0.node(),
            i.w1.node(),
            i.b1.node(),
            i.w2.node(),
            i.b2.node(),
            i.w3.node(),
            i.b3.node(),
        ];
        let p = prepare(
            i.pixels.primitive(),
            [
                i.w0.primitive(),
                i.b0.primitive(),
                i.w1.primitive(),
                i.b1.primitive(),
                i.w2.primitive(),
                i.b2.primitive(),
                i.w3.primitive(),
                i.b3.primitive(),
            ],
        );
        match StackBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let fwd = run_forward(&p);
                let out = features_tensor(&p, &fwd);
                let Prepared {
                    shape,
                    pixels,
                    params,
                    ..
                } = p;
                prep.finish(Saved(Arc::new((shape, pixels, params, fwd))), out)
            }
            OpsKind::UnTracked(prep) => {
                let fwd = run_forward(&p);
                prep.finish(flex_tensor(fwd.features, &[p.batch, p.shape.feature_len()]))
            }
        }
    }
}

/// `VBPR_BURN_OPS=1` runs the encoder and linear layers with burn's own operations on every
/// backend (to compare, or to rule the CPU kernels out when debugging).
pub fn burn_ops_only() -> bool {
    static SET: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *SET.get_or_init(|| {
        std::env::var_os("VBPR_BURN_OPS").is_some_and(|v| !v.is_empty() && v != "0")
    })
}

pub use crate::device::is_flex;

/// The stack with burn's own ops (every backend; the reference for the flex kernels).
pub fn conv_features_reference(convs: &[Conv2d], pixels: Tensor<4>) -> Tensor<2> {
    let mut x = pixels.div_scalar(255.0).sub_scalar(0.5);
    for conv in convs {
        x = relu(conv.forward(x));
    }
    x.flatten(1, 3)
}

/// Flattened conv features of raw pixels (0..255): the flex kernels on the CPU backend, burn's
/// ops elsewhere.
/// The DrQ-v2 stack the kernels implement: four valid 3×3 convolutions with biases, strides
/// 2, 1, 1, 1.
fn is_standard(convs: &[Conv2d]) -> bool {
    convs.len() == STRIDES.len()
        && convs.iter().zip(STRIDES).all(|(c, s)| {
            c.stride == [s, s]
                && c.kernel_size == [3, 3]
                && c.dilation == [1, 1]
                && c.groups == 1
                && c.bias.is_some()
                && matches!(c.padding, burn::nn::PaddingConfig2d::Valid)
        })
}

pub fn conv_features(convs: &[Conv2d], pixels: Tensor<4>) -> Tensor<2> {
    if !(is_standard(convs) && is_flex(&pixels.device())) || burn_ops_only() {
        return conv_features_reference(convs, pixels);
    }
    let param = |c: &Conv2d| {
        (
            c.weight.val().into_dispatch(),
            c.bias
                .as_ref()
                .expect("checked above")
                .val()
                .into_dispatch(),
        )
    };
    let (w0, b0) = param(&convs[0]);
    let (w1, b1) = param(&convs[1]);
    let (w2, b2) = param(&convs[2]);
    let (w3, b3) = param(&convs[3]);
    let out = <Dispatch as ConvStackOps>::drq_conv_stack(StackInputs {
        pixels: pixels.into_dispatch(),
        w0,
        b0,
        w1,
        b1,
        w2,
        b2,
        w3,
        b3,
    });
    Tensor::from_dispatch(out)
}

/// Untracked conv features of raw pixel bytes `(B, C, S, S)`, for frozen encoders and
/// inference: on flex straight from the bytes (`cpu_conv::infer`), elsewhere through a pixel
/// tensor and burn's ops.
pub fn conv_features_of_bytes(
    convs: &[Conv2d],
    bytes: &[u8],
    shape: [usize; 4],
    device: &burn::tensor::Device,
) -> Tensor<2> {
    if !(is_standard(convs) && is_flex(device)) || burn_ops_only() {
        return conv_features(convs, pixels_tensor(bytes, shape, device)).detach();
    }
    let [b, c, s, _] = shape;
    let stack = StackShape {
        in_channels: c,
        image_size: s,
        channels: convs[0].weight.dims()[0],
        strides: STRIDES.to_vec(),
    };
    let params: Vec<(Vec<f32>, Vec<f32>)> = convs
        .iter()
        .map(|c| {
            let w = c.weight.val().into_data().convert::<f32>();
            let bias = c
                .bias
                .as_ref()
                .expect("checked")
                .val()
                .into_data()
                .convert::<f32>();
            (
                w.try_to_vec::<f32>().unwrap_or_default(),
                bias.try_to_vec::<f32>().unwrap_or_default(),
            )
        })
        .collect();
    let weights: Vec<&[f32]> = params.iter().map(|p| p.0.as_slice()).collect();
    let biases: Vec<&[f32]> = params.iter().map(|p| p.1.as_slice()).collect();
    let features = cpu_conv::infer(&stack, bytes, &weights, &biases);
    let flen = stack.feature_len();
    Tensor::from_data(TensorData::new(features, [b, flen]), device)
}

/// A float tensor of raw pixel bytes (values 0–255, as the conv stack takes them).
pub fn pixels_tensor(bytes: &[u8], shape: [usize; 4], device: &burn::tensor::Device) -> Tensor<4> {
    let values: Vec<f32> = bytes.iter().map(|&b| b as f32).collect();
    Tensor::from_data(TensorData::new(values, shape), device)
}
