//! Pipelines: whole jobs built from the layers below (assets, geometry, rig, models), one module per job,
//! each behind one function an embedder calls instead of copying the CLI's workflow. [`skin`] binds a mesh
//! to a given skeleton with bone heat; [`rig`] is learned rigging (today its skin-only mode); the generate
//! and retarget pipelines will sit beside them.

pub mod rig;
pub mod skin;
