//! Errors of the environments crate.

/// What can go wrong when making or driving an environment.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    /// The id is not in the registry. `suggestion` is the closest known id, when one is close.
    #[error("unknown environment id `{id}`{}; known ids: {}", suggestion.as_ref().map(|s| format!(" (did you mean `{s}`?)")).unwrap_or_default(), known.join(", "))]
    UnknownId { id: String, known: Vec<String>, suggestion: Option<String> },
    /// The action does not belong to the environment's action space.
    #[error("invalid action {action} for {env}: expected an element of {space}")]
    InvalidAction { env: String, action: String, space: String },
    /// A constructor or wrapper was given parameters it cannot honour.
    #[error("invalid configuration for {what}: {why}")]
    InvalidConfig { what: String, why: String },
    /// A layout loaded from a file (a fixture, a map) cannot be used.
    #[error("invalid layout: {0}")]
    InvalidLayout(String),
}
