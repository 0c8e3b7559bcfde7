//! `aim expert train`: a neural expert by PPO or PPO-Lagrangian, on the agent's own observation.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use aim_learn::ppo::{PpoAlgo, PpoConfig, PpoRun};
use aim_learn::state::DirLock;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use super::expert::parse_seed_range;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Environment id (see `aim envs`).
    #[arg(long, required_unless_present = "resume")]
    env: Option<String>,
    /// Algorithm: ppo, or ppo-lag (a learned multiplier on the episode cost above --cost-limit).
    #[arg(long, value_enum, default_value = "ppo")]
    algo: PpoAlgo,
    /// Environment steps to train for.
    #[arg(long, default_value_t = 2_000_000, value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    /// Seed of the run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run directory (config.toml, metrics.csv, expert.safetensors, best.safetensors,
    /// checkpoints/, state/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in DIR from its last saved state (Ctrl-C saves one).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["env", "out"])]
    resume: Option<PathBuf>,
    /// Environments stepped in parallel.
    #[arg(long)]
    n_envs: Option<usize>,
    /// Steps per environment per rollout.
    #[arg(long)]
    n_steps: Option<usize>,
    /// Passes over each rollout.
    #[arg(long)]
    epochs: Option<usize>,
    /// Adam learning rate (actor and critics).
    #[arg(long)]
    lr: Option<f32>,
    /// Entropy bonus coefficient.
    #[arg(long)]
    ent_coef: Option<f32>,
    /// MLP hidden widths, comma-separated (vector observations), e.g. 128,128.
    #[arg(long, value_delimiter = ',')]
    hidden: Option<Vec<usize>>,
    /// PPO-Lag: the episode cost allowed.
    #[arg(long)]
    cost_limit: Option<f64>,
    /// PPO-Lag: step size of the multiplier per update (times the excess episode cost).
    #[arg(long)]
    lag_lr: Option<f64>,
    /// Start the actor from behaviour cloning on this many steps of the environment's default
    /// expert (MultiRoom's reward is too sparse for PPO from scratch).
    #[arg(long)]
    bc_warm_start: Option<u64>,
    /// After the behaviour cloning, this many DAgger rounds of --bc-warm-start steps each: the
    /// cloned policy drives, the default expert labels every state.
    #[arg(long, requires = "bc_warm_start")]
    dagger_rounds: Option<u64>,
    /// Initial log standard deviation of the Gaussian policy (continuous actions).
    #[arg(long, allow_negative_numbers = true)]
    init_log_std: Option<f32>,
    /// MetaDrive: training maps FIRST-LAST (default 2000-6999, disjoint from AIM's splits).
    #[arg(long, value_parser = parse_seed_range)]
    scenario_seeds: Option<(u64, u64)>,
    /// Evaluate and checkpoint every this many environment steps.
    #[arg(long)]
    eval_every: Option<u64>,
    /// Evaluation episodes (MetaDrive: the test maps from 1000).
    #[arg(long)]
    eval_episodes: Option<u64>,
    /// Threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Print the final figures as one JSON object.
    #[arg(long)]
    json: bool,
}

fn config_from(a: &TrainArgs) -> anyhow::Result<PpoConfig> {
    let env = a.env.as_deref().context("--env ID is required for a new run")?;
    let mut c = PpoConfig::for_env(env, a.algo, a.steps, a.seed)?;
    macro_rules! set {
        ($($f:ident),*) => { $(if let Some(v) = a.$f.clone() { c.$f = v; })* };
    }
    set!(n_envs, n_steps, epochs, lr, ent_coef, hidden, cost_limit, lag_lr, bc_warm_start, dagger_rounds, init_log_std, eval_every, eval_episodes);
    if let Some(s) = a.scenario_seeds {
        if !aim_envs::spec(env)?.has_splits() {
            anyhow::bail!("--scenario-seeds is a MetaDrive-Safe-v0 option");
        }
        c.train_env.scenario_seeds = Some(s);
    }
    c.command = std::env::args().collect::<Vec<_>>().join(" ");
    c.validate()?;
    Ok(c)
}

pub fn run(a: TrainArgs) -> anyhow::Result<ExitCode> {
    aim_learn::init_threads(a.threads);
    let (mut run, dir) = match &a.resume {
        Some(dir) => {
            let flags = [("--env", a.env.is_some()), ("--n-envs", a.n_envs.is_some()), ("--lr", a.lr.is_some()), ("--hidden", a.hidden.is_some()), ("--bc-warm-start", a.bc_warm_start.is_some()), ("--scenario-seeds", a.scenario_seeds.is_some())];
            let changing: Vec<&str> = flags.iter().filter(|(_, on)| *on).map(|(f, _)| *f).collect();
            if !changing.is_empty() {
                anyhow::bail!("--resume continues a run as its config.toml says; {} would change it", changing.join(", "));
            }
            let lock = DirLock::acquire(dir, "expert training run")?;
            let run = PpoRun::resume(dir).with_context(|| format!("cannot resume `{}`", dir.display()))?;
            (run, (dir.clone(), lock))
        }
        None => {
            let cfg = config_from(&a)?;
            let dir = a.out.clone().context("--out DIR is required for a new run (or --resume DIR)")?;
            if dir.join("state").join("state.json").exists() {
                anyhow::bail!("`{}` holds a training run already: continue it with --resume {}, or choose another --out", dir.display(), dir.display());
            }
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create `{}`", dir.display()))?;
            let lock = DirLock::acquire(&dir, "expert training run")?;
            (PpoRun::new(cfg, &dir)?, (dir, lock))
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let total = run.config().steps;
    let bar = ProgressBar::new(total);
    bar.set_style(ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps  {msg}").expect("template").progress_chars("=> "));
    bar.set_position(run.steps());
    let mut last_eval = String::new();
    let result = run.run(&mut |p| {
        bar.set_position(p.steps);
        if let Some(e) = &p.row.eval {
            last_eval = format!("  eval success {:.2} cost {:.2}", e.success_rate, e.mean_cost);
        }
        bar.set_message(format!("train return {:.1} success {:.2} lambda {:.2}{last_eval}", p.row.train_return, p.row.train_success, p.row.lagrange));
        !stop.load(Ordering::SeqCst)
    });
    bar.finish_and_clear();
    match result {
        Ok(()) => {}
        Err(aim_learn::error::TrainError::Interrupted) => {
            eprintln!("stopped at {} steps; the state is saved: continue with `aim expert train --resume {}`", run.steps(), dir.0.display());
            return Ok(ExitCode::from(130));
        }
        Err(e) => return Err(e.into()),
    }
    let e = run.evaluate()?;
    if a.json {
        crate::output::print_json(&serde_json::json!({ "dir": dir.0, "steps": run.steps(), "eval": e }))?;
    } else {
        println!("{} expert on {} after {} steps: {}", run.config().algo.name(), run.config().env, run.steps(), dir.0.join("expert.safetensors").display());
        println!("success rate      {:.3} ({} episodes, deterministic)", e.success_rate, e.episodes);
        println!("mean return       {:.4}", e.mean_return);
        println!("mean cost         {:.3}", e.mean_cost);
        if let Some(r) = e.route_completion {
            println!("route completion  {r:.3}");
        }
        println!("stall rate        {:.3}", e.stall_rate);
        println!("best checkpoint   {}", dir.0.join("best.safetensors").display());
    }
    Ok(ExitCode::SUCCESS)
}
