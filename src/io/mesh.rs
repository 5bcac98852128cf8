//! Mesh writers: Wavefront OBJ and binary little-endian PLY, written atomically.

use crate::error::{Error, Result};
use crate::io::atomic::AtomicFile;
use std::io::Write;
use std::path::Path;

/// Writes a triangle mesh; the format follows the extension (`.obj` or `.ply`).
pub fn write_mesh(path: impl AsRef<Path>, vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Result<()> {
    let path = path.as_ref();
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("obj") => write_obj(path, vertices, faces),
        Some("ply") => write_ply(path, vertices, faces),
        _ => Err(Error::usage(format!(
            "{}: mesh output must end in .obj or .ply",
            path.display()
        ))),
    }
}

/// Writes a Wavefront OBJ (1-based face indices).
pub fn write_obj(path: impl AsRef<Path>, vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Result<()> {
    let path = path.as_ref();
    let mut f = AtomicFile::create(path)?;
    let w = f.writer();
    let res: std::io::Result<()> = (|| {
        writeln!(
            w,
            "# ehm-gpu SMPL-H mesh: {} vertices, {} faces",
            vertices.len(),
            faces.len()
        )?;
        for v in vertices {
            writeln!(w, "v {} {} {}", v[0], v[1], v[2])?;
        }
        for t in faces {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    })();
    res.map_err(|e| Error::io(path, e))?;
    f.commit()
}

/// Writes a binary little-endian PLY.
pub fn write_ply(path: impl AsRef<Path>, vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Result<()> {
    let path = path.as_ref();
    let mut f = AtomicFile::create(path)?;
    let w = f.writer();
    let res: std::io::Result<()> = (|| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment ehm-gpu SMPL-H mesh\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar uint vertex_indices\nend_header\n",
            vertices.len(),
            faces.len()
        )?;
        for v in vertices {
            for c in v {
                w.write_all(&c.to_le_bytes())?;
            }
        }
        for t in faces {
            w.write_all(&[3u8])?;
            for i in t {
                w.write_all(&i.to_le_bytes())?;
            }
        }
        Ok(())
    })();
    res.map_err(|e| Error::io(path, e))?;
    f.commit()
}
