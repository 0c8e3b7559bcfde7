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
    /// Pixels a grid cell in the PNG.
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u32).range(4..=256))]
    tile: u32,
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

/// Encodes an RGB8 buffer as PNG.
pub fn encode_png(width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().context("encoding PNG")?;
    writer.write_image_data(rgb).context("encoding PNG")?;
    writer.finish().context("encoding PNG")?;
    Ok(bytes)
}
