//! Reading and writing `.npz` archives with validation.
//!
//! [`NpzIn`] reads arrays by key, accepting any float width for float data and any integer width
//! for integer data, and checks shapes and finiteness; every failure names the file and the key.
//! [`NpzOut`] writes an archive atomically.

use crate::error::{Error, Result};
use crate::io::atomic::{AtomicFile, AtomicPending};
use ndarray::{ArrayD, IxDyn};
use ndarray_npy::{NpzReader, ReadNpyError, ReadNpzError, WritableElement, WriteNpyExt};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

/// One expected dimension: a fixed size or any size.
pub type Dim = Option<usize>;

/// Formats a shape spec such as `(T, 3)` with `_` for free dimensions.
fn fmt_spec(spec: &[Dim]) -> String {
    let parts: Vec<String> = spec
        .iter()
        .map(|d| d.map_or_else(|| "_".to_string(), |n| n.to_string()))
        .collect();
    format!("({})", parts.join(", "))
}

/// Formats a concrete shape.
pub fn fmt_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|n| n.to_string()).collect();
    format!("({})", parts.join(", "))
}

/// An `.npz` archive opened for reading.
pub struct NpzIn {
    path: PathBuf,
    zip: NpzReader<BufReader<File>>,
    names: Vec<String>,
}

impl NpzIn {
    /// Opens `path`; a missing or truncated archive is an error naming the file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let mut zip = NpzReader::new(BufReader::new(file)).map_err(|e| {
            Error::invalid(
                path.display(),
                "archive",
                format!("a readable .npz (zip) archive ({e})"),
            )
        })?;
        let names = zip.names().map_err(|e| {
            Error::invalid(
                path.display(),
                "archive",
                format!("a readable .npz archive ({e})"),
            )
        })?;
        Ok(NpzIn { path, zip, names })
    }

    /// The archive's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The array names in the archive.
    pub fn keys(&self) -> &[String] {
        &self.names
    }

    /// Whether `key` is present.
    pub fn has(&self, key: &str) -> bool {
        self.names.iter().any(|n| n == key)
    }

    fn missing(&self, key: &str) -> Error {
        Error::invalid(
            self.path.display(),
            key,
            format!(
                "a required array, but the archive has only [{}]",
                self.names.join(", ")
            ),
        )
    }

    fn read_err(&self, key: &str, what: &str, e: ReadNpzError) -> Error {
        let why = match &e {
            ReadNpzError::Npy(ReadNpyError::WrongDescriptor(d)) => {
                format!("{what} data, found dtype {d}")
            }
            ReadNpzError::Npy(ReadNpyError::MissingData)
            | ReadNpzError::Npy(ReadNpyError::Io(_)) => {
                format!("{what} data, but the entry is truncated ({e})")
            }
            _ => format!("{what} data ({e})"),
        };
        Error::invalid(self.path.display(), key, why)
    }

    /// Reads an entry in row-major order: NumPy writes Fortran-ordered arrays (a transposed or
    /// column-sliced array saved as it is) with `fortran_order`, and every reader here takes
    /// row-major data.
    fn try_read<T: ndarray_npy::ReadableElement + Clone>(
        &mut self,
        key: &str,
    ) -> std::result::Result<ArrayD<T>, ReadNpzError> {
        let a = self.zip.by_name::<ndarray::OwnedRepr<T>, IxDyn>(key)?;
        Ok(if a.is_standard_layout() {
            a
        } else {
            a.as_standard_layout().into_owned()
        })
    }

    /// Reads a float array (f32 or f64) as f64, without shape checks.
    pub fn float_any(&mut self, key: &str) -> Result<ArrayD<f64>> {
        if !self.has(key) {
            return Err(self.missing(key));
        }
        match self.try_read::<f64>(key) {
            Ok(a) => Ok(a),
            Err(ReadNpzError::Npy(ReadNpyError::WrongDescriptor(_))) => {
                match self.try_read::<f32>(key) {
                    Ok(a) => Ok(a.mapv(f64::from)),
                    Err(e) => Err(self.read_err(key, "float32 or float64", e)),
                }
            }
            Err(e) => Err(self.read_err(key, "float32 or float64", e)),
        }
    }

    /// Reads a float array as f64, checks its shape against `spec` and that every value is finite.
    pub fn float(&mut self, key: &str, spec: &[Dim]) -> Result<ArrayD<f64>> {
        let a = self.float_any(key)?;
        self.check_shape(key, a.shape(), spec)?;
        self.check_finite(key, &a)?;
        Ok(a)
    }

    /// Reads an integer array of any width (signed or unsigned) as i64, with a shape check.
    pub fn int(&mut self, key: &str, spec: &[Dim]) -> Result<ArrayD<i64>> {
        if !self.has(key) {
            return Err(self.missing(key));
        }
        macro_rules! attempt {
            ($($t:ty),*) => {{
                let mut last = None;
                $(
                    if last.is_none() || matches!(last, Some(ReadNpzError::Npy(ReadNpyError::WrongDescriptor(_)))) {
                        match self.try_read::<$t>(key) {
                            Ok(a) => {
                                let out = a.mapv(|v| v as i64);
                                self.check_shape(key, out.shape(), spec)?;
                                return Ok(out);
                            }
                            Err(e) => last = Some(e),
                        }
                    }
                )*
                last
            }};
        }
        let last = attempt!(i64, i32, u32, u64, i16, u16, i8, u8);
        Err(self.read_err(key, "integer", last.expect("at least one attempt")))
    }

    /// Checks a shape against a spec; names the key and both shapes on mismatch.
    pub fn check_shape(&self, key: &str, shape: &[usize], spec: &[Dim]) -> Result<()> {
        let ok = shape.len() == spec.len()
            && shape
                .iter()
                .zip(spec)
                .all(|(&n, d)| d.is_none_or(|want| want == n));
        if ok {
            Ok(())
        } else {
            Err(Error::invalid(
                self.path.display(),
                key,
                format!("shape {}, found {}", fmt_spec(spec), fmt_shape(shape)),
            ))
        }
    }

    /// Checks that every value is finite; names the key and the first bad index.
    pub fn check_finite(&self, key: &str, a: &ArrayD<f64>) -> Result<()> {
        if let Some((i, v)) = a.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::invalid(
                self.path.display(),
                key,
                format!("finite values, found {v} at flat index {i}"),
            ));
        }
        Ok(())
    }
}

/// An `.npz` archive being written; it appears under its name only on [`NpzOut::finish`].
pub struct NpzOut {
    target: PathBuf,
    zip: zip::ZipWriter<BufWriter<File>>,
    pending: AtomicPending,
    compress: bool,
}

impl NpzOut {
    /// Starts an uncompressed archive at `path`.
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        Self::create_with(path, false)
    }

    /// Starts an archive at `path`, deflate-compressed if `compress`.
    pub fn create_with(path: impl AsRef<Path>, compress: bool) -> Result<Self> {
        let target = path.as_ref().to_path_buf();
        let (file, pending) = AtomicFile::create(&target)?.into_parts();
        Ok(NpzOut {
            target,
            zip: zip::ZipWriter::new(BufWriter::with_capacity(1 << 20, file)),
            pending,
            compress,
        })
    }

    fn err(&self, name: &str, e: impl std::fmt::Display) -> Error {
        Error::io(
            &self.target,
            std::io::Error::other(format!("writing array {name}: {e}")),
        )
    }

    fn start(&mut self, name: &str, nbytes: usize) -> Result<()> {
        let method = if self.compress {
            zip::CompressionMethod::Deflated
        } else {
            zip::CompressionMethod::Stored
        };
        // A fixed timestamp (1980-01-01), so that equal arrays give equal bytes.
        let opts = zip::write::SimpleFileOptions::default()
            .last_modified_time(zip::DateTime::default())
            .compression_method(method)
            .large_file(nbytes as u64 >= u32::MAX as u64 / 2);
        self.zip
            .start_file(format!("{name}.npy"), opts)
            .map_err(|e| self.err(name, e))
    }

    /// Adds an array under `name`.
    pub fn add<A, S, D>(&mut self, name: &str, array: &ndarray::ArrayBase<S, D>) -> Result<()>
    where
        A: WritableElement,
        S: ndarray::Data<Elem = A>,
        D: ndarray::Dimension,
    {
        self.start(name, array.len() * std::mem::size_of::<A>())?;
        array.write_npy(&mut self.zip).map_err(|e| {
            Error::io(
                &self.target,
                std::io::Error::other(format!("writing array {name}: {e}")),
            )
        })
    }

    /// Adds a numpy unicode string scalar (dtype `<U n`) under `name`, as numpy writes `np.array("lbs")`.
    pub fn add_str(&mut self, name: &str, value: &str) -> Result<()> {
        let n = value.chars().count().max(1);
        let mut header = format!("{{'descr': '<U{n}', 'fortran_order': False, 'shape': (), }}");
        // magic (6) + version (2) + header length (2) + header, padded with spaces to 64, then '\n'.
        let total = 10 + header.len() + 1;
        header.push_str(&" ".repeat((64 - total % 64) % 64));
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        let mut chars: Vec<char> = value.chars().collect();
        chars.resize(n, '\0');
        for c in chars {
            bytes.extend_from_slice(&(c as u32).to_le_bytes());
        }
        self.start(name, bytes.len())?;
        use std::io::Write;
        self.zip.write_all(&bytes).map_err(|e| self.err(name, e))
    }

    /// Finishes the archive and renames it into place.
    pub fn finish(self) -> Result<()> {
        let NpzOut {
            target,
            zip,
            pending,
            ..
        } = self;
        let buffered = zip
            .finish()
            .map_err(|e| Error::io(&target, std::io::Error::other(e.to_string())))?;
        let file = buffered
            .into_inner()
            .map_err(|e| Error::io(&target, e.into_error()))?;
        pending.commit_file(file)
    }
}
