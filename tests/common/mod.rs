//! Shared helpers for the integration tests.
#![allow(dead_code)]

pub mod cli;
pub mod onnx;

use std::path::PathBuf;

/// Whether the tests run under CI (`CI=true`), where nothing may be skipped.
pub fn under_ci() -> bool {
    std::env::var("CI")
        .map(|v| v == "true" || v == "1")
        .unwrap_or(false)
}

/// The shared folder (`$EHM_SHARED`, else `../shared` beside the crate).
pub fn shared_root() -> PathBuf {
    std::env::var_os("EHM_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"))
}

/// `../shared/<rel>`, if it exists.
pub fn shared_file(rel: &str) -> Option<PathBuf> {
    let p = shared_root().join(rel);
    p.exists().then_some(p)
}

use ehm_gpu::backend::gpu::AdapterRequest;
use ehm_gpu::backend::{Backend, CpuBackend, GpuBackend};
use libtest_mimic::{Arguments, Failed, Trial};
use std::sync::{Arc, OnceLock};

static GPU: OnceLock<Result<Arc<GpuBackend>, String>> = OnceLock::new();

/// The GPU backend on any adapter (lavapipe included), opened once per test binary and shared by
/// its trials (so kernels compile once), or why it could not be opened.
pub fn gpu() -> Result<Arc<GpuBackend>, String> {
    GPU.get_or_init(|| {
        let req = AdapterRequest::from_env(true).map_err(|e| e.to_string())?;
        GpuBackend::new(&req)
            .map(|b| {
                eprintln!("GPU adapter: {}", b.ctx.describe());
                Arc::new(b)
            })
            .map_err(|e| e.to_string())
    })
    .clone()
}

/// What a trial needs beyond the CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// A GPU adapter.
    Gpu,
    /// `../shared/<path>`.
    Shared(&'static str),
    /// A running SLURM cluster (`sinfo` answers; CI starts a single-node one).
    Slurm,
    /// `ffmpeg` and `ffprobe` on PATH (CI installs Debian's).
    Ffmpeg,
    /// Blender (`blender` on PATH or `EHM_BLENDER`) with numpy for its glTF importer.
    Blender,
    /// The ONNX Runtime library at `ORT_DYLIB_PATH` (CI downloads the onnxruntime wheel's).
    Ort,
    /// Pose2Sim's walking demo videos (`cam01.mp4` .. `cam04.mp4`) in the folder
    /// `EHM_POSE2SIM_WALK`, and the demo's calibration `../calibration/Calib.qca.txt` beside it
    /// (CI unpacks both from the pose2sim wheel on PyPI).
    Pose2simWalk,
    /// Pose2Sim's two-person demo (`videos/cam01.mp4` .. `cam04.mp4` and
    /// `calibration/Calib.qca.txt`) in the folder `EHM_POSE2SIM_MULTI` (CI unpacks it from the
    /// pose2sim wheel on PyPI).
    Pose2simMulti,
    /// The OpenPose BODY_25B detections Pose2Sim shipped for its walking trial
    /// (`cam01_json` .. `cam04_json`, 100 files each) in the folder `EHM_POSE2SIM_OPENPOSE` (CI
    /// unpacks them from the pose2sim 0.6.1 wheel on PyPI).
    Pose2simOpenpose,
    /// Caliscope's real 4-webcam test session `4_cam_recording` (`camera_array.toml`, MediaPipe
    /// Holistic points `recordings/recording_1/HOLISTIC/xy_HOLISTIC.csv` and Caliscope's own
    /// triangulation `xyz_HOLISTIC.csv` beside them) in the folder `EHM_CALISCOPE_SESSION` (CI
    /// unpacks it from the caliscope 0.7.5 source archive on PyPI).
    Caliscope,
}

/// Why a trial cannot run here, if it cannot.
fn missing(needs: &[Need]) -> Option<String> {
    for n in needs {
        match n {
            Need::Gpu => {
                if let Err(e) = gpu() {
                    return Some(format!("no GPU adapter ({e})"));
                }
            }
            Need::Slurm => {
                let up = std::process::Command::new("sinfo")
                    .args(["-h", "-o", "%T"])
                    .output()
                    .map(|o| o.status.success() && !o.stdout.is_empty())
                    .unwrap_or(false);
                if !up {
                    return Some(
                        "no SLURM cluster (sinfo does not answer; .ci/run starts one)".into(),
                    );
                }
            }
            Need::Ffmpeg => {
                let runs = |p: &str| {
                    std::process::Command::new(p)
                        .arg("-version")
                        .output()
                        .is_ok_and(|o| o.status.success())
                };
                if !(runs("ffmpeg") && runs("ffprobe")) {
                    return Some("no ffmpeg/ffprobe on PATH (.ci/run installs them)".into());
                }
            }
            Need::Blender => {
                let b = std::env::var("EHM_BLENDER").unwrap_or_else(|_| "blender".into());
                let runs = std::process::Command::new(&b)
                    .args(["-b", "--factory-startup", "--python-expr", "import numpy"])
                    .args(["--python-exit-code", "1"])
                    .output()
                    .is_ok_and(|o| o.status.success());
                if !runs {
                    return Some(format!(
                        "no Blender with numpy ({b}; .ci/run installs Debian's blender and python3-numpy)"
                    ));
                }
            }
            Need::Pose2simWalk => {
                let ok = std::env::var_os("EHM_POSE2SIM_WALK").is_some_and(|p| {
                    let p = std::path::Path::new(&p);
                    (1..=4).all(|c| p.join(format!("cam0{c}.mp4")).is_file())
                        && p.join("../calibration/Calib.qca.txt").is_file()
                });
                if !ok {
                    return Some(
                        "EHM_POSE2SIM_WALK does not name a folder with cam01.mp4 .. cam04.mp4 and ../calibration/Calib.qca.txt (.ci/run unpacks Pose2Sim's walking demo from the pose2sim wheel)".into(),
                    );
                }
            }
            Need::Pose2simMulti => {
                let ok = std::env::var_os("EHM_POSE2SIM_MULTI").is_some_and(|p| {
                    let p = std::path::Path::new(&p);
                    (1..=4).all(|c| p.join(format!("videos/cam0{c}.mp4")).is_file())
                        && p.join("calibration/Calib.qca.txt").is_file()
                });
                if !ok {
                    return Some(
                        "EHM_POSE2SIM_MULTI does not name a folder with videos/cam01.mp4 .. cam04.mp4 and calibration/Calib.qca.txt (.ci/run unpacks Pose2Sim's two-person demo from the pose2sim wheel)".into(),
                    );
                }
            }
            Need::Pose2simOpenpose => {
                let ok = std::env::var_os("EHM_POSE2SIM_OPENPOSE").is_some_and(|p| {
                    let p = std::path::Path::new(&p);
                    (1..=4).all(|c| {
                        std::fs::read_dir(p.join(format!("cam0{c}_json")))
                            .is_ok_and(|d| d.count() == 100)
                    })
                });
                if !ok {
                    return Some(
                        "EHM_POSE2SIM_OPENPOSE does not name a folder with cam01_json .. cam04_json of 100 files each (.ci/run unpacks the walking trial's OpenPose detections from the pose2sim 0.6.1 wheel)".into(),
                    );
                }
            }
            Need::Caliscope => {
                let ok = std::env::var_os("EHM_CALISCOPE_SESSION").is_some_and(|p| {
                    let p = std::path::Path::new(&p);
                    let h = p.join("recordings/recording_1/HOLISTIC");
                    p.join("camera_array.toml").is_file()
                        && h.join("xy_HOLISTIC.csv").is_file()
                        && h.join("xyz_HOLISTIC.csv").is_file()
                });
                if !ok {
                    return Some(
                        "EHM_CALISCOPE_SESSION does not name Caliscope's 4_cam_recording session (camera_array.toml, recordings/recording_1/HOLISTIC/xy_HOLISTIC.csv and xyz_HOLISTIC.csv; .ci/run unpacks it from the caliscope 0.7.5 source archive)".into(),
                    );
                }
            }
            Need::Ort => {
                let ok = std::env::var_os("ORT_DYLIB_PATH")
                    .is_some_and(|p| std::path::Path::new(&p).is_file());
                if !ok {
                    return Some(
                        "ORT_DYLIB_PATH does not name ONNX Runtime's library (.ci/run downloads the onnxruntime wheel and sets it)".into(),
                    );
                }
            }
            Need::Shared(rel) => {
                if shared_file(rel).is_none() {
                    return Some(format!(
                        "{} not found (set EHM_SHARED to the shared folder)",
                        shared_root().join(rel).display()
                    ));
                }
            }
        }
    }
    None
}

/// A trial running `f`: outside CI it is ignored (reported as such, with the reason on stderr)
/// when something in `needs` is missing; under CI it runs and fails with the reason instead.
pub fn trial(name: impl Into<String>, needs: &[Need], f: impl FnOnce() + Send + 'static) -> Trial {
    let name = name.into();
    let why = missing(needs);
    let ignored = why.is_some() && !under_ci();
    if let (true, Some(w)) = (ignored, &why) {
        eprintln!("ignored {name}: {w}");
    }
    Trial::test(name, move || {
        if let Some(w) = why {
            return Err(Failed::from(format!("CI=true but {w}")));
        }
        f();
        Ok(())
    })
    .with_ignored_flag(ignored)
}

/// A trial of `f` on the CPU backend and one on the GPU backend: `name [cpu]`, `name [gpu]`.
pub fn on_backends(
    name: &str,
    needs: &[Need],
    f: impl Fn(&dyn Backend) + Send + Sync + 'static,
) -> Vec<Trial> {
    let f = Arc::new(f);
    let g = f.clone();
    let mut gneeds = needs.to_vec();
    gneeds.push(Need::Gpu);
    vec![
        trial(
            format!("{name} [cpu]"),
            needs,
            move || f(&CpuBackend::new()),
        ),
        trial(format!("{name} [gpu]"), &gneeds, move || {
            g(gpu().expect("checked").as_ref())
        }),
    ]
}

/// Runs `trials` like the built-in harness (filters, --ignored, --include-ignored, ...).
pub fn run(trials: Vec<Trial>) -> ! {
    libtest_mimic::run(&Arguments::from_args(), trials).exit()
}

/// `../shared/<rel>` for a trial that declared `Need::Shared(rel)`.
pub fn shared_path(rel: &str) -> PathBuf {
    shared_file(rel).unwrap_or_else(|| panic!("{rel} is missing from the shared folder"))
}

/// Both backends, CPU first (a trial that uses it declares `Need::Gpu`).
pub fn backends() -> Vec<Box<dyn Backend>> {
    vec![
        Box::new(CpuBackend::new()),
        Box::new(gpu().expect("a GPU trial declares Need::Gpu")),
    ]
}

/// A seeded random motion: poses with angles up to `max_angle` per joint, shapes up to 2.
pub fn random_motion(frames: usize, seed: u64, max_angle: f64) -> ehm_gpu::model::Motion {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut m = ehm_gpu::model::Motion::zeros(frames);
    for t in 0..frames {
        let mut p = [0.0; 156];
        for j in 0..52 {
            let axis = [
                rng.random_range(-1.0..1.0f64),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ];
            let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
                .sqrt()
                .max(1e-9);
            let a = rng.random_range(0.0..max_angle);
            for k in 0..3 {
                p[3 * j + k] = axis[k] / n * a;
            }
        }
        m.set_full_pose(t, &p);
        for k in 0..3 {
            m.trans[[t, k]] = rng.random_range(-2.0..2.0);
        }
    }
    m.betas = ndarray::Array2::from_shape_fn((frames, 16), |_| rng.random_range(-2.0..2.0));
    m
}

use ehm_gpu::geometry::camera::{Camera, CameraTable, Distortion, Intrinsics, Pose};
use nalgebra::Vector3;

/// `views` GoPro-like fisheye cameras on a circle of radius 3 m at 1.5 m height, looking at the
/// point (0, 0, 1) of a Z-up world.
pub fn ring_cameras(views: usize) -> Vec<Camera> {
    (0..views)
        .map(|v| {
            let a = std::f64::consts::TAU * v as f64 / views as f64 + 0.3;
            let eye = Vector3::new(3.0 * a.cos(), 3.0 * a.sin(), 1.2 + 0.3 * (v % 3) as f64);
            Camera {
                intrinsics: Intrinsics {
                    width: 3840,
                    height: 2160,
                    fx: 1800.0 + 10.0 * v as f64,
                    fy: 1795.0 + 10.0 * v as f64,
                    cx: 1920.0 + 3.0 * v as f64,
                    cy: 1080.0 - 2.0 * v as f64,
                    distortion: Distortion::Fisheye([0.04, -0.01, 0.002, -0.0004]),
                },
                pose: Pose::look_at(
                    &eye,
                    &Vector3::new(0.0, 0.0, 1.0),
                    &Vector3::new(0.0, 0.0, 1.0),
                ),
            }
        })
        .collect()
}

/// A synthetic triangulation problem: ground-truth points (T, 67, 3) inside a body-sized box around
/// (0, 0, 1), their projections with Gaussian noise `noise_px`, confidences 0.7..1, and a share
/// `outliers` of gross outliers (uniform in the image, low-ish confidence).
pub fn tri_scene(
    frames: usize,
    views: usize,
    noise_px: f64,
    outliers: f64,
    seed: u64,
) -> (CameraTable, ndarray::Array4<f32>, ndarray::Array3<f64>) {
    use rand::{RngExt, SeedableRng};

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let cams = ring_cameras(views);
    let mut gt = ndarray::Array3::zeros((frames, 67, 3));
    let mut kp = ndarray::Array4::<f32>::zeros((views, frames, 67, 3));
    for t in 0..frames {
        for k in 0..67 {
            let p = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(0.1..1.9),
            );
            for c in 0..3 {
                gt[[t, k, c]] = p[c];
            }
            for (v, cam) in cams.iter().enumerate() {
                let Some(uv) = cam.project(&p) else { continue };
                let o = corrupt(&mut rng, uv.x, uv.y, noise_px, outliers);
                for c in 0..3 {
                    kp[[v, t, k, c]] = o[c];
                }
            }
        }
    }
    (CameraTable::fixed(cams, frames), kp, gt)
}

/// A plausible random motion: each non-root joint inside its limits (a random point of the middle
/// half of each range), a Z-up root facing a random heading, translations near the origin.
pub fn limited_motion(frames: usize, seed: u64) -> ehm_gpu::model::Motion {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let lim = ehm_gpu::model::limits::limits();
    let mut m = ehm_gpu::model::Motion::zeros(frames);
    let base: Vec<f64> = (0..153)
        .map(|i| {
            let (lo, hi) = lim[i / 3][i % 3];
            let mid = 0.5 * (lo + hi);
            mid + rng.random_range(-0.25..0.25) * (hi - lo)
        })
        .collect();
    for t in 0..frames {
        let mut p = [0.0; 156];
        // Y-up model to Z-up world, then a heading.
        let yaw = 0.3 + 0.02 * t as f64;
        let r = nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), yaw)
            * nalgebra::Rotation3::from_axis_angle(
                &nalgebra::Vector3::x_axis(),
                std::f64::consts::FRAC_PI_2,
            );
        let w = r.scaled_axis();
        p[..3].copy_from_slice(w.as_slice());
        for i in 0..153 {
            let (lo, hi) = lim[i / 3][i % 3];
            let x = base[i] + 0.05 * (hi - lo) * ((t as f64) * 0.2 + i as f64).sin();
            p[3 + i] = x.clamp(lo + 0.01, hi - 0.01);
        }
        m.set_full_pose(t, &p);
        m.trans[[t, 0]] = 0.1 * (t as f64 * 0.1).sin();
        m.trans[[t, 1]] = 0.05 * t as f64 * 0.1;
        m.trans[[t, 2]] = 1.0;
    }
    for l in 0..16 {
        m.betas[[0, l]] = rng.random_range(-0.8..0.8);
    }
    m
}

/// A fit scene: the 2D keypoints of `motion` seen by `views` ring cameras with `noise_px` pixel
/// noise and a share `outliers` of gross outliers, plus the ground-truth keypoints (T, 67, 3).
pub fn fit_scene(
    model: &ehm_gpu::model::SmplhModel,
    motion: &ehm_gpu::model::Motion,
    views: usize,
    noise_px: f64,
    outliers: f64,
    seed: u64,
) -> (CameraTable, ndarray::Array4<f32>, ndarray::Array3<f64>) {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let t_n = motion.frames();
    let cams = CameraTable::fixed(ring_cameras(views), t_n);
    let out = ehm_gpu::model::lbs::skin(model, motion, false);
    let gt = ehm_gpu::model::lbs::openpose_keypoints(&out.joints);
    let mut kp = ndarray::Array4::<f32>::zeros((views, t_n, 67, 3));
    for v in 0..views {
        for t in 0..t_n {
            for k in 0..67 {
                let x = Vector3::new(gt[[t, k, 0]], gt[[t, k, 1]], gt[[t, k, 2]]);
                let Some(uv) = cams.get(v, t).project(&x) else {
                    continue;
                };
                let o = corrupt(&mut rng, uv.x, uv.y, noise_px, outliers);
                for c in 0..3 {
                    kp[[v, t, k, c]] = o[c];
                }
            }
        }
    }
    (cams, kp, gt)
}

/// The wearer's detections, cameras and head track of an in-memory synthetic take.
pub fn synth_inputs(
    take: &ehm_gpu::synth::SynthTake,
) -> (CameraTable, ndarray::Array4<f32>, Vec<Option<[f64; 3]>>) {
    let v_n = take.cameras.len();
    let t_n = take.motion.frames();
    let cams = CameraTable::fixed(take.cameras.iter().map(|(_, c)| *c).collect(), t_n);
    let mut kp = ndarray::Array4::<f32>::zeros((v_n, t_n, 67, 3));
    for v in 0..v_n {
        for t in 0..t_n {
            if let Some(w) = take.detections.wearer[v][t] {
                let p = &take.detections.people[v][t][w];
                for k in 0..67 {
                    for c in 0..3 {
                        kp[[v, t, k, c]] = p[k][c] as f32;
                    }
                }
            }
        }
    }
    let head = take
        .device_poses
        .iter()
        .map(|d| Some(d.t_world_device))
        .collect();
    (cams, kp, head)
}

/// A detector-like observation of pixel (x, y): Gaussian noise and confidence 0.7..1, or with
/// probability `outliers` a uniform point of a 3840 x 2160 image with confidence 0.61..0.9.
pub fn corrupt(
    rng: &mut rand_chacha::ChaCha8Rng,
    x: f64,
    y: f64,
    noise_px: f64,
    outliers: f64,
) -> [f32; 3] {
    use rand::RngExt;
    use rand_distr::{Distribution, StandardNormal};
    if rng.random::<f64>() < outliers {
        let (a, b) = (rng.random_range(0.0..3840.0), rng.random_range(0.0..2160.0));
        return [a as f32, b as f32, rng.random_range(0.61..0.9) as f32];
    }
    let n1: f64 = StandardNormal.sample(rng);
    let n2: f64 = StandardNormal.sample(rng);
    [
        (x + noise_px * n1) as f32,
        (y + noise_px * n2) as f32,
        rng.random_range(0.7..1.0) as f32,
    ]
}

/// A triangulation that found every point exactly at the ground truth `gt` (T, 67, 3), seen by
/// every one of `views` views.
pub fn exact_triangulation(
    gt: &ndarray::Array3<f64>,
    views: usize,
) -> ehm_gpu::triangulate::TriOutput {
    let frames = gt.shape()[0];
    let mut tri = ehm_gpu::triangulate::TriOutput::empty(frames, views);
    tri.status.fill(0);
    tri.inliers.fill(1);
    tri.points = gt.mapv(|x| x as f32);
    tri
}

/// The fit problem of a scene with default options.
pub fn fit_problem(
    model: &ehm_gpu::model::SmplhModel,
    cams: &CameraTable,
    kp: &ndarray::Array4<f32>,
    tri: &ehm_gpu::triangulate::TriOutput,
    head: Option<&[Option<[f64; 3]>]>,
) -> ehm_gpu::fit::FitProblem {
    let data = ehm_gpu::fit::FitData {
        cameras: cams,
        keypoints: kp.view(),
        tri: Some(tri),
        head,
        fps: 30.0,
    };
    ehm_gpu::fit::FitProblem::new(model, &data, &ehm_gpu::fit::FitOptions::default(), None).unwrap()
}

/// The options `fit` and `eval` give a take by default: its detector's (`--detector auto`,
/// [`ehm_gpu::confidence::resolve`]) and its own ([`ehm_gpu::pipeline::options_for_take`]).
#[allow(dead_code)]
pub fn take_options(
    take: &ehm_gpu::take::Take,
) -> (
    ehm_gpu::triangulate::TriOptions,
    ehm_gpu::fit::FitOptions,
    ehm_gpu::quality::QualityOptions,
) {
    let (_, preset, line) = ehm_gpu::confidence::resolve(ehm_gpu::confidence::Detector::Auto, take);
    eprintln!("{line}");
    let (mut tri, mut fit, mut quality) = Default::default();
    ehm_gpu::confidence::Explicit::default().apply(&preset, &mut tri, &mut fit, &mut quality);
    (
        tri,
        ehm_gpu::pipeline::options_for_take(&fit, take).0,
        quality,
    )
}

/// A real take fitted on the CPU as `fit` does with its defaults (the synthetic model of seed 0,
/// [`take_options`]), from its triangulation `tri`; prints the filter's verdicts on the fit and
/// on the triangulation alone.
#[allow(dead_code)]
pub fn fit_real_take(
    take: &ehm_gpu::take::Take,
    tri: &ehm_gpu::triangulate::TriOutput,
) -> ehm_gpu::fit::FitRun {
    let (_, opts, quality) = take_options(take);
    let run = ehm_gpu::pipeline::fit_take(
        &ehm_gpu::backend::CpuBackend::new(),
        &ehm_gpu::model::synth::model(0),
        take,
        &ehm_gpu::pipeline::camera_table(take),
        tri,
        &opts,
        None,
        &quality,
        &ehm_gpu::progress::Progress::hidden(),
    )
    .unwrap();
    eprintln!(
        "fit: {}\ntriangulation alone: {}",
        run.quality.text(),
        run.triangulation_quality.text()
    );
    run
}

/// `eval --leave-one-out` on a real take with its default options ([`take_options`]; the
/// synthetic model, the CPU backend), its report printed.
#[allow(dead_code)]
pub fn hold_out(take: &ehm_gpu::take::Take) -> ehm_gpu::holdout::HoldoutReport {
    let (tri_opts, opts, _) = take_options(take);
    let rep = ehm_gpu::holdout::leave_one_out(
        &ehm_gpu::backend::CpuBackend::new(),
        &ehm_gpu::model::synth::model(0),
        take,
        &tri_opts,
        &opts,
        None,
        tri_opts.min_conf,
        &ehm_gpu::progress::Progress::hidden(),
    )
    .unwrap();
    eprintln!("{}", rep.text());
    rep
}
