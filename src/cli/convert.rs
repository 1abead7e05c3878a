//! `rigel convert IN -o OUT`: re-exports an asset through Rigel's data model, formats taken from the
//! extensions (`.glb`, `.gltf`, `.obj`, RigNet `.txt` with a sibling `.obj`), in the input's own space,
//! clips included (glTF outputs; OBJ and RigNet cannot hold them, which is warned about).
//! Nothing is written when the input is bad, when the output cannot hold what is asked (`--animate` needs
//! glTF) or when the output is the input (unless `--force`).

use super::asset_args::{check_output, print_warnings, warn_if_rig_dropped, ImportArgs};
use super::CliResult;
use rigel::asset::{self, Content, ExportOptions};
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
    /// Overwrite the input when the output is the same file.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    import: ImportArgs,
}

pub fn run(args: Args) -> CliResult {
    let content = if args.animate { Content::Animation } else { Content::Mesh };
    let format = check_output(&args.output, content, &[&args.input], args.force)?;
    let imported = asset::load_with(&args.input, &args.import.options(args.deform))?;
    print_warnings(&imported.warnings);
    warn_if_rig_dropped(&args.output, format, &imported.asset);
    let clips = imported.asset.animations.len();
    if clips > 0 && !matches!(format, asset::Format::Glb | asset::Format::Gltf) {
        errln!("warning: {} cannot hold animations; left out {clips} clips", args.output.display());
    }
    let options = ExportOptions { animate: args.animate, vertex_colors: !args.no_colors };
    asset::save(&args.output, &imported.asset, &options)?;
    let joints = imported.asset.skeleton.as_ref().map_or(0, |s| s.joints.len());
    errln!(
        "wrote {} ({} vertices, {} triangles, {joints} joints)",
        args.output.display(),
        imported.asset.mesh.positions.len(),
        imported.asset.mesh.triangles.len()
    );
    Ok(())
}
