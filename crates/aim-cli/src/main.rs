//! `aim`: robot-gated interactive imitation learning from the command line.
//!
//! The binary only connects the libraries: each subcommand lives in `commands/<name>.rs` with its
//! clap arguments and a `run` function. `main` prints an error once, with its cause chain, and
//! exits with status 2; a command that ran but found failures (e.g. fixtures that differ) exits 1.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;
mod output;
mod report;
mod serve;

/// Robot-gated interactive imitation learning: AIM, its baselines, native environments.
#[derive(Debug, Parser)]
#[command(name = "aim", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train an agent with an expert in the loop (AIM or a baseline, see --method).
    Train(commands::train::TrainArgs),
    /// Run every (method, seed) pair of a comparison in parallel and write the table.
    Sweep(commands::sweep::SweepArgs),
    /// Re-evaluate a run's checkpoint on held-out seeds.
    Eval(commands::train::EvalArgs),
    /// List the registered environments and their spaces.
    Envs(commands::envs::Args),
    /// MiniGrid tools (conformance against recordings of the Python package).
    #[command(subcommand)]
    Minigrid(commands::minigrid::Command),
    /// MetaDrive tools (map conformance against recordings of the Python package).
    #[command(subcommand)]
    Drive(commands::drive::Command),
    /// Experts that stand in for humans.
    #[command(subcommand)]
    Expert(commands::expert::Command),
    /// Draw an environment top-down (PNG, or text in the terminal).
    Render(commands::render::Args),
    /// The paper's figures from a run or a sweep (PNG, report.md, report.html).
    Report(commands::report::Args),
    /// Speed benchmarks.
    #[command(subcommand)]
    Bench(commands::bench::Command),
    /// Supervise a training run from a browser: the person at the page is the expert.
    Serve(commands::serve::Args),
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Train(args) => commands::train::run_train(args),
        Command::Eval(args) => commands::train::run_eval(args),
        Command::Sweep(args) => commands::sweep::run(args),
        Command::Envs(args) => commands::envs::run(args),
        Command::Minigrid(cmd) => commands::minigrid::run(cmd),
        Command::Drive(cmd) => commands::drive::run(cmd),
        Command::Expert(cmd) => commands::expert::run(cmd),
        Command::Render(args) => commands::render::run(args),
        Command::Report(args) => commands::report::run(args),
        Command::Bench(cmd) => commands::bench::run(cmd),
        Command::Serve(args) => commands::serve::run(args),
    }
}

fn main() -> ExitCode {
    // A reader that closes the pipe early (`aim expert eval | head`) ends the program quietly,
    // as for any Unix tool, instead of a panic in `println!`.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    match run() {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
