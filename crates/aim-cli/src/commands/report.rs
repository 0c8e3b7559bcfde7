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
    /// Also train, for each run, BC from scratch on its first T expert samples (--data-sizes)
    /// and evaluate it: the data-quality figure (minutes per run).
    #[arg(long)]
    data_quality: bool,
    /// Adam steps of each BC training of --data-quality.
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    bc_steps: u64,
    /// Sizes T of --data-quality, comma-separated (default 50,125,250,500,1000,2000).
    #[arg(long, value_delimiter = ',', value_parser = clap::value_parser!(u64).range(1..))]
    data_sizes: Vec<u64>,
    /// Count --data-quality's T samples from the run's first expert sample, warm-up included
    /// (default: from the first after the warm-up).
    #[arg(long)]
    data_with_warm_up: bool,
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
    let data_sizes = if args.data_sizes.is_empty() { crate::report::DATA_SIZES.to_vec() } else { args.data_sizes.iter().map(|&t| t as usize).collect() };
    let opts = crate::report::Options {
        data_quality: args.data_quality,
        proxy_value: args.proxy_value,
        bc_steps: args.bc_steps as usize,
        episodes: args.episodes,
        proxy_steps: args.proxy_steps as usize,
        data_sizes,
        data_with_warm_up: args.data_with_warm_up,
    };
    let written = crate::report::write(&src, &out, &opts)?;
    for p in &written {
        println!("{}", p.display());
    }
    eprintln!("report of {} run(s) in {}", src.runs.len(), out.display());
    Ok(ExitCode::SUCCESS)
}
