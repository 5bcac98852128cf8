//! Noise scales per view and keypoint group (body, hands), estimated from the fit's own 2D
//! residuals at the start of every stage (CPU reference; `shaders/fit/noise.wgsl` is the GPU twin).
//!
//! A view whose detections are noisier than the others' (farther away, seen from the back,
//! blurred) should weigh less instead of pulling the whole body. At each linearisation, for every
//! view v and group g, the median m_vg of the normalised 2D residuals |r| / (sigma_2d x view
//! long side / 1920) over every observation the fit uses is taken from a histogram of log2 values
//! ([`BINS`] bins over [`LOG2_MIN`]..[`LOG2_MAX`]; each observation's count split between the two
//! nearest bin centres in integer units of 1/[`QUANT`], so the median moves continuously with the
//! state and the GPU's integer atomics give the same counts in any order; linear inside the
//! median's bin). The
//! view's scale is m_vg over the geometric mean of the group's m over its views, shrunk towards 1
//! by the factor [`DEADBAND`] (views within 10% of the mean keep 1) and clamped to
//! [`SCALE_MIN`]..[`SCALE_MAX`]: only the views' relative noise changes the weights, the overall
//! level stays the user's `sigma_2d_px`. A view-group with fewer than [`MIN_SAMPLES`]
//! observations keeps scale 1 and is left out of the mean. The 2D term of view v, group g then
//! uses sigma_2d x scale_vg (the robust scale stays in pixels), so a view twice as noisy costs a
//! quarter per pixel of residual.
//!
//! The scales are estimated at the first linearisation of every stage and held for the stage (four
//! times per fit with the default stages, the last from the state the pose stage reached): the
//! Levenberg-Marquardt rule compares each candidate's cost with the state's under one set of
//! weights, and a stage's cost trace stays one function. Re-estimating at every linearisation
//! would change the cost under the rule between two steps (a state's cost would then depend on
//! when it was linearised).

use super::kinematics::FrameKin;
use super::problem::{FitProblem, FitState};
use crate::model::{is_hand_keypoint, NUM_KEYPOINTS};
use rayon::prelude::*;

/// Keypoint groups with a scale of their own: body (0) and hands (1).
pub const GROUPS: usize = 2;
/// Histogram bins per view and group.
pub const BINS: usize = 256;
/// log2 of the smallest normalised residual binned (smaller ones go to the first bin).
pub const LOG2_MIN: f64 = -8.0;
/// log2 of the largest normalised residual binned (larger ones go to the last bin).
pub const LOG2_MAX: f64 = 8.0;
/// Normalised residuals below this count as this (log2 of zero).
pub const E_MIN: f64 = 1e-30;
/// Observations a view-group needs for a scale of its own.
pub const MIN_SAMPLES: u32 = 30;
/// Relative differences of the views' medians up to this factor are taken for sampling noise:
/// each log scale is shrunk towards 0 by ln([`DEADBAND`]) (soft thresholding, continuous), so views
/// that differ by less keep scale 1 and the take fits as without scales.
pub const DEADBAND: f64 = 1.1;
/// Smallest scale (a view at most this much more trusted than the group's mean).
pub const SCALE_MIN: f64 = 0.25;
/// Largest scale.
pub const SCALE_MAX: f64 = 4.0;

/// The group of keypoint `k`.
pub fn group(k: usize) -> usize {
    usize::from(is_hand_keypoint(k))
}

/// Units of count per observation: an observation's count is split between the two bins whose
/// centres it lies between, in proportion (integers, so the GPU's atomic sums are exact and the
/// median moves continuously with the residuals).
pub const QUANT: u32 = 256;

/// The histogram bins of a normalised residual `e` (>= 0) and the counts they get: `(b, c0)`
/// adds `c0` to bin b and `QUANT - c0` to bin b + 1 (clamped to the histogram).
pub fn split(e: f64) -> (usize, u32) {
    let l = e.max(E_MIN).log2();
    let x = (l - LOG2_MIN) / (LOG2_MAX - LOG2_MIN) * BINS as f64 - 0.5;
    if x <= 0.0 {
        return (0, QUANT);
    }
    if x >= (BINS - 1) as f64 {
        return (BINS - 1, QUANT);
    }
    let b = x.floor();
    let hi = ((x - b) * QUANT as f64 + 0.5).floor() as u32;
    (b as usize, QUANT - hi)
}

/// Adds one observation of normalised residual `e` to `hist` ([`BINS`] counts).
pub fn add(hist: &mut [u32], e: f64) {
    let (b, c0) = split(e);
    hist[b] += c0;
    if c0 < QUANT {
        hist[b + 1] += QUANT - c0;
    }
}

/// The median of one histogram, as a normalised residual, or `None` under [`MIN_SAMPLES`]
/// observations.
pub fn median(hist: &[u32]) -> Option<f64> {
    let n: u64 = hist.iter().map(|&c| c as u64).sum();
    if n < (MIN_SAMPLES * QUANT) as u64 {
        return None;
    }
    let half = 0.5 * n as f64;
    let mut below = 0.0;
    for (b, &c) in hist.iter().enumerate() {
        let c = c as f64;
        if c > 0.0 && below + c >= half {
            let frac = (half - below) / c;
            let l = LOG2_MIN + (b as f64 + frac) * (LOG2_MAX - LOG2_MIN) / BINS as f64;
            return Some(l.exp2());
        }
        below += c;
    }
    None
}

/// A log scale shrunk towards 0 by ln([`DEADBAND`]).
fn shrink(l: f64) -> f64 {
    l.signum() * (l.abs() - DEADBAND.ln()).max(0.0)
}

/// Scales (views x [`GROUPS`], row-major) from the histograms (views x groups x [`BINS`]).
pub fn scales_from(hist: &[u32], views: usize) -> Vec<f64> {
    let med: Vec<Option<f64>> = hist.chunks_exact(BINS).map(median).collect();
    let mut out = vec![1.0; views * GROUPS];
    for g in 0..GROUPS {
        let logs: Vec<f64> = (0..views)
            .filter_map(|v| med[v * GROUPS + g])
            .map(f64::ln)
            .collect();
        if logs.len() < 2 {
            continue;
        }
        let mean = logs.iter().sum::<f64>() / logs.len() as f64;
        for v in 0..views {
            if let Some(m) = med[v * GROUPS + g] {
                out[v * GROUPS + g] = shrink(m.ln() - mean).exp().clamp(SCALE_MIN, SCALE_MAX);
            }
        }
    }
    out
}

/// The histograms of the take's normalised 2D residuals at `state` (views x groups x [`BINS`]):
/// every observation with a weight whose point projects.
pub fn histograms(p: &FitProblem, state: &FitState) -> Vec<u32> {
    let per_frame: Vec<Vec<u32>> = (0..p.frames)
        .into_par_iter()
        .map(|t| {
            let mut h = vec![0u32; p.views * GROUPS * BINS];
            let kin = FrameKin::new(&p.model, state.frame(t), &state.betas);
            for k in 0..NUM_KEYPOINTS {
                let x = super::system::point_position(p, &kin, k);
                for v in 0..p.views {
                    if p.obs[[v, t, k, 2]] <= 0.0 {
                        continue;
                    }
                    let Some(uv) = p.cameras.get(v, t).project(&x) else {
                        continue;
                    };
                    let r = nalgebra::Vector2::new(
                        uv.x - p.obs[[v, t, k, 0]] as f64,
                        uv.y - p.obs[[v, t, k, 1]] as f64,
                    );
                    let e = r.norm() / (p.opts.sigma_2d_px * p.view_scale[v]);
                    let at = (v * GROUPS + group(k)) * BINS;
                    add(&mut h[at..at + BINS], e);
                }
            }
            h
        })
        .collect();
    let mut h = vec![0u32; p.views * GROUPS * BINS];
    for f in per_frame {
        for (a, b) in h.iter_mut().zip(f) {
            *a += b;
        }
    }
    h
}

/// The scales at `state` (views x [`GROUPS`]), or every scale 1 when the problem's options turn
/// them off.
pub fn scales(p: &FitProblem, state: &FitState) -> Vec<f64> {
    if !p.opts.noise_scales {
        return vec![1.0; p.views * GROUPS];
    }
    scales_from(&histograms(p, state), p.views)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_split_between_neighbouring_bins() {
        assert_eq!(split(0.0), (0, QUANT));
        assert_eq!(split(1e30), (BINS - 1, QUANT));
        // 1.0 sits on the edge between bins 127 and 128: half in each.
        assert_eq!(split(1.0), (BINS / 2 - 1, QUANT / 2));
        let mut h = vec![0u32; BINS];
        add(&mut h, 1.0);
        assert_eq!((h[127], h[128]), (QUANT / 2, QUANT / 2));
        assert_eq!(h.iter().sum::<u32>(), QUANT);
    }

    #[test]
    fn median_of_a_histogram_moves_continuously() {
        let mut h = vec![0u32; BINS];
        assert_eq!(median(&h), None);
        for _ in 0..100 {
            add(&mut h, 1.0);
        }
        let m = median(&h).unwrap();
        assert!((m - 1.0).abs() < 1e-9, "{m}");
        // A small change of the residuals moves the median a little, not by a bin.
        let mut h2 = vec![0u32; BINS];
        for _ in 0..100 {
            add(&mut h2, 1.001);
        }
        let m2 = median(&h2).unwrap();
        assert!(m2 > m && m2 - m < 0.005, "{m} {m2}");
        let mut few = vec![0u32; BINS];
        for _ in 0..(MIN_SAMPLES - 1) {
            add(&mut few, 1.0);
        }
        assert_eq!(median(&few), None);
    }

    #[test]
    fn a_three_times_noisier_view_gets_three_times_the_scale() {
        let views = 4;
        let mut h = vec![0u32; views * GROUPS * BINS];
        for v in 0..views {
            let m = if v == 2 { 3.0 } else { 1.0 };
            for g in 0..GROUPS {
                // A spread of residuals around m.
                for i in 0..200 {
                    let e = m * (0.5 + i as f64 / 200.0);
                    let at = (v * GROUPS + g) * BINS;
                    add(&mut h[at..at + BINS], e);
                }
            }
        }
        let s = scales_from(&h, views);
        // Relative to the geometric mean (3^(3/4) and 3^(-1/4)), each shrunk by 10%.
        let (noisy, clean) = (3f64.powf(0.75) / DEADBAND, 3f64.powf(-0.25) * DEADBAND);
        assert!((s[2 * GROUPS] / noisy - 1.0).abs() < 0.02, "{s:?}");
        assert!((s[0] / clean - 1.0).abs() < 0.02, "{s:?}");
        // Views within 10% of each other keep 1.
        let mut alike = vec![0u32; views * GROUPS * BINS];
        for v in 0..views {
            for i in 0..200 {
                let e = (1.0 + 0.02 * v as f64) * (0.5 + i as f64 / 200.0);
                let at = v * GROUPS * BINS;
                add(&mut alike[at..at + BINS], e);
            }
        }
        let a = scales_from(&alike, views);
        assert!(a.iter().all(|&x| x == 1.0), "{a:?}");
        // A view-group without enough samples keeps 1 and leaves the others alone.
        for b in 0..BINS {
            h[(3 * GROUPS + 1) * BINS + b] = 0;
        }
        let s2 = scales_from(&h, views);
        assert_eq!(s2[3 * GROUPS + 1], 1.0);
        assert_eq!(s2[0], s[0]);
    }
}
