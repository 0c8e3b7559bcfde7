//! One module per subcommand.

pub mod bench;
pub mod drive;
pub mod envs;
pub mod expert;
pub mod expert_train;
pub mod preset;
pub mod minigrid;
pub mod render;
pub mod report;
pub mod serve;
pub mod sweep;
pub mod train;

/// Makes an environment from its id, with the registry's error (known ids, a suggestion).
pub fn make_env(id: &str) -> anyhow::Result<Box<dyn aim_envs::Env>> {
    Ok(aim_envs::make(id)?)
}
