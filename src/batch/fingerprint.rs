//! The fingerprint of a take's fit: what its inputs are (file names, sizes and modification
//! times under the take's folders), the model file, the backend, the program version and every
//! option that changes the result. A batch skips a take whose `fit.json` records the same.

use super::shard::stable_hash;
use crate::error::{Error, Result};
use serde_json::{json, Value};
use std::path::Path;
use std::time::UNIX_EPOCH;

/// Files, bytes and a stable hash of the names, sizes and modification times under `paths`
/// (folders walked recursively in name order; a missing path counts as such).
pub fn files(paths: &[impl AsRef<Path>]) -> Result<Value> {
    let mut text = String::new();
    let (mut n, mut bytes) = (0u64, 0u64);
    for root in paths {
        let root = root.as_ref();
        text.push_str(&format!("root {}\n", root.display()));
        if !root.exists() {
            text.push_str("missing\n");
            continue;
        }
        let mut stack = vec![root.to_path_buf()];
        while let Some(p) = stack.pop() {
            let meta = std::fs::metadata(&p).map_err(|e| Error::io(&p, e))?;
            if meta.is_dir() {
                let mut entries: Vec<_> = std::fs::read_dir(&p)
                    .map_err(|e| Error::io(&p, e))?
                    .map(|e| e.map(|e| e.path()))
                    .collect::<std::io::Result<_>>()
                    .map_err(|e| Error::io(&p, e))?;
                entries.sort();
                stack.extend(entries.into_iter().rev());
            } else {
                let mtime = meta
                    .modified()
                    .ok()
                    .and_then(|m| m.duration_since(UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                let rel = p.strip_prefix(root).unwrap_or(&p);
                text.push_str(&format!("{} {} {mtime}\n", rel.display(), meta.len()));
                n += 1;
                bytes += meta.len();
            }
        }
    }
    Ok(
        json!({ "files": n, "bytes": bytes, "hash": format!("{:016x}", stable_hash(text.as_bytes())) }),
    )
}

/// The fingerprint of a fit: `inputs` ([`files`] of the take), the model (its source, and the
/// file's [`files`] when it is one), the backend, this program's version and `options`.
pub fn fingerprint(
    inputs: Value,
    model_source: &str,
    model_file: Option<&Path>,
    backend: &str,
    options: Value,
) -> Result<Value> {
    let model = match model_file {
        Some(f) => json!({ "source": model_source, "file": files(&[f])? }),
        None => json!({ "source": model_source }),
    };
    Ok(json!({
        "version": env!("CARGO_PKG_VERSION"),
        "backend": backend,
        "model": model,
        "inputs": inputs,
        "options": options,
    }))
}

/// The `fit.json` of a finished fit (beside `fit.npz`, both present) when it records
/// `fingerprint`.
pub fn finished_with(fit_npz: &Path, fingerprint: &Value) -> Option<Value> {
    if !fit_npz.is_file() {
        return None;
    }
    let text = std::fs::read_to_string(fit_npz.with_extension("json")).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    (v.get("fingerprint") == Some(fingerprint)).then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn changes_with_a_file() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("a/b")).unwrap();
        std::fs::write(d.path().join("a/b/x.json"), "1").unwrap();
        let f0 = files(&[d.path()]).unwrap();
        assert_eq!(f0, files(&[d.path()]).unwrap());
        assert_eq!(f0["files"], 1);
        std::fs::write(d.path().join("a/b/x.json"), "12").unwrap();
        assert_ne!(f0, files(&[d.path()]).unwrap());
        std::fs::write(d.path().join("a/y.json"), "1").unwrap();
        assert_eq!(files(&[d.path()]).unwrap()["files"], 2);
    }
}
