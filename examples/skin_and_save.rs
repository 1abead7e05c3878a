//! Load a mesh and a skeleton, bind the mesh to the skeleton with bone-heat weights, save a rigged GLB.
//!
//! ```sh
//! cargo run --release --example skin_and_save -- MESH SKELETON OUT.glb
//! cargo run --release --example skin_and_save      # makes its own inputs in a temporary folder
//! ```
//!
//! Without arguments the inputs are a procedural quadruped from `rigel::synth`: its bare mesh as an OBJ
//! and its rig as a GLB.

use rigel::asset::{self, ExportOptions, RiggedAsset};
use rigel::pipeline::skin::{skin, SkinOptions};
use rigel::synth::{generate, Family, SynthOptions};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let (mesh_path, skeleton_path, out) = match args.as_slice() {
        [mesh, skeleton, out] => (mesh.clone(), skeleton.clone(), out.clone()),
        [] => {
            let dir = std::env::temp_dir().join(format!("rigel-skin-example-{}", std::process::id()));
            std::fs::create_dir_all(&dir)?;
            let creature = generate(Family::Quadruped, 1, &SynthOptions { resolution: 32 })?.asset;
            let (mesh, skeleton) = (dir.join("mesh.obj"), dir.join("skeleton.glb"));
            asset::save(&mesh, &RiggedAsset::from_mesh(creature.mesh.clone()), &ExportOptions::default())?;
            asset::save(&skeleton, &creature, &ExportOptions::default())?;
            (mesh, skeleton, dir.join("skinned.glb"))
        }
        _ => return Err("usage: skin_and_save [MESH SKELETON OUT.glb]".into()),
    };
    let load = |path: &PathBuf| asset::load(path).map_err(|e| format!("{}: {e}", path.display()));
    let (mesh, skeleton) = (load(&mesh_path)?, load(&skeleton_path)?);
    let (skinned, report) = skin(&mesh, &skeleton, &SkinOptions::default())?;
    let names: Vec<&str> =
        skinned.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.name.as_str())).collect();
    for j in report.unweighted() {
        eprintln!("joint {} moves no vertex", names[j]);
    }
    asset::save(&out, &skinned, &ExportOptions::default()).map_err(|e| format!("{}: {e}", out.display()))?;
    println!(
        "wrote {} ({} of {} joints weighted)",
        out.display(),
        report.heated.len() - report.unweighted().len(),
        report.heated.len()
    );
    Ok(())
}
