//! A view's video frames, as every stage that looks at pixels reads them (the overlay renderer; the
//! detect stage): image folders through the `image` crate, videos through an `ffmpeg` executable.
//!
//! Where a view's frames are looked for, in order, under a take folder:
//! - `frames/<cam>/%06d.jpg` (or `.jpeg`, `.png`): frame k is file k;
//! - `videos/<cam>.<ext>` for any container ffmpeg reads (`mp4`, `mov`, `mkv`, `avi`, `webm`);
//! - `frame_aligned_videos/<cam>.mp4` (an Ego-Exo4D release take).
//!
//! Frame k of a video is frame k of the take. Frames are returned as RGB at the size asked for
//! (resized by ffmpeg's scaler for videos, by a triangle filter for images); a frame the source
//! does not have (a missing image, past the end of a video) is `None`. Videos are decoded on a
//! thread of their own, a few frames ahead of the caller.

use crate::error::{Error, Result};
use image::RgbImage;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;

/// The largest frame side accepted (pixels).
pub const MAX_SIDE: u32 = 16384;

/// Video container extensions looked for under `videos/`.
const VIDEO_EXTS: &[&str] = &["mp4", "mov", "mkv", "avi", "webm", "MP4", "MOV"];

/// Image extensions looked for under `frames/<cam>/`.
const IMAGE_EXTS: &[&str] = &["jpg", "jpeg", "png", "JPG", "PNG"];

/// Where one view's frames come from.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameSource {
    /// `dir/%06d.<ext>`.
    Images {
        /// The folder.
        dir: PathBuf,
        /// The extension of its frames.
        ext: String,
    },
    /// A video file, decoded by ffmpeg.
    Video {
        /// The file.
        path: PathBuf,
    },
}

/// What a source says about itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInfo {
    /// Width in pixels (as displayed: a rotated video's display orientation).
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Frames per second, when the container says.
    pub fps: Option<f64>,
}

impl FrameSource {
    /// The frames of view `cam` under the take folder `take` (see the module docs), or `None`.
    /// A view named after a Pose2Sim keypoint folder (`cam01_json`) also finds `cam01`'s.
    pub fn find(take: &Path, cam: &str) -> Option<FrameSource> {
        std::iter::once(cam)
            .chain(cam.strip_suffix("_json"))
            .find_map(|c| Self::find_exact(take, c))
    }

    fn find_exact(take: &Path, cam: &str) -> Option<FrameSource> {
        let dir = take.join("frames").join(cam);
        if dir.is_dir() {
            for ext in IMAGE_EXTS {
                if dir.join(format!("{:06}.{ext}", 0)).is_file() || any_with_ext(&dir, ext) {
                    return Some(FrameSource::Images {
                        dir,
                        ext: ext.to_string(),
                    });
                }
            }
        }
        for ext in VIDEO_EXTS {
            let p = take.join("videos").join(format!("{cam}.{ext}"));
            if p.is_file() {
                return Some(FrameSource::Video { path: p });
            }
        }
        let p = take.join("frame_aligned_videos").join(format!("{cam}.mp4"));
        p.is_file().then_some(FrameSource::Video { path: p })
    }

    /// The file or folder, for messages.
    pub fn path(&self) -> &Path {
        match self {
            FrameSource::Images { dir, .. } => dir,
            FrameSource::Video { path } => path,
        }
    }

    /// The image file of frame `k`.
    fn image_path(dir: &Path, ext: &str, k: usize) -> PathBuf {
        dir.join(format!("{k:06}.{ext}"))
    }

    /// The number of frames where the source can tell without decoding: for an image folder
    /// one past its highest-numbered `%06d.<ext>` file (gaps are missing frames); for a video
    /// `None` (read until it ends).
    pub fn frame_count_hint(&self) -> Option<usize> {
        let FrameSource::Images { dir, ext } = self else {
            return None;
        };
        numbered_images(dir, ext)?
            .map(|(k, _)| k)
            .filter(|&k| k < crate::take::MAX_FRAMES)
            .max()
            .map(|k| k + 1)
    }

    /// The frame size (and rate, for videos): the first image's header, or ffprobe's answer.
    pub fn info(&self) -> Result<FrameInfo> {
        let (width, height, fps) = match self {
            FrameSource::Images { dir, ext } => {
                let first = first_image(dir, ext).ok_or_else(|| {
                    Error::invalid(
                        dir.display(),
                        "frames",
                        format!("at least one %06d.{ext} image"),
                    )
                })?;
                let (w, h) = image::image_dimensions(&first)
                    .map_err(|e| Error::invalid(first.display(), "image header", e.to_string()))?;
                (w, h, None)
            }
            FrameSource::Video { path } => probe(path)?,
        };
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(Error::invalid(
                self.path().display(),
                "frame size",
                format!("1..={MAX_SIDE} pixels a side, found {width}x{height}"),
            ));
        }
        Ok(FrameInfo { width, height, fps })
    }

    /// Reads frames `range` in order, each resized to `width` x `height`.
    pub fn read(
        &self,
        range: std::ops::Range<usize>,
        width: u32,
        height: u32,
    ) -> Result<FrameReader> {
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(Error::usage(format!(
                "frame size {width}x{height}: expected 1..={MAX_SIDE} pixels a side"
            )));
        }
        match self {
            FrameSource::Images { dir, ext } => Ok(FrameReader::Images {
                dir: dir.clone(),
                ext: ext.clone(),
                next: range.start,
                end: range.end,
                size: (width, height),
            }),
            FrameSource::Video { path } => FrameReader::video(path, range, width, height),
        }
    }
}

fn any_with_ext(dir: &Path, ext: &str) -> bool {
    first_image(dir, ext).is_some()
}

/// The lowest-numbered `%06d.<ext>` file in `dir`.
fn first_image(dir: &Path, ext: &str) -> Option<PathBuf> {
    let zero = FrameSource::image_path(dir, ext, 0);
    if zero.is_file() {
        return Some(zero);
    }
    numbered_images(dir, ext)?
        .min_by_key(|(k, _)| *k)
        .map(|(_, p)| p)
}

/// The `%06d.<ext>` files of `dir` (any number of digits), with their numbers; `None` when the
/// folder cannot be read.
fn numbered_images<'a>(
    dir: &Path,
    ext: &'a str,
) -> Option<impl Iterator<Item = (usize, PathBuf)> + 'a> {
    Some(std::fs::read_dir(dir).ok()?.flatten().filter_map(move |e| {
        let p = e.path();
        if p.extension()? != ext {
            return None;
        }
        let k = p.file_stem()?.to_str()?.parse::<usize>().ok()?;
        Some((k, p))
    }))
}

/// Runs `program` with `args`, or says that it is missing.
fn spawn(program: &str, args: &[&str], what: &Path) -> Result<Child> {
    Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            Error::invalid(
                what.display(),
                "video",
                format!("an `{program}` executable on PATH to decode it ({e}; install ffmpeg)"),
            )
        })
}

/// Width, height (display orientation) and frame rate of a video's first stream, from ffprobe.
fn probe(path: &Path) -> Result<(u32, u32, Option<f64>)> {
    let p = path.to_string_lossy();
    let out = spawn(
        "ffprobe",
        &[
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=width,height,avg_frame_rate:stream_side_data=rotation",
            "-of",
            "json",
            &p,
        ],
        path,
    )?
    .wait_with_output()
    .map_err(|e| Error::io(path, e))?;
    let bad = |why: String| Error::invalid(path.display(), "video stream", why);
    if !out.status.success() {
        return Err(bad(format!(
            "a video ffprobe reads: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| bad(format!("ffprobe's JSON answer ({e})")))?;
    let s = v
        .get("streams")
        .and_then(|s| s.get(0))
        .ok_or_else(|| bad("a video stream".into()))?;
    let dim = |k: &str| {
        s.get(k)
            .and_then(|x| x.as_u64())
            .and_then(|x| u32::try_from(x).ok())
            .ok_or_else(|| bad(format!("a {k}")))
    };
    let (mut w, mut h) = (dim("width")?, dim("height")?);
    let rotation = s
        .get("side_data_list")
        .and_then(|l| l.as_array())
        .into_iter()
        .flatten()
        .filter_map(|d| d.get("rotation").and_then(|r| r.as_f64()))
        .next()
        .unwrap_or(0.0);
    if (rotation.abs() - 90.0).abs() < 1.0 || (rotation.abs() - 270.0).abs() < 1.0 {
        std::mem::swap(&mut w, &mut h);
    }
    let fps = s
        .get("avg_frame_rate")
        .and_then(|r| r.as_str())
        .and_then(|r| {
            let (a, b) = r.split_once('/')?;
            let (a, b): (f64, f64) = (a.parse().ok()?, b.parse().ok()?);
            (b > 0.0 && a > 0.0).then_some(a / b)
        })
        .filter(|f| f.is_finite() && *f > 0.0 && *f < 10_000.0);
    Ok((w, h, fps))
}

/// Frames in order from a [`FrameSource`].
pub enum FrameReader {
    /// Decoding images on the caller's thread.
    Images {
        /// The folder.
        dir: PathBuf,
        /// Extension.
        ext: String,
        /// Next frame.
        next: usize,
        /// One past the last frame.
        end: usize,
        /// Output size.
        size: (u32, u32),
    },
    /// Frames from a decoder thread.
    Video {
        /// Decoded frames (None once the video has ended).
        rx: mpsc::Receiver<Result<Option<RgbImage>>>,
        /// Frames still to return.
        left: usize,
        /// The decoder, killed when the reader is dropped.
        child: std::sync::Arc<std::sync::Mutex<Option<Child>>>,
    },
}

impl FrameReader {
    fn video(
        path: &Path,
        range: std::ops::Range<usize>,
        width: u32,
        height: u32,
    ) -> Result<FrameReader> {
        let filter = format!(
            "select=between(n\\,{}\\,{}),scale={width}:{height}:flags=bilinear",
            range.start,
            range.end.saturating_sub(1).max(range.start)
        );
        let p = path.to_string_lossy();
        let mut child = spawn(
            "ffmpeg",
            &[
                "-v",
                "error",
                "-nostdin",
                "-i",
                &p,
                "-vf",
                &filter,
                "-fps_mode",
                "passthrough",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
                "-",
            ],
            path,
        )?;
        let mut stdout = child.stdout.take().expect("piped");
        let mut stderr = child.stderr.take().expect("piped");
        let child = std::sync::Arc::new(std::sync::Mutex::new(Some(child)));
        let (tx, rx) = mpsc::sync_channel(4);
        let n = range.len();
        let bytes = width as usize * height as usize * 3;
        let path = path.to_path_buf();
        let owner = child.clone();
        std::thread::spawn(move || {
            let err_thread = std::thread::spawn(move || {
                let mut s = String::new();
                let _ = stderr.read_to_string(&mut s);
                s
            });
            for _ in 0..n {
                let mut buf = vec![0u8; bytes];
                match read_full(&mut stdout, &mut buf) {
                    Ok(true) => {
                        let img = RgbImage::from_raw(width, height, buf).expect("sized buffer");
                        if tx.send(Ok(Some(img))).is_err() {
                            return;
                        }
                    }
                    Ok(false) => break,
                    Err(e) => {
                        let _ = tx.send(Err(Error::io(&path, e)));
                        return;
                    }
                }
            }
            drop(stdout);
            let status = owner
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .take()
                .map(|mut c| c.wait());
            let log = err_thread.join().unwrap_or_default();
            if let Some(Ok(s)) = status {
                if !s.success() && !log.trim().is_empty() {
                    let _ = tx.send(Err(Error::invalid(
                        path.display(),
                        "video",
                        format!("a video ffmpeg decodes: {}", log.trim()),
                    )));
                    return;
                }
            }
            let _ = tx.send(Ok(None));
        });
        Ok(FrameReader::Video { rx, left: n, child })
    }

    /// The next frame: `Ok(None)` where the source has no such frame; `None` after the range.
    pub fn next_frame(&mut self) -> Option<Result<Option<RgbImage>>> {
        match self {
            FrameReader::Images {
                dir,
                ext,
                next,
                end,
                size,
            } => {
                if *next >= *end {
                    return None;
                }
                let p = FrameSource::image_path(dir, ext, *next);
                *next += 1;
                if !p.is_file() {
                    return Some(Ok(None));
                }
                Some(load_image(&p, *size).map(Some))
            }
            FrameReader::Video { rx, left, .. } => {
                if *left == 0 {
                    return None;
                }
                *left -= 1;
                match rx.recv() {
                    Ok(Ok(Some(img))) => Some(Ok(Some(img))),
                    Ok(Err(e)) => {
                        *left = 0;
                        Some(Err(e))
                    }
                    // The video ended: the remaining frames are missing.
                    Ok(Ok(None)) | Err(_) => Some(Ok(None)),
                }
            }
        }
    }
}

impl Iterator for FrameReader {
    type Item = Result<Option<RgbImage>>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_frame()
    }
}

impl Drop for FrameReader {
    fn drop(&mut self) {
        if let FrameReader::Video { child, .. } = self {
            if let Some(mut c) = child.lock().unwrap_or_else(|p| p.into_inner()).take() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Fills `buf`; false at a clean end of stream before the first byte.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<bool> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) if got == 0 => return Ok(false),
            Ok(0) => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!("a frame cut short after {got} of {} bytes", buf.len()),
                ))
            }
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

/// Decodes the image `p` (size checked from its header before decoding) at `size`.
pub fn load_image(p: &Path, size: (u32, u32)) -> Result<RgbImage> {
    let reader = image::ImageReader::open(p)
        .map_err(|e| Error::io(p, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(p, e))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| Error::invalid(p.display(), "image header", e.to_string()))?;
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(Error::invalid(
            p.display(),
            "image size",
            format!("1..={MAX_SIDE} pixels a side, found {w}x{h}"),
        ));
    }
    let img = image::ImageReader::open(p)
        .map_err(|e| Error::io(p, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(p, e))?
        .decode()
        .map_err(|e| Error::invalid(p.display(), "image", e.to_string()))?
        .into_rgb8();
    Ok(if img.dimensions() == size {
        img
    } else {
        image::imageops::resize(&img, size.0, size.1, image::imageops::FilterType::Triangle)
    })
}
