//! Skinning on every backend against the f64 CPU reference (`model::lbs`), one test body for all.

mod common;

use common::Need;

use ehm_gpu::backend::{Backend, SkinOutput};
use ehm_gpu::model::{lbs, synth, Motion, SmplhModel};

/// Largest absolute difference between two equally shaped arrays.
fn max_diff(a: &ndarray::ArrayView3<f32>, b: &ndarray::ArrayView3<f64>) -> f64 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (*x as f64 - y).abs())
        .fold(0.0, f64::max)
}

/// The one test body: `backend` skins `motion` like the reference to within `tol` metres.
fn check_skin(backend: &dyn Backend, model: &SmplhModel, motion: &Motion, tol: f64) {
    let reference = lbs::skin(model, motion, true);
    let out = backend.skin(model, motion, SkinOutput::Vertices).unwrap();
    let dv = max_diff(
        &out.vertices.as_ref().unwrap().view(),
        &reference.vertices.view(),
    );
    let dj = max_diff(&out.joints.view(), &reference.joints.view());
    println!(
        "{}: {} frames, max vertex diff {dv:.2e} m, joint diff {dj:.2e} m",
        backend.name(),
        motion.frames()
    );
    assert!(
        dv < tol && dj < tol,
        "{}: vertices {dv}, joints {dj} (tolerance {tol})",
        backend.name()
    );
    // Joints-only and discard modes give the same joints.
    for mode in [SkinOutput::Joints, SkinOutput::Discard] {
        let j = backend.skin(model, motion, mode).unwrap();
        assert!(j.vertices.is_none());
        let d = max_diff(&j.joints.view(), &reference.joints.view());
        assert!(d < tol, "{} {mode:?}: joints differ by {d}", backend.name());
    }
}

/// 1e-4 m: the f32 kernels on a 1.7 m body with translations up to 2 m (the CPU backend is f64 and
/// agrees to ~1e-7, from its f32 output rounding).
const TOL: f64 = 1e-4;

fn main() {
    let mut trials = common::on_backends("random_poses_and_shapes", &[], random_poses_and_shapes);
    trials.extend(common::on_backends(
        "golden_model",
        &[Need::Shared("golden/lbs")],
        golden_model,
    ));
    trials.push(common::trial(
        "dispatches_past_65535_workgroups_use_a_2d_grid",
        &[Need::Gpu],
        dispatches_past_65535_workgroups_use_a_2d_grid,
    ));
    common::run(trials)
}

fn random_poses_and_shapes(b: &dyn Backend) {
    let model = synth::model(3);
    let motion = common::random_motion(203, 11, 3.1);
    check_skin(b, &model, &motion, TOL);
}

fn golden_model(b: &dyn Backend) {
    let dir = common::shared_path("golden/lbs");
    let model = SmplhModel::load(dir.join("model.npz")).unwrap();
    let motion = Motion::load(dir.join("motion.npz")).unwrap();
    let mut exp = ehm_gpu::io::npz::NpzIn::open(dir.join("expected.npz")).unwrap();
    let ev = exp
        .float("vertices", &[Some(8), Some(6890), Some(3)])
        .unwrap();
    let out = b.skin(&model, &motion, SkinOutput::Vertices).unwrap();
    let d = out
        .vertices
        .unwrap()
        .iter()
        .zip(ev.iter())
        .map(|(x, y)| (*x as f64 - y).abs())
        .fold(0.0, f64::max);
    println!("{}: max |vertex - smplx| = {d:.2e} m", b.name());
    assert!(d < 1e-5, "{}: {d}", b.name());
}

#[allow(clippy::assertions_on_constants)] // a compile-time check of the comment below
const _: () = assert!(650 * 6890 / 64 > 65535);

/// 650 frames make the per-vertex skinning dispatch 650 * 6890 / 64 = 70k workgroups, past the
/// 65535 per dimension: the context splits it into a 2-D grid, and every vertex is still skinned.
fn dispatches_past_65535_workgroups_use_a_2d_grid() {
    let gpu = common::gpu().unwrap();
    let model = synth::model(1);
    let motion = Motion::random(650, 5, 1.0);
    let reference = lbs::skin(&model, &motion, true);
    let out = gpu.skin(&model, &motion, SkinOutput::Vertices).unwrap();
    let dv = max_diff(
        &out.vertices.as_ref().unwrap().view(),
        &reference.vertices.view(),
    );
    assert!(dv < TOL, "vertices differ by {dv}");
}
