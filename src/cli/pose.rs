//! `rigel pose`: deforms a rigged asset by a preset or seeded random pose (forward kinematics + linear
//! blend skinning) and writes the posed asset, rig included, in the format of the output extension.

use super::asset_args::{check_output, print_warnings, warn_if_rig_dropped, ImportArgs};
use super::CliResult;
use rigel::asset::{self, Content, ExportOptions, RiggedAsset};
use rigel::geometry::pose::{pose_asset, Pose};
use std::path::PathBuf;

/// Swing preset amplitude per joint, radians.
const SWING_RADIANS: f32 = 0.35;
/// Largest angle of a random pose per joint, radians.
const RANDOM_MAX_RADIANS: f32 = 0.6;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PosePreset {
    /// The rest pose (no change).
    Rest,
    /// Every non-root joint swung by 0.35 rad across its bone, alternating by depth.
    Swing,
    /// Seeded random rotations of up to 0.6 rad per non-root joint.
    Random,
}

/// Pose selection shared by `rigel pose` and `rigel render`.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct PoseArgs {
    /// Deform the rig first.
    #[arg(long, value_enum)]
    pub pose: Option<PosePreset>,
    /// Seed of the random pose.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl PoseArgs {
    /// The asset in the requested pose (unchanged without `--pose`). Errors if a pose is asked of
    /// an asset without skeleton and skin.
    pub fn apply(&self, asset: RiggedAsset) -> Result<RiggedAsset, Box<dyn std::error::Error>> {
        let Some(preset) = self.pose else { return Ok(asset) };
        let Some(skeleton) = &asset.skeleton else {
            return Err("--pose needs a rigged asset (it has no skeleton)".into());
        };
        if asset.skin.is_none() {
            return Err("--pose needs a rigged asset (it has no skin weights)".into());
        }
        let pose = match preset {
            PosePreset::Rest => Pose::identity(skeleton.joints.len()),
            PosePreset::Swing => Pose::swing(skeleton, SWING_RADIANS)?,
            PosePreset::Random => Pose::random(skeleton, self.seed, RANDOM_MAX_RADIANS),
        };
        Ok(pose_asset(&asset, &pose)?)
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Rigged input (.glb, .gltf, or RigNet .txt with its .obj).
    file: PathBuf,
    /// Output file (.glb, .gltf, .obj or RigNet .txt).
    #[arg(short, long)]
    output: PathBuf,
    /// Keep only the deform skeleton (drop helper joints without skin weight).
    #[arg(long)]
    deform: bool,
    /// Pose to apply (default: swing).
    #[command(flatten)]
    pose: PoseArgs,
    /// Overwrite the input when the output is the same file.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    import: ImportArgs,
}

pub fn run(args: Args) -> CliResult {
    let mut pose = args.pose;
    pose.pose.get_or_insert(PosePreset::Swing);
    let format = check_output(&args.output, Content::Mesh, &[&args.file], args.force)?;
    let imported = asset::load_with(&args.file, &args.import.options(args.deform))?;
    print_warnings(&imported.warnings);
    warn_if_rig_dropped(&args.output, format, &imported.asset);
    let asset = pose.apply(imported.asset).map_err(|e| format!("{}: {e}", args.file.display()))?;
    asset::save(&args.output, &asset, &ExportOptions::default())?;
    Ok(())
}
