//! Which takes a batch fits: the subfolders of a folder, the lines of a manifest, or the takes of
//! an Ego-Exo4D release.

use crate::error::{Error, Result};
use crate::io::json::{read_json, At};
use crate::take::KeypointSource;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Where one take of a batch is read from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Location {
    /// A take folder.
    Folder(PathBuf),
    /// A take of an Ego-Exo4D release, with 2D keypoints from a folder.
    EgoExo {
        /// The release root.
        root: PathBuf,
        /// The take's name.
        take: String,
        /// Its 2D keypoints.
        keypoints: KeypointSource,
    },
}

/// One take of a batch: its name (the output folder's name, unique in the batch) and location.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TakeRef {
    /// The take's name.
    pub name: String,
    /// Where it is.
    pub location: Location,
}

impl TakeRef {
    /// The folders and files whose contents are the take's inputs (for the fingerprint).
    pub fn inputs(&self) -> Vec<PathBuf> {
        match &self.location {
            Location::Folder(d) => vec![d.clone()],
            Location::EgoExo {
                root,
                take,
                keypoints,
            } => {
                let mut v = vec![root.join("takes.json"), root.join("takes").join(take)];
                match keypoints {
                    KeypointSource::Dir(d) => v.push(d.clone()),
                    // The annotation files are named by uid; the folders hold every take's, so
                    // their listing (names, sizes, times) is the input.
                    KeypointSource::EgoPose(_) => v.push(root.join("annotations/ego_pose")),
                }
                v
            }
        }
    }
}

/// Whether `dir` looks like a take folder (it has `keypoints2d/`).
fn is_take_folder(dir: &Path) -> bool {
    dir.join("keypoints2d").is_dir()
}

fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}

/// The take folders under `dir` (its subfolders with `keypoints2d/`), by name.
pub fn from_folder(dir: &Path) -> Result<Vec<TakeRef>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, e))?;
        let p = e.path();
        if p.is_dir() && is_take_folder(&p) {
            out.push(TakeRef {
                name: folder_name(&p),
                location: Location::Folder(p),
            });
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    if out.is_empty() {
        return Err(Error::invalid(
            dir.display(),
            "subfolders",
            "at least one take folder (a subfolder with keypoints2d/)",
        ));
    }
    Ok(out)
}

/// The take folders of a manifest: one path per line, blank lines and `#` comments allowed,
/// relative paths against the manifest's folder. Names must be unique.
pub fn from_manifest(file: &Path) -> Result<Vec<TakeRef>> {
    let text = std::fs::read_to_string(file).map_err(|e| Error::io(file, e))?;
    let base = file.parent().unwrap_or(Path::new("."));
    let mut out: Vec<TakeRef> = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let p = Path::new(line);
        let dir = if p.is_absolute() {
            p.to_path_buf()
        } else {
            base.join(p)
        };
        let name = folder_name(&dir);
        if let Some(first) = seen.insert(name.clone(), i + 1) {
            return Err(Error::invalid(
                file.display(),
                format!("line {}", i + 1),
                format!("take names unique in the batch (the output folder's name); {name} is also line {first}"),
            ));
        }
        out.push(TakeRef {
            name,
            location: Location::Folder(dir),
        });
    }
    if out.is_empty() {
        return Err(Error::invalid(
            file.display(),
            "lines",
            "at least one take folder",
        ));
    }
    Ok(out)
}

/// A folder of take folders or a manifest file.
pub fn from_path(source: &Path) -> Result<Vec<TakeRef>> {
    if source.is_dir() {
        from_folder(source)
    } else if source.is_file() {
        from_manifest(source)
    } else {
        Err(Error::io(
            source,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder or manifest"),
        ))
    }
}

/// The takes of an Ego-Exo4D release: every take of `takes.json`, or those named (by name or
/// uid, one per line) in `names`; `split` keeps those `annotations/splits.json` assigns to it.
/// Keypoints come from `keypoints`: a folder (`<folder>/<take_name>/<cam>/...`) or the
/// release's pose annotations.
pub fn from_egoexo(
    root: &Path,
    names: Option<&Path>,
    split: Option<&str>,
    keypoints: &KeypointSource,
) -> Result<Vec<TakeRef>> {
    let takes_path = root.join("takes.json");
    let takes = crate::io::takes_json::read_takes(&takes_path)?;
    let file = takes_path.display().to_string();
    let mut chosen: Vec<&crate::io::takes_json::TakeInfo> = match names {
        None => takes.iter().collect(),
        Some(list) => {
            let text = std::fs::read_to_string(list).map_err(|e| Error::io(list, e))?;
            let mut v = Vec::new();
            for line in text.lines() {
                let line = line.split('#').next().unwrap_or("").trim();
                if !line.is_empty() {
                    v.push(crate::io::takes_json::find_take(&takes, line, &file)?);
                }
            }
            v
        }
    };
    if let Some(split) = split {
        let path = root.join("annotations/splits.json");
        let v = read_json(&path)?;
        let pf = path.display().to_string();
        let mut of_take: HashMap<String, String> = HashMap::new();
        At::root(&pf, &v).key("take_uid_to_split", |m| {
            m.each_entry(|uid, s| {
                of_take.insert(uid.to_string(), s.str()?.to_string());
                Ok(())
            })
        })?;
        chosen.retain(|t| of_take.get(&t.take_uid).map(String::as_str) == Some(split));
    }
    let mut seen = std::collections::HashSet::new();
    chosen.retain(|t| seen.insert(t.take_name.clone()));
    if chosen.is_empty() {
        return Err(Error::invalid(
            file,
            "takes",
            "at least one take to fit (after the names and split)",
        ));
    }
    Ok(chosen
        .into_iter()
        .map(|t| TakeRef {
            name: t.take_name.clone(),
            location: Location::EgoExo {
                root: root.to_path_buf(),
                take: t.take_name.clone(),
                keypoints: match keypoints {
                    KeypointSource::Dir(d) => KeypointSource::Dir(d.join(&t.take_name)),
                    k => k.clone(),
                },
            },
        })
        .collect())
}
