//! Rigel: a CPU engine that turns a mesh or a single image into an animation-ready 3D asset
//! (mesh, skeleton, skinning weights, named joints), after the Rigel3D paper and TRELLIS structured latents.
//!
//! Layers, bottom to top (a layer never imports one above it):
//! `rigel_kernels` -> tensor / autodiff / nn -> sparse voxels, geometry, rig, assets -> models -> pipelines.
//! The `rigel` binary (`src/main.rs`, `src/cli/`) sits on top.

pub mod asset;
pub mod flexicubes;
pub mod geometry;
pub mod models;
pub mod nn;
pub mod optim;
pub mod render;
pub mod rig;
pub mod rng;
pub mod sparse;
pub mod synth;
pub mod tensor;
