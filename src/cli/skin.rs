//! `rigel skin MESH --skeleton SKEL -o OUT`: skin-only mode. Binds MESH to the skeleton of SKEL (a RigNet
//! `.txt` or any rigged glTF/GLB; its skin weights are not used as weights) with bone-heat weights, and
//! writes the rigged asset atomically.
//!
//! When SKEL carries a skin, only its deform skeleton (joints that carry weight, and the joints connecting
//! them) receives weight, so helper joints (IK targets, prop sockets) stay unweighted; `--all-joints` heats
//! every joint. The output keeps SKEL's whole skeleton and its clips. An output that cannot hold a skin
//! (`.obj`) or that is an input (without `--force`) is refused before any work. The work is
//! [`rigel::pipeline::skin::skin`]; this prints its report (joints left without weight, by name) and what
//! it wrote, and with `--preview` renders the result.

use super::asset_args::check_output;
use super::render::check_png_output;
use super::CliResult;
use rigel::asset::{load, save, write_atomic, Content, ExportOptions};
use rigel::pipeline::skin::{skin, SkinOptions};
use rigel::render::preview::preview_png;
use rigel::rig::heat::HeatOptions;
use std::path::PathBuf;

/// Side of each view of `--preview`, pixels.
const PREVIEW_SIZE: u32 = 512;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh to skin (.glb, .gltf, .obj).
    mesh: PathBuf,
    /// Skeleton source: a RigNet .txt (with its OBJ beside it) or a rigged .glb/.gltf.
    #[arg(long)]
    skeleton: PathBuf,
    /// Output file (.glb, .gltf or RigNet .txt).
    #[arg(short, long)]
    output: PathBuf,
    /// Overwrite an input when the output is the same file.
    #[arg(long)]
    force: bool,
    /// Give weight to every joint, helpers included.
    #[arg(long)]
    all_joints: bool,
    /// Also write a rig preview PNG (front and side views, skin colours, joint names).
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Influences kept per vertex.
    #[arg(long, default_value_t = 4)]
    max_influences: usize,
}

pub fn run(args: Args) -> CliResult {
    check_output(&args.output, Content::Rig, &[&args.mesh, &args.skeleton], args.force)?;
    if let Some(preview) = &args.preview {
        check_png_output(preview)?;
    }
    let source = load(&args.skeleton).map_err(|e| format!("--skeleton input: {e}"))?;
    if source.skeleton.is_none() {
        return Err(format!("--skeleton input {} has no skeleton", args.skeleton.display()).into());
    }
    let mesh = load(&args.mesh).map_err(|e| format!("mesh input: {e}"))?;
    let heat = HeatOptions { max_influences: args.max_influences.clamp(1, 4), ..HeatOptions::default() };
    let (asset, report) = skin(&mesh, &source, &SkinOptions { all_joints: args.all_joints, heat })
        .map_err(|e| format!("mesh input {}: {e}", args.mesh.display()))?;
    if report.heat.unconverged > 0 {
        errln!(
            "warning: {} of {} joint solves stopped before the tolerance",
            report.heat.unconverged,
            report.heated.len()
        );
    }
    if report.heat.fallback_vertices > 0 {
        errln!("warning: {} vertices saw no bone and took the nearest one", report.heat.fallback_vertices);
    }
    let names: Vec<&str> =
        asset.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.name.as_str())).collect();
    for j in report.unweighted() {
        errln!("warning: joint {j} ({}) moves no vertex (no weight above {})", names[j], heat.min_weight);
    }
    save(&args.output, &asset, &ExportOptions { animate: false, ..ExportOptions::default() })?;
    errln!(
        "wrote {} ({} of {} heated joints weighted, {} clips)",
        args.output.display(),
        report.heated.len() - report.unweighted().len(),
        report.heated.len(),
        asset.animations.len()
    );
    if let Some(preview) = &args.preview {
        write_atomic(preview, &preview_png(&asset, PREVIEW_SIZE, true)?)?;
        errln!("wrote {}", preview.display());
    }
    Ok(())
}
