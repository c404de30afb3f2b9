//! Networks: the pixel encoder, the BPR action predictor, the agents' actor and twin critic
//! (`heads`), and DrQ-v2's initialisation.

pub mod conv_stack;
pub mod cpu_conv;
pub mod cpu_gemm;
pub mod encoder;
pub mod ensemble;
pub mod heads;
pub mod init;
pub mod linear;
pub mod params;
pub mod state_encoder;

pub use encoder::{BprModel, Encoder, EncoderConfig, Layout, Predictor};
