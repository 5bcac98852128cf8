//! The crate's one error type.
//!
//! Every reader turns bad input into [`Error::Invalid`], which names the file, the field (an npz key,
//! a CSV column and line, a JSON path) and what was expected, so the CLI can print one line that
//! tells the user exactly what to fix.

use std::fmt::Display;
use std::path::{Path, PathBuf};

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in ehm-gpu.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path that failed.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Input data is malformed.
    #[error("{file}: {field}: {expected}")]
    Invalid {
        /// The file (or other source) that holds the bad data.
        file: String,
        /// The key, column, line or JSON path of the bad value.
        field: String,
        /// What was expected, and usually what was found instead.
        expected: String,
    },
    /// No usable GPU adapter, or a GPU operation failed.
    #[error("GPU: {0}")]
    Gpu(String),
    /// Bad arguments to a command or a library call.
    #[error("{0}")]
    Usage(String),
    /// A numerical procedure could not produce a result (singular system, no valid data).
    #[error("{0}")]
    Numerical(String),
}

impl Error {
    /// Malformed input: `file`, the `field` within it, and what was `expected`.
    pub fn invalid(file: impl Display, field: impl Display, expected: impl Display) -> Self {
        Error::Invalid {
            file: file.to_string(),
            field: field.to_string(),
            expected: expected.to_string(),
        }
    }

    /// An I/O failure on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// Bad arguments.
    pub fn usage(msg: impl Display) -> Self {
        Error::Usage(msg.to_string())
    }

    /// A GPU failure.
    pub fn gpu(msg: impl Display) -> Self {
        Error::Gpu(msg.to_string())
    }
}
