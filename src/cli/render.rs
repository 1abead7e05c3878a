//! `rigel render`: a PNG preview of an asset: front and side views side by side, faces coloured by
//! blended skin-weight colours, the skeleton drawn on top; optionally posed and with joint names.

use super::asset_args::{print_warnings, ImportArgs};
use super::pose::PoseArgs;
use super::CliResult;
use rigel::asset;
use rigel::render::preview::preview_png;
use std::path::PathBuf;

const MIN_SIZE: u32 = 32;
const MAX_SIZE: u32 = 4096;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Asset to show (.glb, .gltf, .obj or RigNet .txt).
    file: PathBuf,
    /// Output PNG.
    #[arg(short, long)]
    output: PathBuf,
    /// Side of each of the two views, pixels.
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Print joint names next to the joints.
    #[arg(long)]
    names: bool,
    /// Show only the deform skeleton (drop helper joints without skin weight).
    #[arg(long)]
    deform: bool,
    #[command(flatten)]
    pose: PoseArgs,
    #[command(flatten)]
    import: ImportArgs,
}

/// Refuses a preview path that is not a `.png` file, before any work.
pub fn check_png_output(path: &std::path::Path) -> CliResult {
    let is_png = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(format!("output {} must be a .png file", path.display()).into());
    }
    Ok(())
}

pub fn run(args: Args) -> CliResult {
    if !(MIN_SIZE..=MAX_SIZE).contains(&args.size) {
        return Err(format!("--size must be between {MIN_SIZE} and {MAX_SIZE}, got {}", args.size).into());
    }
    check_png_output(&args.output)?;
    let imported = asset::load_with(&args.file, &args.import.options(args.deform))?;
    print_warnings(&imported.warnings);
    let in_input = |e: &dyn std::fmt::Display| format!("{}: {e}", args.file.display());
    let asset = args.pose.apply(imported.asset).map_err(|e| in_input(&e))?;
    let png = preview_png(&asset, args.size, args.names).map_err(|e| in_input(&e))?;
    asset::write_atomic(&args.output, &png)?;
    Ok(())
}
