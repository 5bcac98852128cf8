//! The command line end to end: exit codes, outputs and error messages.

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn ehm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ehm-gpu"))
        .args(args)
        .env(
            "XDG_RUNTIME_DIR",
            std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()),
        )
        .output()
        .expect("run ehm-gpu")
}

fn ok(args: &[&str]) -> String {
    let out = ehm(args);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "ehm-gpu {args:?} failed:\n{text}");
    text
}

fn fails(args: &[&str]) -> String {
    let out = ehm(args);
    let text = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "ehm-gpu {args:?} should fail");
    assert!(
        !text.contains("panicked"),
        "ehm-gpu {args:?} panicked:\n{text}"
    );
    text
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn synth_model_and_mesh_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.npz");
    ok(&["synth-model", "--out", s(&model), "--seed", "2"]);
    let info = ok(&["info", "--model", s(&model)]);
    assert!(info.contains("6890") && info.contains("13776"), "{info}");
    let motion = dir.path().join("motion.npz");
    ehm_gpu::model::Motion::random(5, 3, 1.0)
        .save(&motion)
        .unwrap();
    let out = dir.path().join("out.npz");
    ok(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&motion),
        "--out",
        s(&out),
        "--backend",
        "cpu",
    ]);
    let mut npz = ehm_gpu::io::npz::NpzIn::open(&out).unwrap();
    npz.float("vertices", &[Some(5), Some(6890), Some(3)])
        .unwrap();
    npz.float("joints", &[Some(5), Some(73), Some(3)]).unwrap();
    npz.float("keypoints", &[Some(5), Some(67), Some(3)])
        .unwrap();
    for ext in ["obj", "ply"] {
        let m = dir.path().join(format!("frame.{ext}"));
        ok(&[
            "mesh",
            "--model",
            s(&model),
            "--motion",
            s(&motion),
            "--out",
            s(&m),
            "--frame",
            "4",
            "--backend",
            "cpu",
        ]);
        assert!(std::fs::metadata(&m).unwrap().len() > 100_000);
    }
    let obj = std::fs::read_to_string(dir.path().join("frame.obj")).unwrap();
    assert_eq!(obj.lines().filter(|l| l.starts_with("v ")).count(), 6890);
    assert_eq!(obj.lines().filter(|l| l.starts_with("f ")).count(), 13776);
    // A frame past the end, a bad extension, a missing model, a broken motion: clear errors.
    let e = fails(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&motion),
        "--out",
        s(&dir.path().join("x.obj")),
        "--frame",
        "9",
    ]);
    assert!(e.contains("--frame 9") && e.contains("5 frames"), "{e}");
    let e = fails(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&motion),
        "--out",
        s(&dir.path().join("x.txt")),
    ]);
    assert!(e.contains("x.txt"), "{e}");
    let e = fails(&[
        "mesh",
        "--model",
        s(&dir.path().join("nope.npz")),
        "--motion",
        s(&motion),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("nope.npz"), "{e}");
    let bad = dir.path().join("bad_motion.npz");
    let mut w = ehm_gpu::io::npz::NpzOut::create(&bad).unwrap();
    w.add("root_orient", &ndarray::Array2::<f64>::zeros((4, 3)))
        .unwrap();
    w.add("pose_body", &ndarray::Array2::<f64>::zeros((4, 60)))
        .unwrap();
    w.finish().unwrap();
    let e = fails(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&bad),
        "--out",
        s(&out),
    ]);
    assert!(
        e.contains("bad_motion.npz") && e.contains("pose_body") && e.contains("(4, 63)"),
        "{e}"
    );
}

#[test]
fn info_lists_adapters() {
    let text = ok(&["info"]);
    assert!(
        text.contains("GPU adapters") && text.contains("--backend auto") && text.contains("cpu:"),
        "{text}"
    );
    if common::under_ci() {
        assert!(text.contains("max_storage_buffer_binding_size"), "{text}");
    }
}
