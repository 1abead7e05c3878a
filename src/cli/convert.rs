//! `rigel convert IN -o OUT`: re-exports an asset through Rigel's data model, formats taken from the
//! extensions (`.glb`, `.gltf`, `.obj`, RigNet `.txt` with a sibling `.obj`), in the input's own space,
//! clips included (glTF outputs; OBJ and RigNet cannot hold them, which is warned about).
//! Nothing is written when the input is bad.

use super::asset_args::{print_warnings, ImportArgs};
use super::CliResult;
use rigel::asset::{self, ExportOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Input file.
    input: PathBuf,
    /// Output file; its extension picks the format.
    #[arg(short, long)]
    output: PathBuf,
    /// Keep only the deform skeleton (drop helper joints without weight that connect nothing).
    #[arg(long)]
    deform: bool,
    /// Add a short clip swinging every joint (glTF outputs).
    #[arg(long)]
    animate: bool,
    /// Leave vertex colours out of glTF outputs.
    #[arg(long)]
    no_colors: bool,
    #[command(flatten)]
    import: ImportArgs,
}

pub fn run(args: Args) -> CliResult {
    asset::Format::from_path(&args.output)?;
    let imported = asset::load_with(&args.input, &args.import.options(args.deform))?;
    print_warnings(&imported.warnings);
    let clips = imported.asset.animations.len();
    if clips > 0
        && !matches!(asset::Format::from_path(&args.output)?, asset::Format::Glb | asset::Format::Gltf)
    {
        eprintln!("warning: {} cannot hold animations; left out {clips} clips", args.output.display());
    }
    let options = ExportOptions { animate: args.animate, vertex_colors: !args.no_colors };
    asset::save(&args.output, &imported.asset, &options)?;
    let joints = imported.asset.skeleton.as_ref().map_or(0, |s| s.joints.len());
    eprintln!(
        "wrote {} ({} vertices, {} triangles, {joints} joints)",
        args.output.display(),
        imported.asset.mesh.positions.len(),
        imported.asset.mesh.triangles.len()
    );
    Ok(())
}
