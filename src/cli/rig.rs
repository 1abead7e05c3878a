//! `rigel rig MESH --skeleton RIG -o OUT [--model PATH] [--preview PNG] [--json REPORT]`: learned skin-only
//! rigging (`rigel::pipeline::rig`): D_skin weights MESH's own vertices for RIG's skeleton (the mesh keeps
//! its geometry, materials and placement; the output gets RIG's whole skeleton and clips). `--model`
//! loads a model file made by `rigel train skin`; without it the model built into the binary runs. Mesh-only
//! rigging (no `--skeleton`) needs the skeleton decoder, which does not exist yet: the command says so.

use super::asset_args::check_output;
use super::render::check_png_output;
use super::CliResult;
use rigel::asset::{load, save, write_atomic, Content, ExportOptions};
use rigel::pipeline::rig::{skin_learned, RigModel};
use rigel::render::preview::preview_png;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The default model: D_skin trained by `rigel train skin` on the shared data (weights/MODEL_CARD.md).
const DEFAULT_MODEL: &[u8] = include_bytes!("../../weights/skin_decoder_tiny.safetensors");
/// Side of each view of `--preview`, pixels.
const PREVIEW_SIZE: u32 = 512;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh to rig (.glb, .gltf, .obj; a rig it already has is replaced).
    mesh: PathBuf,
    /// Skeleton to weight the mesh for: a rigged .glb/.gltf or a RigNet .txt.
    #[arg(long)]
    skeleton: Option<PathBuf>,
    /// Output file (.glb, .gltf or RigNet .txt).
    #[arg(short, long)]
    output: PathBuf,
    /// A model file from `rigel train skin` instead of the built-in one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Give weight to every joint, helpers included, not only the deform skeleton.
    #[arg(long)]
    all_joints: bool,
    /// Also write a rig preview PNG.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Write a JSON report (phases in ms, joints, vertices per joint).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Overwrite an input when the output is the same file.
    #[arg(long)]
    force: bool,
}

pub fn run(args: Args) -> CliResult {
    let Some(skeleton_path) = &args.skeleton else {
        return Err("mesh-only rigging (a skeleton predicted from the mesh) needs the skeleton decoder, which \
                    Rigel does not have yet; give --skeleton RIG for learned skin weights, or use `rigel skin`"
            .into());
    };
    check_output(&args.output, Content::Rig, &[&args.mesh, skeleton_path], args.force)?;
    if let Some(preview) = &args.preview {
        check_png_output(preview)?;
    }
    let start = Instant::now();
    let model = match &args.model {
        Some(path) => RigModel::load(path)?,
        None => RigModel::from_bytes(DEFAULT_MODEL, Path::new("<built-in model>"))?,
    };
    let load_model_ms = ms_since(start);
    let t = Instant::now();
    let source = load(skeleton_path).map_err(|e| format!("--skeleton input: {e}"))?;
    if source.skeleton.is_none() {
        return Err(format!("--skeleton input {} has no skeleton", skeleton_path.display()).into());
    }
    let mesh = load(&args.mesh).map_err(|e| format!("mesh input: {e}"))?;
    let load_ms = ms_since(t);
    let t = Instant::now();
    let (asset, report) = skin_learned(&mesh, &source, &model, args.all_joints)
        .map_err(|e| format!("mesh input {}: {e}", args.mesh.display()))?;
    let rig_ms = ms_since(t);
    let t = Instant::now();
    save(&args.output, &asset, &ExportOptions::default())?;
    let save_ms = ms_since(t);
    let names: Vec<&str> =
        asset.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.name.as_str())).collect();
    for j in report.unweighted() {
        errln!("warning: joint {j} ({}) moves no vertex", names[j]);
    }
    errln!(
        "wrote {} ({} of {} joints weighted, {} vertices, {:.0} ms)",
        args.output.display(),
        report.heated.len() - report.unweighted().len(),
        report.heated.len(),
        asset.mesh.positions.len(),
        ms_since(start)
    );
    if let Some(preview) = &args.preview {
        write_atomic(preview, &preview_png(&asset, PREVIEW_SIZE, true)?)?;
        errln!("wrote {}", preview.display());
    }
    if let Some(json) = &args.json {
        let per_joint: Vec<serde_json::Value> = report
            .heated
            .iter()
            .map(|&j| serde_json::json!({ "joint": names[j], "vertices": report.vertices_per_joint[j] }))
            .collect();
        let value = serde_json::json!({
            "output": args.output,
            "vertices": asset.mesh.positions.len(),
            "triangles": asset.mesh.triangles.len(),
            "joints": names.len(),
            "weighted_joints": per_joint,
            "phases_ms": { "load_model": load_model_ms, "load": load_ms, "rig": rig_ms, "save": save_ms },
            "total_ms": ms_since(start),
        });
        write_atomic(json, serde_json::to_string_pretty(&value)?.as_bytes())?;
    }
    Ok(())
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
