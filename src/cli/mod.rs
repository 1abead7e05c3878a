//! Command-line front end: one module per subcommand, each with an `Args` struct and a `run` function.
//! Errors are printed as `error: ...` and give exit code 1; output files are written atomically. Terminal
//! output goes through [`output`]'s `outln!` / `errln!`: a closed stdout ends a command normally.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[macro_use]
mod output;
mod asset_args;
mod bench;
mod convert;
mod dataset;
mod eval;
mod info;
mod inspect;
mod label;
mod pose;
mod render;
mod rig;
mod skin;
mod synth;
mod train;

/// Turns a mesh or an image into an animation-ready rigged 3D asset, on the CPU.
#[derive(Parser, Debug)]
#[command(name = "rigel", version, about)]
struct Cli {
    /// Worker threads for parallel kernels (default: all cores). Results do not depend on it.
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print the version, the instruction set in use and the thread count.
    Info(info::Args),
    /// Time a kernel (gemm, attention, gathered-gemm, ...) on representative shapes: median and GFLOP/s.
    Bench(bench::Args),
    /// Rig a mesh with the learned model (today: skin weights for a given skeleton).
    Rig(rig::Args),
    /// Bind a mesh to a skeleton with bone-heat skinning weights (skin-only mode).
    Skin(skin::Args),
    /// Compare predicted rigs with reference rigs (skeleton, skinning and mesh metrics).
    Eval(eval::Args),
    /// Generate procedural rigged creatures (GLB + manifest.jsonl) for training.
    Synth(synth::Args),
    /// Print counts, the joint hierarchy, weight sanity and the deform-skeleton size of an asset file.
    Inspect(inspect::Args),
    /// Convert between .glb, .gltf, .obj and RigNet .txt through Rigel's data model.
    Convert(convert::Args),
    /// Render a preview PNG: front and side views, skin-weight colours, skeleton on top.
    Render(render::Args),
    /// Rename a rig's joints to a bone-name vocabulary (rule-based labeler): mixamo, ue4, ue5, unity, vrm, smpl.
    Label(label::Args),
    /// Pose a rigged asset (preset or random) and write the posed asset.
    Pose(pose::Args),
    /// Build training records of the rig-aware autoencoder from rigged assets and synthetic creatures.
    Dataset(dataset::Args),
    /// Train a model on a dataset folder (checkpoints, resume, validation, loss curve).
    Train(train::Args),
}

/// Error type of every subcommand: a message for the user.
pub type CliResult = Result<(), Box<dyn std::error::Error>>;

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(threads) = cli.threads {
        if let Err(err) = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build_global() {
            errln!("error: cannot set up {threads} threads: {err}");
            return ExitCode::FAILURE;
        }
    }
    let result = match cli.command {
        Command::Info(args) => info::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Rig(args) => rig::run(args),
        Command::Skin(args) => skin::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Synth(args) => synth::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Convert(args) => convert::run(args),
        Command::Render(args) => render::run(args),
        Command::Label(args) => label::run(args),
        Command::Pose(args) => pose::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::Train(args) => train::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if err.is::<output::StdoutClosed>() => ExitCode::SUCCESS,
        Err(err) => {
            errln!("error: {err}");
            ExitCode::FAILURE
        }
    }
}
