//! Learning components of the AIM reference implementation.
//!
//! [`nets`]: the policy and proxy-Q networks with their training steps (hand-written kernels, with
//! burn 0.22 flex as the reference engine behind the `reference-engine` feature, which this
//! crate's tests, benches and examples turn on and the `aim` binary leaves off).
//! [`bench`](mod@bench): the network speed benchmark behind `aim bench nn`.

pub mod agent;
pub mod analysis;
pub mod algo;
pub mod bench;
pub mod buffer;
pub mod config;
pub mod ensemble;
pub mod error;
pub mod eval;
pub mod gate;
pub mod metrics;
pub mod nets;
pub mod neural_expert;
pub mod ppo;
pub mod sb3;
pub mod session;
pub mod state;
pub mod steplog;
pub mod train;

pub use nets::{
    images_to_input, init_threads, AdamConfig, Categorical, CnnConfig, Engine, GridCnn, MlpConfig,
    NetError, ParamSet, PolicyMlp, QMlp, SplitMix64, UniformRng,
};
