//! `rigel train skin --data DIR --steps N --out RUN [--resume]`: trains D_skin
//! (`rigel::models::skin_decoder`) on the train split of a dataset folder (`rigel dataset build`),
//! validating on its val split; the test split is never read. The run folder gets the trainer's
//! checkpoint, `metrics.jsonl` and `loss.png`, the model's `config.json`, and at the end
//! `skin_decoder.safetensors` (the model file of `rigel rig --model`: f16 weights with both configs). A run folder with a checkpoint resumes
//! bit-identically; Ctrl-C checkpoints and stops.

use super::CliResult;
use rigel::dataset::build::read_manifests;
use rigel::dataset::{Record, Split};
use rigel::models::skin_decoder::train::{SkinExample, SkinTask};
use rigel::models::skin_decoder::{SkinDecoder, SkinDecoderConfig};
use rigel::nn::io::StorageDtype;
use rigel::nn::{Module, VarBuilder};
use rigel::optim::{AdamW, AdamWConfig, CosineSchedule, GroupRule, ParamGroups};
use rigel::pipeline::rig::RigModel;
use rigel::train::{Outcome, TrainConfig, Trainer};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    model: Model,
}

#[derive(clap::Subcommand, Debug)]
enum Model {
    /// The skinning decoder D_skin (skin-only mode: weights for a given skeleton).
    Skin(SkinArgs),
}

#[derive(clap::Args, Debug)]
struct SkinArgs {
    /// Dataset folder made by `rigel dataset build`.
    #[arg(long)]
    data: PathBuf,
    /// Run folder (checkpoint, logs, weights); resumes when it holds a checkpoint.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 4000)]
    steps: u64,
    /// Assets per step.
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// Surface samples per asset per step.
    #[arg(long, default_value_t = 512)]
    points: usize,
    #[arg(long, default_value_t = 2e-3)]
    lr: f32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Validation every this many steps.
    #[arg(long, default_value_t = 250)]
    validate_every: u64,
}

pub fn run(args: Args) -> CliResult {
    let Model::Skin(args) = args.model;
    let rows = read_manifests(&args.data)?;
    let (mut train, mut val) = (Vec::new(), Vec::new());
    let mut feature_width = None;
    let mut record_config = None;
    for row in &rows {
        let split: Split = serde_json::from_value(row["split"].clone())?;
        if split == Split::Test {
            continue;
        }
        let path = args.data.join(row["record"].as_str().ok_or("a manifest row without `record`")?);
        let record = Record::load(&path)?;
        feature_width.get_or_insert(record.feature_width);
        // The same config gives the same feature width; the model is trained for one config.
        if *record_config.get_or_insert(record.config) != record.config {
            return Err(format!("{}: built with another config than the others", path.display()).into());
        }
        let example = SkinExample::from_record(&record).map_err(|e| format!("{}: {e}", path.display()))?;
        match split {
            Split::Train => train.push(example),
            _ => val.push(example),
        }
    }
    let feature_width = feature_width.ok_or("the dataset has no train or val records")?;
    errln!("{} train and {} val records from {}", train.len(), val.len(), args.data.display());
    let config = SkinDecoderConfig::tiny(feature_width);
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    rigel::fs::write_atomic(
        &args.out.join("config.json"),
        serde_json::to_string_pretty(&config)?.as_bytes(),
    )?;
    let vb = VarBuilder::seeded(args.seed);
    let task = SkinTask { model: SkinDecoder::new(&vb, config)?, points_per_step: args.points };
    let params = vb.params();
    let groups = ParamGroups::new(params.named_params(), &[GroupRule::no_decay()])?;
    let warmup = (args.steps / 20).max(1);
    let train_config = TrainConfig {
        seed: args.seed,
        steps: args.steps,
        batch_size: args.batch,
        schedule: CosineSchedule { base_lr: args.lr, min_lr: args.lr / 20.0, warmup, total: args.steps },
        validate_every: (!val.is_empty()).then_some(args.validate_every),
        checkpoint_every: Some(args.validate_every),
        ..TrainConfig::default()
    };
    let optimizer = AdamW::new(AdamWConfig { weight_decay: 0.01, ..AdamWConfig::default() });
    let mut trainer = Trainer::start(train_config, &args.out, groups, optimizer)?;
    let val: Option<&[Arc<SkinExample>]> = (!val.is_empty()).then_some(&val[..]);
    let outcome = trainer.fit(&task, &train[..], val)?;
    if outcome == Outcome::Finished {
        let weights = args.out.join("skin_decoder.safetensors");
        RigModel::new(task.model, params, record_config.expect("records were read"))
            .save(&weights, StorageDtype::F16)?;
        outln!("wrote {}", weights.display())?;
    } else {
        outln!("stopped ({outcome:?}); run the same command again to resume")?;
    }
    Ok(())
}
