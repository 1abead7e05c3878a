//! The crate's one integration-test binary; each area of Rigel adds a module here.

mod assets;
mod bench;
mod cli;
mod engine;
mod flexicubes;
mod geometry;
mod rig;
mod sparse;
