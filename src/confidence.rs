//! Confidence thresholds that fit the detector (`--detector`): each detector scales its scores
//! differently (OpenPose's are mostly 0.3-0.8, so a 0.6 threshold drops about half of them;
//! ViTPose's mostly 0.6-0.95; the Ego-Exo4D-HM pipeline's and ehm-gpu's synthetic detector's sit
//! near 0.9), so one fixed threshold either drops good keypoints or keeps bad ones.
//!
//! | detector | triangulation | fit body | fit hands | quality filter |
//! |---|---|---|---|---|
//! | `paper` (the Ego-Exo4D-HM thresholds) | 0.6 | 0.4 | 0.6 | 0.5 |
//! | `vitpose` | 0.5 | 0.4 | 0.5 | 0.5 |
//! | `openpose` | 0.3 | 0.2 | 0.3 | 0.3 |
//! | `mediapipe` (visibility x presence) | 0.5 | 0.4 | 0.5 | 0.5 |
//!
//! `auto` (the default) picks from the take's own scores: the median confidence of the
//! selected person's detected body keypoints below 0.7 reads as OpenPose, below 0.8 as
//! ViTPose, else the paper's thresholds (also for takes whose confidences are all 1, such as
//! annotations; ehm-gpu's synthetic detector sits at 0.85). An explicit `--min-conf` or fit-options `min_conf_body` / `min_conf_hand`
//! overrides the detector's value.

use crate::take::Take;

/// Which detector made the keypoints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Detector {
    /// Chosen from the take's confidences.
    #[default]
    Auto,
    /// The Ego-Exo4D-HM pipeline's thresholds.
    Paper,
    /// OpenPose (BODY_25, BODY_25B, COCO).
    Openpose,
    /// ViTPose and other heatmap detectors trained on COCO.
    Vitpose,
    /// MediaPipe pose and hand landmarks.
    Mediapipe,
}

/// The confidence thresholds of one detector.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Thresholds {
    /// Triangulation: observations above this are used.
    pub tri: f64,
    /// The fit's body keypoints.
    pub fit_body: f64,
    /// The fit's hand keypoints.
    pub fit_hand: f64,
    /// The quality filter's samples.
    pub quality: f64,
}

impl Detector {
    /// The thresholds of a named detector (`auto` resolves through [`resolve`]).
    pub fn thresholds(self) -> Thresholds {
        let t = |tri, fit_body, fit_hand, quality| Thresholds {
            tri,
            fit_body,
            fit_hand,
            quality,
        };
        match self {
            Detector::Auto | Detector::Paper => t(0.6, 0.4, 0.6, 0.5),
            Detector::Vitpose | Detector::Mediapipe => t(0.5, 0.4, 0.5, 0.5),
            Detector::Openpose => t(0.3, 0.2, 0.3, 0.3),
        }
    }
}

/// Confidence thresholds a user set explicitly (`--min-conf`, fit options `min_conf_body` /
/// `min_conf_hand`), which a detector's thresholds do not replace.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Explicit {
    /// Triangulation.
    pub tri: Option<f64>,
    /// The fit's body keypoints.
    pub fit_body: Option<f64>,
    /// The fit's hand keypoints.
    pub fit_hand: Option<f64>,
}

impl Explicit {
    /// Sets the options' confidence thresholds from `th`, keeping the explicit ones.
    pub fn apply(
        &self,
        th: &Thresholds,
        tri: &mut crate::triangulate::TriOptions,
        fit: &mut crate::fit::FitOptions,
        quality: &mut crate::quality::QualityOptions,
    ) {
        tri.min_conf = self.tri.unwrap_or(th.tri);
        fit.min_conf_body = self.fit_body.unwrap_or(th.fit_body);
        fit.min_conf_hand = self.fit_hand.unwrap_or(th.fit_hand);
        quality.min_conf = th.quality;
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

/// The detector for `take` (auto resolved from its confidences) and its thresholds, with a line
/// saying what was chosen and why.
pub fn resolve(d: Detector, take: &Take) -> (Detector, Thresholds, String) {
    let (chosen, why) = match d {
        Detector::Auto => match median_body_confidence(take) {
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
        d => (d, "as given".to_string()),
    };
    let th = chosen.thresholds();
    let line = format!(
        "detector {chosen:?} ({why}): confidence thresholds triangulation {}, fit body {} / hands {}, quality {}",
        th.tri, th.fit_body, th.fit_hand, th.quality
    );
    (chosen, th, line)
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
            assert_eq!(th, want.thresholds());
            assert_eq!(resolve(Detector::Vitpose, &take).0, Detector::Vitpose);
        }
    }
}
