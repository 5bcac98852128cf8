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
//! view's relative scale is m_vg over the geometric mean of the group's m over its views, shrunk
//! towards 1 by the factor [`DEADBAND`] (views within 10% of the mean keep 1).
//!
//! With the fit option `noise_level` (the default) each group also gets a level: the geometric
//! mean of its views' m over [`RAYLEIGH_MEDIAN`] (the median |r| / sigma of a 2D residual whose
//! coordinates have noise sigma), 1 within a factor [`LEVEL_DEADBAND`] of it and fading in
//! beyond ([`shrink_level`]). A take whose residuals show the noise `sigma_2d_px` says (the
//! synthetic takes' 4 px at 4K) keeps level 1; a real capture whose residuals are three times
//! that (the detector's noise and the body model's and the calibration's misfit) gets about 3.
//! The level divides the smoothness sigmas of the group's blocks ([`block_group`]): noisier
//! detections are smoothed more over time, as a Wiener filter would, while the 2D and 3D terms
//! keep their weights against the pose and shape priors (weakening the data against those too,
//! as a plain rescaled sigma_2d would, cost a real 12-frame capture its shape: README, Stage 3).
//! Without the option the level is 1.
//!
//! Scales are clamped to [`SCALE_MIN`]..[`SCALE_MAX`], levels to [`LEVEL_MIN`]..[`SCALE_MAX`]
//! (a level never weakens the smoothing). A view-group with fewer than
//! [`MIN_SAMPLES`] observations keeps scale 1 and is left out of the mean. The 2D term of view v,
//! group g then uses sigma_2d x scale_vg (the robust scale stays in pixels), so a view twice as
//! noisy costs a quarter per pixel of residual.
//!
//! The scales are estimated at the first linearisation of every stage that asks for it
//! (`estimate_noise`; with the default stages the last one, from the state the pose stage reached)
//! and held for the stage: the
//! Levenberg-Marquardt rule compares each candidate's cost with the state's under one set of
//! weights, and a stage's cost trace stays one function. Re-estimating at every linearisation
//! would change the cost under the rule between two steps (a state's cost would then depend on
//! when it was linearised). An engine run starts from the problem's `noise_start` (all 1 unless
//! given): the keypoint calibration's re-runs of the last stage start from the first run's
//! scales and levels and do not estimate them again ([`super::calibrate`]).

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
/// Levels within this factor of 1 are taken for `sigma_2d_px` being right (the synthetic takes'
/// hands, 6 px at 4K against the 4 px sigma says, stay at 1); beyond it the level fades in
/// ([`shrink_level`]).
pub const LEVEL_DEADBAND: f64 = 1.5;
/// Smallest level: residuals below what `sigma_2d_px` says keep the default smoothing (weaker
/// smoothing fitted the hands of a synthetic take with 1.5 px of noise worse: 1.09 mm against
/// 1.04 at level 0.42).
pub const LEVEL_MIN: f64 = 1.0;
/// The median of |r| / sigma for a 2D residual r with independent N(0, sigma^2) coordinates
/// (a Rayleigh distribution's median, sqrt(2 ln 2)): the normalised median a group's residuals
/// have when its noise is `sigma_2d_px`.
pub const RAYLEIGH_MEDIAN: f64 = 1.177_410_022_515_474_7;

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

/// A view's log scale shrunk towards 0 by ln([`DEADBAND`]).
fn shrink(l: f64) -> f64 {
    l.signum() * (l.abs() - DEADBAND.ln()).max(0.0)
}

/// A log level: 0 within ln([`LEVEL_DEADBAND`]) = b of 0, beyond it l - b^2 / l (continuous,
/// and nearly l for a level well beyond the band, where the soft threshold of the views' scales
/// would take a factor 1.5 off every level).
fn shrink_level(l: f64) -> f64 {
    let b = LEVEL_DEADBAND.ln();
    if l.abs() <= b {
        0.0
    } else {
        l - b * b / l
    }
}

/// Scales ([`len`]`(views)`: views x [`GROUPS`], row-major, then the groups' levels) from the
/// histograms (views x groups x [`BINS`]). Each view's scale is its median over the geometric
/// mean of the group's medians; with `level`, the group's level is that geometric mean over
/// [`RAYLEIGH_MEDIAN`] ([`shrink_level`]). Without `level` (or without a view of enough
/// samples) the level is 1.
pub fn scales_from(hist: &[u32], views: usize, level: bool) -> Vec<f64> {
    let med: Vec<Option<f64>> = hist.chunks_exact(BINS).map(median).collect();
    let mut out = vec![1.0; len(views)];
    for g in 0..GROUPS {
        let logs: Vec<f64> = (0..views)
            .filter_map(|v| med[v * GROUPS + g])
            .map(f64::ln)
            .collect();
        // One view has no relative scale, but has a level.
        if logs.len() < if level { 1 } else { 2 } {
            continue;
        }
        let mean = logs.iter().sum::<f64>() / logs.len() as f64;
        let lvl = if level {
            shrink_level(mean - RAYLEIGH_MEDIAN.ln())
        } else {
            0.0
        };
        out[views * GROUPS + g] = lvl.exp().clamp(LEVEL_MIN, SCALE_MAX);
        for v in 0..views {
            if let Some(m) = med[v * GROUPS + g] {
                out[v * GROUPS + g] = shrink(m.ln() - mean).exp().clamp(SCALE_MIN, SCALE_MAX);
            }
        }
    }
    out
}

/// Length of a take's scales: views x [`GROUPS`] view scales, then [`GROUPS`] levels.
pub fn len(views: usize) -> usize {
    (views + 1) * GROUPS
}

/// Every scale and level 1 (before the first estimate, or with the option off).
pub fn ones(views: usize) -> Vec<f64> {
    vec![1.0; len(views)]
}

/// The keypoint group whose level a smoothness block follows: the hands' for the hand joints,
/// the body's for the translation, the root and the body joints.
pub fn block_group(b: usize) -> usize {
    usize::from(b >= HAND_BLOCK0)
}

/// The first hand joint's block.
pub const HAND_BLOCK0: usize = super::layout::joint_block(crate::model::NUM_BODY_JOINTS + 1);

/// Group `g`'s level in `scales` (laid out as [`scales_from`]'s), or 1 for an empty slice.
pub fn level(scales: &[f64], g: usize) -> f64 {
    match scales.len().checked_sub(GROUPS) {
        Some(at) => scales[at + g],
        None => 1.0,
    }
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

/// The scales at `state` ([`scales_from`]'s layout), or every scale 1 when the problem's options
/// turn them off.
pub fn scales(p: &FitProblem, state: &FitState) -> Vec<f64> {
    if !p.opts.noise_scales {
        return ones(p.views);
    }
    scales_from(&histograms(p, state), p.views, p.opts.noise_level)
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

    /// Every view's residuals with median `m` (a spread around it), in group 0 only.
    fn uniform(views: usize, m: f64) -> Vec<u32> {
        let mut h = vec![0u32; views * GROUPS * BINS];
        for v in 0..views {
            for i in 0..=200 {
                let e = m * (0.5 + i as f64 / 200.0);
                let at = v * GROUPS * BINS;
                add(&mut h[at..at + BINS], e);
            }
        }
        h
    }

    #[test]
    fn a_take_three_times_noisier_than_sigma_gets_level_three() {
        let views = 3;
        let h = uniform(views, 3.0 * RAYLEIGH_MEDIAN);
        let s = scales_from(&h, views, true);
        assert_eq!(s.len(), len(views));
        // The level, faded in past the deadband; the views, alike, keep scale 1.
        let b = LEVEL_DEADBAND.ln();
        let want = (3f64.ln() - b * b / 3f64.ln()).exp();
        assert!((level(&s, 0) / want - 1.0).abs() < 0.02, "{s:?}");
        assert!((0..views).all(|v| s[v * GROUPS] == 1.0), "{s:?}");
        // The hands have no samples: level and scales 1.
        assert_eq!(level(&s, 1), 1.0);
        assert!((0..views).all(|v| s[v * GROUPS + 1] == 1.0));
        // Without the level: only relative scales, all 1 here.
        let r = scales_from(&h, views, false);
        assert!(r.iter().all(|&x| x == 1.0), "{r:?}");
        // Residuals at the noise sigma says, or 1.4 times it (within the deadband): level 1.
        for m in [1.0, 1.4] {
            let ok = scales_from(&uniform(views, m * RAYLEIGH_MEDIAN), views, true);
            assert!(ok.iter().all(|&x| x == 1.0), "{m}: {ok:?}");
        }
        // A third of it: level 1 (the smallest), continuous across the band's edge.
        let low = scales_from(&uniform(views, RAYLEIGH_MEDIAN / 3.0), views, true);
        assert_eq!(level(&low, 0), LEVEL_MIN, "{low:?}");
        assert_eq!(shrink_level(b), 0.0);
        assert!(shrink_level(b * 1.0001) < 1e-4);
        assert_eq!(block_group(HAND_BLOCK0 - 1), 0);
        assert_eq!(block_group(HAND_BLOCK0), 1);
        assert_eq!(block_group(0), 0);
        // One view is enough for a level; far too noisy clamps.
        let one = scales_from(&uniform(1, 100.0), 1, true);
        assert_eq!((one[0], level(&one, 0)), (1.0, SCALE_MAX));
        assert_eq!(level(&[], 0), 1.0);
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
        let s = scales_from(&h, views, false);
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
        let a = scales_from(&alike, views, false);
        assert!(a.iter().all(|&x| x == 1.0), "{a:?}");
        // A view-group without enough samples keeps 1 and leaves the others alone.
        for b in 0..BINS {
            h[(3 * GROUPS + 1) * BINS + b] = 0;
        }
        let s2 = scales_from(&h, views, false);
        assert_eq!(s2[3 * GROUPS + 1], 1.0);
        assert_eq!(s2[0], s[0]);
    }
}
