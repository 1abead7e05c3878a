//! `rigel label RIG -o OUT [--vocab mixamo|ue4|ue5|unity|vrm|smpl] [--json REPORT] [--force]`: renames RIG's
//! joints to a fixed vocabulary with the rule-based labeler (`rigel::rig::labels`): each raw name is cleaned
//! (Rigel3D §9), matched to canonical joints by its tokens, and the joints are assigned one-to-one to the
//! vocabulary's names; joints without a match keep their cleaned name, made unique. Only names change: mesh,
//! skin, skeleton and clips are written back as they were read. Prints `raw -> cleaned -> name` per joint.
//!
//! The learned open-vocabulary labeler (Rigel3D §8: a MiniLM text encoder, InfoNCE) and `--query` are not
//! built yet. Nothing is written when the input has no skeleton, when OUT cannot hold the rig (or the
//! input's clips), or when OUT is RIG (unless `--force`).

use super::asset_args::check_output;
use super::CliResult;
use rigel::asset::{load, save, write_atomic, Content, ExportOptions};
use rigel::rig::labels::relabel;
use rigel::rig::vocab::Vocabulary;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "This is the rule-based labeler (name clean-up, token matching, one-to-one assignment). \
                        The learned open-vocabulary labeler (MiniLM text encoder, InfoNCE) and --query are \
                        not built yet."
)]
pub struct Args {
    /// Rigged input (.glb, .gltf or RigNet .txt).
    rig: PathBuf,
    /// Output file (.glb, .gltf or RigNet .txt); only joint names differ from the input.
    #[arg(short, long)]
    output: PathBuf,
    /// Target vocabulary: mixamo, ue4, ue5, unity, vrm or smpl.
    #[arg(long, default_value = "mixamo")]
    vocab: Vocabulary,
    /// Write the mapping as JSON (raw, cleaned, informative, canonical joint, new name per joint).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Overwrite the input when the output is the same file.
    #[arg(long)]
    force: bool,
}

pub fn run(args: Args) -> CliResult {
    check_output(&args.output, Content::Rig, &[&args.rig], args.force)?;
    let mut asset = load(&args.rig)?;
    if !asset.animations.is_empty() {
        check_output(&args.output, Content::Animation, &[&args.rig], args.force)?;
    }
    let Some(skeleton) = asset.skeleton.as_mut() else {
        return Err(format!("{} has no skeleton to label", args.rig.display()).into());
    };
    let labels = relabel(skeleton, args.vocab);
    for (joint, label) in skeleton.joints.iter_mut().zip(&labels) {
        joint.name.clone_from(&label.name);
    }
    save(&args.output, &asset, &ExportOptions::default())?;
    let matched = labels.iter().filter(|l| l.matched()).count();
    for label in &labels {
        let target = if label.matched() { label.name.as_str() } else { "(unmatched)" };
        outln!("{} -> {} -> {target}", label.raw, label.cleaned)?;
    }
    errln!(
        "wrote {} ({matched} of {} joints named from {}, the others keep their cleaned names)",
        args.output.display(),
        labels.len(),
        args.vocab
    );
    if let Some(json) = &args.json {
        let value = serde_json::json!({
            "input": args.rig,
            "output": args.output,
            "vocabulary": args.vocab.id(),
            "joints": labels.len(),
            "matched": matched,
            "labels": labels,
        });
        write_atomic(json, serde_json::to_string_pretty(&value)?.as_bytes())?;
    }
    Ok(())
}
