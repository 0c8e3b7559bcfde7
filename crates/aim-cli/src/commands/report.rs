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
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let src = crate::report::load(&args.dir)?;
    let out = args.out.unwrap_or_else(|| args.dir.join("report"));
    for (name, why) in &src.excluded {
        eprintln!("left out: {name}: {why}");
    }
    let written = crate::report::write(&src, &out)?;
    for p in &written {
        println!("{}", p.display());
    }
    eprintln!("report of {} run(s) in {}", src.runs.len(), out.display());
    Ok(ExitCode::SUCCESS)
}
