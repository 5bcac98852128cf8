//! Atomic output files: write to a temporary file beside the target, then rename.
//!
//! A crash or an error half-way never leaves a partial file under the final name.

use crate::error::{Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// A file being written; it appears under its final name only on [`AtomicFile::commit`].
pub struct AtomicFile {
    target: PathBuf,
    tmp: PathBuf,
    file: Option<BufWriter<File>>,
}

impl AtomicFile {
    /// Creates the temporary file in the target's folder (creating the folder if needed).
    pub fn create(target: impl AsRef<Path>) -> Result<Self> {
        let target = target.as_ref().to_path_buf();
        let dir = match target.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let name = target
            .file_name()
            .ok_or_else(|| Error::usage(format!("{}: not a file path", target.display())))?
            .to_string_lossy()
            .into_owned();
        let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        Ok(AtomicFile {
            target,
            tmp,
            file: Some(BufWriter::new(file)),
        })
    }

    /// The writer for the content.
    pub fn writer(&mut self) -> &mut BufWriter<File> {
        self.file.as_mut().expect("AtomicFile used after commit")
    }

    /// The final path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flushes, syncs and renames the temporary file onto the target.
    pub fn commit(mut self) -> Result<()> {
        let mut w = self.file.take().expect("AtomicFile committed twice");
        w.flush().map_err(|e| Error::io(&self.tmp, e))?;
        let f = w
            .into_inner()
            .map_err(|e| Error::io(&self.tmp, e.into_error()))?;
        f.sync_all().map_err(|e| Error::io(&self.tmp, e))?;
        drop(f);
        std::fs::rename(&self.tmp, &self.target).map_err(|e| Error::io(&self.target, e))
    }

    /// Commits a file whose content was written through another handle to [`AtomicFile::tmp_path`].
    pub(crate) fn tmp_path(&self) -> &Path {
        &self.tmp
    }

    /// Takes the underlying file out (for writers that need `Write + Seek`); commit with
    /// [`AtomicFile::commit_file`].
    pub(crate) fn into_parts(mut self) -> (File, AtomicPending) {
        let w = self.file.take().expect("AtomicFile used after commit");
        let f = w
            .into_inner()
            .expect("fresh BufWriter has nothing buffered");
        let pending = AtomicPending {
            target: std::mem::take(&mut self.target),
            tmp: std::mem::take(&mut self.tmp),
        };
        (f, pending)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.is_some() && !self.tmp.as_os_str().is_empty() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// The rename still to be done for a file taken out with `into_parts`.
pub(crate) struct AtomicPending {
    target: PathBuf,
    tmp: PathBuf,
}

impl AtomicPending {
    /// Syncs `file` and renames it onto the target.
    pub(crate) fn commit_file(mut self, file: File) -> Result<()> {
        file.sync_all().map_err(|e| Error::io(&self.tmp, e))?;
        drop(file);
        let (tmp, target) = (
            std::mem::take(&mut self.tmp),
            std::mem::take(&mut self.target),
        );
        std::fs::rename(&tmp, &target).map_err(|e| Error::io(&target, e))
    }
}

impl Drop for AtomicPending {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    let tmp = f.tmp_path().to_path_buf();
    f.writer()
        .write_all(bytes)
        .map_err(|e| Error::io(&tmp, e))?;
    f.commit()
}

/// Writes a string to `path` atomically.
pub fn write_string(path: impl AsRef<Path>, s: &str) -> Result<()> {
    write_bytes(path, s.as_bytes())
}
