//! mp4 output through an `ffmpeg` executable: raw RGB frames piped in, H.264 (libx264, or
//! MPEG-4 part 2 where the build has no libx264) out, written to a temporary name and renamed
//! when the encoder has finished cleanly.

use crate::error::{Error, Result};
use image::RgbImage;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// Whether `ffmpeg` runs.
pub fn available() -> bool {
    Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The best H.264-or-fallback encoder this ffmpeg has.
fn encoder() -> &'static str {
    let out = Command::new("ffmpeg")
        .args(["-hide_banner", "-encoders"])
        .stderr(Stdio::null())
        .output();
    match out {
        Ok(o) if String::from_utf8_lossy(&o.stdout).contains("libx264 ") => "libx264",
        _ => "mpeg4",
    }
}

/// An mp4 being written.
pub struct VideoWriter {
    target: PathBuf,
    tmp: PathBuf,
    child: Child,
    size: (u32, u32),
}

impl VideoWriter {
    /// Starts an encoder of `size` frames at `fps` into `target`.
    pub fn create(target: &Path, size: (u32, u32), fps: f64) -> Result<Self> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(Error::usage(format!(
                "video frame rate {fps}: expected a positive number"
            )));
        }
        let dir = target
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = dir.join(format!(".{name}.{}.tmp.mp4", std::process::id()));
        let codec = encoder();
        let mut args: Vec<String> = ["-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args.extend([
            "-s".into(),
            format!("{}x{}", size.0, size.1),
            "-r".into(),
            format!("{fps}"),
            "-i".into(),
            "-".into(),
            "-c:v".into(),
            codec.into(),
        ]);
        if codec == "libx264" {
            args.extend(["-preset", "veryfast", "-crf", "20"].map(String::from));
        } else {
            args.extend(["-q:v", "3"].map(String::from));
        }
        args.extend(
            [
                "-pix_fmt",
                "yuv420p",
                "-movflags",
                "+faststart",
                "-f",
                "mp4",
            ]
            .map(String::from),
        );
        args.push(tmp.to_string_lossy().into_owned());
        let child = Command::new("ffmpeg")
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                Error::io(
                    target,
                    std::io::Error::other(format!("starting ffmpeg: {e}")),
                )
            })?;
        Ok(VideoWriter {
            target: target.to_path_buf(),
            tmp,
            child,
            size,
        })
    }

    /// Appends one frame.
    pub fn push(&mut self, img: &RgbImage) -> Result<()> {
        if img.dimensions() != self.size {
            return Err(Error::usage(format!(
                "{}: a {:?} frame for a {:?} video",
                self.target.display(),
                img.dimensions(),
                self.size
            )));
        }
        let stdin = self.child.stdin.as_mut().expect("piped");
        stdin.write_all(img.as_raw()).map_err(|e| {
            Error::io(
                &self.target,
                std::io::Error::other(format!("ffmpeg stopped taking frames: {e}")),
            )
        })
    }

    /// Closes the stream, waits for the encoder and renames the file into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        drop(self.child.stdin.take());
        let out = self
            .child
            .wait_with_output()
            .map_err(|e| Error::io(&self.target, e))?;
        if !out.status.success() {
            let _ = std::fs::remove_file(&self.tmp);
            return Err(Error::io(
                &self.target,
                std::io::Error::other(format!(
                    "ffmpeg failed: {}",
                    String::from_utf8_lossy(&out.stderr).trim()
                )),
            ));
        }
        std::fs::rename(&self.tmp, &self.target).map_err(|e| Error::io(&self.target, e))?;
        Ok(self.target.clone())
    }
}
