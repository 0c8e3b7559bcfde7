//! `aim report`: the paper's figures from a run or a sweep directory (see [`crate::report`]).

use std::path::PathBuf;
use std::process::ExitCode;

/// Draw the figures of a run or a sweep: PNG files, `report.md` and a self-contained
/// `report.html`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A run directory (`aim train --out`) or a sweep directory (`aim sweep --out`).
    dir: PathBuf,
    /// Where the figures and the report go (default: DIR/report).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also train, for each run, BC from scratch on its first T expert samples (T up to 2,000)
    /// and evaluate it: the data-quality figure (minutes per run).
    #[arg(long)]
    data_quality: bool,
    /// Adam steps of each BC training of --data-quality.
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    bc_steps: u64,
    /// Evaluation episodes of each BC policy of --data-quality (default: the run's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: Option<u64>,
    /// Also train, at 10 points of each run, an AIM proxy value on the expert data collected so
    /// far: the proxy-value figure.
    #[arg(long)]
    proxy_value: bool,
    /// Adam steps of each proxy-value fit of --proxy-value.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    proxy_steps: u64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let src = crate::report::load(&args.dir)?;
    let out = args.out.unwrap_or_else(|| args.dir.join("report"));
    for (name, why) in &src.excluded {
        eprintln!("left out: {name}: {why}");
    }
    let opts = crate::report::Options { data_quality: args.data_quality, proxy_value: args.proxy_value, bc_steps: args.bc_steps as usize, episodes: args.episodes, proxy_steps: args.proxy_steps as usize };
    let written = crate::report::write(&src, &out, &opts)?;
    for p in &written {
        println!("{}", p.display());
    }
    eprintln!("report of {} run(s) in {}", src.runs.len(), out.display());
    Ok(ExitCode::SUCCESS)
}
