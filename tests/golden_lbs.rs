//! smplx's own SMPL-H forward pass (../shared/golden/lbs) against the CPU reference.

mod common;

use common::Need;
use ehm_gpu::io::npz::NpzIn;
use ehm_gpu::model::{lbs, Motion, SmplhModel};

fn main() {
    common::run(vec![common::trial(
        "cpu_skinning_matches_smplx_golden",
        &[Need::Shared("golden/lbs")],
        cpu_skinning_matches_smplx_golden,
    )])
}

fn cpu_skinning_matches_smplx_golden() {
    let dir = common::shared_path("golden/lbs");
    let model = SmplhModel::load(dir.join("model.npz")).unwrap();
    let motion = Motion::load(dir.join("motion.npz")).unwrap();
    let mut exp = NpzIn::open(dir.join("expected.npz")).unwrap();
    let ev = exp
        .float("vertices", &[Some(8), Some(6890), Some(3)])
        .unwrap();
    let ej = exp.float("joints", &[Some(8), Some(73), Some(3)]).unwrap();
    let out = lbs::skin(&model, &motion, true);
    let dv = (&out.vertices.into_dyn() - &ev)
        .mapv(f64::abs)
        .fold(0.0f64, |a, &b| a.max(b));
    let dj = (&out.joints.into_dyn() - &ej)
        .mapv(f64::abs)
        .fold(0.0f64, |a, &b| a.max(b));
    println!("max |vertex diff| {dv:.3e} m, max |joint diff| {dj:.3e} m");
    assert!(dv < 1e-6, "vertices differ by {dv}");
    assert!(dj < 1e-6, "joints differ by {dj}");
}
