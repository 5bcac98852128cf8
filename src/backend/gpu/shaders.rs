//! The WGSL library: every shader file, embedded at build time, the generated files of
//! [`super::shared`] (`gen/...`), and a tiny include resolver.
//!
//! A line `// #include path.wgsl` is replaced by that file (once per shader, recursively), so the
//! kernels share rotation, camera and model helpers without copies. The comment form keeps each
//! file valid WGSL on its own. The resolver keeps, for every line of the expanded source, the file
//! and line it came from, so that a compile error names the original place ([`Source::locate`]).
//! Every `.wgsl` file under `shaders/` must be listed in [`FILES`] (a test checks the folder).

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
    "lib/camera.wgsl",
    "skin/params.wgsl",
    "skin/skinning.wgsl",
    "skin/pose.wgsl",
    "skin/blend.wgsl",
    "skin/lbs.wgsl",
    "skin/keypoints.wgsl",
    "tri/params.wgsl",
    "tri/solve.wgsl",
    "tri/prepare.wgsl",
    "tri/hypotheses.wgsl",
    "tri/refine.wgsl",
    "fit/frame.wgsl",
    "fit/kinematics.wgsl",
    "fit/terms.wgsl",
    "fit/prior.wgsl",
    "fit/linearize.wgsl",
    "fit/cost.wgsl",
    "fit/noise.wgsl",
    "fit/sums.wgsl",
    "fit/solve.wgsl",
    "fit/dense.wgsl",
    "fit/dense_check.wgsl",
    "fit/step.wgsl",
    "fit/rule.wgsl",
    "fit/lm.wgsl",
    "fit/lm_check.wgsl",
    "render/overlay.wgsl",
    "detect/crop.wgsl",
);

/// The kernels: the files with a compute, vertex or fragment entry point.
pub fn kernels() -> impl Iterator<Item = &'static str> {
    FILES
        .iter()
        .filter(|(_, src)| {
            ["@compute", "@vertex", "@fragment"]
                .iter()
                .any(|e| src.contains(e))
        })
        .map(|(p, _)| *p)
}

/// The canonical path and text of library file `path` (`lib/` may be left out).
fn file(path: &str) -> Result<(String, String)> {
    if let Some(text) = super::shared::generated(path) {
        return Ok((path.to_string(), text));
    }
    FILES
        .iter()
        .find(|(p, _)| *p == path || p.strip_prefix("lib/") == Some(path))
        .map(|(p, s)| (p.to_string(), s.to_string()))
        .ok_or_else(|| Error::gpu(format!("shader {path} is not in the library")))
}

/// An expanded shader and where each of its lines came from.
pub struct Source {
    /// The WGSL text.
    pub text: String,
    /// Per line of `text`: (file, 1-based line).
    pub lines: Vec<(String, usize)>,
    /// Every file included, the kernel first.
    pub files: Vec<String>,
}

impl Source {
    /// `file:line` of 1-based line `line` of the expanded text.
    pub fn locate(&self, line: usize) -> String {
        match self.lines.get(line.wrapping_sub(1)) {
            Some((f, l)) => format!("shaders/{f}:{l}"),
            None => format!("line {line} of the expanded source"),
        }
    }

    /// A naga error message with every `wgsl:LINE:COL` location mapped to the original file.
    fn describe(&self, spans: Vec<(naga::Span, String)>, message: String) -> String {
        let mut out = message;
        for (span, label) in spans {
            let loc = span.location(&self.text);
            out.push_str(&format!(
                "\n  at {}:{}: {label}",
                self.locate(loc.line_number as usize),
                loc.line_position
            ));
        }
        out
    }

    /// Parses and validates the text with naga (no optional capabilities: no f64, which Metal
    /// lacks); errors name the original file and line.
    pub fn validate(&self, kernel: &str) -> Result<(naga::Module, naga::valid::ModuleInfo)> {
        let module = naga::front::wgsl::parse_str(&self.text).map_err(|e| {
            let spans = e
                .labels()
                .map(|(span, label)| (span, label.to_string()))
                .collect();
            Error::gpu(format!(
                "{kernel}: {}",
                self.describe(spans, e.message().to_string())
            ))
        })?;
        let info = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .map_err(|e| {
            let spans = e
                .spans()
                .map(|(span, label)| (*span, label.clone()))
                .collect();
            Error::gpu(format!(
                "{kernel}: {}",
                self.describe(spans, format!("{}", e.as_inner()))
            ))
        })?;
        Ok((module, info))
    }
}

/// The full source of shader `path` with its includes resolved.
pub fn source(path: &str) -> Result<Source> {
    let mut out = Source {
        text: String::new(),
        lines: Vec::new(),
        files: Vec::new(),
    };
    expand(path, &mut out)?;
    Ok(out)
}

fn expand(path: &str, out: &mut Source) -> Result<()> {
    let (canonical, text) = file(path)?;
    if out.files.contains(&canonical) {
        return Ok(());
    }
    out.files.push(canonical.clone());
    for (i, line) in text.lines().enumerate() {
        match line.trim().strip_prefix("// #include ") {
            Some(inc) => expand(inc.trim(), out)?,
            None => {
                out.text.push_str(line);
                out.text.push('\n');
                out.lines.push((canonical.clone(), i + 1));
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
            if let Err(e) = src.validate(k) {
                panic!("{e}");
            }
        }
    }

    /// Every file in the library is used by some kernel, every generated file too, and every
    /// `.wgsl` file under shaders/ is listed.
    #[test]
    fn library_has_no_orphans_and_lists_every_file() {
        let mut used: Vec<String> = Vec::new();
        for k in kernels() {
            used.extend(source(k).unwrap().files);
        }
        for (path, _) in FILES {
            assert!(
                used.iter().any(|p| p == path),
                "{path} is not used by any kernel"
            );
        }
        for path in super::super::shared::GENERATED {
            assert!(
                used.iter().any(|p| p == path),
                "{path} is not used by any kernel"
            );
        }
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
        let mut stack = vec![root.clone()];
        while let Some(dir) = stack.pop() {
            for e in std::fs::read_dir(&dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.extension().is_some_and(|x| x == "wgsl") {
                    let rel = p
                        .strip_prefix(&root)
                        .unwrap()
                        .to_string_lossy()
                        .replace('\\', "/");
                    assert!(
                        FILES.iter().any(|(f, _)| *f == rel),
                        "shaders/{rel} is not listed in backend/gpu/shaders.rs"
                    );
                }
            }
        }
    }

    /// A compile error names the file and line it comes from, behind the include mechanism.
    #[test]
    fn errors_name_the_original_file_and_line() {
        let src = source("tri/refine.wgsl").unwrap();
        let bad = Source {
            text: src.text.replacen("fn write(", "fn write(oops oops", 1),
            lines: src.lines.clone(),
            files: src.files.clone(),
        };
        let msg = bad.validate("tri/refine.wgsl").unwrap_err().to_string();
        let line = src
            .text
            .lines()
            .position(|l| l.contains("fn write("))
            .unwrap();
        let want = src.locate(line + 1);
        assert!(want.starts_with("shaders/tri/refine.wgsl:"), "{want}");
        assert!(msg.contains(&want), "{msg} should name {want}");
    }
}
