//! `aim drive check-maps`: regenerate the maps of MetaDrive fixture files from their seeds alone
//! and compare them with the recorded maps.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use aim_envs::metadrive::map::{check_fixture_maps, Map, MapConfig};
use anyhow::Context;

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Regenerate the maps of MetaDrive fixture files from their seeds and compare.
    ///
    /// For every seed of each file (`safe_maps_seed*.json`: an object keyed by seed), the map is
    /// generated from the seed alone and compared with the recording: block ids,
    /// sockets and parameters (1e-4 relative), every lane's geometry (1e-3 m), the ego's spawn and
    /// route. Prints a line per mismatching seed and `N passed, M failed`; exits 1 on failure.
    CheckMaps {
        /// Fixture files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Also print a line for every seed that matches.
        #[arg(long, short)]
        verbose: bool,
    },
}

pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::CheckMaps { files, verbose } => {
            // Read and validate every file first, so that bad input is an error (exit 2) before
            // any seed is reported.
            let mut loaded = Vec::with_capacity(files.len());
            for f in &files {
                loaded.push((f, load_fixture_file(f)?));
            }
            let config = MapConfig::default();
            let (mut passed, mut failed) = (0usize, 0usize);
            for (f, value) in &loaded {
                let checks = check_fixture_maps(value, &config).with_context(|| format!("`{}`", f.display()))?;
                for c in &checks {
                    if c.passed() {
                        passed += 1;
                    } else {
                        failed += 1;
                    }
                    if verbose || !c.passed() {
                        println!("{}: {c}", f.display());
                    }
                }
            }
            println!("{passed} passed, {failed} failed");
            Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
    }
}

/// Reads a fixture file and checks that it is an object of seed -> recorded map, each of which
/// loads; an error names the file (and the seed).
fn load_fixture_file(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read `{}`", path.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("`{}` is not valid JSON", path.display()))?;
    let obj = value
        .as_object()
        .with_context(|| format!("`{}`: expected a JSON object keyed by seed (a MetaDrive map fixture)", path.display()))?;
    if obj.is_empty() {
        anyhow::bail!("`{}`: no seeds in the file", path.display());
    }
    for (key, entry) in obj {
        if key.parse::<u64>().is_err() {
            anyhow::bail!("`{}`: key {key:?} is not a seed", path.display());
        }
        Map::from_fixture_json(entry).with_context(|| format!("`{}`: seed {key}", path.display()))?;
    }
    Ok(value)
}
