//! FlexiCubes differentiable iso-surface extraction (TRELLIS §6.3-§7).
pub mod tables;
