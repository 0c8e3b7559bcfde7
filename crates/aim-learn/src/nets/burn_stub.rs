//! Stand-ins for the burn implementations when aim-learn is built without the
//! `reference-engine` feature (the `aim` binary): types with the same methods, so the engine
//! dispatch in [`super`] compiles unchanged and the burn arms are dead code.
//!
//! Nothing constructs them: the network constructors refuse [`super::Engine::Burn`] with
//! [`super::Engine::check`]'s message before they get here, and `new` panics the same way.

use super::loss::{Loss, OutAct};
use super::params::{AdamConfig, ParamSet};
use super::Activation;

#[cold]
fn unavailable() -> ! {
    panic!("{}", super::Engine::Burn.check().unwrap_err())
}

/// Never constructed (see the module documentation).
#[derive(Clone)]
pub(crate) struct BurnMlp {
    _private: (),
}

impl BurnMlp {
    pub fn new(_dims: &[usize], _hidden_act: Activation, _out_act: OutAct, _p: &ParamSet, _adam_cfg: AdamConfig) -> Self {
        unavailable()
    }

    pub fn export(&self, _p: &mut ParamSet) {
        unavailable()
    }

    pub fn forward(&self, _x: &[f32], _batch: usize) -> Vec<f32> {
        unavailable()
    }

    pub fn step(&mut self, _x: &[f32], _batch: usize, _loss: &Loss) -> f32 {
        unavailable()
    }

    pub fn set_lr(&mut self, _lr: f32) {
        unavailable()
    }

    pub fn dims(&self) -> &[usize] {
        unavailable()
    }

    pub fn out_act(&self) -> OutAct {
        unavailable()
    }

    pub fn hidden_act(&self) -> Activation {
        unavailable()
    }

    pub fn adam_cfg(&self) -> AdamConfig {
        unavailable()
    }
}

/// Never constructed (see the module documentation).
#[derive(Clone)]
pub(crate) struct BurnCnn {
    _private: (),
}

impl BurnCnn {
    pub fn new(_c: usize, _n: usize, _p: &ParamSet, _adam_cfg: AdamConfig) -> Self {
        unavailable()
    }

    pub fn export(&self, _p: &mut ParamSet) {
        unavailable()
    }

    pub fn forward(&self, _x: &[f32], _batch: usize) -> Vec<f32> {
        unavailable()
    }

    pub fn step(&mut self, _x: &[f32], _batch: usize, _loss: &Loss) -> f32 {
        unavailable()
    }

    pub fn set_lr(&mut self, _lr: f32) {
        unavailable()
    }
}
