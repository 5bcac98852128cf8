//! Stage 1: 2D keypoints from a take's videos or image folders through ONNX Runtime.
//!
//! Per view a body model runs on a crop that follows the person: with MediaPipe's pose model
//! (the built-in config) the crop is its own region of interest (a square on the hip centre,
//! rotated upright, from the previous frame's auxiliary landmarks), iterated a few times from
//! the whole frame when a view starts or has lost the person, then tracked frame to frame; a
//! view whose presence score falls below the threshold starts again from the whole frame, seeded
//! where it can be by the other views (the person's keypoints triangulated from the views that
//! still track it, projected into this one). Where several people are in sight, the views are
//! kept on one: a calibrated view whose person is not the one most views see (without a
//! majority, the one followed in the previous frame; [`consensus`]) searches again from that
//! person's points projected into it, and has no person in that frame where it finds none who
//! agrees (not with an Aria head track, which decides who the wearer is). With a heatmap or
//! SimCC model the crop is the
//! previous frame's keypoint box, else the whole frame. Hands: a square from the body's wrist
//! and hand points (BlazePose), else, or where the hand model sees no hand there, from the palm
//! a palm detector finds about the wrist (when configured, for any body with elbows and
//! wrists); refined once from the hand model's own landmarks. Crops of every view of a
//! frame run as one batch (in runs of at most the batch size the model takes). Fisheye and
//! radial-tangential frames are undistorted inside the crop warp ([`crop`]); keypoints are
//! written in the take's declared keypoint space (take.json `keypoint_space`, default raw).
//!
//! Output: `keypoints2d/<cam>/%06d_keypoints.json` in the 67-point layout (201 values per
//! person), one person per view and frame where the model sees one, none where it does not.

pub mod config;
pub mod consensus;
pub mod crop;
pub mod decode;
pub mod palm;
pub mod runtime;
pub mod track;
pub mod wearer;

use std::path::{Path, PathBuf};
use std::time::Instant;

use image::RgbImage;
use nalgebra::Vector2;

use crate::error::{Error, Result};
use crate::geometry::camera::Camera;
use crate::io::frames::FrameSource;
use crate::io::manifest::TakeManifest;
use crate::io::openpose::{self, Keypoints67, Layout};
use crate::model::skeleton::kp;
use crate::progress::Progress;
use crate::take::{view_key, KeypointSpace};
use config::{Config, CropRule, ModelConfig, OutputKind};
use crop::{PixelSpace, Roi};
use runtime::{Ep, Session};
use track::iou;

/// Frames of head track looked up when the take's frame count is not known before decoding.
const HEAD_FRAMES: usize = 1 << 17;

/// Options of [`detect_take`].
#[derive(Clone)]
pub struct DetectOptions {
    /// The models.
    pub config: Config,
    /// Where relative model files are found.
    pub models: PathBuf,
    /// Execution provider.
    pub ep: Ep,
    /// Crops per inference run (models with a fixed batch take their own).
    pub batch: usize,
    /// Intra-op threads (0: ONNX Runtime's default).
    pub threads: usize,
    /// At most this many frames (from the first).
    pub max_frames: Option<usize>,
    /// Passes of the pose ROI from the whole frame when a view starts or has lost the person.
    pub start_passes: usize,
    /// Presence score below which a view has lost the person (MediaPipe models).
    pub min_presence: f64,
    /// Writes every crop as the model sees it (`%06d.png`, in run order) to this folder.
    pub dump_crops: Option<PathBuf>,
    /// Keep the calibrated views on the person most of them see ([`consensus`]).
    pub consensus: bool,
    /// Where the crop warp runs (default the CPU: with ONNX Runtime reading host memory, the GPU
    /// warp adds an upload of the frame and a read-back of the crops; see the README).
    pub crop_backend: std::sync::Arc<dyn crate::backend::Backend>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            config: Config::read(None).expect("the built-in config parses"),
            models: PathBuf::from("models"),
            ep: Ep::Cpu,
            batch: 8,
            threads: 0,
            max_frames: None,
            start_passes: 3,
            min_presence: 0.5,
            dump_crops: None,
            consensus: true,
            crop_backend: std::sync::Arc::new(crate::backend::CpuBackend::new()),
        }
    }
}

/// Seconds spent per stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StageTimes {
    /// Waiting for decoded frames.
    pub decode: f64,
    /// The crop warp.
    pub crop: f64,
    /// Inference runs.
    pub inference: f64,
    /// Decoding outputs into keypoints, writing files.
    pub outputs: f64,
}

/// What one view gave.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ViewReport {
    /// The view (output folder name).
    pub name: String,
    /// Its frames source.
    pub source: String,
    /// Frames read.
    pub frames: usize,
    /// Frames with a person.
    pub detected: usize,
    /// Hands found (0..2 per frame).
    pub hands: usize,
    /// Times the person was lost and searched for again.
    pub restarts: usize,
    /// Searches started from the wearer's box (the Aria head track).
    pub head_seeds: usize,
    /// Searches started from the other views' keypoints.
    pub view_seeds: usize,
    /// Searches started again from the person most views see ([`consensus`]), where this view
    /// followed another one.
    pub consensus_seeds: usize,
    /// Searches started from a person detector's box (its best, or the one refining the
    /// wearer's proposal).
    pub detector_seeds: usize,
    /// People found besides the one followed (from the detector's other boxes), over all frames.
    pub other_people: usize,
    /// Hands whose first crop came from the palm detector.
    pub palm_seeds: usize,
}

/// What [`detect_take`] did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DetectReport {
    /// Per view.
    pub views: Vec<ViewReport>,
    /// Frames of the take.
    pub frames: usize,
    /// Crops run through the body model and through the hand models (the palm detector's
    /// searches and the hand model's crops).
    pub crops: [usize; 2],
    /// Inference runs (batches).
    pub runs: usize,
    /// Stage times.
    pub times: StageTimes,
    /// The provider the models ran on.
    pub ep: Ep,
    /// Where the keypoints went.
    pub out: PathBuf,
    /// Notices (provider fallbacks, a take.json written, ...).
    pub notices: Vec<String>,
}

/// The views of a take folder with frames: take.json `views` when given, else every
/// `frames/<cam>/`, `videos/<cam>.<ext>` and `frame_aligned_videos/<cam>.mp4` (exo cameras:
/// names starting with `aria` are skipped).
pub fn find_views(take: &Path, manifest: &TakeManifest) -> Result<Vec<(String, FrameSource)>> {
    if let Some(names) = &manifest.views {
        return names
            .iter()
            .map(|n| {
                FrameSource::find(take, n)
                    .map(|s| (n.clone(), s))
                    .ok_or_else(|| {
                        Error::invalid(
                            take.join("take.json").display(),
                            format!("views ({n})"),
                            format!("frames/{n}/%06d.jpg|png or videos/{n}.mp4 in the take folder"),
                        )
                    })
            })
            .collect();
    }
    let mut names = std::collections::BTreeSet::new();
    if let Ok(rd) = std::fs::read_dir(take.join("frames")) {
        for e in rd.flatten() {
            if e.path().is_dir() {
                names.insert(e.file_name().to_string_lossy().into_owned());
            }
        }
    }
    for folder in ["videos", "frame_aligned_videos"] {
        if let Ok(rd) = std::fs::read_dir(take.join(folder)) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_file() {
                    if let Some(stem) = p.file_stem() {
                        names.insert(stem.to_string_lossy().into_owned());
                    }
                }
            }
        }
    }
    let views: Vec<(String, FrameSource)> = names
        .into_iter()
        .filter(|n| !n.to_ascii_lowercase().starts_with("aria"))
        .filter_map(|n| FrameSource::find(take, &n).map(|s| (n, s)))
        .collect();
    if views.is_empty() {
        return Err(Error::invalid(
            take.display(),
            "frames",
            "frames/<cam>/%06d.jpg|png, videos/<cam>.mp4 or frame_aligned_videos/<cam>.mp4",
        ));
    }
    Ok(views)
}

/// One model, opened.
struct Model {
    cfg: ModelConfig,
    session: Session,
    names: Vec<String>,
}

impl Model {
    fn open(cfg: &ModelConfig, opts: &DetectOptions, notices: &mut Vec<String>) -> Result<Model> {
        let session = runtime::open(
            &cfg.path(&opts.models),
            opts.ep,
            opts.threads,
            cfg.input.as_deref(),
            notices,
        )?;
        let names = cfg.output.names().into_iter().map(String::from).collect();
        Ok(Model {
            cfg: cfg.clone(),
            session,
            names,
        })
    }

    /// Runs the crops `jobs` (frame, working space, ROI) in batches; returns each one's decoded
    /// keypoints (input pixels).
    fn run(
        &mut self,
        jobs: &[(&RgbImage, PixelSpace, Roi)],
        opts: &DetectOptions,
        times: &mut StageTimes,
        runs: &mut usize,
    ) -> Result<Vec<decode::Decoded>> {
        let (batch, dump) = (opts.batch, opts.dump_crops.as_deref());
        let [iw, ih] = self.cfg.size;
        let per = (iw * ih * 3) as usize;
        let max = self.session.max_batch(batch);
        let mut out = Vec::with_capacity(jobs.len());
        for chunk in jobs.chunks(max) {
            let t0 = Instant::now();
            // Crops of one frame go to the crop backend together.
            let mut data = Vec::with_capacity(per * chunk.len());
            let mut i = 0;
            while i < chunk.len() {
                let img = chunk[i].0;
                let n = chunk[i..]
                    .iter()
                    .take_while(|j| std::ptr::eq(j.0, img))
                    .count();
                let crops: Vec<crop::CropJob> = chunk[i..i + n]
                    .iter()
                    .map(|&(_, space, roi)| crop::CropJob { space, roi })
                    .collect();
                data.extend(opts.crop_backend.crop(img, &crops, &self.cfg)?);
                i += n;
            }
            if let Some(d) = dump {
                for slot in data.chunks_exact(per) {
                    dump_crop(d, &self.cfg, slot)?;
                }
            }
            let shape = match self.cfg.layout {
                config::TensorLayout::Nchw => vec![chunk.len(), 3, ih as usize, iw as usize],
                config::TensorLayout::Nhwc => vec![chunk.len(), ih as usize, iw as usize, 3],
            };
            let t1 = Instant::now();
            times.crop += (t1 - t0).as_secs_f64();
            let names: Vec<&str> = self.names.iter().map(String::as_str).collect();
            let outputs = self.session.run(&shape, data, &names)?;
            *runs += 1;
            let t2 = Instant::now();
            times.inference += (t2 - t1).as_secs_f64();
            let file = self.session.path.display().to_string();
            for b in 0..chunk.len() {
                out.push(decode::decode(
                    &self.cfg.output,
                    &outputs,
                    b,
                    iw,
                    ih,
                    &file,
                )?);
            }
            times.outputs += t2.elapsed().as_secs_f64();
        }
        Ok(out)
    }
}

/// A pass of a search that saw the person: its keypoints (working space) and the next crop.
type Pass = (Vec<[f64; 3]>, Option<Roi>);

/// Writes one model input (normalised, in the model's layout and colour order) back as an RGB
/// PNG, numbered after the files already in `dir`.
fn dump_crop(dir: &Path, cfg: &ModelConfig, input: &[f32]) -> Result<()> {
    let [iw, ih] = cfg.size;
    let plane = (iw * ih) as usize;
    let n = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .count();
    let mut im = RgbImage::new(iw, ih);
    let order = match cfg.colour {
        config::Colour::Rgb => [0, 1, 2],
        config::Colour::Bgr => [2, 1, 0],
    };
    for (i, p) in im.pixels_mut().enumerate() {
        for (c, &src) in order.iter().enumerate() {
            let v = match cfg.layout {
                config::TensorLayout::Nhwc => input[i * 3 + c],
                config::TensorLayout::Nchw => input[c * plane + i],
            };
            p.0[src] = ((v * cfg.std[c] + cfg.mean[c]) * cfg.scale)
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    crate::io::png::write_png(&dir.join(format!("{n:06}.png")), &im)
}

/// One view's state between frames.
struct ViewState {
    name: String,
    source: FrameSource,
    reader: crate::io::frames::FrameReader,
    space: PixelSpace,
    /// The body crop for the next frame (from this frame's keypoints), or none: search.
    roi: Option<Roi>,
    /// Keypoints of the last frame in working space (body model order), if tracked.
    last: Option<Vec<[f64; 3]>>,
    /// The camera for re-seeding and keypoint spaces (calibration scaled to the frame size).
    camera: Option<Camera>,
    /// The keypoint space to write and the calibration at its own size.
    out_space: Option<(KeypointSpace, crate::geometry::camera::Intrinsics)>,
    size: (u32, u32),
    /// The source's frame rate, when it says.
    fps: Option<f64>,
    /// Its frame count, where it tells without decoding (image folders).
    count: Option<usize>,
    done: bool,
    report: ViewReport,
}

/// Runs stage 1 on the take folder `take`, writing `out/<cam>/%06d_keypoints.json` (default
/// `take/keypoints2d`).
pub fn detect_take(
    take: &Path,
    out: Option<&Path>,
    opts: &DetectOptions,
    progress: &Progress,
) -> Result<DetectReport> {
    if !take.is_dir() {
        return Err(Error::io(
            take,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such take folder"),
        ));
    }
    let manifest_path = take.join("take.json");
    let manifest = if manifest_path.is_file() {
        TakeManifest::read(&manifest_path)?
    } else {
        TakeManifest::default()
    };
    let views = find_views(take, &manifest)?;
    let mut notices = vec![];
    // Calibrations, where the take has them (undistortion, re-seeding, keypoint spaces).
    let calibs = match crate::take::calibrated_cameras(take, &manifest) {
        Ok(c) => c,
        Err(e) => {
            notices.push(format!(
                "no calibration used ({e}): crops are not undistorted and views do not re-seed each other"
            ));
            vec![]
        }
    };
    let out_dir = out.map_or_else(|| take.join("keypoints2d"), Path::to_path_buf);
    let mut states = Vec::with_capacity(views.len());
    let limit = opts.max_frames.or(manifest.frames);
    for (name, source) in views {
        let info = source.info()?;
        let count = source.frame_count_hint();
        let end = limit.or(count).unwrap_or(crate::take::MAX_FRAMES);
        let reader = source.read(0..end, info.width, info.height)?;
        let calib = calibs
            .iter()
            .find(|(n, _)| view_key(n) == view_key(&name))
            .map(|(_, c)| *c);
        let camera = calib.map(|c| Camera {
            intrinsics: c.intrinsics.scaled(info.width, info.height),
            pose: c.pose,
        });
        let space = PixelSpace::for_frame(
            calib.as_ref().map(|c| &c.intrinsics),
            info.width,
            info.height,
        );
        let spec = manifest
            .view_keypoint_space
            .get(&name)
            .or(manifest.keypoint_space.as_ref());
        let spec = spec.filter(|s| **s != crate::io::manifest::SpaceSpec::Raw);
        let out_space = match (spec, &calib) {
            (Some(s), Some(c)) => Some((KeypointSpace::from_spec(s, c, &name)?, c.intrinsics)),
            (Some(_), None) => {
                return Err(Error::invalid(
                    manifest_path.display(),
                    "keypoint_space",
                    format!("a calibration for view {name} to write keypoints in that space"),
                ))
            }
            _ => None,
        };
        states.push(ViewState {
            report: ViewReport {
                name: name.clone(),
                source: source.path().display().to_string(),
                frames: 0,
                detected: 0,
                hands: 0,
                restarts: 0,
                head_seeds: 0,
                view_seeds: 0,
                consensus_seeds: 0,
                detector_seeds: 0,
                other_people: 0,
                palm_seeds: 0,
            },
            name,
            source,
            reader,
            space,
            roi: None,
            last: None,
            camera,
            out_space,
            size: (info.width, info.height),
            fps: info.fps,
            count,
            done: false,
        });
    }
    let mut pose = Model::open(&opts.config.pose, opts, &mut notices)?;
    let mut detector = match &opts.config.detector {
        Some(d) => Some(Model::open(d, opts, &mut notices)?),
        None => None,
    };
    let mut hand = match &opts.config.hand {
        Some(h) => Some(Model::open(h, opts, &mut notices)?),
        None => None,
    };
    let mut palm = match &opts.config.palm {
        Some(p) => Some(Model::open(p, opts, &mut notices)?),
        None => None,
    };
    for s in &states {
        std::fs::create_dir_all(out_dir.join(&s.name))
            .map_err(|e| Error::io(out_dir.join(&s.name), e))?;
    }
    let known = limit.or_else(|| {
        states
            .iter()
            .map(|s| s.count)
            .collect::<Option<Vec<_>>>()
            .and_then(|c| c.into_iter().max())
    });
    progress.set_len(known.unwrap_or(0) as u64);
    // The Aria head track, where the take has one: the wearer's box seeds each search.
    let fps = manifest
        .fps
        .or_else(|| states.iter().find_map(|s| s.fps))
        .unwrap_or(30.0);
    let heads = match crate::take::head_track_of(take, &manifest, known.unwrap_or(HEAD_FRAMES), fps)
    {
        Ok(h) => h,
        Err(e) => {
            notices.push(format!("head track not used ({e})"));
            None
        }
    };
    let mut times = StageTimes::default();
    let (mut runs, mut crops) = (0usize, [0usize; 2]);
    let mut t = 0usize;
    // The person the views agreed on in the previous frame.
    let mut followed = None;
    loop {
        // Decode this frame of every view.
        let t0 = Instant::now();
        let mut imgs: Vec<Option<RgbImage>> = Vec::with_capacity(states.len());
        for s in states.iter_mut() {
            if s.done {
                imgs.push(None);
                continue;
            }
            match s.reader.next_frame() {
                None => {
                    s.done = true;
                    imgs.push(None);
                }
                Some(Err(e)) => return Err(e),
                Some(Ok(img)) => {
                    let is_video = matches!(s.source, FrameSource::Video { .. });
                    if img.is_none() && is_video {
                        s.done = true;
                    }
                    if img.is_some() {
                        s.report.frames += 1;
                    }
                    imgs.push(img);
                }
            }
        }
        times.decode += t0.elapsed().as_secs_f64();
        if states.iter().all(|s| s.done) {
            break;
        }
        let head = heads.as_ref().and_then(|h| h.get(t).copied().flatten());
        // The detector's boxes on every view with a frame (working space, best first).
        let mut boxes: Vec<Vec<[f64; 5]>> = vec![vec![]; states.len()];
        if let Some(d) = detector.as_mut() {
            let with: Vec<usize> = (0..states.len()).filter(|&v| imgs[v].is_some()).collect();
            let found = detect_boxes(d, &states, &imgs, &with, opts, &mut times, &mut runs)?;
            for (&v, b) in with.iter().zip(found) {
                boxes[v] = b;
            }
        }
        let body = body_frame(
            &mut pose,
            &boxes,
            &mut states,
            &imgs,
            head,
            &mut followed,
            opts,
            &mut times,
            &mut runs,
            &mut crops[0],
        )?;
        // Per view the people (the one followed first) and their keypoints in working space.
        let mut bodies: Vec<Vec<Vec<[f64; 3]>>> = states
            .iter()
            .zip(&body)
            .map(|(s, b)| match (b, &s.last) {
                (Some(_), Some(l)) => vec![l.clone()],
                _ => vec![],
            })
            .collect();
        if detector.is_some() {
            let others = other_people(
                &mut pose,
                &boxes,
                &states,
                &imgs,
                opts,
                &mut times,
                &mut runs,
                &mut crops[0],
            )?;
            for (v, o) in others.into_iter().enumerate() {
                states[v].report.other_people += o.len();
                bodies[v].extend(o);
            }
        }
        let tt = Instant::now();
        let mut people: Vec<Vec<Keypoints67>> = bodies
            .iter()
            .zip(&states)
            .map(|(list, s)| {
                list.iter()
                    .map(|work| {
                        let points = to_frame_points(&s.space, work);
                        match pose.cfg.output {
                            OutputKind::MediapipePose { .. } => decode::blazepose_to_67(&points),
                            OutputKind::Heatmap { order, .. } | OutputKind::Simcc { order, .. } => {
                                decode::order_to_67(order, &points)
                            }
                            OutputKind::MediapipeHand { .. }
                            | OutputKind::Boxes { .. }
                            | OutputKind::MediapipePalm { .. } => {
                                unreachable!("validated config: a body output kind")
                            }
                        }
                    })
                    .collect()
            })
            .collect();
        times.outputs += tt.elapsed().as_secs_f64();
        // Hands: from the palms near the body's wrists, or a BlazePose body's hand points.
        if let Some(h) = hand.as_mut() {
            let seeds = hands_frame(
                h,
                palm.as_mut(),
                &pose.cfg.output,
                &states,
                &imgs,
                &bodies,
                &mut people,
                opts,
                &mut times,
                &mut runs,
                &mut crops,
            )?;
            for (s, n) in states.iter_mut().zip(seeds) {
                s.report.palm_seeds += n;
            }
        }
        // Frame pixels -> the declared keypoint space; write.
        let tw = Instant::now();
        for (v, s) in states.iter_mut().enumerate() {
            if imgs[v].is_none() && s.done {
                continue;
            }
            let mut list = std::mem::take(&mut people[v]);
            s.report.detected += usize::from(!list.is_empty());
            for k in list.iter_mut() {
                to_keypoint_space(k, s);
                s.report.hands += [kp::LEFT_HAND, kp::RIGHT_HAND]
                    .iter()
                    .filter(|&&h| k[h][2] > 0.0)
                    .count();
            }
            openpose::write_frame(
                out_dir.join(&s.name).join(openpose::frame_file_name(t)),
                &list,
                Layout::Hm67,
            )?;
        }
        times.outputs += tw.elapsed().as_secs_f64();
        progress.inc(1);
        t += 1;
        if limit.is_some_and(|f| t >= f) {
            break;
        }
    }
    for s in &states {
        if s.report.frames == 0 {
            return Err(Error::invalid(
                s.source.path().display(),
                "frames",
                "at least one decodable frame",
            ));
        }
    }
    // MediaPipe's body model: the fit takes MediaPipe's defaults (crate::confidence) where
    // take.json says so.
    let mediapipe = matches!(
        opts.config.pose.output,
        config::OutputKind::MediapipePose { .. }
    );
    if out.is_none() && !manifest_path.exists() {
        let m = TakeManifest {
            keypoint_space: Some(crate::io::manifest::SpaceSpec::Raw),
            detector: mediapipe.then_some(crate::io::manifest::Detector::Mediapipe),
            ..TakeManifest::default()
        };
        let v = serde_json::to_value(&m)
            .map_err(|e| Error::invalid("take.json", "manifest", e.to_string()))?;
        crate::io::json::write_json(&manifest_path, &v, true)?;
        notices.push(format!(
            "wrote {} (keypoint_space: raw{})",
            manifest_path.display(),
            if mediapipe {
                ", detector: mediapipe"
            } else {
                ""
            }
        ));
    } else if out.is_none() && mediapipe && manifest.detector.is_none() {
        notices.push(format!(
            "{} declares no detector: add \"detector\": \"mediapipe\" so that `fit` and `eval` use MediaPipe's defaults (README, Detector confidences)",
            manifest_path.display()
        ));
    }
    Ok(DetectReport {
        views: states.into_iter().map(|s| s.report).collect(),
        frames: t,
        crops,
        runs,
        times,
        ep: pose.session.ep,
        out: out_dir,
        notices,
    })
}

/// Frame pixels of the view's frames -> the keypoint space take.json declares (via the
/// calibration's own image size); points that cannot be mapped are dropped (confidence 0).
fn to_keypoint_space(k: &mut Keypoints67, s: &ViewState) {
    let Some((space, calib)) = &s.out_space else {
        return;
    };
    let (sx, sy) = (
        calib.width as f64 / s.size.0 as f64,
        calib.height as f64 / s.size.1 as f64,
    );
    for p in k.iter_mut().filter(|p| p[2] > 0.0) {
        match space.from_raw(calib, &Vector2::new(p[0] * sx, p[1] * sy)) {
            Some(q) => {
                p[0] = q.x;
                p[1] = q.y;
            }
            None => *p = [0.0; 3],
        }
    }
}

/// The body model on this frame of every view: keypoints in frame pixels (model order), per
/// view, where the person is seen. Updates each view's crop for the next frame.
#[allow(clippy::too_many_arguments)]
fn body_frame(
    model: &mut Model,
    boxes: &[Vec<[f64; 5]>],
    states: &mut [ViewState],
    imgs: &[Option<RgbImage>],
    head: Option<[f64; 3]>,
    memory: &mut Option<consensus::Consensus>,
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut usize,
) -> Result<Vec<Option<Vec<[f64; 3]>>>> {
    let n = states.len();
    let mediapipe = matches!(model.cfg.crop, CropRule::Mediapipe);
    // Views that lost the person can be seeded from the others' keypoints.
    let seeds = seed_lost_views(states, imgs);
    let mut roi: Vec<Option<Roi>> = vec![None; n];
    let mut passes = vec![0usize; n];
    for v in 0..n {
        let Some(img) = &imgs[v] else { continue };
        if let Some(r) = states[v].roi {
            roi[v] = Some(r);
            continue;
        }
        passes[v] = if mediapipe {
            opts.start_passes.max(1)
        } else {
            0
        };
        let s = &mut states[v];
        // The wearer's proposal, refined by the detector's box that agrees with it.
        let wearer = head.and_then(|h| wearer_box(s, &h)).map(|p| {
            let agreeing = boxes[v]
                .iter()
                .map(|b| ([b[0], b[1], b[2], b[3]], b[4]))
                .filter(|(b, score)| {
                    *score > DETECTOR_WEARER_SCORE && iou(b, &p) > DETECTOR_WEARER_IOU
                })
                .max_by(|a, b| iou(&a.0, &p).total_cmp(&iou(&b.0, &p)));
            match agreeing {
                Some((b, _)) => {
                    s.report.detector_seeds += 1;
                    b
                }
                None => p,
            }
        });
        let best_box = boxes[v].first().map(|b| [b[0], b[1], b[2], b[3]]);
        roi[v] = Some(
            if let Some(r) = wearer.and_then(|b| roi_from_box(&b, &model.cfg)) {
                s.report.head_seeds += 1;
                r
            } else if let Some(r) = best_box.and_then(|b| roi_from_box(&b, &model.cfg)) {
                s.report.detector_seeds += 1;
                r
            } else if let Some(r) = seeds[v] {
                s.report.view_seeds += 1;
                r
            } else {
                whole_roi(&s.space, img, &model.cfg)
            },
        );
    }
    let views: Vec<usize> = (0..n).filter(|&v| roi[v].is_some()).collect();
    let starts: Vec<(usize, Roi, usize)> = views
        .iter()
        .map(|&v| (v, roi[v].expect("views with crops"), passes[v]))
        .collect();
    let found = body_passes(model, states, imgs, &starts, opts, times, runs, crops)?;
    let mut result: Vec<Option<Vec<[f64; 3]>>> = vec![None; n];
    for (&v, f) in views.iter().zip(found) {
        let s = &mut states[v];
        let Some((work, follow)) = f else {
            if s.last.is_some() {
                s.report.restarts += 1;
            }
            s.roi = None;
            s.last = None;
            continue;
        };
        s.roi = follow;
        result[v] = Some(to_frame_points(&s.space, &work));
        s.last = Some(work);
    }
    // The head track, where there is one, says who the wearer is; else the views agree on one.
    if head.is_none() && opts.consensus {
        follow_the_consensus(
            model,
            states,
            imgs,
            &mut result,
            memory,
            opts,
            times,
            runs,
            crops,
        )?;
    } else {
        *memory = None;
    }
    Ok(result)
}

/// A view's person (frame pixels) for [`consensus`], where the view has a camera.
fn consensus_view<'a>(
    s: &'a ViewState,
    points: Option<&'a [[f64; 3]]>,
) -> Option<consensus::View<'a>> {
    Some(consensus::View {
        cam: s.camera.as_ref()?,
        long_side: s.size.0.max(s.size.1) as f64,
        points: points?,
    })
}

/// Views whose person is not the one most views see ([`consensus::find`]; without a majority,
/// the one `memory` followed in the previous frame) search again from that person's keypoints
/// projected into them; where the search finds a person who does not agree
/// with the others either, the view has no person in this frame (and is seeded from the others
/// in the next, [`seed_lost_views`]).
#[allow(clippy::too_many_arguments)]
fn follow_the_consensus(
    model: &mut Model,
    states: &mut [ViewState],
    imgs: &[Option<RgbImage>],
    result: &mut [Option<Vec<[f64; 3]>>],
    memory: &mut Option<consensus::Consensus>,
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut usize,
) -> Result<()> {
    let (found, others) = {
        let views: Vec<Option<consensus::View>> = states
            .iter()
            .zip(result.iter())
            .map(|(s, r)| consensus_view(s, r.as_deref()))
            .collect();
        let Some(c) = consensus::find(&views, memory.as_ref()) else {
            *memory = None;
            return Ok(());
        };
        let others: Vec<usize> = (0..views.len())
            .filter(|&v| views[v].is_some() && !c.members.contains(&v))
            .collect();
        (c, others)
    };
    let found: &consensus::Consensus = memory.insert(found);
    if others.is_empty() {
        return Ok(());
    }
    // One pass: the crop is placed from the person's own 3D points already, and further
    // passes, placed from the landmarks, drift to whoever stands in front of them.
    let passes = usize::from(matches!(model.cfg.crop, CropRule::Mediapipe));
    let mut starts = vec![];
    for &v in &others {
        let s = &mut states[v];
        let seed = s
            .camera
            .as_ref()
            .and_then(|cam| roi_around(cam, &s.space, found.points.iter().flatten()));
        match seed {
            Some(r) => starts.push((v, r, passes)),
            None => {
                result[v] = None;
                (s.last, s.roi) = (None, None);
            }
        }
    }
    let again = body_passes(model, states, imgs, &starts, opts, times, runs, crops)?;
    for (&(v, _, _), f) in starts.iter().zip(again) {
        let s = &mut states[v];
        s.report.consensus_seeds += 1;
        let agrees = f.and_then(|(work, follow)| {
            let pts = to_frame_points(&s.space, &work);
            let d = consensus_view(s, Some(&pts))
                .and_then(|w| consensus::disagreement(&w, &found.points));
            d.filter(|&d| d < consensus::AGREE_PX)
                .map(|_| (pts, work, follow))
        });
        match agrees {
            Some((pts, work, follow)) => {
                result[v] = Some(pts);
                (s.last, s.roi) = (Some(work), follow);
            }
            None => {
                result[v] = None;
                (s.last, s.roi) = (None, None);
            }
        }
    }
    Ok(())
}

/// Working-space keypoints to frame pixels; a point the camera cannot see, or that a model gave
/// as a non-finite number, is missing ((0, 0, 0): the keypoint files stay readable).
fn to_frame_points(space: &PixelSpace, work: &[[f64; 3]]) -> Vec<[f64; 3]> {
    work.iter()
        .map(|p| match space.to_frame(Vector2::new(p[0], p[1])) {
            Some(q) if q.x.is_finite() && q.y.is_finite() && p[2].is_finite() => {
                [q.x, q.y, p[2].clamp(0.0, 1.0)]
            }
            _ => [0.0; 3],
        })
        .collect()
}

/// The body model from the crops `starts` (view, first crop, passes: each pass but the last
/// places the next crop from its landmarks), all views' crops of a pass as one batch. Per start
/// the keypoints (working space) and the crop for the next frame, or `None` where the person
/// is not seen (a later pass that loses it falls back to the last pass that had it).
#[allow(clippy::too_many_arguments)]
fn body_passes(
    model: &mut Model,
    states: &[ViewState],
    imgs: &[Option<RgbImage>],
    starts: &[(usize, Roi, usize)],
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut usize,
) -> Result<Vec<Option<Pass>>> {
    let [iw, ih] = model.cfg.size;
    let mediapipe = matches!(model.cfg.crop, CropRule::Mediapipe);
    let mut roi: Vec<Roi> = starts.iter().map(|s| s.1).collect();
    let mut passes: Vec<usize> = starts.iter().map(|s| s.2).collect();
    let mut best: Vec<Option<Pass>> = vec![None; starts.len()];
    let mut result: Vec<Option<Pass>> = vec![None; starts.len()];
    let mut pending: Vec<usize> = (0..starts.len()).collect();
    while !pending.is_empty() {
        let jobs: Vec<(&RgbImage, PixelSpace, Roi)> = pending
            .iter()
            .map(|&j| {
                let v = starts[j].0;
                (
                    imgs[v].as_ref().expect("views with crops have frames"),
                    states[v].space,
                    roi[j],
                )
            })
            .collect();
        *crops += jobs.len();
        let decoded = model.run(&jobs, opts, times, runs)?;
        let tt = Instant::now();
        let mut next = vec![];
        for (&j, d) in pending.iter().zip(decoded) {
            let seen = d.presence >= opts.min_presence;
            let work = roi[j].points_to_work(&d.points, iw, ih);
            let follow = if mediapipe {
                seen.then(|| track::pose_roi(&work)).flatten()
            } else if let CropRule::Box { box_scale } = model.cfg.crop {
                track::keypoint_box(&work, 0.3)
                    .map(|b| Roi::boxed(b, box_scale, iw as f64 / ih as f64))
                    .filter(|_| seen)
            } else {
                None
            };
            if let (true, Some(f)) = (passes[j] > 1, follow) {
                passes[j] -= 1;
                roi[j] = f;
                best[j] = Some((work, follow));
                next.push(j);
                continue;
            }
            result[j] = match (follow.is_some(), best[j].take()) {
                (true, _) => Some((work, follow)),
                (false, b) => b,
            };
        }
        times.outputs += tt.elapsed().as_secs_f64();
        pending = next;
    }
    Ok(result)
}

/// Further people per view from the detector's boxes: each box that overlaps neither the view's
/// person (its keypoints' box) nor an earlier box by more than [`OTHER_PERSON_IOU`] is searched
/// from, as a new search; the people found, in working space, best box first.
#[allow(clippy::too_many_arguments)]
fn other_people(
    model: &mut Model,
    boxes: &[Vec<[f64; 5]>],
    states: &[ViewState],
    imgs: &[Option<RgbImage>],
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut usize,
) -> Result<Vec<Vec<Vec<[f64; 3]>>>> {
    let passes = if matches!(model.cfg.crop, CropRule::Mediapipe) {
        opts.start_passes.max(1)
    } else {
        0
    };
    let mut starts = vec![];
    for (v, bs) in boxes.iter().enumerate() {
        let mut taken: Vec<[f64; 4]> = states[v]
            .last
            .as_ref()
            .and_then(|l| track::keypoint_box(l, 0.3))
            .into_iter()
            .collect();
        for b in bs {
            let b = [b[0], b[1], b[2], b[3]];
            if taken.iter().any(|t| iou(t, &b) > OTHER_PERSON_IOU) {
                continue;
            }
            taken.push(b);
            if let Some(r) = roi_from_box(&b, &model.cfg) {
                starts.push((v, r, passes));
            }
        }
    }
    let found = body_passes(model, states, imgs, &starts, opts, times, runs, crops)?;
    let mut out = vec![vec![]; states.len()];
    for (&(v, _, _), f) in starts.iter().zip(found) {
        if let Some((work, _)) = f {
            out[v].push(work);
        }
    }
    Ok(out)
}

/// Detector boxes overlapping a person already found by more than this IoU are that person.
pub const OTHER_PERSON_IOU: f64 = 0.3;

/// The wearer's proposal box (the Aria head's cylinder projected into the view, and 0.3 m above
/// the head, which reaches above the Aria's centre) in working space.
fn wearer_box(s: &ViewState, head: &[f64; 3]) -> Option<[f64; 4]> {
    let cam = s.camera.as_ref()?;
    let (_, mut pts) = wearer::proposal(cam, head)?;
    pts.extend(cam.project(&nalgebra::Vector3::new(head[0], head[1], head[2] + 0.3)));
    let work: Vec<[f64; 3]> = pts
        .iter()
        .filter_map(|q| s.space.from_frame(*q))
        .map(|w| [w.x, w.y, 1.0])
        .collect();
    track::keypoint_box(&work, 0.5)
}

/// The first crop of a search from a person box (working space): MediaPipe's square 1.25 x the
/// box's longer side, upright; a box model's box as its crop rule scales it.
fn roi_from_box(b: &[f64; 4], cfg: &ModelConfig) -> Option<Roi> {
    let r = match cfg.crop {
        CropRule::Box { box_scale } => {
            Roi::boxed(*b, box_scale, cfg.size[0] as f64 / cfg.size[1] as f64)
        }
        _ => Roi::square_up(
            Vector2::new((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0),
            1.25 * (b[2] - b[0]).max(b[3] - b[1]),
            Vector2::new(0.0, -1.0),
        ),
    };
    r.is_valid().then_some(r)
}

/// A detector box must score above this to refine the wearer's proposal.
pub const DETECTOR_WEARER_SCORE: f64 = 0.7;
/// ... and overlap the proposal by more than this IoU.
pub const DETECTOR_WEARER_IOU: f64 = 0.3;

/// The person detector on the whole frames of the views `views`: each one's boxes in working
/// space, best first.
fn detect_boxes(
    detector: &mut Model,
    states: &[ViewState],
    imgs: &[Option<RgbImage>],
    views: &[usize],
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
) -> Result<Vec<Vec<[f64; 5]>>> {
    let [iw, ih] = detector.cfg.size;
    let jobs: Vec<(&RgbImage, PixelSpace, Roi)> = views
        .iter()
        .filter_map(|&v| {
            let img = imgs[v].as_ref()?;
            Some((
                img,
                states[v].space,
                whole_roi(&states[v].space, img, &detector.cfg),
            ))
        })
        .collect();
    let decoded = detector.run(&jobs, opts, times, runs)?;
    Ok(jobs
        .iter()
        .zip(decoded)
        .map(|((_, _, r), d)| {
            d.boxes
                .iter()
                .map(|b| {
                    let p0 = r.to_work(b[0], b[1], iw, ih);
                    let p1 = r.to_work(b[2], b[3], iw, ih);
                    [
                        p0.x.min(p1.x),
                        p0.y.min(p1.y),
                        p0.x.max(p1.x),
                        p0.y.max(p1.y),
                        b[4],
                    ]
                })
                .collect()
        })
        .collect())
}

/// The crop over a whole frame in the model's aspect (working space).
fn whole_roi(space: &PixelSpace, img: &RgbImage, cfg: &ModelConfig) -> Roi {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let centre = space
        .from_frame(Vector2::new(w / 2.0, h / 2.0))
        .unwrap_or(Vector2::new(w / 2.0, h / 2.0));
    let aspect = cfg.size[0] as f64 / cfg.size[1] as f64;
    let mut r = Roi::boxed([0.0, 0.0, w, h], 1.0, aspect);
    r.center = centre;
    r
}

/// A first crop for each view that has lost the person, from the other views: the body's
/// keypoints triangulated from the views still tracking it (their last frame), projected into
/// the lost view; their box, 1.25 x its longer side, upright. `None` where the view tracks, has
/// no frame or camera, or fewer than two calibrated views track the person.
fn seed_lost_views(states: &[ViewState], imgs: &[Option<RgbImage>]) -> Vec<Option<Roi>> {
    let mut seeds = vec![None; states.len()];
    let tracked: Vec<usize> = (0..states.len())
        .filter(|&v| states[v].last.is_some() && states[v].camera.is_some())
        .collect();
    if tracked.len() < 2 {
        return seeds;
    }
    let tri_opts = crate::triangulate::TriOptions::default();
    for v in 0..states.len() {
        if states[v].roi.is_some() || imgs[v].is_none() {
            continue;
        }
        let Some(cam) = states[v].camera else {
            continue;
        };
        let mut points = vec![];
        let count = states[tracked[0]].last.as_ref().map_or(0, Vec::len).min(33);
        for k in 0..count {
            let obs: Vec<crate::triangulate::cpu::Obs> = tracked
                .iter()
                .filter_map(|&w| {
                    let s = &states[w];
                    let p = s.last.as_ref()?[k];
                    if p[2] < 0.5 {
                        return None;
                    }
                    let q = s.space.to_frame(Vector2::new(p[0], p[1]))?;
                    let c = s.camera.as_ref()?;
                    match crate::triangulate::cpu::prepare(
                        w,
                        c,
                        [q.x as f32, q.y as f32, 1.0],
                        &tri_opts,
                    ) {
                        crate::triangulate::cpu::Prepared::Ok(o) => Some(o),
                        _ => None,
                    }
                })
                .collect();
            if obs.len() < 2 {
                continue;
            }
            let r = crate::triangulate::cpu::point(&obs, false, &[], &tri_opts);
            if r.status == crate::triangulate::Status::Valid {
                points.push(r.x);
            }
        }
        seeds[v] = roi_around(&cam, &states[v].space, points.iter());
    }
    seeds
}

/// A first crop around world points projected into a view: their box, 1.25 x its longer side,
/// upright (working space); `None` where fewer than two project.
fn roi_around<'a>(
    cam: &Camera,
    space: &PixelSpace,
    points: impl Iterator<Item = &'a nalgebra::Vector3<f64>>,
) -> Option<Roi> {
    let projected: Vec<[f64; 3]> = points
        .filter_map(|x| cam.project(x).and_then(|q| space.from_frame(q)))
        .map(|uv| [uv.x, uv.y, 1.0])
        .collect();
    let b = track::keypoint_box(&projected, 0.5)?;
    let side = (b[2] - b[0]).max(b[3] - b[1]) * 1.25;
    let centre = Vector2::new((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let r = Roi::square_up(centre, side.max(16.0), Vector2::new(0.0, -1.0));
    r.is_valid().then_some(r)
}

/// The elbow and wrist of the person's left and right arm in a body model's keypoint order
/// (`None`: a body output without arms).
fn arm_points(kind: &OutputKind) -> Option<[(usize, usize); 2]> {
    match kind {
        OutputKind::MediapipePose { .. } => Some([(13, 15), (14, 16)]),
        OutputKind::Heatmap { .. } | OutputKind::Simcc { .. } => Some([(7, 9), (8, 10)]),
        _ => None,
    }
}

/// The hand model on both hands of every view with a body this frame; fills the 67-point
/// hand blocks (frame pixels). Each hand's first crop comes from a BlazePose body's wrist and
/// hand points; where there is none (other body models, unsure hand points) or the hand model
/// does not see a hand there, from the palm the palm detector (when configured) finds in a
/// square about the wrist, nearest the body's wrist; then the hand model runs once more on the
/// crop its own landmarks give. Returns per view the hands found from a palm.
#[allow(clippy::too_many_arguments)]
fn hands_frame(
    model: &mut Model,
    palm: Option<&mut Model>,
    body_kind: &OutputKind,
    states: &[ViewState],
    imgs: &[Option<RgbImage>],
    bodies: &[Vec<Vec<[f64; 3]>>],
    people: &mut [Vec<Keypoints67>],
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut [usize; 2],
) -> Result<Vec<usize>> {
    let mut palm_seeds = vec![0usize; states.len()];
    let Some(arms) = arm_points(body_kind) else {
        return Ok(palm_seeds);
    };
    let blazepose = matches!(body_kind, OutputKind::MediapipePose { .. });
    // ((view, person), left hand, first crop from the body, palm search crop).
    type Hand = ((usize, usize), bool, Option<Roi>, Option<Roi>);
    let mut hands: Vec<Hand> = vec![];
    for (v, list) in bodies.iter().enumerate() {
        if imgs[v].is_none() {
            continue;
        }
        for (p, body) in list.iter().enumerate() {
            for (left, (elbow, wrist)) in [(true, arms[0]), (false, arms[1])] {
                let from_body = if blazepose {
                    let (w, pk, i) = if left { (15, 17, 19) } else { (16, 18, 20) };
                    (body[w][2].min(body[pk][2]).min(body[i][2]) >= 0.3)
                        .then(|| track::hand_roi_from_body(body, left))
                        .flatten()
                } else {
                    None
                };
                let search = (palm.is_some() && body[elbow][2].min(body[wrist][2]) >= 0.3)
                    .then(|| track::palm_search_roi(&body[elbow], &body[wrist]))
                    .flatten();
                if from_body.is_some() || search.is_some() {
                    hands.push(((v, p), left, from_body, search));
                }
            }
        }
    }
    let crop_of = |i: usize, r: Roi| {
        let v = hands[i].0 .0;
        (
            imgs[v].as_ref().expect("views with bodies have frames"),
            states[v].space,
            r,
        )
    };
    // The crop each found hand is tracked to (from its landmarks).
    let mut next: Vec<Option<Roi>> = vec![None; hands.len()];
    let mut seeded = vec![false; hands.len()];
    let from_body: Vec<(usize, Roi)> = (0..hands.len())
        .filter_map(|i| hands[i].2.map(|r| (i, r)))
        .collect();
    for (i, r) in hand_pass(model, &from_body, &crop_of, opts, times, runs, crops)? {
        next[i] = r.and_then(|work| track::hand_roi_from_landmarks(&work));
    }
    if let Some(pm) = palm {
        let [pw, ph] = pm.cfg.size;
        let searched: Vec<(usize, Roi)> = (0..hands.len())
            .filter(|&i| next[i].is_none())
            .filter_map(|i| hands[i].3.map(|r| (i, r)))
            .collect();
        let decoded = run_hand_crops(pm, &searched, &crop_of, opts, times, runs, crops)?;
        let tt = Instant::now();
        let mut from_palm: Vec<(usize, Roi)> = vec![];
        for (&(i, search), d) in searched.iter().zip(decoded) {
            let ((v, p), left, _, _) = hands[i];
            let (elbow, wrist) = arms[usize::from(!left)];
            let body = &bodies[v][p];
            let w = Vector2::new(body[wrist][0], body[wrist][1]);
            let forearm = (w - Vector2::new(body[elbow][0], body[elbow][1])).norm();
            // The palm whose wrist is nearest the body's wrist, within reach of it.
            let nearest = d
                .palms
                .iter()
                .map(|q| palm::WorkPalm::new(q, &search, pw, ph))
                .filter(|q| (q.wrist - w).norm() < track::PALM_WRIST_REACH * forearm)
                .min_by(|a, b| (a.wrist - w).norm().total_cmp(&(b.wrist - w).norm()));
            if let Some(r) = nearest.and_then(|q| q.hand_roi(track::HAND_MIN_SIDE * forearm)) {
                from_palm.push((i, r));
            }
        }
        times.outputs += tt.elapsed().as_secs_f64();
        for (i, r) in hand_pass(model, &from_palm, &crop_of, opts, times, runs, crops)? {
            next[i] = r.and_then(|work| track::hand_roi_from_landmarks(&work));
            seeded[i] = true;
        }
    }
    // The last pass, from the landmarks: the hand's keypoints.
    let tracked: Vec<(usize, Roi)> = (0..hands.len())
        .filter_map(|i| next[i].map(|r| (i, r)))
        .collect();
    for (i, r) in hand_pass(model, &tracked, &crop_of, opts, times, runs, crops)? {
        let Some(work) = r else { continue };
        let ((v, p), left, _, _) = hands[i];
        palm_seeds[v] += usize::from(seeded[i]);
        let first = if left { kp::LEFT_HAND } else { kp::RIGHT_HAND };
        let person = &mut people[v][p];
        for (j, q) in to_frame_points(&states[v].space, &work)
            .into_iter()
            .enumerate()
        {
            person[first + j] = q;
        }
    }
    Ok(palm_seeds)
}

/// `model` (the hand model or the palm detector) on the crops `jobs` (hand index, crop), counted
/// as hand crops.
#[allow(clippy::too_many_arguments)]
fn run_hand_crops<'a>(
    model: &mut Model,
    jobs: &[(usize, Roi)],
    crop_of: &dyn Fn(usize, Roi) -> (&'a RgbImage, PixelSpace, Roi),
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut [usize; 2],
) -> Result<Vec<decode::Decoded>> {
    let batch: Vec<(&RgbImage, PixelSpace, Roi)> =
        jobs.iter().map(|&(i, r)| crop_of(i, r)).collect();
    crops[1] += batch.len();
    model.run(&batch, opts, times, runs)
}

/// A hand's 21 landmarks (working space, confidence).
type Landmarks = Vec<[f64; 3]>;

/// One run of the hand model over the crops `jobs` (hand index, crop): per job its landmarks
/// (working space) where it sees a hand (presence at least `--min-presence`).
fn hand_pass<'a>(
    model: &mut Model,
    jobs: &[(usize, Roi)],
    crop_of: &dyn Fn(usize, Roi) -> (&'a RgbImage, PixelSpace, Roi),
    opts: &DetectOptions,
    times: &mut StageTimes,
    runs: &mut usize,
    crops: &mut [usize; 2],
) -> Result<Vec<(usize, Option<Landmarks>)>> {
    if jobs.is_empty() {
        return Ok(vec![]);
    }
    let [iw, ih] = model.cfg.size;
    let decoded = run_hand_crops(model, jobs, crop_of, opts, times, runs, crops)?;
    let tt = Instant::now();
    let out = jobs
        .iter()
        .zip(decoded)
        .map(|(&(i, r), d)| {
            let seen = d.presence >= opts.min_presence;
            (i, seen.then(|| r.points_to_work(&d.points, iw, ih)))
        })
        .collect();
    times.outputs += tt.elapsed().as_secs_f64();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_model_outputs_become_missing_points() {
        let pts = [
            [10.0, 20.0, 0.9],
            [f64::NAN, 1.0, 0.9],
            [1.0, 2.0, f64::NAN],
            [f64::INFINITY, 1.0, 1.0],
            [3.0, 4.0, 1.5],
        ];
        let out = to_frame_points(&PixelSpace::Frame, &pts);
        assert_eq!(out[0], [10.0, 20.0, 0.9]);
        assert!(out[1..4].iter().all(|p| *p == [0.0; 3]));
        assert_eq!(out[4], [3.0, 4.0, 1.0]);
    }
}
