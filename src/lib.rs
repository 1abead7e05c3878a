//! Rigel: a CPU engine that turns a mesh or a single image into an animation-ready 3D asset
//! (mesh, skeleton, skinning weights, named joints), after the Rigel3D paper and TRELLIS structured latents.
//!
//! Layers, bottom to top (a layer never imports one above it):
//! `rigel_kernels` -> tensor / autodiff / nn / optim / train -> sparse voxels, geometry, rig, assets -> models
//! -> pipelines. `fs` (committing files, reading file references), `rng` and `draw` sit below them all.
//! The `rigel` binary (`src/main.rs`, `src/cli/`) sits on top. Every `unsafe` block lives in `rigel_kernels`;
//! this crate forbids them.

#![forbid(unsafe_code)]

pub mod asset;
pub mod dataset;
pub mod draw;
pub mod features;
pub mod flexicubes;
pub mod fs;
pub mod geometry;
pub mod models;
pub mod nn;
pub mod optim;
pub mod pipeline;
pub mod render;
pub mod rig;
pub mod rng;
pub mod sparse;
pub mod synth;
pub mod tensor;
pub mod train;
