//! Reading the Ego-Exo4D-HM release's hands: PCA coefficients (`hand_pose`, 2 x 45 per frame,
//! without the mean) decoded to axis-angle with a basis file, against the axis-angle they were
//! made from; through the library and through `ehm-gpu mesh --hand-pca`.

use ehm_gpu::io::npz::{NpzIn, NpzOut};
use ehm_gpu::io::released::load_motion;
use ehm_gpu::model::hand_pca::HandPca;
use ndarray::{s, Array1, Array2, Axis};
use rand::{RngExt, SeedableRng};
use std::process::Command;

mod common;

/// A random, well-conditioned 45 x 45 basis (rows) and a mean.
fn basis(seed: u64) -> (Array2<f64>, Array1<f64>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let c = Array2::from_shape_fn((45, 45), |(i, j)| {
        let d = if i == j { 1.0 } else { 0.0 };
        d + 0.2 * (rng.random::<f64>() - 0.5)
    });
    let m = Array1::from_shape_fn(45, |_| 0.3 * (rng.random::<f64>() - 0.5));
    (c, m)
}

/// Solves c C = a - mean for c (C 45 x 45) by Gaussian elimination on C^T c^T = (a - mean)^T.
fn coefficients(c: &Array2<f64>, mean: &Array1<f64>, a: &Array2<f64>) -> Array2<f64> {
    let ct = nalgebra::DMatrix::from_fn(45, 45, |i, j| c[[j, i]]);
    let lu = ct.lu();
    let mut out = Array2::zeros((a.nrows(), 45));
    for t in 0..a.nrows() {
        let rhs = nalgebra::DVector::from_fn(45, |i, _| a[[t, i]] - mean[i]);
        let x = lu.solve(&rhs).expect("invertible basis");
        for i in 0..45 {
            out[[t, i]] = x[i];
        }
    }
    out
}

struct Files {
    _dir: tempfile::TempDir,
    basis: std::path::PathBuf,
    released: std::path::PathBuf,
    truth: std::path::PathBuf,
    hands: Array2<f64>,
}

fn files() -> Files {
    let dir = tempfile::tempdir().unwrap();
    let ((cl, ml), (cr, mr)) = (basis(1), basis(2));
    let basis_path = dir.path().join("basis.npz");
    let mut b = NpzOut::create(&basis_path).unwrap();
    b.add("hands_componentsl", &cl).unwrap();
    b.add("hands_componentsr", &cr).unwrap();
    b.add("hands_meanl", &ml).unwrap();
    b.add("hands_meanr", &mr).unwrap();
    b.finish().unwrap();
    // The motion the release encodes: random hands around the mean.
    let mut motion = common::random_motion(6, 7, 0.5);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    motion.pose_hand = Array2::from_shape_fn((6, 90), |_| 0.6 * (rng.random::<f64>() - 0.5));
    let truth = dir.path().join("truth.npz");
    motion.save(&truth).unwrap();
    let hands = motion.pose_hand.clone();
    let mut coeffs = Array2::zeros((6, 90));
    coeffs.slice_mut(s![.., ..45]).assign(&coefficients(
        &cl,
        &ml,
        &hands.slice(s![.., ..45]).to_owned(),
    ));
    coeffs.slice_mut(s![.., 45..]).assign(&coefficients(
        &cr,
        &mr,
        &hands.slice(s![.., 45..]).to_owned(),
    ));
    // The release layout: float32, a leading batch axis of 1, PCA hands, no pose_hand.
    let released = dir.path().join("released.npz");
    let f = |a: &Array2<f64>| a.mapv(|x| x as f32).insert_axis(Axis(0));
    let mut r = NpzOut::create(&released).unwrap();
    r.add("trans", &f(&motion.trans)).unwrap();
    r.add("root_orient", &f(&motion.root_orient)).unwrap();
    r.add("pose_body", &f(&motion.pose_body)).unwrap();
    r.add("hand_pose", &f(&coeffs)).unwrap();
    let betas = Array2::from_shape_fn((6, 16), |(t, l)| motion.betas_at(t)[l]);
    r.add("betas_per_frame", &f(&betas)).unwrap();
    r.finish().unwrap();
    Files {
        _dir: dir,
        basis: basis_path,
        released,
        truth,
        hands,
    }
}

#[test]
fn release_pca_hands_decode_to_the_axis_angle_they_were_made_from() {
    let f = files();
    let pca = HandPca::load(&f.basis).unwrap();
    let (m, warning) = load_motion(&f.released, Some((&pca, true))).unwrap();
    assert!(warning.is_none());
    let err = (&m.pose_hand - &f.hands)
        .mapv(f64::abs)
        .fold(0.0f64, |a, &b| a.max(b));
    assert!(err < 1e-5, "decoded hands off by {err} rad");
    // Without the mean the hands differ by exactly the mean.
    let (flat, _) = load_motion(&f.released, Some((&pca, false))).unwrap();
    let d = &m.pose_hand - &flat.pose_hand;
    assert!(
        (d[[3, 7]] - pca.mean_l[7]).abs() < 1e-12 && (d[[3, 50]] - pca.mean_r[5]).abs() < 1e-12
    );
    // Without a basis: flat hands and a warning that says so.
    let (none, warning) = load_motion(&f.released, None).unwrap();
    assert!(none.pose_hand.iter().all(|&x| x == 0.0));
    let w = warning.expect("a warning");
    assert!(
        w.contains("cannot be converted") && w.contains("--hand-pca"),
        "{w}"
    );
}

#[test]
fn mesh_with_hand_pca_matches_the_axis_angle_motion() {
    let f = files();
    let out = f.basis.parent().unwrap();
    let model = out.join("model.npz");
    let (a, b) = (out.join("a.npz"), out.join("b.npz"));
    let path = |p: &std::path::Path| p.to_str().unwrap().to_string();
    // `ehm-gpu mesh` of `motion` into `dest`, with `extra` options: its stderr, or the failure's.
    let mesh = |motion: &std::path::Path, extra: &[String], dest: &std::path::Path| {
        let mut args: Vec<String> = ["mesh", "--backend", "cpu", "--model"]
            .map(String::from)
            .to_vec();
        args.extend([
            path(&model),
            "--motion".into(),
            path(motion),
            "--out".into(),
            path(dest),
        ]);
        args.extend(extra.iter().cloned());
        let o = Command::new(env!("CARGO_BIN_EXE_ehm-gpu"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        if o.status.success() {
            Ok(err)
        } else {
            Err(err)
        }
    };
    let made = Command::new(env!("CARGO_BIN_EXE_ehm-gpu"))
        .args(["synth-model", "--out", &path(&model)])
        .status()
        .unwrap();
    assert!(made.success());
    let basis = ["--hand-pca".to_string(), path(&f.basis)];
    mesh(&f.released, &basis, &a).unwrap();
    mesh(&f.truth, &[], &b).unwrap();
    let va = NpzIn::open(&a).unwrap().float_any("vertices").unwrap();
    let vb = NpzIn::open(&b).unwrap().float_any("vertices").unwrap();
    let err = (&va - &vb).mapv(f64::abs).fold(0.0f64, |x, &y| x.max(y));
    assert!(err < 1e-4, "vertices off by {err} m");
    let stderr = mesh(&f.released, &[], &a).unwrap();
    assert!(stderr.contains("cannot be converted"), "{stderr}");
    // A model file without a basis is refused with the reason.
    let e = mesh(&f.released, &["--hand-pca".to_string(), path(&model)], &a).unwrap_err();
    assert!(
        e.contains("hands_componentsl") && e.contains("AMASS"),
        "{e}"
    );
}
