//! The crate's one integration-test binary; each area of Rigel adds a module here.

mod animation;
mod assets;
mod bench;
mod cli;
mod dataset;
mod engine;
mod flexicubes;
mod geometry;
mod label;
mod motion;
mod rig;
mod sparse;
mod train;

/// The shared rigged data: `../shared` beside the repository (CI), or two levels up from a worktree.
pub fn rigged_data_dir() -> std::path::PathBuf {
    let beside = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/rigged"));
    let above = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/rigged"));
    if beside.is_dir() { beside } else { above }.to_path_buf()
}
