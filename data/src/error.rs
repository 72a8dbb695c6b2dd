//! The crate's one error type: each names the file and what is wrong.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The path is none of the dataset kinds.
    #[error(
        "{}: not a dataset planloc reads (expected a ROS 2 bag folder or .mcap, a `planloc sim` folder \
         with world.json, a `planloc pseudolabel` folder with pseudolabels.jsonl, or an NYU-layout folder \
         with images/, labels/ and classes.json or class_map.txt)",
        path.display()
    )]
    UnknownKind { path: PathBuf },
    #[error("{}: {action} failed: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// An image file that does not decode, or has the wrong pixel type.
    #[error("image {}: {problem}", path.display())]
    Image { path: PathBuf, problem: String },
    /// A bag that cannot be read, or a message in it that does not decode.
    #[error("bag {}: {source}", path.display())]
    Bag {
        path: PathBuf,
        #[source]
        source: planloc_bag::BagError,
    },
    /// A file whose content is wrong (an index line, a class map, a label value, a size).
    #[error("{}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: String },
    /// The dataset holds no frame.
    #[error("{}: no labelled frames found", path.display())]
    Empty { path: PathBuf },
    /// The read options are inconsistent.
    #[error("read options: {0}")]
    Options(String),
}
