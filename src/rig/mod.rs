//! The rig side of Rigel: the skeleton tokenizer the autoregressive decoder is trained on, the rig metrics
//! training and `rigel eval` report (also skinning under the reference's own clips, [`motion`]), bone-heat
//! skinning (the classical baseline and skin-only mode), and the rule-based joint labels (name clean-up,
//! the fixed bone-name vocabularies, renaming by assignment).
//!
//! Frame, for everything in this module: glTF's right-handed +Y-up frame with the asset normalised by
//! [`crate::asset::RiggedAsset::normalize`] into [-0.5, 0.5]^3, longest bounding-box side 1. Axes: +X is the
//! character's left, +Y is up, +Z is forward (characters face +Z). The tokenizer's (z, y, x) sort and every
//! metric distance (J2J, J2B, B2B at a 0.005 bone-sampling step, joint matching at 0.05) are in this frame.

pub mod assignment;
pub mod evaluate;
pub mod heat;
pub mod labels;
pub mod metrics;
pub mod motion;
pub mod sparse;
pub mod tokenizer;
pub mod vocab;
