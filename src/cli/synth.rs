//! `ehm-gpu synth`: a synthetic take written as a take folder.

use clap::ValueEnum;
use ehm_gpu::io::manifest::SpaceSpec;
use ehm_gpu::io::openpose::{BodyLayout, Layout};
use ehm_gpu::model::SmplhModel;
use ehm_gpu::synth::{self, DetectOptions, MotionOptions, SynthOptions, WriteOptions};
use ehm_gpu::Result;
use std::path::PathBuf;
use std::time::Instant;

/// Keypoint pixel space of the written files.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Space {
    /// Distorted pixels of the KB4 calibration (3840x2160).
    Raw,
    /// The paper's: pinhole new_K with balance 0.8 at 1920x1080.
    Undistorted,
}

/// OpenPose JSON layout.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum LayoutArg {
    /// Ego-Exo4D-HM: all 67 points in pose_keypoints_2d.
    Hm67,
    /// Standard OpenPose: BODY_25 plus hand_left / hand_right arrays.
    Standard,
    /// OpenPose BODY_25B (no neck, mid-hip or hands), declared in take.json.
    Body25b,
    /// HALPE_26 (AlphaPose, RTMPose; no hands), declared in take.json.
    Halpe26,
    /// COCO-17 (no neck, mid-hip, feet or hands), declared in take.json.
    Coco17,
    /// COCO-WholeBody's 133 points (the hands in the pose array), declared in take.json.
    Coco133,
    /// BlazePose-33 with MediaPipe Holistic's hands (no neck, mid-hip or small toes), declared in
    /// take.json.
    Blazepose33,
}

/// Arguments of `synth`.
#[derive(clap::Args)]
pub struct SynthArgs {
    /// Output take folder (created; must be absent or empty).
    #[arg(long)]
    out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = SynthOptions::default().frames)]
    frames: usize,
    /// Number of exo cameras.
    #[arg(long, default_value_t = SynthOptions::default().views)]
    views: usize,
    /// Seed of the take (motion, rig, detector noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frame rate.
    #[arg(long, default_value_t = SynthOptions::default().fps)]
    fps: f64,
    /// Generate the motion at this rate, a whole multiple of --fps, and keep every k-th frame:
    /// the same seed then gives the same motion at, say, 60 and 30 fps.
    #[arg(long)]
    motion_fps: Option<f64>,
    /// Body keypoint noise, std per coordinate in pixels at 3840 width.
    #[arg(long, default_value_t = DetectOptions::default().body_noise_px)]
    noise_body_px: f64,
    /// Hand keypoint noise, std per coordinate in pixels at 3840 width.
    #[arg(long, default_value_t = DetectOptions::default().hand_noise_px)]
    noise_hand_px: f64,
    /// Share of visible keypoints dropped by occlusion.
    #[arg(long, default_value_t = DetectOptions::default().dropout)]
    dropout: f64,
    /// Share of kept keypoints made gross outliers.
    #[arg(long, default_value_t = DetectOptions::default().outliers)]
    outliers: f64,
    /// No bystander.
    #[arg(long)]
    no_bystander: bool,
    /// Let the pose leave the joint-limit boxes by up to this many radians (slow smooth offsets
    /// on every body and hand joint), as real motion capture does; 0 keeps it within them.
    #[arg(long, default_value_t = 0.0)]
    beyond_limits: f64,
    /// Keypoint pixel space.
    #[arg(long, value_enum, default_value_t = Space::Raw)]
    space: Space,
    /// OpenPose layout.
    #[arg(long, value_enum, default_value_t = LayoutArg::Hm67)]
    layout: LayoutArg,
    /// SMPL-H model.npz to animate. Default: the built-in synthetic model
    /// `ehm_gpu::model::synth::model(0)` (`ehm-gpu synth-model --seed 0 --out M.npz` writes it);
    /// fit the take with the same model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Detector-like offsets of the wearer's hips, shoulders, ankles and ears (2-5 cm, in the
    /// detections and the ground truth alike).
    #[arg(long, value_enum, default_value_t = synth::offsets::OffsetProfile::None)]
    keypoint_offsets: synth::offsets::OffsetProfile,
    /// How the detector scores its keypoints.
    #[arg(long, value_enum, default_value_t = synth::detect::ConfProfile::Default)]
    conf_profile: synth::detect::ConfProfile,
    /// A view noisier than the others: CAM=FACTOR (e.g. cam02=3) multiplies its keypoint noise;
    /// repeatable.
    #[arg(long, value_name = "CAM=FACTOR")]
    view_noise: Vec<String>,
    /// A view whose clock is off: CAM=FRAMES (e.g. cam03=2.5): its frame t + FRAMES shows what
    /// the others show at frame t; rounded to the motion's rate (--motion-fps for sub-frame
    /// offsets); repeatable.
    #[arg(long, value_name = "CAM=FRAMES", allow_hyphen_values = true)]
    time_offset: Vec<String>,
}

/// Per-view values of `flag` (CAM=VALUE, repeatable) for `views` cameras named cam01, cam02, ...;
/// `default` elsewhere, values at least `min` where given.
fn per_view(
    flag: &str,
    specs: &[String],
    views: usize,
    default: f64,
    min: Option<f64>,
) -> Result<Vec<f64>> {
    let mut out = vec![default; views];
    for spec in specs {
        let bad = || {
            let bound = min.map(|m| format!(" >= {m}")).unwrap_or_default();
            ehm_gpu::Error::usage(format!(
                "--{flag} {spec:?}: expected CAM=VALUE with CAM one of cam01..cam{views:02} and a finite VALUE{bound}"
            ))
        };
        let (cam, f) = spec.split_once('=').ok_or_else(bad)?;
        let v = cam
            .trim()
            .strip_prefix("cam")
            .and_then(|n| n.parse::<usize>().ok())
            .filter(|&n| (1..=views).contains(&n))
            .ok_or_else(bad)?;
        let f: f64 = f.trim().parse().map_err(|_| bad())?;
        if !(f.is_finite() && min.is_none_or(|m| f >= m)) {
            return Err(bad());
        }
        out[v - 1] = f;
    }
    Ok(out)
}

pub fn run(a: &SynthArgs) -> Result<()> {
    let start = Instant::now();
    let model = match &a.model {
        Some(p) => SmplhModel::load(p)?,
        None => ehm_gpu::model::synth::model(0),
    };
    let mut detect = DetectOptions {
        body_noise_px: a.noise_body_px,
        hand_noise_px: a.noise_hand_px,
        dropout: a.dropout,
        outliers: a.outliers,
        view_noise: per_view("view-noise", &a.view_noise, a.views, 1.0, Some(0.0))?,
        ..DetectOptions::default()
    };
    a.conf_profile.apply(&mut detect);
    let opts = SynthOptions {
        frames: a.frames,
        views: a.views,
        seed: a.seed,
        fps: a.fps,
        motion_fps: a.motion_fps,
        bystander: !a.no_bystander,
        motion: MotionOptions {
            beyond_limits: a.beyond_limits,
            ..MotionOptions::default()
        },
        detect,
        keypoint_offsets: a.keypoint_offsets,
        time_offsets: per_view("time-offset", &a.time_offset, a.views, 0.0, None)?,
        ..SynthOptions::default()
    };
    let take = synth::generate(&model, &opts)?;
    let generated = start.elapsed().as_secs_f64();
    let w = synth::write_take(
        &a.out,
        &take,
        &WriteOptions {
            layout: match a.layout {
                LayoutArg::Hm67 => Layout::Hm67,
                LayoutArg::Standard => Layout::Standard,
                LayoutArg::Body25b => Layout::Declared(BodyLayout::Body25b),
                LayoutArg::Halpe26 => Layout::Declared(BodyLayout::Halpe26),
                LayoutArg::Coco17 => Layout::Declared(BodyLayout::Coco17),
                LayoutArg::Coco133 => Layout::Declared(BodyLayout::Coco133),
                LayoutArg::Blazepose33 => Layout::Declared(BodyLayout::Blazepose33),
            },
            space: match a.space {
                Space::Raw => SpaceSpec::Raw,
                Space::Undistorted => WriteOptions::paper_space(),
            },
            ..WriteOptions::default()
        },
    )?;
    let name = |v: Option<clap::builder::PossibleValue>| v.map(|v| v.get_name().to_string());
    println!(
        "wrote synthetic take {} to {}: {} frames at {} fps, {} views (space {}, layout {})",
        w.name,
        w.dir.display(),
        w.frames,
        opts.fps,
        w.views,
        name(a.space.to_possible_value()).unwrap_or_default(),
        name(a.layout.to_possible_value()).unwrap_or_default()
    );
    println!(
        "  keypoint files {}: {} people ({} wearer, {} bystander), {} keypoints dropped by the space",
        w.keypoint_files, w.people, w.wearer_entries, w.bystander_entries, w.dropped_keypoints
    );
    println!(
        "  trajectory {} samples; ground truth {} frames (body 17, hands 42 joints, SMPL-H motion{})",
        w.trajectory_samples,
        w.frames,
        if take.bystander.is_some() {
            ", bystander motion"
        } else {
            ""
        }
    );
    println!(
        "  {} files, {:.1} MB in {:.2} s ({:.2} s generating)",
        w.files.len(),
        w.bytes as f64 / 1e6,
        start.elapsed().as_secs_f64(),
        generated
    );
    println!("  model: {} (fit with the same model)", model.source);
    Ok(())
}
