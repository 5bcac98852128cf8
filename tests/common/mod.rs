//! Shared helpers for the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// Whether the tests run under CI (`CI=true`), where nothing may be skipped.
pub fn under_ci() -> bool {
    std::env::var("CI")
        .map(|v| v == "true" || v == "1")
        .unwrap_or(false)
}

/// `../shared/<rel>` (or `$EHM_SHARED/<rel>`); outside CI a missing file skips the test with a
/// printed reason, under CI it fails.
pub fn shared_path(rel: &str) -> Option<PathBuf> {
    let root = std::env::var_os("EHM_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let p = root.join(rel);
    if p.exists() {
        Some(p)
    } else if under_ci() {
        panic!(
            "{} is missing and CI=true: shared test data must be present",
            p.display()
        );
    } else {
        eprintln!(
            "SKIPPED: {} not found (set EHM_SHARED to the shared folder)",
            p.display()
        );
        None
    }
}

use ehm_gpu::backend::gpu::AdapterRequest;
use ehm_gpu::backend::{Backend, CpuBackend, GpuBackend};

/// The GPU backend on any adapter (lavapipe included). Outside CI a missing adapter skips the
/// test with a printed reason; under CI it fails.
pub fn gpu_backend() -> Option<GpuBackend> {
    let req = AdapterRequest::from_env(true).expect("adapter request");
    match GpuBackend::new(&req) {
        Ok(b) => {
            eprintln!("GPU adapter: {}", b.ctx.describe());
            Some(b)
        }
        Err(e) if under_ci() => panic!("CI=true but no GPU adapter could be opened: {e}"),
        Err(e) => {
            eprintln!("SKIPPED (GPU half): {e}");
            None
        }
    }
}

/// Both backends, CPU first; the GPU one only where an adapter opens (always under CI).
pub fn backends() -> Vec<Box<dyn Backend>> {
    let mut v: Vec<Box<dyn Backend>> = vec![Box::new(CpuBackend::new())];
    if let Some(g) = gpu_backend() {
        v.push(Box::new(g));
    }
    v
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
