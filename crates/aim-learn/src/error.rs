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
    Net(#[from] crate::nets::NetError),
    #[error(transparent)]
    State(#[from] crate::algo::StateError),
    #[error("{0}")]
    Run(String),
    /// The progress callback asked to stop; the run can be resumed from its last saved state.
    #[error("interrupted; resume with --resume")]
    Interrupted,
    #[error("{what} `{path}`: {source}")]
    Io { what: &'static str, path: PathBuf, source: std::io::Error },
}
