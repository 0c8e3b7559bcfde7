//! `aim expert eval`: how well an expert does on its own.

use std::process::ExitCode;

use aim_envs::registry::ActionSet;
use aim_learn::expert::make_expert;
use anyhow::Context;

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Run an expert alone for N episodes (seeds S, S+1, ...) and report its figures.
    Eval(EvalArgs),
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Environment id (see `aim envs`).
    #[arg(long)]
    env: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,
    /// Seed of the first episode; episode i is reset with seed + i.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Figures of an evaluation.
#[derive(Debug, serde::Serialize)]
pub struct EvalReport {
    pub env: String,
    pub expert: &'static str,
    pub episodes: u64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
}

/// The environment's expert alone on `episodes` episodes with seeds `seed..`.
pub fn evaluate_expert(env_id: &str, episodes: u64, seed: u64) -> anyhow::Result<EvalReport> {
    let mut env = super::make_env(env_id)?;
    seed.checked_add(episodes).with_context(|| format!("--seed {seed} plus --episodes {episodes} overflows a 64-bit seed"))?;
    let mut expert = make_expert(&*env, ActionSet::Full)?;
    let (mut successes, mut total_return, mut total_len) = (0u64, 0.0f64, 0u64);
    for i in 0..episodes {
        let seed = seed + i;
        let (mut obs, _) = env.reset(Some(seed));
        loop {
            let action = expert.act(&*env, &obs).with_context(|| format!("the expert has no action (seed {seed})"))?;
            let step = env.step(&action)?;
            total_return += step.reward;
            total_len += 1;
            successes += step.info.success as u64;
            if step.done() {
                break;
            }
            obs = step.obs;
        }
    }
    let n = episodes as f64;
    Ok(EvalReport {
        env: env_id.to_string(),
        expert: expert.name(),
        episodes,
        success_rate: successes as f64 / n,
        mean_return: total_return / n,
        mean_length: total_len as f64 / n,
    })
}

pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    let Command::Eval(args) = cmd;
    let report = evaluate_expert(&args.env, args.episodes, args.seed)?;
    if args.json {
        crate::output::print_json(&report)?;
    } else {
        println!("{} expert on {}, {} episodes (seeds {}..{})", report.expert, report.env, report.episodes, args.seed, args.seed + args.episodes - 1);
        println!("success rate  {:.3}", report.success_rate);
        println!("mean return   {:.4}", report.mean_return);
        println!("mean length   {:.2}", report.mean_length);
    }
    Ok(ExitCode::SUCCESS)
}
