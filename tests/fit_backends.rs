//! The fit through the path users call (`pipeline::fit_take` on a take folder written in the real
//! formats and read back) with default options, on every backend: the same generic body checks
//! each backend's accuracy against the ground truth; the GPU trial also compares its fit with the
//! CPU's (costs, accuracy, quality filter, and the rule's decisions, which are the same).

mod common;

use common::Need;
use ehm_gpu::backend::{Backend, CpuBackend};
use ehm_gpu::fit::{FitOptions, FitRun};
use ehm_gpu::model::synth;
use ehm_gpu::pipeline;
use ehm_gpu::progress::Progress;
use ehm_gpu::quality::QualityOptions;
use ehm_gpu::triangulate::TriOptions;

fn main() {
    let mut trials = common::on_backends("fit_take_is_accurate", &[], |b| {
        fit_and_check(b);
    });
    trials.extend(common::on_backends(
        "a_noisier_view_gets_a_larger_noise_scale",
        &[],
        a_noisier_view_gets_a_larger_noise_scale,
    ));
    trials.extend(common::on_backends(
        "a_noisier_take_gets_a_higher_noise_level",
        &[],
        a_noisier_take_gets_a_higher_noise_level,
    ));
    trials.extend(common::on_backends(
        "keypoint_calibration_corrects_detector_offsets",
        &[],
        keypoint_calibration_corrects_detector_offsets,
    ));
    trials.extend(common::on_backends(
        "the_calibration_rounds_hold_the_first_runs_noise_levels",
        &[],
        the_calibration_rounds_hold_the_first_runs_noise_levels,
    ));
    trials.push(common::trial(
        "the_joint_calibration_minimises_the_cost_on_the_cpu",
        &[],
        the_joint_calibration_minimises_the_cost_on_the_cpu,
    ));
    trials.push(common::trial(
        "the_gpu_refuses_the_joint_calibration",
        &[Need::Gpu],
        || {
            let (so, _) = offsets_take();
            let e = try_fit_synth(common::gpu().unwrap().as_ref(), &so, &joint_options())
                .expect_err("the GPU backend refuses calibration_solve \"joint\"");
            assert!(e.to_string().contains("CPU backend only"), "{e}");
        },
    ));
    trials.push(common::trial(
        "gpu_fit_agrees_with_the_cpu",
        &[Need::Gpu],
        gpu_fit_agrees_with_the_cpu,
    ));
    // A 64-camera dome (the views limit): the whole pipeline, wearer check included, on both.
    trials.push(common::trial(
        "a_64_view_take_fits_alike_on_both_backends",
        &[Need::Gpu],
        || {
            let (c, cb, ch) = fit_views(
                &ehm_gpu::backend::CpuBackend::new(),
                10,
                64,
                &Default::default(),
            );
            let (g, gb, gh) =
                fit_views(common::gpu().unwrap().as_ref(), 10, 64, &Default::default());
            println!("64 views: cpu {cb:.2}/{ch:.2} mm, gpu {gb:.2}/{gh:.2} mm");
            assert!(cb < 3.0 && ch < 3.0, "cpu {cb}/{ch}");
            assert!(
                (cb - gb).abs() < 0.1 && (ch - gh).abs() < 0.1,
                "gpu {gb}/{gh}"
            );
            assert!(c.quality.passed && g.quality.passed);
        },
    ));
    common::run(trials)
}

/// Writes a synthetic 24-frame, 4-view take with the default corruption, reads it back, and fits it
/// on `b`: the fit and the take's MPJPE (body, hands) against its ground truth.
fn fit_take(b: &dyn Backend) -> (FitRun, f64, f64) {
    fit_views(b, 24, 4, &FitOptions::default())
}

/// [`fit_take`] with `frames` frames, `views` views and the fit options `opts`.
fn fit_views(
    b: &dyn Backend,
    frames: usize,
    views: usize,
    opts: &FitOptions,
) -> (FitRun, f64, f64) {
    let so = ehm_gpu::synth::SynthOptions {
        frames,
        views,
        seed: 7,
        ..Default::default()
    };
    fit_synth(b, &so, opts)
}

/// Writes the synthetic take `so` (model seed 0), reads it back and fits it with `opts` on `b`.
fn fit_synth(
    b: &dyn Backend,
    so: &ehm_gpu::synth::SynthOptions,
    opts: &FitOptions,
) -> (FitRun, f64, f64) {
    try_fit_synth(b, so, opts).unwrap()
}

/// [`fit_synth`], the fit's error returned.
fn try_fit_synth(
    b: &dyn Backend,
    so: &ehm_gpu::synth::SynthOptions,
    opts: &FitOptions,
) -> ehm_gpu::Result<(FitRun, f64, f64)> {
    let model = synth::model(0);
    let dir = tempfile::tempdir().unwrap();
    let st = ehm_gpu::synth::generate(&model, so).unwrap();
    let path = dir.path().join("take");
    ehm_gpu::synth::write::write_take(&path, &st, &Default::default()).unwrap();
    let take = ehm_gpu::pipeline::open_take(&path).unwrap();
    let cams = pipeline::camera_table(&take);
    let hidden = Progress::hidden();
    let tri = pipeline::triangulate_take(b, &take, &cams, &TriOptions::default(), &hidden).unwrap();
    let run = pipeline::fit_take(
        b,
        &model,
        &take,
        &cams,
        &tri,
        opts,
        None,
        &QualityOptions::default(),
        &hidden,
    )?;
    let report =
        ehm_gpu::eval::evaluate_take(&take, run.keypoints.view(), &Default::default()).unwrap();
    let body = report.body.unwrap().mpjpe.mean_mm.unwrap();
    let hands = report.hands.unwrap().mpjpe.mean_mm.unwrap();
    Ok((run, body, hands))
}

fn fit_and_check(b: &dyn Backend) -> (FitRun, f64, f64) {
    let (run, body, hands) = fit_take(b);
    println!(
        "{}: body {body:.2} mm, hands {hands:.2} mm; {:?}",
        b.name(),
        run.stages
    );
    assert!(
        body < 8.0 && hands < 8.0,
        "{}: body {body} hands {hands}",
        b.name()
    );
    assert!(run.quality.passed, "{}: {}", b.name(), run.quality.text());
    // The per-iteration cost trace (fit.json `stages[].costs`): it starts at the stage's first
    // cost, ends at its last, has one value per kept step, and never rises.
    for s in &run.stages {
        assert_eq!(s.costs.len(), s.iterations + 1, "{}: {s:?}", b.name());
        assert_eq!(s.costs[0], s.cost_start, "{}: {s:?}", b.name());
        assert_eq!(*s.costs.last().unwrap(), s.cost_end, "{}: {s:?}", b.name());
        assert!(
            s.costs.windows(2).all(|w| w[1] <= w[0]),
            "{}: {s:?}",
            b.name()
        );
    }
    (run, body, hands)
}

fn gpu_fit_agrees_with_the_cpu() {
    let gpu = common::gpu().unwrap();
    // The rule on one function: without the views' noise scales, which each backend estimates
    // from its own residuals (below).
    let fixed = FitOptions {
        noise_scales: false,
        ..FitOptions::default()
    };
    let (c, cb, ch) = fit_views(&CpuBackend::new(), 24, 4, &fixed);
    let (g, gb, gh) = fit_views(gpu.as_ref(), 24, 4, &fixed);
    println!("cpu {cb:.3}/{ch:.3} mm, gpu {gb:.3}/{gh:.3} mm");
    println!(
        "decisions cpu {}\n          gpu {}",
        c.lm.history_text(),
        g.lm.history_text()
    );
    // The same rule, applied on both: the same accept / stall / reject sequence, up to a
    // decision that the CPU made on a value within 5% of one of the rule's thresholds (there an
    // f32 cost or step can fall on the other side, and the two fits go on differently; the
    // README says so). A divergence anywhere else is an engine error.
    let (ct, gt) = (c.lm.history_text(), g.lm.history_text());
    if let Some(i) = ct.chars().zip(gt.chars()).position(|(a, b)| a != b) {
        println!(
            "first difference at decision {i}: cpu {:?}",
            c.lm.margins[i]
        );
        assert!(
            c.lm.near_threshold(i, 0.05),
            "decision {i} differs (cpu {ct}, gpu {gt}) on values far from the thresholds: {:?}",
            c.lm.margins[i]
        );
        assert!(i >= 8, "the sequences differ as early as decision {i}");
    } else {
        assert_eq!(ct, gt, "one sequence is a prefix of the other");
    }
    assert!(
        (cb - gb).abs() < 0.1 && (ch - gh).abs() < 0.1,
        "MPJPE cpu {cb}/{ch} gpu {gb}/{gh}"
    );
    assert_eq!(c.quality.passed, g.quality.passed);
    assert_eq!(c.stages.len(), g.stages.len());
    let (cc, gc) = (
        c.stages.last().unwrap().cost_end,
        g.stages.last().unwrap().cost_end,
    );
    assert!((cc - gc).abs() < 1e-3 * cc, "final cost cpu {cc} gpu {gc}");
    // The first stage's trace is the same on both (its decisions agree).
    let (c0, g0) = (&c.stages[0].costs, &g.stages[0].costs);
    assert_eq!(c0.len(), g0.len(), "cpu {c0:?} gpu {g0:?}");
    for (x, y) in c0.iter().zip(g0) {
        assert!((x - y).abs() < 1e-3 * x.abs(), "cpu {c0:?} gpu {g0:?}");
    }
    // With the noise scales (the default): the GPU's f32 medians of its own residuals against the
    // CPU's (within 0.2%), and the fits and their final costs (within 0.1 mm and 0.2%).
    let (c, cb, ch) = fit_take(&CpuBackend::new());
    let (g, gb, gh) = fit_take(gpu.as_ref());
    println!(
        "noise scales cpu {:?}\n             gpu {:?}",
        c.noise_scales, g.noise_scales
    );
    assert_eq!(c.noise_scales.len(), 10);
    assert_same_noise_and_mpjpe(&c, &g, (cb, ch), (gb, gh));
    let (cc, gc) = (
        c.stages.last().unwrap().cost_end,
        g.stages.last().unwrap().cost_end,
    );
    assert!((cc - gc).abs() < 2e-3 * cc, "final cost cpu {cc} gpu {gc}");
    // A take three times as noisy: levels near 2, which scale the smoothness on both alike.
    let (c, cb, ch) = fit_synth(&CpuBackend::new(), &noise_take(3.0), &FitOptions::default());
    let (g, gb, gh) = fit_synth(gpu.as_ref(), &noise_take(3.0), &FitOptions::default());
    let lv = |r: &FitRun| ehm_gpu::fit::noise::level(&r.noise_scales, 0);
    println!(
        "3x noise: levels cpu {:?} gpu {:?}; {cb:.3}/{ch:.3} vs {gb:.3}/{gh:.3} mm",
        &c.noise_scales[8..],
        &g.noise_scales[8..]
    );
    assert!(lv(&c) > 1.5, "{:?}", c.noise_scales);
    assert_same_noise_and_mpjpe(&c, &g, (cb, ch), (gb, gh));
}

/// The CPU's and the GPU's noise scales and levels (within 0.2%: each backend takes the medians
/// of its own residuals, f32 on the GPU) and their body / hand MPJPE (within 0.1 mm).
fn assert_same_noise_and_mpjpe(c: &FitRun, g: &FitRun, cm: (f64, f64), gm: (f64, f64)) {
    for (a, b) in c.noise_scales.iter().zip(&g.noise_scales) {
        assert!(
            (a / b - 1.0).abs() < 2e-3,
            "noise scales cpu {:?} gpu {:?}",
            c.noise_scales,
            g.noise_scales
        );
    }
    assert!(
        (cm.0 - gm.0).abs() < 0.1 && (cm.1 - gm.1).abs() < 0.1,
        "MPJPE cpu {cm:?} gpu {gm:?}"
    );
}

/// A 24-frame, 4-view take with every view's detection noise `times` the synthetic default's.
fn noise_take(times: f64) -> ehm_gpu::synth::SynthOptions {
    let mut so = ehm_gpu::synth::SynthOptions {
        frames: 24,
        views: 4,
        seed: 7,
        ..Default::default()
    };
    so.detect.body_noise_px *= times;
    so.detect.hand_noise_px *= times;
    so
}

/// Every view's detections three times noisier than the synthetic default (12 px body, 18 px
/// hands at 4K, where `sigma_2d_px` 2 at 1920 says 4 px): the groups' levels come out well above
/// the default take's, whose body level is near 1 (its residuals are what sigma says), on every
/// backend, and the views' relative scales stay near 1; with `noise_level` off every level is 1.
/// (The levels grow less than the noise: the
/// synthetic detector gives its worse detections lower confidences, and those under the fit's
/// threshold are not among the residuals.)
fn a_noisier_take_gets_a_higher_noise_level(b: &dyn Backend) {
    use ehm_gpu::fit::noise::level;
    let (base, noisy) = (noise_take(1.0), noise_take(3.0));
    let (clean, cb, ch) = fit_synth(b, &base, &FitOptions::default());
    let (run, body, hands) = fit_synth(b, &noisy, &FitOptions::default());
    let off = FitOptions {
        noise_level: false,
        ..FitOptions::default()
    };
    let (flat, fb, fh) = fit_synth(b, &noisy, &off);
    let l = |r: &FitRun| [level(&r.noise_scales, 0), level(&r.noise_scales, 1)];
    println!(
        "{}: levels default take {:?} ({cb:.2} / {ch:.2} mm), 3x noise {:?} ({body:.2} / \
         {hands:.2} mm), 3x noise without the level {:?} ({fb:.2} / {fh:.2} mm)",
        b.name(),
        l(&clean),
        l(&run),
        l(&flat)
    );
    assert_eq!(l(&clean)[0], 1.0, "{:?}", clean.noise_scales);
    let [lb, lh] = l(&run);
    assert!((1.7..3.4).contains(&lb), "body level {lb}");
    assert!(
        lb > 1.6 * l(&clean)[0],
        "body level {lb} vs {:?}",
        l(&clean)
    );
    assert!(
        lh > 1.4 * l(&clean)[1],
        "hand level {lh} vs {:?}",
        l(&clean)
    );
    assert_eq!(l(&flat), [1.0, 1.0]);
    // The views, alike, keep relative scales near 1: the level goes to the smoothness only.
    for v in 0..4 {
        let s = run.noise_scales[2 * v];
        assert!((0.8..1.25).contains(&s), "{:?}", run.noise_scales);
    }
}

/// One view's detections three times noisier than the others' (`synth --view-noise cam02=3`):
/// its noise scales, body and hands, come out well above every other view's, on every backend.
fn a_noisier_view_gets_a_larger_noise_scale(b: &dyn Backend) {
    let mut so = ehm_gpu::synth::SynthOptions {
        frames: 24,
        views: 4,
        seed: 7,
        ..Default::default()
    };
    so.detect.view_noise = vec![1.0, 3.0, 1.0, 1.0];
    let (run, body, hands) = fit_synth(b, &so, &FitOptions::default());
    let s = &run.noise_scales;
    println!(
        "{}: noise scales {s:?}; {body:.2} / {hands:.2} mm",
        b.name()
    );
    assert_eq!(s.len(), 10);
    for g in 0..2 {
        let noisy = s[2 + g];
        for v in [0, 2, 3] {
            assert!(noisy > 1.2 * s[2 * v + g], "group {g}: {s:?}");
        }
    }
    assert!(body < 8.0 && hands < 8.0, "{body} / {hands}");
}

/// The calibration's re-runs of the last stage hold the noise scales and levels that the first run
/// estimated, on every backend: on a take with COCO-like offsets and three times the default
/// noise, the calibrated fit keeps offsets and re-runs, and ends with the uncalibrated fit's
/// scales and levels (its first run). Estimated again from the calibrated fit's own residuals,
/// which shrink as the fit follows the noise, the levels came out lower each round and the
/// smoothing weaker (README, Real captures: the walk's hands held out worse).
fn the_calibration_rounds_hold_the_first_runs_noise_levels(b: &dyn Backend) {
    use ehm_gpu::fit::{noise::level, Calibration};
    let mut so = noise_take(3.0);
    so.keypoint_offsets = ehm_gpu::synth::offsets::OffsetProfile::Coco;
    let with = |c| FitOptions {
        keypoint_calibration: c,
        ..FitOptions::default()
    };
    let (on, on_body, on_hands) = fit_synth(b, &so, &with(Calibration::On));
    let (off, off_body, off_hands) = fit_synth(b, &so, &with(Calibration::Off));
    println!(
        "{}: levels calibrated {:?} ({on_body:.2} / {on_hands:.2} mm), not {:?} ({off_body:.2} / \
         {off_hands:.2} mm)",
        b.name(),
        [level(&on.noise_scales, 0), level(&on.noise_scales, 1)],
        [level(&off.noise_scales, 0), level(&off.noise_scales, 1)]
    );
    assert!(
        on.keypoint_offsets.iter().any(|o| o != &[0.0; 3]),
        "no offset kept"
    );
    assert!(on.stages.len() > 4, "no re-run: {:?}", on.stages);
    assert!(level(&off.noise_scales, 0) > 1.5, "{:?}", off.noise_scales);
    assert_eq!(on.noise_scales.len(), off.noise_scales.len());
    for (a, c) in on.noise_scales.iter().zip(&off.noise_scales) {
        assert!(
            (a - c).abs() <= 1e-6 * c,
            "calibrated {:?}, not {:?}",
            on.noise_scales,
            off.noise_scales
        );
    }
}

/// The take of [`calibrated_and_not`] and its options.
fn offsets_take() -> (ehm_gpu::synth::SynthOptions, FitOptions) {
    let so = ehm_gpu::synth::SynthOptions {
        frames: 24,
        views: 4,
        seed: 3,
        keypoint_offsets: ehm_gpu::synth::offsets::OffsetProfile::Coco,
        ..Default::default()
    };
    let opts = FitOptions {
        keypoint_calibration: ehm_gpu::fit::Calibration::On,
        ..FitOptions::default()
    };
    (so, opts)
}

/// The calibration with the offsets in the exact solve's border (`calibration_solve` joint).
fn joint_options() -> FitOptions {
    FitOptions {
        calibration_solve: ehm_gpu::fit::CalibrationSolve::Joint,
        ..offsets_take().1
    }
}

/// The last stage's cost of a calibrated run plus its offsets' prior: the joint cost both
/// calibrations minimise.
fn joint_cost(run: &FitRun, opts: &FitOptions) -> f64 {
    let prior: f64 = run
        .keypoint_offsets
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let s = if ehm_gpu::model::is_hand_keypoint(k) {
                opts.sigma_offset_hand
            } else {
                opts.sigma_offset_body
            };
            (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]) / (s * s)
        })
        .sum();
    let last = run.stages.last().unwrap();
    // The joint run's costs include the prior already.
    if last.scope == "pose+offsets" {
        last.cost_end
    } else {
        last.cost_end + prior
    }
}

/// On the CPU, the joint calibration (one run of the last stage with the supported offsets in the
/// exact solve's border) ends at a joint cost no higher than the three alternating rounds', with
/// offsets kept and a lower body MPJPE than without the calibration.
fn the_joint_calibration_minimises_the_cost_on_the_cpu() {
    let cpu = ehm_gpu::backend::CpuBackend::new();
    let (so, alternate) = offsets_take();
    let joint = joint_options();
    let (j, j_body, _) = fit_synth(&cpu, &so, &joint);
    let (a, a_body, _) = fit_synth(&cpu, &so, &alternate);
    let off = FitOptions {
        keypoint_calibration: ehm_gpu::fit::Calibration::Off,
        ..FitOptions::default()
    };
    let (_, off_body, _) = fit_synth(&cpu, &so, &off);
    let (jc, ac) = (joint_cost(&j, &joint), joint_cost(&a, &alternate));
    println!(
        "joint: cost {jc:.6e}, body {j_body:.2} mm; alternate: cost {ac:.6e}, body {a_body:.2} \
         mm; off: body {off_body:.2} mm; stages {:?}",
        j.stages
            .iter()
            .map(|s| (&s.scope, s.iterations))
            .collect::<Vec<_>>()
    );
    assert_eq!(j.stages.last().unwrap().scope, "pose+offsets");
    assert!(
        j.keypoint_offsets.iter().any(|o| o != &[0.0; 3]),
        "no offset kept"
    );
    assert!(jc <= ac, "joint cost {jc} above the alternation's {ac}");
    assert!(
        j_body < off_body,
        "joint {j_body} mm, uncalibrated {off_body} mm"
    );
}

/// The calibrated and the uncalibrated fit of a take with COCO-like keypoint offsets on `b`:
/// (calibrated run, its body MPJPE, the uncalibrated body MPJPE).
fn calibrated_and_not(b: &dyn Backend) -> (FitRun, f64, f64) {
    let (so, _) = offsets_take();
    let with = |c| FitOptions {
        keypoint_calibration: c,
        ..FitOptions::default()
    };
    let (run, on, _) = fit_synth(b, &so, &with(ehm_gpu::fit::Calibration::On));
    let (_, off, _) = fit_synth(b, &so, &with(ehm_gpu::fit::Calibration::Off));
    (run, on, off)
}

/// On either backend (the rounds through the same public path, the offsets in the GPU's points
/// and Jacobians), the calibration lowers the body MPJPE of a take whose detections carry COCO-like
/// offsets; on the GPU its offsets and MPJPE match the CPU's.
fn keypoint_calibration_corrects_detector_offsets(b: &dyn Backend) {
    let (run, on, off) = calibrated_and_not(b);
    println!(
        "{}: body MPJPE calibrated {on:.2} mm, not {off:.2} mm",
        b.name()
    );
    assert!(
        on < off - 0.5,
        "{}: calibrated {on} mm, not {off} mm",
        b.name()
    );
    assert!(run.keypoint_offsets.iter().any(|o| o != &[0.0; 3]));
    // The 4 stages, then 3 re-runs of the last with the shape held.
    assert_eq!(run.stages.len(), 7);
    assert!(run.stages[4..].iter().all(|s| s.scope == "pose"));
    if b.is_gpu() {
        let (cpu, cpu_on, _) = calibrated_and_not(&ehm_gpu::backend::CpuBackend::new());
        let gap = run
            .keypoint_offsets
            .iter()
            .zip(&cpu.keypoint_offsets)
            .map(|(g, c)| (0..3).map(|i| (g[i] - c[i]).powi(2)).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        println!(
            "GPU against CPU: offsets {:.2} mm apart at most, MPJPE {on:.2} / {cpu_on:.2}",
            gap * 1e3
        );
        // f32 against f64: the offsets within 2 mm, the MPJPE within 0.1 mm.
        assert!(gap < 0.002, "offsets {gap} m apart");
        assert!((on - cpu_on).abs() < 0.1, "GPU {on} mm, CPU {cpu_on} mm");
    }
}
