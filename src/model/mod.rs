//! Networks and the CPU kernels under them: the pixel encoder, the state encoders, the BPR
//! action predictor, the agents' actor and twin critic and the MLP builders (`heads`), the
//! tanh-Gaussian policy and temperatures (`gaussian`), EDAC's ensemble critic, target networks
//! (`params`), the initialisations (`init`), and the GEMM, convolution and Linear kernels.

pub mod conv_stack;
pub mod cpu_conv;
pub mod cpu_gemm;
pub mod cpu_peak;
pub mod encoder;
pub mod ensemble;
pub mod ensemble_critic;
pub mod gaussian;
pub mod heads;
pub mod init;
pub mod linear;
pub mod params;
pub mod state_encoder;

pub use encoder::{BprModel, Encoder, EncoderConfig, Layout, Predictor};
