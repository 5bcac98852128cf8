//! The WGSL library: every shader file, embedded at build time, and a tiny include resolver.
//!
//! A line `// #include path.wgsl` is replaced by that file (once per shader, recursively), so the
//! kernels share rotation, camera and model helpers without copies. The comment form keeps each
//! file valid WGSL on its own.

use crate::error::{Error, Result};

macro_rules! shader_files {
    ($($path:literal),* $(,)?) => {
        /// Every shader file, by its path under `shaders/`.
        pub const FILES: &[(&str, &str)] = &[
            $(($path, include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $path)))),*
        ];
    };
}

shader_files!(
    "lib/common.wgsl",
    "lib/rotation.wgsl",
    "lib/smplh.wgsl",
    "skin/params.wgsl",
    "skin/skinning.wgsl",
    "skin/pose.wgsl",
    "skin/blend.wgsl",
    "skin/lbs.wgsl",
    "skin/keypoints.wgsl",
    "lib/camera.wgsl",
    "tri/params.wgsl",
    "tri/solve.wgsl",
    "tri/prepare.wgsl",
    "tri/hypotheses.wgsl",
    "tri/refine.wgsl",
    "fit/params.wgsl",
    "fit/layout.wgsl",
    "fit/kinematics.wgsl",
    "fit/terms.wgsl",
    "fit/prior.wgsl",
    "fit/linearize.wgsl",
    "fit/cost.wgsl",
    "fit/reduce.wgsl",
    "fit/update.wgsl",
    "fit/system.wgsl",
    "fit/pcg.wgsl",
    "fit/pcg_blocks.wgsl",
    "fit/pcg_setup.wgsl",
    "fit/pcg_matvec.wgsl",
    "fit/pcg_precond.wgsl",
    "fit/pcg_reduce.wgsl",
    "fit/pcg_scalars.wgsl",
    "fit/pcg_update.wgsl",
);

/// The kernels: the files with a compute entry point.
pub fn kernels() -> impl Iterator<Item = &'static str> {
    FILES
        .iter()
        .filter(|(_, src)| src.contains("@compute"))
        .map(|(p, _)| *p)
}

fn file(path: &str) -> Result<&'static str> {
    FILES
        .iter()
        .find(|(p, _)| *p == path || p.strip_prefix("lib/") == Some(path))
        .map(|(_, s)| *s)
        .ok_or_else(|| Error::gpu(format!("shader {path} is not in the library")))
}

/// The full source of shader `path` with its includes resolved.
pub fn source(path: &str) -> Result<String> {
    let mut out = String::new();
    let mut seen = Vec::new();
    expand(path, &mut out, &mut seen)?;
    Ok(out)
}

fn expand(path: &str, out: &mut String, seen: &mut Vec<String>) -> Result<()> {
    let text = file(path)?;
    let canonical = FILES
        .iter()
        .find(|(p, _)| *p == path || p.strip_prefix("lib/") == Some(path))
        .map(|(p, _)| p.to_string())
        .unwrap_or_else(|| path.to_string());
    if seen.contains(&canonical) {
        return Ok(());
    }
    seen.push(canonical);
    for line in text.lines() {
        match line.trim().strip_prefix("// #include ") {
            Some(inc) => expand(inc.trim(), out, seen)?,
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kernel parses and validates with naga.
    #[test]
    fn every_kernel_validates_with_naga() {
        for k in kernels() {
            let src = source(k).unwrap();
            let module = naga::front::wgsl::parse_str(&src)
                .unwrap_or_else(|e| panic!("{k}: {}", e.emit_to_string(&src)));
            naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::empty(),
            )
            .validate(&module)
            .unwrap_or_else(|e| panic!("{k}: {e:?}"));
        }
    }

    /// Every file in the library is used by some kernel, and every kernel is listed.
    #[test]
    fn library_has_no_orphans() {
        for (path, _) in FILES {
            let used = kernels().any(|k| {
                let mut seen = Vec::new();
                let mut s = String::new();
                expand(k, &mut s, &mut seen).unwrap();
                seen.iter().any(|p| p == path)
            });
            assert!(used, "{path} is not used by any kernel");
        }
    }
}
