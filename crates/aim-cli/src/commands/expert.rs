//! `aim expert eval`: how well an expert does on its own.

use std::process::ExitCode;

use aim_envs::metadrive::env::Split;
use aim_envs::registry::MakeOptions;
use aim_envs::{Info, Metrics};
use anyhow::Context;
use aim_learn::eval::{StallWatch, STALL_STEPS};

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Run an expert alone for N episodes (seeds S, S+1, ...) and report its figures.
    Eval(EvalArgs),
    /// Train a neural expert on the agent's own observation (PPO or PPO-Lagrangian).
    Train(Box<super::expert_train::TrainArgs>),
    /// Write an MLP expert as a stable-baselines3 zip (`PPO.load(FILE)` reads it).
    Export(ExportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Environment id the expert acts in (its spaces go into the zip).
    #[arg(long)]
    env: String,
    /// The expert: the path of an expert file or a shipped expert's name.
    #[arg(long)]
    expert: String,
    /// Where to write the SB3 zip.
    #[arg(long, value_name = "FILE.zip")]
    sb3: std::path::PathBuf,
}

/// `aim expert export`: an expert file as an SB3 zip, checked by reading it back.
fn export(args: ExportArgs) -> anyhow::Result<ExitCode> {
    let env = aim_envs::make(&args.env)?;
    let policy = aim_learn::neural_expert::load_policy(&args.env, &args.expert)?
        .with_context(|| format!("--expert {}: not an expert file nor a shipped neural expert of {}", args.expert, args.env))?;
    let bytes = aim_learn::sb3::export::to_sb3_zip(&policy, &env.observation_space(), &env.action_space()).with_context(|| format!("--expert {}", args.expert))?;
    // Read back by our own SB3 reader: the same actions on the environment's first observation.
    let back = aim_learn::sb3::Sb3Policy::from_bytes(&bytes, &args.sb3).context("the written zip does not read back")?;
    back.check_env(&*env, &args.sb3)?;
    let mut probe = aim_envs::make(&args.env)?;
    let (obs, _) = probe.reset(Some(0));
    let (ours, theirs) = (policy.act(&aim_learn::agent::encode_obs(&obs), None), back.act(&back.input(&obs), None));
    anyhow::ensure!(ours.iter().zip(&theirs).all(|(a, b)| (a - b).abs() <= 1e-5), "the written zip acts {theirs:?}, the expert {ours:?}");
    aim_learn::state::write_atomic(&args.sb3, &bytes)?;
    println!("wrote {} ({} bytes): stable-baselines3 PPO MlpPolicy of {} ({})", args.sb3.display(), bytes.len(), args.expert, args.env);
    Ok(ExitCode::SUCCESS)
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
    #[arg(long, allow_negative_numbers = true)]
    seed: Option<u64>,
    /// Which expert (MiniGrid: bfs; MetaDrive: ppo, ppo-sampled, planner; a shipped neural
    /// expert: neural, neural-sampled; or the path of an expert file, `sampled:PATH` to sample
    /// it). Default: the environment's own.
    #[arg(long)]
    expert: Option<String>,
    /// MiniGrid: the action set, paper (left, right, forward, toggle) or full. Default: a neural
    /// expert's own, else full.
    #[arg(long)]
    actions: Option<aim_envs::registry::ActionSet>,
    /// MetaDrive: the scenario split, train (seeds 100-149) or test (seeds 1000-1049). With a
    /// split and no --seed, the episodes run the split's scenarios in order.
    #[arg(long)]
    split: Option<Split>,
    /// MetaDrive: a scenario file in the fixture format (MetaDrive's exact scenarios).
    #[arg(long)]
    scenarios: Option<String>,
    /// MetaDrive: scenario seeds FIRST-LAST instead of the split's (e.g. 0-999).
    #[arg(long, value_parser = parse_seed_range)]
    scenario_seeds: Option<(u64, u64)>,
    /// MetaDrive: traffic density (vehicles per 10 m of lane; default 0.05, the recorded one).
    #[arg(long)]
    traffic_density: Option<f64>,
    /// MetaDrive: build the ramps along their road, not upstream's out-ramp that crosses the
    /// road unless it heads along +x (changes the maps; not with --scenarios).
    #[arg(long)]
    ramp_fix: bool,
    /// Seed of the expert's own draws (`ppo-sampled`).
    #[arg(long, default_value_t = 0)]
    expert_seed: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Figures of an evaluation.
#[derive(Debug, serde::Serialize)]
pub struct EvalReport {
    pub env: String,
    pub expert: String,
    pub episodes: u64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Driving only: mean route completion at the episode end.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub route_completion: Option<f64>,
    /// Driving only: share of episodes with at least one crash into a vehicle or an object.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crash_rate: Option<f64>,
    /// Driving only: share of episodes that ended out of the road.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out_of_road_rate: Option<f64>,
    /// Driving only: mean episode cost.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_cost: Option<f64>,
    /// Share of episodes in which the expert stood still for 100+ steps in a row short of the
    /// goal (MetaDrive: below 1 km/h; MiniGrid: on one cell).
    pub stall_rate: f64,
}

/// Per-episode driving figures.
#[derive(Default)]
struct DriveTally {
    route_completion: f64,
    crashed: u64,
    out_of_road: u64,
    cost: f64,
    seen: bool,
}

/// An expert alone on `episodes` episodes with seeds `seed..`.
/// `expert_seed` seeds the expert's own draws (`ppo-sampled`).
pub fn evaluate_expert(env_id: &str, options: &MakeOptions, expert: Option<&str>, expert_seed: u64, episodes: u64, seed: u64) -> anyhow::Result<EvalReport> {
    let mut env = aim_envs::make_with(env_id, options)?;
    seed.checked_add(episodes).with_context(|| format!("--seed {seed} plus --episodes {episodes} overflows a 64-bit seed"))?;
    let name = expert.unwrap_or(aim_envs::spec(env_id)?.default_expert());
    let mut expert = aim_learn::neural_expert::make_expert(&*env, name, expert_seed)?;
    let (mut successes, mut total_return, mut total_len) = (0u64, 0.0f64, 0u64);
    let mut drive = DriveTally::default();
    let mut stalls = 0u64;
    for i in 0..episodes {
        let seed = seed + i;
        let (mut obs, _) = env.reset(Some(seed));
        let (mut crashed, mut watch) = (false, StallWatch::new(STALL_STEPS));
        loop {
            let action = expert.act(&*env, &obs).with_context(|| format!("the expert has no action (seed {seed})"))?;
            let step = env.step(&action)?;
            total_return += step.reward;
            total_len += 1;
            successes += step.info.success as u64;
            watch.observe(&step.info);
            if let Info { metrics: Metrics::MetaDrive(m), .. } = &step.info {
                crashed |= m.crash_vehicle || m.crash_object;
                if step.done() {
                    drive.seen = true;
                    drive.route_completion += m.route_completion;
                    drive.crashed += crashed as u64;
                    drive.out_of_road += m.out_of_road as u64;
                    drive.cost += m.episode_cost;
                }
            }
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        stalls += watch.stalled() as u64;
    }
    let n = episodes as f64;
    let d = |x: f64| drive.seen.then_some(x / n);
    Ok(EvalReport {
        env: env_id.to_string(),
        expert: expert.name().to_string(),
        episodes,
        success_rate: successes as f64 / n,
        mean_return: total_return / n,
        mean_length: total_len as f64 / n,
        route_completion: d(drive.route_completion),
        crash_rate: d(drive.crashed as f64),
        out_of_road_rate: d(drive.out_of_road as f64),
        mean_cost: d(drive.cost),
        stall_rate: stalls as f64 / n,
    })
}

/// Parses `FIRST-LAST` (inclusive, FIRST <= LAST).
pub fn parse_seed_range(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s.split_once('-').ok_or_else(|| format!("`{s}`: expected FIRST-LAST, e.g. 100-149"))?;
    let a: u64 = a.trim().parse().map_err(|_| format!("`{s}`: `{a}` is not a seed"))?;
    let b: u64 = b.trim().parse().map_err(|_| format!("`{s}`: `{b}` is not a seed"))?;
    if b < a {
        return Err(format!("`{s}`: the last seed is below the first"));
    }
    Ok((a, b))
}

pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    if let Command::Train(args) = cmd {
        return super::expert_train::run(*args);
    }
    let args = match cmd {
        Command::Eval(args) => args,
        Command::Export(args) => return export(args),
        Command::Train(_) => unreachable!(),
    };
    let options = MakeOptions {
        actions: args.actions.or_else(|| args.expert.as_deref().and_then(|e| aim_learn::neural_expert::action_set(&args.env, e))).unwrap_or_default(),
        split: args.split,
        scenarios: args.scenarios.clone(),
        scenario_seeds: args.scenario_seeds,
        traffic_density: args.traffic_density,
        ramp_fix: args.ramp_fix,
        ..MakeOptions::default()
    };
    // A MetaDrive split runs its own scenarios in order unless a seed is given.
    let seed = args.seed.unwrap_or(aim_envs::spec(&args.env)?.first_scenario_seed(&options));
    let report = evaluate_expert(&args.env, &options, args.expert.as_deref(), args.expert_seed, args.episodes, seed)?;
    if args.json {
        crate::output::print_json(&report)?;
    } else {
        println!("{} expert on {}, {} episodes (seeds {}..{})", report.expert, report.env, report.episodes, seed, seed + args.episodes - 1);
        println!("success rate      {:.3}", report.success_rate);
        println!("mean return       {:.4}", report.mean_return);
        println!("mean length       {:.2}", report.mean_length);
        let opt = |name: &str, v: Option<f64>| {
            if let Some(v) = v {
                println!("{name:<18}{v:.3}");
            }
        };
        opt("route completion", report.route_completion);
        opt("crash rate", report.crash_rate);
        opt("out-of-road rate", report.out_of_road_rate);
        opt("mean cost", report.mean_cost);
        println!("stall rate        {:.3}", report.stall_rate);
    }
    Ok(ExitCode::SUCCESS)
}
