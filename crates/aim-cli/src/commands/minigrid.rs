//! `aim minigrid check-fixtures`: replay recordings of the Python package.

use std::path::PathBuf;
use std::process::ExitCode;

use aim_envs::minigrid::fixture::{check_file, collect_files};

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Replay MiniGrid recordings (`.jsonl`, files or directories, recursively) seeded and
    /// transplanted; print a line per failing file and `N passed, M failed`; exit 1 on failure.
    CheckFixtures {
        /// Recording files or directories holding them.
        #[arg(required = true)]
        paths: Vec<PathBuf>,
    },
}

pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::CheckFixtures { paths } => {
            let files = collect_files(&paths).map_err(anyhow::Error::msg)?;
            if files.is_empty() {
                anyhow::bail!("no `.jsonl` recordings found under {}", paths.iter().map(|p| format!("`{}`", p.display())).collect::<Vec<_>>().join(", "));
            }
            let mut failed = 0;
            for f in &files {
                if let Err(failure) = check_file(f) {
                    failed += 1;
                    println!("{}: {failure}", f.display());
                }
            }
            println!("{} passed, {} failed", files.len() - failed, failed);
            Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
    }
}
