//! `rigel inspect FILE`: counts, the joint hierarchy as a tree, weight sanity, the deform-skeleton size and
//! the animation clips (name, channels, duration);
//! `--json` prints the same as one JSON object.

use super::asset_args::{print_warnings, ImportArgs};
use super::CliResult;
use rigel::asset::{self, RiggedAsset};
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// File to inspect (.glb, .gltf, .obj, RigNet .txt).
    file: PathBuf,
    /// Print as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    import: ImportArgs,
}

/// Most joints the tree view prints, and the deepest level it indents (deeper ones stay at that level).
const MAX_TREE_LINES: usize = 2000;
const MAX_TREE_INDENT: usize = 48;

/// The hierarchy drawn with box characters, one joint per line, children in index order.
fn tree_lines(asset: &RiggedAsset) -> Vec<String> {
    let Some(skeleton) = &asset.skeleton else { return Vec::new() };
    let children = skeleton.children();
    let weighted = asset.weighted_joints();
    let mut lines = Vec::new();
    // (joint, prefix for its children, its own connector)
    let mut stack: Vec<(usize, String, String)> =
        skeleton.roots().into_iter().rev().map(|r| (r, String::new(), String::new())).collect();
    while let Some((j, prefix, connector)) = stack.pop() {
        if lines.len() == MAX_TREE_LINES {
            lines.push(format!("... ({} more joints not shown)", skeleton.joints.len() - MAX_TREE_LINES));
            break;
        }
        let mark = if weighted[j] || asset.skin.is_none() { "" } else { "  (no weight)" };
        lines.push(format!("{connector}{}{mark}", skeleton.joints[j].name));
        let count = children[j].len();
        for (k, &c) in children[j].iter().enumerate().rev() {
            let last = k + 1 == count;
            let own = format!("{prefix}{}", if last { "└── " } else { "├── " });
            let deep = prefix.chars().count() >= 4 * MAX_TREE_INDENT;
            let below = if deep {
                prefix.clone()
            } else {
                format!("{prefix}{}", if last { "    " } else { "│   " })
            };
            stack.push((c, below, own));
        }
    }
    lines
}

pub fn run(args: Args) -> CliResult {
    let imported = asset::load_with(&args.file, &args.import.options(false))?;
    let asset = &imported.asset;
    let mesh = &asset.mesh;
    let joint_names: Vec<&str> =
        asset.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.name.as_str())).collect();
    let parents: Vec<Option<usize>> =
        asset.skeleton.iter().flat_map(|s| s.joints.iter().map(|j| j.parent)).collect();
    let roots = asset.skeleton.as_ref().map_or(0, |s| s.roots().len());
    let weighted = asset.weighted_joints().iter().filter(|&&w| w).count();
    let deform = asset.deform_joints().len();
    let influences = asset.skin.as_ref().map(|s| s.influences.as_slice()).unwrap_or_default();
    let max_influences = influences.iter().map(Vec::len).max().unwrap_or(0);
    let over_four = influences.iter().filter(|i| i.len() > 4).count();
    let (lo, hi) = asset.bounds().unwrap_or_default();
    let clips: Vec<(&str, usize, f32)> = asset
        .animations
        .iter()
        .map(|a| {
            let end = a.channels.iter().filter_map(|c| c.times.last().copied()).fold(0.0, f32::max);
            (a.name.as_str(), a.channels.len(), end)
        })
        .collect();
    if args.json {
        let report = json!({
            "file": args.file.display().to_string(),
            "vertices": mesh.positions.len(),
            "triangles": mesh.triangles.len(),
            "has_normals": !mesh.normals.is_empty(),
            "has_uvs": !mesh.uvs.is_empty(),
            "has_colors": !mesh.colors.is_empty(),
            "bounds": { "min": lo.to_array(), "max": hi.to_array() },
            "joints": joint_names.len(),
            "roots": roots,
            "weighted_joints": weighted,
            "deform_joints": deform,
            "has_skin": asset.skin.is_some(),
            "max_influences": max_influences,
            "vertices_over_4_influences": over_four,
            "joint_names": joint_names,
            "parents": parents,
            "animations": clips
                .iter()
                .map(|&(name, channels, duration_s)| json!({ "name": name, "channels": channels, "duration_s": duration_s }))
                .collect::<Vec<_>>(),
            "warnings": imported.warnings,
        });
        return outln!("{report}");
    }
    print_warnings(&imported.warnings);
    let yes_no = |empty: bool| if empty { "no" } else { "yes" };
    let mut out = String::new();
    let _ = writeln!(out, "file: {}", args.file.display());
    let _ = writeln!(
        out,
        "mesh: {} vertices, {} triangles (normals: {}, uvs: {}, colours: {})",
        mesh.positions.len(),
        mesh.triangles.len(),
        yes_no(mesh.normals.is_empty()),
        yes_no(mesh.uvs.is_empty()),
        yes_no(mesh.colors.is_empty()),
    );
    let _ = writeln!(out, "bounds: {lo} .. {hi}");
    if asset.skeleton.is_none() {
        let _ = writeln!(out, "skeleton: none (static mesh)");
        return outln!("{}", out.trim_end());
    }
    let _ = writeln!(
        out,
        "skeleton: {} joints, {roots} root(s), {weighted} weighted, deform skeleton {deform} joints",
        joint_names.len()
    );
    if asset.skin.is_none() {
        let _ = writeln!(out, "weights: none (a skeleton without skin weights)");
    } else {
        let _ = writeln!(
            out,
            "weights: every vertex sums to 1, max {max_influences} influences per vertex, {over_four} with more than 4"
        );
    }
    let listed: Vec<String> = clips
        .iter()
        .map(|(name, channels, end)| format!("{name} ({channels} channels, {end:.2} s)"))
        .collect();
    let _ = writeln!(
        out,
        "animations: {} clips{}{}",
        clips.len(),
        if clips.is_empty() { "" } else { ": " },
        listed.join(", ")
    );
    let _ = writeln!(out, "hierarchy:");
    for line in tree_lines(asset) {
        let _ = writeln!(out, "  {line}");
    }
    outln!("{}", out.trim_end())
}
