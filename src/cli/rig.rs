//! `rigel rig MESH --skeleton RIG -o OUT [--model PATH] [--preview PNG] [--json REPORT]`: learned skin-only
//! rigging (`rigel::pipeline::rig`): D_skin weights MESH's own vertices for RIG's skeleton (the mesh keeps
//! its geometry, materials and placement; the output gets RIG's whole skeleton and clips). `--model`
//! loads a model file made by `rigel train skin`; without it the model built into the binary runs. Mesh-only
//! rigging (no `--skeleton`) needs the skeleton decoder, which does not exist yet: the command says so.
//! `rigel rig DIR --skeleton RIG|SKELDIR -o OUTDIR [--shard k/n]` rigs a folder (see [`run_folder`]).

use super::asset_args::check_output;
use super::render::check_png_output;
use super::CliResult;
use indicatif::{ProgressBar, ProgressStyle};
use rigel::asset::{load, save, write_atomic, Content, ExportOptions, RiggedAsset};
use rigel::pipeline::rig::{skin_learned, RigModel};
use rigel::pipeline::skin::SkinReport;
use rigel::render::preview::preview_png;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The default model: D_skin trained by `rigel train skin` on the shared data (weights/MODEL_CARD.md).
const DEFAULT_MODEL: &[u8] = include_bytes!("../../weights/skin_decoder_tiny.safetensors");
/// Side of each view of `--preview`, pixels.
const PREVIEW_SIZE: u32 = 512;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh to rig (.glb, .gltf, .obj; a rig it already has is replaced), or a folder of them (then -o is a
    /// folder too).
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
    /// With a folder MESH: rig only shard k of n (k in 0..n), the meshes whose index in name order is k modulo n.
    #[arg(long, value_parser = super::dataset::parse_shard, default_value = "0/1")]
    shard: (usize, usize),
}

pub fn run(args: Args) -> CliResult {
    let Some(skeleton_path) = &args.skeleton else {
        return Err("mesh-only rigging (a skeleton predicted from the mesh) needs the skeleton decoder, which \
                    Rigel does not have yet; give --skeleton RIG for learned skin weights, or use `rigel skin`"
            .into());
    };
    let (k, n) = args.shard;
    if args.mesh.is_dir() {
        return run_folder(&args, skeleton_path);
    }
    if (k, n) != (0, 1) {
        return Err("--shard splits a folder of meshes; MESH is a single file".into());
    }
    check_output(&args.output, Content::Rig, &[&args.mesh, skeleton_path], args.force)?;
    if let Some(preview) = &args.preview {
        check_png_output(preview)?;
    }
    let start = Instant::now();
    let model = load_model(&args)?;
    let load_model_ms = ms_since(start);
    let done = rig_one(&args.mesh, skeleton_path, &args.output, &model, args.all_joints)?;
    let (asset, report) = (&done.asset, &done.report);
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
        write_atomic(preview, &preview_png(asset, PREVIEW_SIZE, true)?)?;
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
            "phases_ms": { "load_model": load_model_ms, "load": done.load_ms, "rig": done.rig_ms, "save": done.save_ms },
            "total_ms": ms_since(start),
        });
        write_atomic(json, serde_json::to_string_pretty(&value)?.as_bytes())?;
    }
    Ok(())
}

fn load_model(args: &Args) -> Result<RigModel, Box<dyn std::error::Error>> {
    Ok(match &args.model {
        Some(path) => RigModel::load(path)?,
        None => RigModel::from_bytes(DEFAULT_MODEL, Path::new("<built-in model>"))?,
    })
}

/// One rigged mesh and the time its phases took.
struct Rigged {
    asset: RiggedAsset,
    report: SkinReport,
    load_ms: f64,
    rig_ms: f64,
    save_ms: f64,
}

/// Loads `mesh` and the skeleton source, weights the mesh, writes `output`.
fn rig_one(
    mesh: &Path,
    skeleton: &Path,
    output: &Path,
    model: &RigModel,
    all_joints: bool,
) -> Result<Rigged, Box<dyn std::error::Error>> {
    let t = Instant::now();
    let source = load(skeleton).map_err(|e| format!("--skeleton input: {e}"))?;
    if source.skeleton.is_none() {
        return Err(format!("--skeleton input {} has no skeleton", skeleton.display()).into());
    }
    let mesh_asset = load(mesh).map_err(|e| format!("mesh input: {e}"))?;
    let load_ms = ms_since(t);
    let t = Instant::now();
    let (asset, report) = skin_learned(&mesh_asset, &source, model, all_joints)
        .map_err(|e| format!("mesh input {}: {e}", mesh.display()))?;
    let rig_ms = ms_since(t);
    let t = Instant::now();
    save(output, &asset, &ExportOptions::default())?;
    Ok(Rigged { asset, report, load_ms, rig_ms, save_ms: ms_since(t) })
}

/// Folder mode: every `.glb` / `.gltf` / `.obj` directly in MESH (sorted by name; shard `k` of `n` takes
/// those whose index is `k` modulo `n`) rigged to `OUTDIR/<stem>.glb`, each as the single-file command would
/// (the same bytes). `--skeleton` is one skeleton for all, or a folder holding one per mesh by stem. An
/// output already there is finished (outputs are written atomically) and skipped. Failures do not stop
/// the others; they are listed in `OUTDIR/failures.json` (`failures.K-of-N.json` for a shard) and make the
/// exit status non-zero.
fn run_folder(args: &Args, skeleton: &Path) -> CliResult {
    let (k, n) = args.shard;
    if args.preview.is_some() || args.json.is_some() {
        return Err("--preview and --json are for one mesh; a folder run writes OUTDIR/failures.json".into());
    }
    let mut meshes: Vec<PathBuf> = std::fs::read_dir(&args.mesh)
        .map_err(|e| format!("{}: {e}", args.mesh.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file() && matches!(p.extension().and_then(|e| e.to_str()), Some("glb" | "gltf" | "obj"))
        })
        .collect();
    meshes.sort();
    if meshes.is_empty() {
        return Err(format!("{}: no .glb, .gltf or .obj file to rig", args.mesh.display()).into());
    }
    std::fs::create_dir_all(&args.output).map_err(|e| format!("{}: {e}", args.output.display()))?;
    let model = load_model(args)?;
    let mine: Vec<&PathBuf> = meshes.iter().enumerate().filter(|(i, _)| i % n == k).map(|(_, m)| m).collect();
    let bar = ProgressBar::new(mine.len() as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} meshes, {elapsed} elapsed, ETA {eta}")
            .expect("static template"),
    );
    let (mut written, mut skipped, mut failures) = (0, 0, Vec::new());
    for mesh in mine {
        let stem = mesh.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let output = args.output.join(format!("{stem}.glb"));
        if output.exists() {
            skipped += 1;
        } else {
            match skeleton_for(skeleton, &stem)
                .and_then(|s| rig_one(mesh, &s, &output, &model, args.all_joints))
            {
                Ok(_) => written += 1,
                Err(e) => failures.push(serde_json::json!({ "mesh": mesh, "error": e.to_string() })),
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let suffix = if n == 1 { String::new() } else { format!(".{k}-of-{n}") };
    let report = args.output.join(format!("failures{suffix}.json"));
    write_atomic(&report, serde_json::to_string_pretty(&failures)?.as_bytes())?;
    outln!(
        "{written} rigged, {skipped} already there, {} failed (listed in {})",
        failures.len(),
        report.display()
    )?;
    for failure in &failures {
        errln!(
            "failed: {}: {}",
            failure["mesh"].as_str().unwrap_or(""),
            failure["error"].as_str().unwrap_or("")
        );
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(format!("{} of the meshes failed", failures.len()).into())
    }
}

/// The skeleton source of mesh `stem`: `skeleton` itself, or its `<stem>.glb` / `.gltf` / `_rig.txt` when it
/// is a folder.
fn skeleton_for(skeleton: &Path, stem: &str) -> Result<PathBuf, Box<dyn std::error::Error>> {
    if !skeleton.is_dir() {
        return Ok(skeleton.to_path_buf());
    }
    [format!("{stem}.glb"), format!("{stem}.gltf"), format!("{stem}_rig.txt")]
        .into_iter()
        .map(|name| skeleton.join(name))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            format!("no skeleton for {stem} in {} (.glb, .gltf or _rig.txt)", skeleton.display()).into()
        })
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
