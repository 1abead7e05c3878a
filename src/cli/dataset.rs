//! `rigel dataset build --input DIR... [--synth FAMILY:COUNT ...] [--poses N] --resolution 32|64 --out DIR
//! [--shard k/n]`: training records of the rig-aware autoencoder (`rigel::dataset`), with a progress bar
//! and a summary of what was written, kept, and failed (a failed source is listed, not fatal).

use super::CliResult;
use indicatif::{ProgressBar, ProgressStyle};
use rigel::dataset::build::{build_dataset, BuildOptions, SourceSpec};
use rigel::dataset::RecordConfig;
use rigel::features::GeometricBackbone;
use rigel::synth::Family;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Build (or bring up to date) a folder of records plus manifest.jsonl.
    Build(BuildArgs),
}

#[derive(clap::Args, Debug)]
struct BuildArgs {
    /// Folder of rigged .glb/.gltf files (its manifest.jsonl names and groups them); repeatable.
    #[arg(long)]
    input: Vec<PathBuf>,
    /// Synthetic creatures, FAMILY:COUNT (families of `rigel synth`); repeatable.
    #[arg(long)]
    synth: Vec<String>,
    /// Random-pose augmentations per source, besides the asset as given.
    #[arg(long, default_value_t = 0)]
    poses: usize,
    /// Voxel grid side: 64 (TRELLIS) or 32 (the tiny models).
    #[arg(long)]
    resolution: u32,
    /// Surface samples with ground-truth weights per record.
    #[arg(long, default_value_t = 2048)]
    samples: usize,
    /// Feature views per record.
    #[arg(long, default_value_t = 24)]
    views: u32,
    /// Render size of the feature views, pixels.
    #[arg(long, default_value_t = 256)]
    image_size: u32,
    /// Skeletons with more joints fail with a reason.
    #[arg(long, default_value_t = 96)]
    max_joints: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Build only shard k of n (k in 0..n): the sources whose index in id order is k modulo n.
    #[arg(long, value_parser = parse_shard, default_value = "0/1")]
    shard: (usize, usize),
    /// Output folder (created if missing).
    #[arg(long)]
    out: PathBuf,
}

/// `k/n` with `k < n` (shard `k` of `n`, 0-based), the `--shard` argument of every folder command.
pub fn parse_shard(text: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard takes k/n with k < n, got {text:?}");
    let (k, n) = text.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (k.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if k < n {
        Ok((k, n))
    } else {
        Err(bad())
    }
}

fn parse_synth(text: &str) -> Result<SourceSpec, String> {
    let bad = |why: &str| format!("--synth takes FAMILY:COUNT, got {text:?}: {why}");
    let (family, count) = text.split_once(':').ok_or_else(|| bad("no ':'"))?;
    let names: Vec<&str> = Family::ALL.iter().map(|f| f.name()).collect();
    let family =
        Family::from_name(family).ok_or_else(|| bad(&format!("families are {}", names.join(", "))))?;
    let count = count.parse().map_err(|_| bad("COUNT is not a number"))?;
    Ok(SourceSpec::Synth { family, count })
}

pub fn run(args: Args) -> CliResult {
    let Command::Build(args) = args.command;
    if ![32, 64].contains(&args.resolution) {
        return Err(format!("--resolution must be 32 or 64, got {}", args.resolution).into());
    }
    let mut sources: Vec<SourceSpec> = args.input.iter().cloned().map(SourceSpec::Folder).collect();
    for spec in &args.synth {
        sources.push(parse_synth(spec)?);
    }
    if sources.is_empty() {
        return Err("nothing to build: give --input DIR and/or --synth FAMILY:COUNT".into());
    }
    let config = RecordConfig {
        resolution: args.resolution,
        samples: args.samples,
        max_joints: args.max_joints,
        views: args.views,
        image_size: args.image_size,
        seed: args.seed,
        ..RecordConfig::default()
    };
    let options = BuildOptions { sources, poses: args.poses, config, out: args.out, shard: args.shard };
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} sources, {elapsed} elapsed, ETA {eta}")
            .expect("static template"),
    );
    let report = build_dataset(&options, &GeometricBackbone, "geometric", &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    outln!(
        "{} records written, {} up to date, {} sources failed; manifest {}",
        report.written,
        report.up_to_date,
        report.failures.len(),
        report.manifest.display()
    )?;
    if report.written > 0 {
        let per = |ms: f64| ms / report.written as f64;
        let l = &report.lift;
        outln!(
            "feature lifting per record (mean): prepare {:.1} ms, render {:.1} ms, backbone {:.1} ms, sample {:.1} ms",
            per(l.prepare_ms),
            per(l.render_ms),
            per(l.backbone_ms),
            per(l.sample_ms)
        )?;
    }
    for (source, reason) in &report.failures {
        errln!("failed: {source}: {reason}");
    }
    if report.written + report.up_to_date == 0 {
        return Err("no record could be built".into());
    }
    Ok(())
}
