//! The crate's one integration-test binary; each area of Rigel adds a module here.

mod assets;
mod cli;
mod geometry;
mod rig;
