//! `aim bench`: speed benchmarks (timed goals live here, never in tests).

use std::process::ExitCode;
use std::time::Instant;

use aim_envs::rng::splitmix64;
use aim_envs::{Action, Env, Space};

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Step an environment with random actions on one thread (resetting at episode ends) and
    /// report steps/s and resets/s.
    Env(EnvArgs),
    /// Time the networks' training steps and batch-1 action selection against their targets.
    Nn(NnArgs),
}

#[derive(Debug, clap::Args)]
pub struct NnArgs {
    /// Fewer repetitions (a rougher figure, in seconds rather than tens of seconds).
    #[arg(long)]
    quick: bool,
    /// Threads of the network kernels (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

fn run_nn(args: NnArgs) -> anyhow::Result<ExitCode> {
    let threads = aim_learn::init_threads(args.threads);
    let rows = aim_learn::bench::nn(args.quick);
    if args.json {
        crate::output::print_json(&serde_json::json!({ "threads": threads, "rows": rows }))?;
    } else {
        println!("{threads} threads");
        for r in &rows {
            println!("{:<12} {:<7} batch {:<5} {:>10.1} us   target {:>8.1} us   {}", r.name, r.engine, r.batch, r.median_s * 1e6, r.target_s * 1e6, if r.median_s <= r.target_s { "ok" } else { "MISSED" });
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, clap::Args)]
pub struct EnvArgs {
    /// Environment id (see `aim envs`).
    #[arg(long)]
    env: String,
    /// Number of steps.
    #[arg(long, default_value_t = 2_000_000, allow_negative_numbers = true, value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    /// Seed of the first reset and of the random actions.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Drive with this expert instead of random actions (e.g. `ppo` on MetaDrive, where random
    /// actions leave the road within a few steps); only the environment's steps are timed.
    #[arg(long)]
    expert: Option<String>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, serde::Serialize)]
struct EnvReport {
    env: String,
    steps: u64,
    episodes: u64,
    steps_per_s: f64,
    resets: u64,
    resets_per_s: f64,
}

/// A random action of `space` from the counter `t`.
fn random_action(space: &Space, seed: u64, t: u64) -> Action {
    let r = splitmix64(seed ^ t.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    match space {
        Space::Discrete { n } => Action::Discrete((r % *n as u64) as usize),
        Space::Box { shape, low, high, .. } => {
            let n: usize = shape.iter().product();
            Action::Continuous(
                (0..n)
                    .map(|i| {
                        let u = (splitmix64(r ^ i as u64) >> 11) as f32 / (1u64 << 53) as f32;
                        low + (high - low) * u
                    })
                    .collect(),
            )
        }
    }
}

pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    let args = match cmd {
        Command::Env(args) => args,
        Command::Nn(args) => return run_nn(args),
    };
    let mut env = super::make_env(&args.env)?;
    let space = env.action_space();
    let mut expert = match &args.expert {
        Some(name) => Some(aim_learn::neural_expert::make_expert(&*env, name, 0)?),
        None => None,
    };
    let (mut obs, _) = env.reset(Some(args.seed));
    let mut episodes = 0;
    let mut step_secs = 0.0;
    let start = Instant::now();
    for t in 0..args.steps {
        let action = match &mut expert {
            Some(e) => e.act(&*env, &obs)?,
            None => random_action(&space, args.seed, t),
        };
        let t0 = expert.as_ref().map(|_| Instant::now());
        let step = env.step(&action)?;
        if let Some(t0) = t0 {
            step_secs += t0.elapsed().as_secs_f64();
        }
        let done = step.done();
        obs = step.obs;
        if done {
            episodes += 1;
            obs = env.reset(None).0;
        }
    }
    if expert.is_none() {
        step_secs = start.elapsed().as_secs_f64();
    }
    let resets = (args.steps / 100).max(1_000);
    let start = Instant::now();
    for i in 0..resets {
        std::hint::black_box(env.reset(Some(args.seed.wrapping_add(i))));
    }
    let reset_secs = start.elapsed().as_secs_f64();
    let report = EnvReport {
        env: args.env,
        steps: args.steps,
        episodes,
        steps_per_s: args.steps as f64 / step_secs,
        resets,
        resets_per_s: resets as f64 / reset_secs,
    };
    if args.json {
        crate::output::print_json(&report)?;
    } else {
        let how = args.expert.as_deref().map_or("random".to_string(), |e| format!("{e}-expert"));
        println!("{}: {} {how} steps ({} episodes) on one thread", report.env, report.steps, report.episodes);
        println!("steps/s   {:.0}", report.steps_per_s);
        println!("resets/s  {:.0}", report.resets_per_s);
    }
    Ok(ExitCode::SUCCESS)
}
