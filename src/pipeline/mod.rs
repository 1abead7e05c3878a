//! Pipelines: whole jobs built from the layers below (assets, geometry, rig, models), one module per job,
//! each behind one function an embedder calls instead of copying the CLI's workflow. [`skin`] binds a mesh
//! to a given skeleton; the rig, generate and retarget pipelines sit beside it.

pub mod skin;
