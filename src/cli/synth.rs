//! `rigel synth --family F --count N --seed S -o DIR`: procedural rigged creatures (`rigel::synth`) as GLBs
//! plus `manifest.jsonl` (one row per file: path, family, category, seed, pose, joints, vertices,
//! triangles). The same arguments give the same bytes. Every file is written atomically; the manifest last.

use super::CliResult;
use indicatif::ProgressBar;
use rayon::prelude::*;
use rigel::asset::{save, write_atomic, ExportOptions};
use rigel::synth::{generate, sample_seed, Family, SynthOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Family: humanoid, quadruped, bird, fish, snake, insect, tentacled, multi_armed, machine, or all.
    #[arg(long, default_value = "all")]
    family: String,
    /// Creatures per family.
    #[arg(long, default_value_t = 1)]
    count: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Marching-cubes cells along the longest side.
    #[arg(long, default_value_t = 64)]
    resolution: usize,
    /// Output directory (created if missing).
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args) -> CliResult {
    let families: Vec<Family> = if args.family == "all" {
        Family::ALL.to_vec()
    } else {
        let names: Vec<&str> = Family::ALL.iter().map(|f| f.name()).collect();
        vec![Family::from_name(&args.family).ok_or_else(|| {
            format!("unknown family {:?}; expected one of {} or all", args.family, names.join(", "))
        })?]
    };
    if !(8..=256).contains(&args.resolution) {
        return Err(format!("--resolution must be in 8..=256, got {}", args.resolution).into());
    }
    std::fs::create_dir_all(&args.output)
        .map_err(|e| format!("cannot create {}: {e}", args.output.display()))?;
    let jobs: Vec<(Family, usize)> =
        families.iter().flat_map(|&f| (0..args.count).map(move |i| (f, i))).collect();
    let progress = ProgressBar::new(jobs.len() as u64);
    let options = SynthOptions { resolution: args.resolution };
    let rows: Vec<Result<String, String>> = jobs
        .par_iter()
        .map(|&(family, index)| {
            let seed = sample_seed(args.seed, family, index as u64);
            let creature =
                generate(family, seed, &options).map_err(|e| format!("{} {index}: {e}", family.name()))?;
            let name = format!("{}_{:05}.glb", family.name(), index);
            save(args.output.join(&name), &creature.asset, &ExportOptions::default())
                .map_err(|e| e.to_string())?;
            let skeleton = creature.asset.skeleton.as_ref().map_or(0, |s| s.joints.len());
            progress.inc(1);
            Ok(serde_json::json!({
                "path": name,
                "family": family.name(),
                "category": family.name(),
                "seed": seed,
                "pose": creature.pose,
                "joints": skeleton,
                "verts": creature.asset.mesh.positions.len(),
                "tris": creature.asset.mesh.triangles.len(),
                "generator": "rigel synth",
            })
            .to_string())
        })
        .collect();
    progress.finish_and_clear();
    let mut manifest = String::new();
    for row in rows {
        manifest.push_str(&row?);
        manifest.push('\n');
    }
    write_atomic(&args.output.join("manifest.jsonl"), manifest.as_bytes())?;
    Ok(())
}
