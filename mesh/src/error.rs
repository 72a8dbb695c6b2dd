//! The one error type of this crate.

use std::path::PathBuf;

/// Everything that can go wrong reading, checking, writing or indexing a mesh.
///
/// `name` is the file the problem is in (its path, or the name given to [`crate::parse_mesh`]);
/// `location` says where in it ("line 12", "vertex 7", "byte 1044").
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file name does not end in a mesh extension this crate reads.
    #[error("{}: unknown mesh format {extension:?} (expected .ply, .obj, .stl or .off)", path.display())]
    UnknownFormat { path: PathBuf, extension: String },
    /// The file ends before the data its header or structure promises.
    #[error("{name}: truncated: {what}")]
    Truncated { name: String, what: String },
    /// The file is not a well-formed file of its format.
    #[error("{name}: {location}: {what}")]
    Malformed { name: String, location: String, what: String },
    /// A valid file using a feature of its format that this crate does not read.
    #[error("{name}: {location}: unsupported: {what}")]
    Unsupported { name: String, location: String, what: String },
    /// A face refers to a vertex that does not exist.
    #[error("{name}: {location}: vertex index {index} out of range ({vertex_count} vertices)")]
    IndexOutOfRange { name: String, location: String, index: i64, vertex_count: usize },
    /// A coordinate is NaN or infinite.
    #[error("{name}: {location}: non-finite coordinate")]
    NonFinite { name: String, location: String },
    /// No triangle is left once degenerate ones are dropped (or the file has none).
    #[error("{name}: no triangles ({degenerate_dropped} degenerate dropped)")]
    Empty { name: String, degenerate_dropped: usize },
    /// A [`crate::TriangleMesh`] built in memory breaks an invariant (see
    /// [`crate::TriangleMesh::validate`]).
    #[error("invalid mesh: {what}")]
    InvalidMesh { what: String },
}
