//! `aim envs`: the registry.

use std::process::ExitCode;

/// List the registered environment ids with their spaces.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(serde::Serialize)]
struct Row {
    id: &'static str,
    observation_space: String,
    action_space: String,
    max_episode_steps: usize,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut rows = Vec::new();
    for id in aim_envs::registry::ids() {
        let env = super::make_env(id)?;
        rows.push(Row {
            id,
            observation_space: env.observation_space().to_string(),
            action_space: env.action_space().to_string(),
            max_episode_steps: env.max_episode_steps(),
        });
    }
    if args.json {
        crate::output::print_json(&serde_json::json!({ "envs": rows }))?;
    } else {
        for r in rows {
            println!("{:<30} obs {:<28} act {:<12} max_steps {}", r.id, r.observation_space, r.action_space, r.max_episode_steps);
        }
    }
    Ok(ExitCode::SUCCESS)
}
