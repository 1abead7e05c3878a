//! `rigel skin MESH --skeleton SKEL -o OUT`: skin-only mode. Binds MESH to the skeleton of SKEL (a RigNet
//! `.txt` or any rigged glTF/GLB; its skin weights are not used as weights) with bone-heat weights, and
//! writes the rigged asset atomically.
//!
//! When SKEL carries a skin, only its deform skeleton (joints that carry weight, and the joints connecting
//! them) receives weight, so helper joints (IK targets, prop sockets) stay unweighted; `--all-joints` heats
//! every joint. The output keeps SKEL's whole skeleton. An output that cannot hold a skin (`.obj`) or that is
//! an input (without `--force`) is refused before any work.

use super::asset_args::check_output;
use super::CliResult;
use rigel::asset::{load, save, Content, ExportOptions, Influence, Skin};
use rigel::geometry::Bvh;
use rigel::rig::heat::{bone_heat, HeatOptions};
use std::path::PathBuf;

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
    /// Influences kept per vertex.
    #[arg(long, default_value_t = 4)]
    max_influences: usize,
}

pub fn run(args: Args) -> CliResult {
    check_output(&args.output, Content::Rig, &[&args.mesh, &args.skeleton], args.force)?;
    let source = load(&args.skeleton).map_err(|e| format!("--skeleton input: {e}"))?;
    let Some(skeleton) = source.skeleton.clone() else {
        return Err(format!("--skeleton input {} has no skeleton", args.skeleton.display()).into());
    };
    let (heated, kept) = if args.all_joints || source.skin.is_none() {
        (skeleton.clone(), (0..skeleton.joints.len()).collect::<Vec<_>>())
    } else {
        let deform = source.deform_skeleton();
        (deform.skeleton.unwrap_or_default(), source.deform_joints())
    };
    let mut asset = load(&args.mesh).map_err(|e| format!("mesh input: {e}"))?;
    let mesh_error = |e: &dyn std::fmt::Display| format!("mesh input {}: {e}", args.mesh.display());
    let bvh = Bvh::build(&asset.mesh.positions, &asset.mesh.triangles).map_err(|e| mesh_error(&e))?;
    let options = HeatOptions { max_influences: args.max_influences.clamp(1, 4), ..HeatOptions::default() };
    let (skin, report) = bone_heat(&asset.mesh, &heated, &bvh, &options).map_err(|e| mesh_error(&e))?;
    if report.unconverged > 0 {
        errln!("warning: {} of {} joint solves stopped before the tolerance", report.unconverged, kept.len());
    }
    if report.fallback_vertices > 0 {
        errln!("warning: {} vertices saw no bone and took the nearest one", report.fallback_vertices);
    }
    let influences = skin
        .influences
        .into_iter()
        .map(|row| row.into_iter().map(|i| Influence { joint: kept[i.joint as usize] as u32, ..i }).collect())
        .collect();
    asset.skeleton = Some(skeleton);
    asset.skin = Some(Skin { influences });
    save(&args.output, &asset, &ExportOptions { animate: false, ..ExportOptions::default() })?;
    Ok(())
}
