//! The one error type of asset import and export. Every variant names the problem and where it is
//! (accessor, vertex, joint, line); `load` and `save` add the file ([`AssetError::InFile`]), so the CLI can
//! print it as is.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    #[error("cannot read or write {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("unknown file format for {0} (expected .glb, .gltf, .obj or a RigNet .txt)")]
    UnknownFormat(PathBuf),
    #[error("corrupt GLB container: {0}")]
    CorruptGlb(String),
    #[error("not a GLB or glTF file: {0}")]
    NotGltf(String),
    #[error("invalid glTF document: {0}")]
    InvalidGltf(String),
    #[error("buffer {index} is missing: {reason}")]
    MissingBuffer { index: usize, reason: String },
    #[error("accessor {index} is invalid: {reason}")]
    InvalidAccessor { index: usize, reason: String },
    #[error("the file has no triangles (empty mesh)")]
    EmptyMesh,
    #[error("mesh too large: {vertices} vertices and {triangles} triangles exceed the limit of {max_vertices} vertices / {max_triangles} triangles")]
    MeshTooLarge { vertices: usize, triangles: usize, max_vertices: usize, max_triangles: usize },
    #[error("vertex {vertex} has a non-finite position {position:?}")]
    NonFinitePosition { vertex: usize, position: [f32; 3] },
    #[error("triangle {triangle} uses vertex {index}, but the mesh has {vertices} vertices")]
    TriangleIndexOutOfRange { triangle: usize, index: u64, vertices: usize },
    #[error("vertex {vertex} references joint {joint}, but the skeleton has {joints} joints")]
    JointIndexOutOfRange { vertex: usize, joint: u64, joints: usize },
    #[error("vertex {vertex} has a negative or non-finite weight {weight} for joint {joint}")]
    InvalidWeight { vertex: usize, joint: u32, weight: f32 },
    #[error("vertex {vertex} has no skin weight (all weights are zero)")]
    UnweightedVertex { vertex: usize },
    #[error("the skin has {skin} vertices but the mesh has {mesh}")]
    SkinLengthMismatch { skin: usize, mesh: usize },
    #[error("joint {joint} ({name}) has a non-finite rest position")]
    NonFiniteJoint { joint: usize, name: String },
    #[error("joint {joint} ({name}) names parent {parent}, but the skeleton has {joints} joints")]
    ParentOutOfRange { joint: usize, name: String, parent: usize, joints: usize },
    #[error("the joint hierarchy has a cycle through joint {joint} ({name})")]
    CyclicHierarchy { joint: usize, name: String },
    #[error("the joint hierarchy is disconnected: {0}")]
    DisconnectedHierarchy(String),
    #[error("{format} parse error at line {line}: {reason}")]
    Parse { format: &'static str, line: usize, reason: String },
    /// A problem of the whole file rather than of one line.
    #[error("invalid {format} file: {reason}")]
    InvalidFile { format: &'static str, reason: String },
    #[error("cannot export: {0}")]
    Export(String),
    #[error("{file}: cannot use the file it refers to: {reason}")]
    ExternalFile { file: PathBuf, reason: String },
    #[error("{path}: a {format} file cannot hold {what}; write {formats}")]
    CannotHold { path: PathBuf, format: &'static str, what: &'static str, formats: String },
    /// Any other error, with the file it concerns (what `load` and `save` return).
    #[error("{}: {source}", path.display())]
    InFile { path: PathBuf, source: Box<AssetError> },
}

impl From<crate::fs::WriteError> for AssetError {
    fn from(e: crate::fs::WriteError) -> Self {
        AssetError::Io { path: e.path, source: e.source }
    }
}

impl AssetError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        AssetError::Io { path: path.into(), source }
    }

    /// The error with `path` named, unless it names a file already.
    pub(crate) fn in_file(self, path: &Path) -> Self {
        match self {
            AssetError::Io { .. }
            | AssetError::UnknownFormat(_)
            | AssetError::ExternalFile { .. }
            | AssetError::CannotHold { .. }
            | AssetError::InFile { .. } => self,
            other => AssetError::InFile { path: path.to_path_buf(), source: Box::new(other) },
        }
    }

    /// The error without the file it concerns: what went wrong.
    pub fn cause(&self) -> &AssetError {
        match self {
            AssetError::InFile { source, .. } => source.cause(),
            other => other,
        }
    }
}
