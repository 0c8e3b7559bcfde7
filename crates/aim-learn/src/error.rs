//! Errors of training and evaluation.

use std::path::PathBuf;

/// Errors of training and evaluation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Env(#[from] aim_envs::EnvError),
    #[error(transparent)]
    Spaces(#[from] crate::agent::SpaceError),
    #[error(transparent)]
    Expert(#[from] aim_envs::ExpertError),
    #[error(transparent)]
    ExpertFile(#[from] crate::neural_expert::ExpertFileError),
    #[error(transparent)]
    Sb3(#[from] crate::sb3::Sb3Error),
    #[error(transparent)]
    Net(#[from] crate::nets::NetError),
    #[error(transparent)]
    State(#[from] crate::algo::StateError),
    #[error("{0}")]
    Run(String),
    /// A loss or a weight became NaN or infinite: the run stopped; its last good checkpoint and
    /// state are kept (and `failed.json` says what happened).
    #[error("training diverged at environment step {step} ({expert_involved} expert-involved steps): {what} is {value}; the run stopped, keeping its last good checkpoint and state{hint}")]
    Diverged { what: String, value: f64, step: u64, expert_involved: u64, hint: String },
    /// The progress callback asked to stop; the run can be resumed from its last saved state.
    #[error("interrupted; resume with --resume")]
    Interrupted,
    /// The OS error is part of the message (not a separate cause), so it is printed once.
    #[error("{what} `{path}`: {error}")]
    Io { what: &'static str, path: PathBuf, error: std::io::Error },
}

impl From<crate::neural_expert::MakeExpertError> for TrainError {
    fn from(e: crate::neural_expert::MakeExpertError) -> Self {
        match e {
            crate::neural_expert::MakeExpertError::File(e) => TrainError::ExpertFile(e),
            crate::neural_expert::MakeExpertError::Expert(e) => TrainError::Expert(e),
            crate::neural_expert::MakeExpertError::Sb3(e) => TrainError::Sb3(e),
        }
    }
}
