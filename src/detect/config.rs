//! The model config (`models.toml`): what each ONNX model takes and returns, so that a user's
//! own export plugs in without code.
//!
//! ```toml
//! [pose]                                  # the body model (required)
//! file = "mediapipe/pose_landmark_full.onnx"   # relative to --models / EHM_MODELS / the config
//! input = "input_1"                       # the input's name (default: the model's first)
//! layout = "nhwc"                         # or "nchw"
//! size = [256, 256]                       # input width, height
//! colour = "rgb"                          # or "bgr"
//! scale = 255.0                           # value = (pixel / scale - mean) / std, pixel in 0..255
//! mean = [0.0, 0.0, 0.0]
//! std = [1.0, 1.0, 1.0]
//! crop = { rule = "mediapipe" }           # or { rule = "box", box_scale = 1.25 }
//! output = { kind = "mediapipe_pose", landmarks = "Identity", presence = "Identity_1" }
//!
//! [hand]                                  # optional: both hands from the body's wrists
//! file = "mediapipe/hand_landmark_full.onnx"
//! layout = "nchw"
//! size = [224, 224]
//! crop = { rule = "hand" }
//! output = { kind = "mediapipe_hand", landmarks = "Identity", presence = "Identity_1" }
//! ```
//!
//! Output kinds: `mediapipe_pose` (BlazePose-33 plus 6 auxiliary landmarks, 5 values each, in
//! input pixels; visibility and presence are logits), `mediapipe_hand` (21 x 3 in input pixels),
//! `heatmap` (`output`: N x K x h x w, argmax with sub-pixel refinement; `order`: `coco17` or
//! `wholebody133`), `simcc` (`x`, `y`: N x K x (split W), N x K x (split H); `split`, default
//! 2; `order` as for heatmaps). A `heatmap` or `simcc` body model takes `crop = { rule = "box" }`:
//! the person box (the previous frame's keypoints, else the whole frame) scaled by `box_scale` and
//! padded to the input's aspect. A person detector is an optional `[detector]` model with
//! `crop = { rule = "whole" }` (the whole frame, padded to its input's aspect) and `output = {
//! kind = "boxes", output = "...", min_score = 0.5, class = 0 }` (per box x1, y1, x2, y2 in input
//! pixels, a score, optionally a class; shape (N,) M x 5 or 6): a view's search for the person
//! starts from its best box, or, with an Aria head track, from the box that agrees with the
//! wearer's proposal (score above 0.7, IoU above 0.3).
//!
//! A palm detector is an optional `[palm]` model beside a `[hand]` model (MediaPipe's
//! `palm_detection_full.onnx`: NHWC 192 x 192, RGB in 0..1):
//!
//! ```toml
//! [palm]
//! file = "mediapipe/palm_detection_full.onnx"
//! input = "input_1"
//! layout = "nhwc"
//! size = [192, 192]
//! crop = { rule = "palm" }
//! output = { kind = "mediapipe_palm", boxes = "Identity", scores = "Identity_1", min_score = 0.5 }
//! ```
//!
//! It searches an upright square about each wrist (from the body's elbow and wrist, for any body
//! model: BlazePose, COCO-17 or WholeBody), and the palm nearest the wrist places the hand
//! model's first crop where the body gives none (a COCO or WholeBody body, unsure BlazePose
//! hand points) or where the hand model saw no hand in the body's crop ([`crate::detect`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{Error, Result};

/// Tensor layout of an image input.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TensorLayout {
    /// Batch, channel, row, column.
    Nchw,
    /// Batch, row, column, channel.
    Nhwc,
}

/// Channel order of an image input.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Colour {
    /// Red, green, blue.
    Rgb,
    /// Blue, green, red (OpenCV-trained models).
    Bgr,
}

/// How a model's crop is placed.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(tag = "rule", rename_all = "lowercase", deny_unknown_fields)]
pub enum CropRule {
    /// MediaPipe's pose region of interest: a square centred on auxiliary landmark 33 (hip
    /// centre), 2.5 x |aux34 - aux33| wide, rotated so that aux34 lies straight above aux33,
    /// from the previous frame's landmarks.
    Mediapipe,
    /// A hand's square from the body's wrist and hand points, rotated so the fingers point up.
    Hand,
    /// The whole frame, padded to the input's aspect (a person detector).
    Whole,
    /// A palm detector's search square about each wrist, from the body's elbow and wrist:
    /// centred [`crate::detect::track::PALM_SEARCH_SHIFT`] forearms beyond the wrist, side
    /// [`crate::detect::track::PALM_SEARCH_SCALE`] forearms, upright.
    Palm,
    /// The person's box scaled by `box_scale`, padded to the input's aspect, not rotated.
    Box {
        /// Scale of the box about its centre.
        #[serde(default = "default_box_scale")]
        box_scale: f64,
    },
}

fn default_box_scale() -> f64 {
    1.25
}

/// Keypoint orders a heatmap or SimCC model can emit.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Order {
    /// COCO-17 body.
    Coco17,
    /// COCO-WholeBody-133 (body, feet, face, left hand, right hand).
    Wholebody133,
}

/// What a model returns and how it is decoded.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum OutputKind {
    /// MediaPipe pose landmarks.
    MediapipePose {
        /// The landmarks output (39 x 5).
        landmarks: String,
        /// The pose presence output.
        presence: String,
    },
    /// MediaPipe hand landmarks.
    MediapipeHand {
        /// The landmarks output (21 x 3).
        landmarks: String,
        /// The hand presence output.
        presence: String,
    },
    /// Top-down heatmaps.
    Heatmap {
        /// The heatmaps output (N, K, h, w).
        output: String,
        /// The keypoint order.
        order: Order,
    },
    /// Person boxes: per box x1, y1, x2, y2 (input pixels), score and optionally a class.
    Boxes {
        /// The boxes output ((N,) M, 5 or 6).
        output: String,
        /// Boxes scoring below this are dropped.
        #[serde(default = "default_min_score")]
        min_score: f64,
        /// Keep only this class (sixth value), when given.
        #[serde(default)]
        class: Option<u32>,
    },
    /// MediaPipe's palm detector (an SSD over fixed anchors): per anchor a box (centre offset,
    /// width, height) and 7 palm keypoints (wrist centre first, middle-finger knuckle third),
    /// in input pixels relative to the anchor's centre, and a score logit.
    MediapipePalm {
        /// The regressions output (N, anchors, 4 + 2 x 7).
        boxes: String,
        /// The scores output (N, anchors, 1), logits.
        scores: String,
        /// Palms scoring below this (after the sigmoid) are dropped.
        #[serde(default = "default_min_score")]
        min_score: f64,
        /// The anchor layers' strides (input pixels per cell): consecutive equal strides share
        /// a grid with two anchors per layer at each cell (MediaPipe's SSD anchors with a fixed
        /// anchor size; palm_detection_full: 8, 16, 16, 16, 2,016 anchors at 192 x 192).
        #[serde(default = "default_palm_strides")]
        strides: Vec<u32>,
    },
    /// SimCC coordinate classification.
    Simcc {
        /// The x output (N, K, split W).
        x: String,
        /// The y output (N, K, split H).
        y: String,
        /// Bins per input pixel.
        #[serde(default = "default_split")]
        split: f64,
        /// The keypoint order.
        order: Order,
    },
}

fn default_split() -> f64 {
    2.0
}

fn default_min_score() -> f64 {
    0.5
}

fn default_palm_strides() -> Vec<u32> {
    vec![8, 16, 16, 16]
}

impl OutputKind {
    /// The output names a run must return, in the order the decoders take them.
    pub fn names(&self) -> Vec<&str> {
        match self {
            OutputKind::MediapipePose {
                landmarks,
                presence,
            }
            | OutputKind::MediapipeHand {
                landmarks,
                presence,
            } => vec![landmarks, presence],
            OutputKind::Heatmap { output, .. } | OutputKind::Boxes { output, .. } => vec![output],
            OutputKind::Simcc { x, y, .. } => vec![x, y],
            OutputKind::MediapipePalm { boxes, scores, .. } => vec![boxes, scores],
        }
    }
}

/// One model of the config.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The ONNX file (relative paths: against the models folder).
    pub file: PathBuf,
    /// The input's name (default: the model's first input).
    #[serde(default)]
    pub input: Option<String>,
    /// Tensor layout.
    pub layout: TensorLayout,
    /// Input width and height.
    pub size: [u32; 2],
    /// Channel order.
    #[serde(default = "default_colour")]
    pub colour: Colour,
    /// Pixel divisor before the mean and std.
    #[serde(default = "default_scale")]
    pub scale: f32,
    /// Per-channel mean (in the config's colour order).
    #[serde(default)]
    pub mean: [f32; 3],
    /// Per-channel standard deviation.
    #[serde(default = "default_std")]
    pub std: [f32; 3],
    /// Crop placement.
    pub crop: CropRule,
    /// Output decoding.
    pub output: OutputKind,
}

fn default_colour() -> Colour {
    Colour::Rgb
}
fn default_scale() -> f32 {
    255.0
}
fn default_std() -> [f32; 3] {
    [1.0; 3]
}

/// The models `detect` runs.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The body model.
    pub pose: ModelConfig,
    /// The hand model (both hands), if any.
    #[serde(default)]
    pub hand: Option<ModelConfig>,
    /// A person detector, if any: where a view's search for the person starts (its best box,
    /// or the one that agrees with the Aria head's proposal).
    #[serde(default)]
    pub detector: Option<ModelConfig>,
    /// A palm detector, if any (with a hand model): each hand's first crop from the palm it
    /// finds near the body's wrist, for any body model with elbows and wrists.
    #[serde(default)]
    pub palm: Option<ModelConfig>,
}

/// The built-in config: the MediaPipe pose and hand landmark models of `../shared/models`
/// (files `mediapipe/pose_landmark_full.onnx`, `mediapipe/hand_landmark_full.onnx` under the
/// models folder).
pub const DEFAULT_CONFIG: &str = r#"
[pose]
file = "mediapipe/pose_landmark_full.onnx"
input = "input_1"
layout = "nhwc"
size = [256, 256]
colour = "rgb"
scale = 255.0
crop = { rule = "mediapipe" }
output = { kind = "mediapipe_pose", landmarks = "Identity", presence = "Identity_1" }

[hand]
file = "mediapipe/hand_landmark_full.onnx"
input = "input_1"
layout = "nchw"
size = [224, 224]
colour = "rgb"
scale = 255.0
crop = { rule = "hand" }
output = { kind = "mediapipe_hand", landmarks = "Identity", presence = "Identity_1" }
"#;

/// The `[palm]` section for MediaPipe's palm detector of `../shared/models`
/// (`mediapipe/palm_detection_full.onnx`), to append to a config that has a `[hand]` model
/// (such as [`DEFAULT_CONFIG`]); not in the built-in config (README: measured).
pub const PALM_CONFIG: &str = r#"
[palm]
file = "mediapipe/palm_detection_full.onnx"
input = "input_1"
layout = "nhwc"
size = [192, 192]
colour = "rgb"
scale = 255.0
crop = { rule = "palm" }
output = { kind = "mediapipe_palm", boxes = "Identity", scores = "Identity_1", min_score = 0.5 }
"#;

impl Config {
    /// Parses a config; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Config> {
        let c: Config = toml::from_str(text)
            .map_err(|e| Error::invalid(file, "model config", e.to_string()))?;
        let models = std::iter::once(("pose", &c.pose))
            .chain(c.hand.iter().map(|h| ("hand", h)))
            .chain(c.detector.iter().map(|d| ("detector", d)))
            .chain(c.palm.iter().map(|p| ("palm", p)));
        for (name, m) in models {
            m.validate(file, name)?;
        }
        if !matches!(
            c.pose.output,
            OutputKind::MediapipePose { .. }
                | OutputKind::Heatmap { .. }
                | OutputKind::Simcc { .. }
        ) {
            return Err(Error::invalid(
                file,
                "pose.output",
                "a body output kind (mediapipe_pose, heatmap or simcc)",
            ));
        }
        let kind_is =
            |m: &Option<ModelConfig>, field: &str, want: &str, ok: fn(&OutputKind) -> bool| match m
            {
                Some(m) if !ok(&m.output) => {
                    Err(Error::invalid(file, field, format!("kind = \"{want}\"")))
                }
                _ => Ok(()),
            };
        kind_is(&c.hand, "hand.output", "mediapipe_hand", |k| {
            matches!(k, OutputKind::MediapipeHand { .. })
        })?;
        kind_is(&c.detector, "detector.output", "boxes", |k| {
            matches!(k, OutputKind::Boxes { .. })
        })?;
        kind_is(&c.palm, "palm.output", "mediapipe_palm", |k| {
            matches!(k, OutputKind::MediapipePalm { .. })
        })?;
        if c.palm.is_some() && c.hand.is_none() {
            return Err(Error::invalid(
                file,
                "palm",
                "a [hand] model beside it (the palms place the hand model's crops)",
            ));
        }
        Ok(c)
    }

    /// Reads `path`, or the built-in config when `None`.
    pub fn read(path: Option<&Path>) -> Result<Config> {
        match path {
            None => Config::parse(DEFAULT_CONFIG, "the built-in model config"),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
                Config::parse(&text, &p.display().to_string())
            }
        }
    }
}

impl ModelConfig {
    fn validate(&self, file: &str, name: &str) -> Result<()> {
        let bad = |field: &str, expected: &str| {
            Err(Error::invalid(file, format!("{name}.{field}"), expected))
        };
        if self.size.iter().any(|&s| s == 0 || s > 4096) {
            return bad("size", "[width, height], each 1..=4096");
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return bad("scale", "a positive number");
        }
        if !self.mean.iter().all(|m| m.is_finite()) {
            return bad("mean", "three finite numbers");
        }
        if !self.std.iter().all(|s| s.is_finite() && *s > 0.0) {
            return bad("std", "three positive numbers");
        }
        if let CropRule::Box { box_scale } = self.crop {
            if !(box_scale.is_finite() && (0.1..=10.0).contains(&box_scale)) {
                return bad("crop.box_scale", "a number in 0.1..=10");
            }
        }
        if let OutputKind::Boxes { min_score, .. } = self.output {
            if !(0.0..=1.0).contains(&min_score) {
                return bad("output.min_score", "a number in 0..=1");
            }
        }
        if let OutputKind::MediapipePalm {
            min_score, strides, ..
        } = &self.output
        {
            if !(0.0..=1.0).contains(min_score) {
                return bad("output.min_score", "a number in 0..=1");
            }
            if strides.is_empty()
                || strides
                    .iter()
                    .any(|&s| s == 0 || s > self.size[0].min(self.size[1]))
            {
                return bad(
                    "output.strides",
                    "one or more strides, each 1..=the input size",
                );
            }
        }
        if let OutputKind::Simcc { split, .. } = self.output {
            if !(split.is_finite() && (0.1..=64.0).contains(&split)) {
                return bad("output.split", "a number in 0.1..=64");
            }
        }
        let rule_fits = matches!(
            (&self.output, self.crop),
            (OutputKind::MediapipePose { .. }, CropRule::Mediapipe)
                | (OutputKind::MediapipeHand { .. }, CropRule::Hand)
                | (
                    OutputKind::Heatmap { .. } | OutputKind::Simcc { .. },
                    CropRule::Box { .. }
                )
                | (OutputKind::Boxes { .. }, CropRule::Whole)
                | (OutputKind::MediapipePalm { .. }, CropRule::Palm)
        );
        if !rule_fits {
            return bad(
                "crop",
                "the rule of the output kind: mediapipe for mediapipe_pose, hand for mediapipe_hand, box for heatmap and simcc, whole for boxes, palm for mediapipe_palm",
            );
        }
        Ok(())
    }

    /// The model file resolved against `models` (absolute paths as they are).
    pub fn path(&self, models: &Path) -> PathBuf {
        if self.file.is_absolute() {
            self.file.clone()
        } else {
            models.join(&self.file)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_config_parses() {
        let c = Config::read(None).unwrap();
        assert_eq!(c.pose.size, [256, 256]);
        assert_eq!(c.hand.as_ref().unwrap().layout, TensorLayout::Nchw);
    }

    #[test]
    fn each_model_has_its_kind_and_a_palm_detector_needs_a_hand_model() {
        let palm = r#"
[palm]
file = "mediapipe/palm_detection_full.onnx"
layout = "nhwc"
size = [192, 192]
crop = { rule = "palm" }
output = { kind = "mediapipe_palm", boxes = "Identity", scores = "Identity_1" }
"#;
        let c = Config::parse(&format!("{DEFAULT_CONFIG}{palm}"), "m.toml").unwrap();
        assert!(matches!(
            &c.palm.unwrap().output,
            OutputKind::MediapipePalm { strides, min_score, .. } if strides == &[8, 16, 16, 16] && *min_score == 0.5
        ));
        let pose_only = &DEFAULT_CONFIG[..DEFAULT_CONFIG.find("[hand]").unwrap()];
        let fails = |text: String, field: &str| {
            let e = Config::parse(&text, "m.toml").unwrap_err().to_string();
            assert!(e.contains("m.toml") && e.contains(field), "{field}: {e}");
        };
        fails(format!("{pose_only}{palm}"), "palm");
        fails(
            format!(
                "{DEFAULT_CONFIG}{}",
                palm.replace("rule = \"palm\"", "rule = \"hand\"")
            ),
            "palm.crop",
        );
        fails(
            format!(
                "{DEFAULT_CONFIG}{}",
                palm.replace("Identity_1\" }", "Identity_1\", strides = [] }")
            ),
            "palm.output.strides",
        );
        // A detector must give boxes, a body model a body.
        fails(
            format!("{DEFAULT_CONFIG}{}", palm.replace("[palm]", "[detector]")),
            "detector.output",
        );
        let boxes = DEFAULT_CONFIG
            .replacen("rule = \"mediapipe\"", "rule = \"whole\"", 1)
            .replacen(
                "{ kind = \"mediapipe_pose\", landmarks = \"Identity\", presence = \"Identity_1\" }",
                "{ kind = \"boxes\", output = \"Identity\" }",
                1,
            );
        fails(boxes, "pose.output");
    }

    #[test]
    fn a_heatmap_model_needs_the_box_rule_and_an_order() {
        let ok = r#"[pose]
file = "vitpose.onnx"
layout = "nchw"
size = [192, 256]
scale = 1.0
mean = [123.675, 116.28, 103.53]
std = [58.395, 57.12, 57.375]
crop = { rule = "box", box_scale = 1.25 }
output = { kind = "heatmap", output = "heatmaps", order = "coco17" }
"#;
        let c = Config::parse(ok, "t.toml").unwrap();
        assert!(matches!(c.pose.crop, CropRule::Box { box_scale } if box_scale == 1.25));
        let bad = ok.replace("rule = \"box\", box_scale = 1.25", "rule = \"mediapipe\"");
        let e = Config::parse(&bad, "t.toml").unwrap_err().to_string();
        assert!(e.contains("pose.crop"), "{e}");
        let e = Config::parse(&ok.replace("[192, 256]", "[0, 256]"), "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("pose.size"), "{e}");
        let e = Config::parse(&ok.replace("coco17", "coco18"), "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.toml"), "{e}");
    }
}
