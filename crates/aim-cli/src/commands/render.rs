//! `aim render`: a top-down picture of an environment after reset.

use std::path::PathBuf;
use std::process::ExitCode;

use aim_envs::minigrid::{render, MiniGrid};
use anyhow::Context;

/// Draw the environment after `reset(seed)`: a PNG with `--out`, text with `--ascii`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Environment id (see `aim envs`).
    #[arg(long)]
    env: String,
    /// Seed of the reset.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Write a PNG here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the layout in the terminal.
    #[arg(long)]
    ascii: bool,
    /// Pixels a grid cell in the PNG (MiniGrid).
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u32).range(4..=256))]
    tile: u32,
    /// Pixels per metre (MetaDrive).
    #[arg(long, default_value_t = 4.0)]
    scale: f64,
    /// MetaDrive: the scenario split (train or test); the seed selects a scenario of it.
    #[arg(long)]
    split: Option<aim_envs::metadrive::env::Split>,
    /// MetaDrive: build the ramps along their road, not upstream's out-ramp that crosses the
    /// road unless it heads along +x (changes the maps).
    #[arg(long)]
    ramp_fix: bool,
    /// MetaDrive: drive one episode with this expert (ppo, ppo-sampled, planner) and draw its
    /// trajectory on the map (needs --episode).
    #[arg(long, requires = "episode")]
    expert: Option<String>,
    /// MetaDrive: draw the whole episode driven by --expert instead of the state after reset.
    #[arg(long, requires = "expert")]
    episode: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.out.is_none() && !args.ascii {
        anyhow::bail!("nothing to draw to: give --out FILE.png, --ascii, or both");
    }
    if let Some(out) = &args.out {
        if out.extension().is_none_or(|e| !e.eq_ignore_ascii_case("png")) {
            anyhow::bail!("--out `{}`: expected a file name ending in .png", out.display());
        }
    }
    if aim_envs::spec(&args.env)?.is_metadrive() {
        return run_metadrive(&args);
    }
    if args.split.is_some() || args.expert.is_some() || args.ramp_fix {
        anyhow::bail!("--split, --expert and --ramp-fix are MetaDrive options; `{}` is not a MetaDrive id", args.env);
    }
    let mut env = super::make_env(&args.env)?;
    env.reset(Some(args.seed));
    let grid: &MiniGrid = env.unwrapped().downcast_ref().with_context(|| format!("rendering `{}` is not supported", args.env))?;
    if args.ascii {
        print!("{}", render::ascii(grid));
    }
    if let Some(out) = &args.out {
        let img = render::render(grid, args.tile as usize);
        let png = encode_png(img.width as u32, img.height as u32, &img.data)?;
        crate::output::write_atomic(out, &png)?;
        eprintln!("wrote {} ({}x{})", out.display(), img.width, img.height);
    }
    Ok(ExitCode::SUCCESS)
}

/// A MetaDrive scenario top-down: after reset, or with the trajectory of an expert's episode.
fn run_metadrive(args: &Args) -> anyhow::Result<ExitCode> {
    use aim_envs::metadrive::env::MetaDrive;
    use aim_envs::metadrive::render::{render as draw, Scale};
    if args.ascii {
        anyhow::bail!("--ascii is a MiniGrid option");
    }
    if !(args.scale.is_finite() && args.scale > 0.0 && args.scale <= 64.0) {
        anyhow::bail!("--scale {}: expected pixels per metre in (0, 64]", args.scale);
    }
    let options = aim_envs::registry::MakeOptions { split: args.split, ramp_fix: args.ramp_fix, ..Default::default() };
    let mut env = aim_envs::make_with(&args.env, &options)?;
    let (mut obs, _) = env.reset(Some(args.seed));
    let mut trajectory = Vec::new();
    let mut summary = String::new();
    if let Some(name) = &args.expert {
        let mut expert = aim_learn::neural_expert::make_expert(&*env, name, 0)?;
        let md: &MetaDrive = env.unwrapped().downcast_ref().expect("a MetaDrive id");
        trajectory.push(md.ego().state().position);
        let mut ret = 0.0;
        loop {
            let action = expert.act(&*env, &obs)?;
            let step = env.step(&action)?;
            ret += step.reward;
            let md: &MetaDrive = env.unwrapped().downcast_ref().expect("a MetaDrive id");
            trajectory.push(md.ego().state().position);
            if step.done() {
                let m = md.metrics();
                summary = format!(
                    "{} steps, return {ret:.1}, {}, route completion {:.2}, cost {}",
                    md.elapsed_steps(),
                    if m.arrive_dest { "arrived" } else if m.out_of_road { "out of road" } else { "time limit" },
                    m.route_completion,
                    m.episode_cost
                );
                break;
            }
            obs = step.obs;
        }
    }
    let md: &MetaDrive = env.unwrapped().downcast_ref().expect("a MetaDrive id");
    let mut scene = md.scene().expect("after reset");
    if !trajectory.is_empty() {
        scene.trajectory = Some(trajectory);
    }
    let img = draw(&scene, Scale::PixelsPerMetre(args.scale));
    let out = args.out.as_ref().expect("checked above");
    let png = encode_png(img.width as u32, img.height as u32, &img.data)?;
    crate::output::write_atomic(out, &png)?;
    let scenario = md.metrics().scenario;
    eprintln!("wrote {} ({}x{}), scenario {scenario}{}", out.display(), img.width, img.height, if summary.is_empty() { String::new() } else { format!(": {summary}") });
    Ok(ExitCode::SUCCESS)
}

/// Encodes an RGB8 buffer as PNG (compressed hard: pictures and figures are mostly flat colour,
/// and figures go into READMEs and HTML pages).
pub fn encode_png(width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<Vec<u8>> {
    encode_png_with(width, height, rgb, png::Compression::Best)
}

/// [`encode_png`] at a chosen compression (`aim serve`'s live frames: fast).
pub fn encode_png_with(width: u32, height: u32, rgb: &[u8], compression: png::Compression) -> anyhow::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(compression);
    enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = enc.write_header().context("encoding PNG")?;
    writer.write_image_data(rgb).context("encoding PNG")?;
    writer.finish().context("encoding PNG")?;
    Ok(bytes)
}
