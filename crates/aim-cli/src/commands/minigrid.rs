//! `aim minigrid check-fixtures`: replay recordings of the Python package.

use std::path::PathBuf;
use std::process::ExitCode;

use aim_envs::minigrid::fixture::{check_file, collect_files, Failure};

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Replay MiniGrid recordings (`.jsonl`, files or directories, recursively) seeded and
    /// transplanted; print a line per failing file and `N passed, M failed`; exit 1 when a
    /// recording differs, 2 when a file is not a valid recording (malformed or truncated).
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
            let (mut failed, mut bad_input) = (0, false);
            for f in &files {
                if let Err(failure) = check_file(f) {
                    failed += 1;
                    bad_input |= !matches!(failure, Failure::Mismatch { .. });
                    println!("{}: {failure}", f.display());
                }
            }
            println!("{} passed, {} failed", files.len() - failed, failed);
            Ok(match (failed, bad_input) {
                (0, _) => ExitCode::SUCCESS,
                (_, true) => ExitCode::from(2),
                (_, false) => ExitCode::from(1),
            })
        }
    }
}
