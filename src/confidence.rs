//! Defaults that fit the detector (`--detector`): confidence thresholds, and the fit's rotation
//! smoothing. Each detector scales its scores differently (OpenPose's are mostly 0.3-0.8, so a
//! 0.6 threshold drops about half of them; ViTPose's mostly 0.6-0.95; the Ego-Exo4D-HM
//! pipeline's and ehm-gpu's synthetic detector's sit near 0.9), so one fixed threshold either
//! drops good keypoints or keeps bad ones.
//!
//! | detector | triangulation | fit body | fit hands | quality filter | rotation smoothing |
//! |---|---|---|---|---|---|
//! | `paper` (the Ego-Exo4D-HM thresholds) | 0.6 | 0.4 | 0.6 | 0.5 | 1 |
//! | `vitpose` | 0.5 | 0.4 | 0.5 | 0.5 | 1 |
//! | `openpose` | 0.3 | 0.2 | 0.3 | 0.3 | 1 |
//! | `mediapipe` (visibility x presence) | 0.5 | 0.4 | 0.5 | 0.5 | 0.5 |
//!
//! The rotation smoothing multiplies the fit's `sigma_smooth_rot` (0.5: twice as smooth, a
//! quarter of the variance per frame). MediaPipe's landmarks held out better with it on every
//! MediaPipe capture measured (README, Real captures), while OpenPose's detections of the same
//! walk and the synthetic takes did worse.
//!
//! `auto` (the default) takes the detector take.json declares (`detector`; `ehm-gpu detect`
//! declares `mediapipe` for its MediaPipe body model), else `mediapipe` for BlazePose-33
//! keypoints (`keypoint_layout` `blazepose33`, which only MediaPipe writes), else picks from
//! the take's own scores: the median confidence of the selected person's detected body
//! keypoints below 0.7 reads as OpenPose, below 0.8 as ViTPose, else the paper's thresholds
//! (also for takes whose confidences are all 1, such as annotations; ehm-gpu's synthetic
//! detector sits at 0.85). An explicit `--min-conf`, or fit-options `min_conf_body`,
//! `min_conf_hand` or `sigma_smooth_rot`, overrides the detector's value.

use crate::io::openpose::BodyLayout;
use crate::take::Take;

pub use crate::io::manifest::Detector;

/// The defaults of one detector.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Preset {
    /// Triangulation: observations above this confidence are used.
    pub tri: f64,
    /// The fit's body keypoints.
    pub fit_body: f64,
    /// The fit's hand keypoints.
    pub fit_hand: f64,
    /// The quality filter's samples.
    pub quality: f64,
    /// Factor on the fit's `sigma_smooth_rot`.
    pub smooth_rot: f64,
}

impl Detector {
    /// The defaults of a named detector (`auto` resolves through [`resolve`]).
    pub fn preset(self) -> Preset {
        let t = |tri, fit_body, fit_hand, quality, smooth_rot| Preset {
            tri,
            fit_body,
            fit_hand,
            quality,
            smooth_rot,
        };
        match self {
            Detector::Auto | Detector::Paper => t(0.6, 0.4, 0.6, 0.5, 1.0),
            Detector::Vitpose => t(0.5, 0.4, 0.5, 0.5, 1.0),
            Detector::Mediapipe => t(0.5, 0.4, 0.5, 0.5, 0.5),
            Detector::Openpose => t(0.3, 0.2, 0.3, 0.3, 1.0),
        }
    }
}

/// Values a user set explicitly (`--min-conf`, fit options `min_conf_body`, `min_conf_hand`,
/// `sigma_smooth_rot`), which a detector's defaults do not replace.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Explicit {
    /// Triangulation.
    pub tri: Option<f64>,
    /// The fit's body keypoints.
    pub fit_body: Option<f64>,
    /// The fit's hand keypoints.
    pub fit_hand: Option<f64>,
    /// The fit's rotation smoothness sigma.
    pub smooth_rot: Option<f64>,
}

impl Explicit {
    /// Sets the options' detector defaults from `p`, keeping the explicit ones.
    pub fn apply(
        &self,
        p: &Preset,
        tri: &mut crate::triangulate::TriOptions,
        fit: &mut crate::fit::FitOptions,
        quality: &mut crate::quality::QualityOptions,
    ) {
        tri.min_conf = self.tri.unwrap_or(p.tri);
        self.apply_fit(p, fit);
        quality.min_conf = p.quality;
    }

    /// Sets the fit options' detector defaults from `p`, keeping the explicit ones.
    pub fn apply_fit(&self, p: &Preset, fit: &mut crate::fit::FitOptions) {
        fit.min_conf_body = self.fit_body.unwrap_or(p.fit_body);
        fit.min_conf_hand = self.fit_hand.unwrap_or(p.fit_hand);
        fit.sigma_smooth_rot = self
            .smooth_rot
            .unwrap_or(crate::fit::FitOptions::default().sigma_smooth_rot * p.smooth_rot);
    }
}

/// The median confidence of the detected body keypoints (BODY_25 part) of the selected person,
/// over every view and frame; `None` without any.
pub fn median_body_confidence(take: &Take) -> Option<f64> {
    let k = &take.keypoints;
    let mut c: Vec<f32> = Vec::new();
    for v in 0..k.shape()[0] {
        for t in 0..k.shape()[1] {
            for j in 0..25 {
                let x = k[[v, t, j, 2]];
                if x > 0.0 {
                    c.push(x);
                }
            }
        }
    }
    if c.is_empty() {
        return None;
    }
    let mid = c.len() / 2;
    let (_, m, _) = c.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m as f64)
}

/// The detector for `take` (auto resolved from its take.json, its layout, else its confidences)
/// and its defaults, with a line saying what was chosen and why.
pub fn resolve(d: Detector, take: &Take) -> (Detector, Preset, String) {
    let (chosen, why) = match (d, take.detector) {
        (Detector::Auto, Some(declared)) => (declared, "take.json detector".to_string()),
        (Detector::Auto, None) if take.body_layout == BodyLayout::Blazepose33 => {
            (Detector::Mediapipe, "BlazePose-33 keypoints".to_string())
        }
        (Detector::Auto, None) => match median_body_confidence(take) {
            Some(m) if m < 0.7 => (
                Detector::Openpose,
                format!("median body confidence {m:.2} < 0.7"),
            ),
            Some(m) if m < 0.8 => (
                Detector::Vitpose,
                format!("median body confidence {m:.2} < 0.8"),
            ),
            Some(m) => (Detector::Paper, format!("median body confidence {m:.2}")),
            None => (Detector::Paper, "no confident body keypoints".to_string()),
        },
        (d, _) => (d, "as given".to_string()),
    };
    let p = chosen.preset();
    let smoothing = if p.smooth_rot == 1.0 {
        String::new()
    } else {
        format!(", rotation smoothing sigma x {}", p.smooth_rot)
    };
    let line = format!(
        "detector {chosen:?} ({why}): confidence thresholds triangulation {}, fit body {} / hands {}, quality {}{smoothing}",
        p.tri, p.fit_body, p.fit_hand, p.quality
    );
    (chosen, p, line)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Synthetic takes scored like OpenPose read as OpenPose; the default synthetic detector
    /// keeps the paper's thresholds.
    #[test]
    fn auto_reads_the_detector_from_the_scores() {
        let model = crate::model::synth::model(0);
        for (profile, want) in [
            (
                crate::synth::detect::ConfProfile::Openpose,
                Detector::Openpose,
            ),
            (crate::synth::detect::ConfProfile::Default, Detector::Paper),
        ] {
            let mut opts = crate::synth::SynthOptions {
                frames: 20,
                ..Default::default()
            };
            profile.apply(&mut opts.detect);
            let st = crate::synth::generate(&model, &opts).unwrap();
            let dir =
                std::env::temp_dir().join(format!("ehm-conf-{}-{profile:?}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            crate::synth::write::write_take(&dir, &st, &Default::default()).unwrap();
            let take = crate::pipeline::open_take_inputs(&dir).unwrap();
            std::fs::remove_dir_all(&dir).unwrap();
            let (got, th, line) = resolve(Detector::Auto, &take);
            assert_eq!(got, want, "{line}");
            assert_eq!(th, want.preset());
            assert_eq!(resolve(Detector::Vitpose, &take).0, Detector::Vitpose);
        }
    }

    /// `auto` takes the detector take.json declares before the layout, and the layout before the
    /// confidences; a named detector wins over both.
    #[test]
    fn auto_takes_the_declared_detector_then_the_layout() {
        let model = crate::model::synth::model(0);
        let opts = crate::synth::SynthOptions {
            frames: 10,
            ..Default::default()
        };
        let st = crate::synth::generate(&model, &opts).unwrap();
        let dir = std::env::temp_dir().join(format!("ehm-conf-declared-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        crate::synth::write::write_take(&dir, &st, &Default::default()).unwrap();
        let mut take = crate::pipeline::open_take_inputs(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(resolve(Detector::Auto, &take).0, Detector::Paper);
        take.body_layout = BodyLayout::Blazepose33;
        let (got, p, line) = resolve(Detector::Auto, &take);
        assert_eq!(
            (got, p),
            (Detector::Mediapipe, Detector::Mediapipe.preset())
        );
        assert!(
            line.contains("BlazePose-33") && line.contains("x 0.5"),
            "{line}"
        );
        take.detector = Some(Detector::Openpose);
        let (got, _, line) = resolve(Detector::Auto, &take);
        assert_eq!(got, Detector::Openpose);
        assert!(line.contains("take.json"), "{line}");
        assert_eq!(resolve(Detector::Vitpose, &take).0, Detector::Vitpose);
    }

    /// MediaPipe's preset halves the rotation smoothness sigma unless the user set it; the
    /// others keep the default.
    #[test]
    fn the_preset_sets_the_smoothing_unless_given() {
        let default = crate::fit::FitOptions::default().sigma_smooth_rot;
        let mut fit = crate::fit::FitOptions::default();
        Explicit::default().apply_fit(&Detector::Mediapipe.preset(), &mut fit);
        assert_eq!(fit.sigma_smooth_rot, 0.5 * default);
        assert_eq!((fit.min_conf_body, fit.min_conf_hand), (0.4, 0.5));
        // Applied again (a batch's take after the named detector's): from the default, not
        // compounded.
        Explicit::default().apply_fit(&Detector::Mediapipe.preset(), &mut fit);
        assert_eq!(fit.sigma_smooth_rot, 0.5 * default);
        Explicit::default().apply_fit(&Detector::Openpose.preset(), &mut fit);
        assert_eq!(fit.sigma_smooth_rot, default);
        let given = Explicit {
            smooth_rot: Some(0.03),
            fit_hand: Some(0.7),
            ..Default::default()
        };
        given.apply_fit(&Detector::Mediapipe.preset(), &mut fit);
        assert_eq!((fit.sigma_smooth_rot, fit.min_conf_hand), (0.03, 0.7));
    }
}
