//! Arguments shared by several commands: the take, the model, the stage options.

use ehm_gpu::fit::FitOptions;
use ehm_gpu::model::SmplhModel;
use ehm_gpu::take::Take;
use ehm_gpu::triangulate::{RansacScope, TriOptions};
use ehm_gpu::{Error, Result};
use std::path::PathBuf;

/// Environment variable naming the SMPL-H model.npz when --model is not given.
pub const ENV_MODEL: &str = "EHM_SMPLH_MODEL";

/// Where the take comes from.
#[derive(clap::Args, Clone, Debug)]
pub struct TakeArgs {
    /// A take folder, or with --egoexo the take's name or uid.
    #[arg(long)]
    pub take: Option<String>,
    /// An Ego-Exo4D release root; --take then names the take and --keypoints gives its 2D keypoints.
    #[arg(long)]
    pub egoexo: Option<PathBuf>,
    /// Folder of per-view OpenPose keypoints for --egoexo (keypoints2d/<cam>/%06d_keypoints.json).
    #[arg(long, conflicts_with = "keypoints_from")]
    pub keypoints: Option<PathBuf>,
    /// With --egoexo: take the 2D keypoints from the release's own pose annotations instead
    /// (annotation2D of the exo cameras; no detector needed).
    #[arg(long, value_enum)]
    pub keypoints_from: Option<KeypointsFrom>,
    /// Align the views' clocks: auto finds views whose frames are offset in time from their own
    /// keypoints (the default for a take folder; take.json "sync"), off keeps them as they are
    /// (the default for an Ego-Exo4D release take).
    #[arg(long, value_enum)]
    pub sync: Option<ehm_gpu::io::manifest::SyncMode>,
}

/// The release's pose annotations as 2D keypoints.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeypointsFrom {
    /// `ego_pose/<split>/{body,hand}/automatic/`: dense pseudo-ground truth.
    EgoPoseAutomatic,
    /// `ego_pose/<split>/{body,hand}/annotation/`: sparse, human-corrected.
    EgoPoseManual,
}

impl TakeArgs {
    /// The keypoint source of an --egoexo take (`dir` joined with the take's name in batch mode).
    pub fn keypoint_source(&self) -> Result<ehm_gpu::take::KeypointSource> {
        use ehm_gpu::take::{EgoPoseKind, KeypointSource};
        match (&self.keypoints, self.keypoints_from) {
            (_, Some(KeypointsFrom::EgoPoseAutomatic)) => Ok(KeypointSource::EgoPose(EgoPoseKind::Automatic)),
            (_, Some(KeypointsFrom::EgoPoseManual)) => Ok(KeypointSource::EgoPose(EgoPoseKind::Manual)),
            (Some(d), None) => Ok(KeypointSource::Dir(d.clone())),
            (None, None) => Err(Error::usage(
                "--egoexo needs --keypoints DIR (OpenPose files) or --keypoints-from ego-pose-automatic|ego-pose-manual",
            )),
        }
    }
}

impl TakeArgs {
    /// Opens the take and prints its warnings.
    pub fn open(&self) -> Result<Take> {
        self.open_with(true)
    }

    /// Opens the take without its ground truth (for stages that do not evaluate).
    pub fn open_inputs(&self) -> Result<Take> {
        self.open_with(false)
    }

    fn open_with(&self, with_gt: bool) -> Result<Take> {
        let name = self.take.as_deref().ok_or_else(|| {
            Error::usage("--take is required (a take folder, or with --egoexo a take name)")
        })?;
        let take = match &self.egoexo {
            Some(root) => ehm_gpu::pipeline::open_egoexo_take_with(
                root,
                name,
                &self.keypoint_source()?,
                self.sync,
            )?,
            None => ehm_gpu::pipeline::open_take_as(name, with_gt, self.sync)?,
        };
        for w in &take.warnings {
            eprintln!("warning: {w}");
        }
        Ok(take)
    }
}

/// The body model.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// SMPL-H model.npz (AMASS layout); default $EHM_SMPLH_MODEL, else the synthetic model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Seed of the synthetic model used when no model file is given (synthetic takes use 0).
    #[arg(long, default_value_t = 0)]
    pub model_seed: u64,
}

impl ModelArgs {
    /// The model file: --model, else $EHM_SMPLH_MODEL; none for the synthetic model.
    pub fn path(&self) -> Option<PathBuf> {
        self.model
            .clone()
            .or_else(|| std::env::var_os(ENV_MODEL).map(PathBuf::from))
    }

    /// Loads the model, or makes the synthetic one with a warning.
    pub fn load(&self) -> Result<SmplhModel> {
        match self.path() {
            Some(p) => SmplhModel::load(p),
            None => {
                eprintln!(
                    "warning: no --model and no {ENV_MODEL}: using the synthetic SMPL-H model (seed {}), which only fits synthetic takes",
                    self.model_seed
                );
                Ok(ehm_gpu::model::synth::model(self.model_seed))
            }
        }
    }
}

/// Triangulation settings.
#[derive(clap::Args, Clone, Debug)]
pub struct TriArgs {
    /// Which detector made the keypoints: sets the confidence thresholds of triangulation, fit
    /// and quality filter, and the fit's rotation smoothing (auto: from take.json `detector`,
    /// the keypoint layout, else the take's confidences; see the README).
    #[arg(long, value_enum, default_value_t = ehm_gpu::confidence::Detector::Auto)]
    pub detector: ehm_gpu::confidence::Detector,
    /// Observations need a confidence above this (default: the detector's, 0.6 for the paper's).
    #[arg(long)]
    pub min_conf: Option<f64>,
    /// RANSAC inlier threshold, pixels at a 3840 px image long side (scaled with each view's long side).
    #[arg(long, default_value_t = 35.0)]
    pub threshold_px: f64,
    /// Keypoints that get RANSAC over views.
    #[arg(long, value_enum, default_value_t = RansacScope::All)]
    pub ransac: RansacScope,
    /// Huber scale of the refinement, pixels at a 3840 px long side (default: plain least squares).
    #[arg(long)]
    pub huber_px: Option<f64>,
    /// Most view pairs RANSAC tries per point: all pairs up to this many, else each view's
    /// best-placed partners (many-camera domes).
    #[arg(long, default_value_t = ehm_gpu::triangulate::DEFAULT_MAX_PAIRS)]
    pub max_pairs: usize,
}

impl TriArgs {
    /// The detector's defaults for `take`, printing what was chosen.
    pub fn preset(&self, take: &Take) -> ehm_gpu::confidence::Preset {
        let (_, p, line) = ehm_gpu::confidence::resolve(self.detector, take);
        eprintln!("{line}");
        p
    }

    /// The options for a take whose detector defaults are `p`.
    pub fn options_with(&self, p: &ehm_gpu::confidence::Preset) -> TriOptions {
        TriOptions {
            min_conf: self.min_conf.unwrap_or(p.tri),
            ..self.options()
        }
    }

    /// The options with the named detector's threshold (the paper's for auto; a batch then
    /// resolves each take's own).
    pub fn options(&self) -> TriOptions {
        TriOptions {
            min_conf: self.min_conf.unwrap_or(self.detector.preset().tri),
            threshold_px: self.threshold_px,
            ransac: self.ransac,
            huber_px: self.huber_px,
            max_pairs: self.max_pairs,
            ..TriOptions::default()
        }
    }
}

/// Fit settings: the main weights as flags, everything through a JSON file.
#[derive(clap::Args, Clone, Debug)]
pub struct FitArgs {
    /// A JSON file of fit options: any subset of the keys `fit.json` records under "options";
    /// the rest keep their defaults, unknown keys are errors.
    #[arg(long)]
    pub fit_options: Option<PathBuf>,
    /// Weight of the 2D reprojection term.
    #[arg(long)]
    pub w_2d: Option<f64>,
    /// Weight of the 3D term (distance to the triangulated points).
    #[arg(long)]
    pub w_3d: Option<f64>,
    /// Weight of the head term (the model's head follows the Aria track).
    #[arg(long)]
    pub w_head: Option<f64>,
    /// Weight of temporal smoothness.
    #[arg(long)]
    pub w_smooth: Option<f64>,
    /// Sigma of the shape prior (smaller keeps the betas nearer zero).
    #[arg(long)]
    pub sigma_betas: Option<f64>,
    /// SLAHMR's hip adjustment (for COCO / ViTPose-style hips); the keypoint calibration, when
    /// it runs, replaces it.
    #[arg(long)]
    pub hip_adjust: bool,
    /// Keypoint calibration: per-take offsets of every keypoint in its joint's frame, estimated
    /// with the body (auto: for takes of at least 10 frames, fit option
    /// `calibration_min_frames`).
    #[arg(long, value_enum)]
    pub keypoint_calibration: Option<ehm_gpu::fit::Calibration>,
    /// Preset keypoint offsets: an npz with `keypoint_offsets` (67, 3), such as an earlier
    /// fit.npz of the same detector; the fit starts from them and the calibration draws them
    /// toward them.
    #[arg(long)]
    pub keypoint_offsets: Option<PathBuf>,
    /// Keep every view's 2D sigma as given instead of estimating a noise scale per view and
    /// keypoint group from the residuals (fit option `noise_scales`).
    #[arg(long)]
    pub no_noise_scales: bool,
    /// A Gaussian pose prior npz: `mean` (63 or 153,) and `precision` (n, n).
    #[arg(long)]
    pub pose_prior: Option<PathBuf>,
}

impl FitArgs {
    /// The options.
    pub fn options(&self) -> Result<FitOptions> {
        let mut o = match &self.fit_options {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
                serde_json::from_str(&text).map_err(|e| {
                    Error::invalid(
                        p.display(),
                        format!("line {} column {}", e.line(), e.column()),
                        format!("fit options JSON ({e})"),
                    )
                })?
            }
            None => FitOptions::default(),
        };
        if let Some(w) = self.w_2d {
            o.w_2d = w;
        }
        if let Some(w) = self.w_3d {
            o.w_3d = w;
        }
        if let Some(w) = self.w_head {
            o.w_head = w;
        }
        if let Some(w) = self.w_smooth {
            o.w_smooth = w;
        }
        if let Some(s) = self.sigma_betas {
            o.sigma_betas = s;
        }
        o.hip_adjust |= self.hip_adjust;
        if let Some(c) = self.keypoint_calibration {
            o.keypoint_calibration = c;
        }
        if let Some(p) = &self.keypoint_offsets {
            o.preset_offsets = Some(ehm_gpu::fit::calibrate::read_offsets(p)?);
        }
        o.noise_scales &= !self.no_noise_scales;
        o.validate()?;
        Ok(o)
    }

    /// The options with the detector's defaults `p` for what the fit-options file does not
    /// set itself.
    pub fn options_with(&self, p: &ehm_gpu::confidence::Preset) -> Result<FitOptions> {
        let mut o = self.options()?;
        self.explicit_in(&o, None)?.apply_fit(p, &mut o);
        o.validate()?;
        Ok(o)
    }

    /// The values the fit-options file sets (confidence thresholds, rotation smoothing), which
    /// a detector's defaults do not replace, with the triangulation's threshold `tri`.
    pub fn explicit(&self, tri: Option<f64>) -> Result<ehm_gpu::confidence::Explicit> {
        self.explicit_in(&self.options()?, tri)
    }

    /// [`Self::explicit`] with the options `o` already read.
    fn explicit_in(
        &self,
        o: &FitOptions,
        tri: Option<f64>,
    ) -> Result<ehm_gpu::confidence::Explicit> {
        // The keys the fit-options file sets (options() has read and checked it already).
        let given: serde_json::Value = match &self.fit_options {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
                serde_json::from_str(&text).unwrap_or_default()
            }
            None => serde_json::Value::Null,
        };
        Ok(ehm_gpu::confidence::Explicit {
            tri,
            fit_body: given.get("min_conf_body").map(|_| o.min_conf_body),
            fit_hand: given.get("min_conf_hand").map(|_| o.min_conf_hand),
            smooth_rot: given.get("sigma_smooth_rot").map(|_| o.sigma_smooth_rot),
        })
    }

    /// The pose prior, if one was given.
    pub fn prior(&self) -> Result<Option<ehm_gpu::fit::PosePrior>> {
        self.pose_prior
            .as_ref()
            .map(ehm_gpu::fit::PosePrior::load)
            .transpose()
    }
}

/// Parses `A:B` against `n` frames.
pub fn frame_range(spec: Option<&str>, n: usize) -> Result<std::ops::Range<usize>> {
    let Some(spec) = spec else { return Ok(0..n) };
    let bad = || {
        Error::usage(format!(
            "--frames: expected A:B with 0 <= A < B <= {n}, found {spec:?}"
        ))
    };
    let (a, b) = spec.split_once(':').ok_or_else(bad)?;
    let a: usize = if a.trim().is_empty() {
        0
    } else {
        a.trim().parse().map_err(|_| bad())?
    };
    let b: usize = if b.trim().is_empty() {
        n
    } else {
        b.trim().parse().map_err(|_| bad())?
    };
    if a >= b || b > n {
        return Err(bad());
    }
    Ok(a..b)
}

/// Decoding a released fit's PCA hands.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct HandPcaArgs {
    /// A hand PCA basis (an npz with hands_componentsl/r and hands_meanl/r, such as SMPL-X's
    /// model file) to turn a released fit's PCA `hand_pose` into axis-angle hands.
    #[arg(long)]
    pub hand_pca: Option<PathBuf>,
    /// With --hand-pca: the coefficients already include the mean (fitted with smplx's
    /// flat_hand_mean=True), so it is not added.
    #[arg(long, requires = "hand_pca")]
    pub hand_pca_flat_mean: bool,
}

impl HandPcaArgs {
    /// Loads a motion file, decoding PCA hands with the basis (a warning without one).
    pub fn load_motion(&self, path: &std::path::Path) -> Result<ehm_gpu::model::Motion> {
        let basis = match &self.hand_pca {
            Some(p) => Some(ehm_gpu::model::hand_pca::HandPca::load(p)?),
            None => None,
        };
        let (motion, warning) = ehm_gpu::io::released::load_motion(
            path,
            basis.as_ref().map(|b| (b, !self.hand_pca_flat_mean)),
        )?;
        if let Some(w) = warning {
            eprintln!("warning: {w}");
        }
        Ok(motion)
    }
}
