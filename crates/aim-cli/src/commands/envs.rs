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
    /// The experts that can stand in for the human; the first is the default.
    experts: &'static [&'static str],
    /// Whether the id has train and test scenario splits.
    splits: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut rows = Vec::new();
    for spec in aim_envs::registry::SPECS {
        let env = super::make_env(spec.id)?;
        rows.push(Row {
            id: spec.id,
            observation_space: env.observation_space().to_string(),
            action_space: env.action_space().to_string(),
            max_episode_steps: env.max_episode_steps(),
            experts: spec.experts,
            splits: spec.has_splits(),
        });
    }
    if args.json {
        crate::output::print_json(&serde_json::json!({ "envs": rows }))?;
    } else {
        for r in rows {
            let splits = if r.splits { "  splits train|test" } else { "" };
            println!("{:<30} obs {:<28} act {:<12} max_steps {:<5} experts {}{splits}", r.id, r.observation_space, r.action_space, r.max_episode_steps, r.experts.join(","));
        }
    }
    Ok(ExitCode::SUCCESS)
}
