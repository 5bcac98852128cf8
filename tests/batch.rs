//! `ehm-gpu fit --batch` end to end: broken takes recorded and the rest fitted as single fits
//! are, resume after SIGKILL byte for byte, shards, bounded input, and a real SLURM array.

mod common;

use common::cli::{arg as s, command as ehm, ok, run};
use common::Need;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn synth_takes(dir: &Path, names: &[&str], frames: usize) {
    for (i, n) in names.iter().enumerate() {
        let seed = (i + 1).to_string();
        let f = frames.to_string();
        ok(&[
            "synth",
            "--out",
            s(&dir.join(n)),
            "--frames",
            &f,
            "--views",
            "3",
            "--seed",
            &seed,
        ]);
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// Sets (or with `None` removes) take.json's frame count.
fn set_frames(take: &Path, frames: Option<u64>) {
    let path = take.join("take.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let m = v.as_object_mut().unwrap();
    match frames {
        Some(f) => m.insert("frames".into(), f.into()),
        None => m.remove("frames"),
    };
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// Broken copies of take `good` under `dir`, with the words their error must contain.
fn broken_takes(dir: &Path, good: &Path) -> Vec<(&'static str, &'static str)> {
    let mk = |n: &str| {
        let d = dir.join(n);
        copy_dir(good, &d);
        d
    };
    let d = mk("no_calibration");
    std::fs::remove_file(d.join("trajectory/gopro_calibs.csv")).unwrap();
    let d = mk("truncated_json");
    let f = d.join("keypoints2d/cam01/000003_keypoints.json");
    let t = std::fs::read(&f).unwrap();
    std::fs::write(&f, &t[..t.len() / 2]).unwrap();
    let d = mk("nan_calibration");
    let csv = d.join("trajectory/gopro_calibs.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut cells: Vec<String> = lines[1].split(',').map(str::to_string).collect();
    cells[2] = "NaN".into();
    lines[1] = cells.join(",");
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    let d = mk("zero_frames");
    set_frames(&d, Some(0));
    let d = mk("huge_frame_count");
    set_frames(&d, Some(1_000_000_000_000));
    let d = mk("stray_frame_file");
    set_frames(&d, None);
    std::fs::copy(
        d.join("keypoints2d/cam02/000001_keypoints.json"),
        d.join("keypoints2d/cam02/99999999999_keypoints.json"),
    )
    .unwrap();
    vec![
        ("no_calibration", "gopro_calibs.csv"),
        ("truncated_json", "000003_keypoints.json"),
        ("nan_calibration", "NaN"),
        ("zero_frames", "no frames"),
        ("huge_frame_count", "frame count of at most"),
        ("stray_frame_file", "99999999999_keypoints.json"),
    ]
}

fn summary(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("summary.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn by_take(lines: &[serde_json::Value]) -> BTreeMap<String, serde_json::Value> {
    lines
        .iter()
        .map(|l| (l["take"].as_str().unwrap().to_string(), l.clone()))
        .collect()
}

/// fit.json without its timing fields.
fn fit_json_sans_time(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("seconds");
    v
}

/// Fits take `name` of `takes` alone with `backend` (into `scratch`) and checks that the batch's
/// fit.npz in `out` is the same, byte for byte.
fn assert_equals_single_fit(scratch: &Path, takes: &Path, out: &Path, name: &str, backend: &str) {
    let single = scratch.join(format!("{name}.npz"));
    ok(&[
        "fit",
        "--take",
        s(&takes.join(name)),
        "--out",
        s(&single),
        "--backend",
        backend,
    ]);
    let a = std::fs::read(&single).unwrap();
    let b = std::fs::read(out.join(name).join("fit.npz")).unwrap();
    assert!(
        a == b,
        "{name}: the batch's fit.npz differs from the single fit's"
    );
}

fn batch_with_broken_takes(backend: &'static str) {
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let good = ["walk_a", "walk_b", "walk_c"];
    synth_takes(&takes, &good, 12);
    let broken = broken_takes(&takes, &takes.join("walk_a"));
    let out = dir.path().join("out");
    let res = run(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&out),
        "--backend",
        backend,
    ]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(
        res.status.code(),
        Some(1),
        "a batch with failed takes exits 1:\n{err}"
    );
    assert!(
        err.contains(&format!(
            "{} of {} takes failed",
            broken.len(),
            broken.len() + good.len()
        )),
        "{err}"
    );
    let lines = by_take(&summary(&out));
    assert_eq!(lines.len(), good.len() + broken.len());
    for (name, words) in &broken {
        let l = &lines[*name];
        assert_eq!(l["status"], "failed", "{name}: {l}");
        let e = l["error"].as_str().unwrap();
        assert!(e.contains(words), "{name}: {e:?} should name {words:?}");
        assert!(!out.join(name).join("fit.npz").exists());
    }
    for name in good {
        let l = &lines[name];
        assert_eq!(l["status"], "ok", "{name}: {l}");
        assert_eq!(l["frames"], 12);
        assert_eq!(l["views"], 3);
        assert!(l["mpjpe_body_mm"].as_f64().unwrap() < 20.0, "{l}");
        // The same as a single-take fit with the same backend, byte for byte.
        assert_equals_single_fit(dir.path(), &takes, &out, name, backend);
    }
    let table = ok(&["batch-summary", s(&out)]);
    assert!(
        table.contains(&format!("failed               {}", broken.len())),
        "{table}"
    );
    // A rerun skips what is done and fails the broken ones again.
    let res = run(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&out),
        "--backend",
        backend,
    ]);
    assert_eq!(res.status.code(), Some(1));
    let lines = summary(&out);
    let second = &lines[good.len() + broken.len()..];
    assert_eq!(
        second.iter().filter(|l| l["status"] == "skipped").count(),
        good.len()
    );
    // --fail-fast stops at the first failure (the takes are in name order: a broken one first).
    let out2 = dir.path().join("out2");
    let res = run(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&out2),
        "--backend",
        backend,
        "--fail-fast",
    ]);
    assert_eq!(res.status.code(), Some(1));
    assert_eq!(
        summary(&out2).len(),
        1,
        "--fail-fast wrote more than the first failure"
    );
}

/// Starts a batch, kills it with SIGKILL once its first output is being written, reruns it, and
/// compares every output with an uninterrupted run's.
fn kill_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let names = ["k0", "k1", "k2", "k3"];
    synth_takes(&takes, &names, 20);
    let clean = dir.path().join("clean");
    ok(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&clean),
        "--backend",
        "cpu",
    ]);
    let out = dir.path().join("out");
    let mut killed_mid_write = false;
    for attempt in 0..20 {
        let mut child = ehm()
            .args([
                "fit",
                "--batch",
                s(&takes),
                "--out-dir",
                s(&out),
                "--backend",
                "cpu",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Kill when a temporary output appears (a write in progress), else at the first output.
        let t0 = std::time::Instant::now();
        loop {
            let writing = std::fs::read_dir(&out)
                .ok()
                .into_iter()
                .flatten()
                .flatten()
                .any(|e| {
                    std::fs::read_dir(e.path())
                        .ok()
                        .into_iter()
                        .flatten()
                        .flatten()
                        .any(|f| {
                            let n = f.file_name().to_string_lossy().into_owned();
                            n.ends_with(".tmp") || n == "fit.npz"
                        })
                });
            if writing || child.try_wait().unwrap().is_some() || t0.elapsed().as_secs() > 60 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
        let _ = child.kill();
        let _ = child.wait();
        let tmp_left = walk(&out)
            .iter()
            .any(|p| p.to_string_lossy().ends_with(".tmp"));
        killed_mid_write |= tmp_left;
        // Nothing that looks complete is left half-written: every fit.json has its fit.npz.
        for p in walk(&out) {
            if p.file_name().is_some_and(|n| n == "fit.json") {
                assert!(p.with_file_name("fit.npz").is_file());
            }
        }
        if killed_mid_write || attempt == 19 {
            break;
        }
        let _ = std::fs::remove_dir_all(&out);
    }
    eprintln!("kill_and_resume: killed while writing: {killed_mid_write}");
    ok(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&out),
        "--backend",
        "cpu",
    ]);
    let left: Vec<_> = walk(&out)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(
        left.is_empty(),
        "temporary files left after the resume: {left:?}"
    );
    for n in names {
        let a = std::fs::read(clean.join(n).join("fit.npz")).unwrap();
        let b = std::fs::read(out.join(n).join("fit.npz")).unwrap();
        assert!(a == b, "{n}: fit.npz after kill and resume differs");
        assert_eq!(
            fit_json_sans_time(&clean.join(n).join("fit.json")),
            fit_json_sans_time(&out.join(n).join("fit.json")),
            "{n}: fit.json after kill and resume differs"
        );
    }
    let latest = by_take(&summary(&out));
    assert!(names
        .iter()
        .all(|n| latest[*n]["status"] == "ok" || latest[*n]["status"] == "skipped"));
    // A changed option re-fits.
    ok(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&out),
        "--backend",
        "cpu",
        "--w-smooth",
        "2",
    ]);
    let lines = summary(&out);
    assert!(lines[lines.len() - names.len()..]
        .iter()
        .all(|l| l["status"] == "ok"));
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = vec![];
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out
}

/// Three processes at once on one output folder, shards 0/3, 1/3, 2/3 of a manifest: every take
/// once, no line lost.
fn shards_cover_every_take_once() {
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let names: Vec<String> = (0..9).map(|i| format!("s{i}")).collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    synth_takes(&takes, &refs, 8);
    let manifest = dir.path().join("takes.txt");
    let mut text = String::from("# the takes\n\n");
    for n in &names {
        text.push_str(&format!("takes/{n}   # seed\n"));
    }
    std::fs::write(&manifest, text).unwrap();
    let out = dir.path().join("out");
    let children: Vec<_> = (0..3)
        .map(|i| {
            ehm()
                .args([
                    "fit",
                    "--batch",
                    s(&manifest),
                    "--out-dir",
                    s(&out),
                    "--backend",
                    "cpu",
                ])
                .args(["--shard", &format!("{i}/3")])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    let lines = summary(&out);
    assert_eq!(lines.len(), names.len(), "one line per take: {lines:?}");
    let mut shards = BTreeMap::new();
    for l in &lines {
        assert_eq!(l["status"], "ok");
        *shards
            .entry(l["shard"].as_str().unwrap().to_string())
            .or_insert(0) += 1;
    }
    assert_eq!(by_take(&lines).len(), names.len());
    assert!(shards.len() >= 2, "{shards:?}");
    // The SLURM variables choose the shard when --shard is absent.
    let out2 = dir.path().join("out2");
    let o = ehm()
        .args([
            "fit",
            "--batch",
            s(&manifest),
            "--out-dir",
            s(&out2),
            "--backend",
            "cpu",
        ])
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "3")
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("shard 1/3 from SLURM"));
    let expected = lines.iter().filter(|l| l["shard"] == "1/3").count();
    assert_eq!(summary(&out2).len(), expected);
}

/// A 4-task SLURM array over a manifest (contrib/slurm/fit-array.sbatch), on the single-node
/// cluster that CI starts (SLURM_CONF set).
fn slurm_array() {
    let dir =
        tempfile::tempdir_in(std::env::var("EHM_SLURM_TMP").unwrap_or_else(|_| "/tmp".into()))
            .unwrap();
    let takes = dir.path().join("takes");
    let names: Vec<String> = (0..6).map(|i| format!("a{i}")).collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    synth_takes(&takes, &refs, 8);
    let manifest = dir.path().join("takes.txt");
    std::fs::write(
        &manifest,
        names
            .iter()
            .map(|n| format!("takes/{n}\n"))
            .collect::<String>(),
    )
    .unwrap();
    let out = dir.path().join("out");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("contrib/slurm/fit-array.sbatch");
    let o = Command::new("sbatch")
        .args(["--wait", "--array=0-3", "--cpus-per-task=1", "--mem=1G"])
        .args(["-o", s(&dir.path().join("slurm-%A_%a.out"))])
        .arg(&script)
        .arg(s(&manifest))
        .arg(s(&out))
        .arg("--backend")
        .arg("cpu")
        .env("EHM_GPU", env!("CARGO_BIN_EXE_ehm-gpu"))
        .output()
        .expect("run sbatch");
    let logs: String = walk(dir.path())
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("slurm-"))
        .map(|p| std::fs::read_to_string(p).unwrap_or_default())
        .collect();
    assert!(
        o.status.success(),
        "sbatch failed: {}\n{logs}",
        String::from_utf8_lossy(&o.stderr)
    );
    // sbatch --wait can exit 0 when a step failed: check the outputs.
    let lines = by_take(&summary(&out));
    assert_eq!(lines.len(), names.len(), "{lines:?}\n{logs}");
    assert!(lines.values().all(|l| l["status"] == "ok"), "{lines:?}");
    let shards: std::collections::BTreeSet<_> =
        lines.values().map(|l| l["shard"].to_string()).collect();
    assert!(shards.iter().all(|s| s.contains("/4")), "{shards:?}");
    let table = ok(&["batch-summary", s(&out)]);
    assert!(
        table.contains(&format!("ok                   {}", names.len())),
        "{table}"
    );
}

/// On a headless node (no terminal, no XDG_RUNTIME_DIR): plain log lines, and no "error:" that
/// is not one.
fn headless_prints_no_false_errors() {
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    synth_takes(&takes, &["h0"], 6);
    let out = dir.path().join("out");
    let o = ehm()
        .env_remove("XDG_RUNTIME_DIR")
        .args(["fit", "--batch", s(&takes), "--out-dir", s(&out)])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("error:"), "{err}");
    assert!(err.contains("[1/1] h0 ok, 6 frames"), "{err}");
}

fn egoexo_release_names_and_split() {
    use ehm_gpu::batch::source::{from_egoexo, Location};
    use ehm_gpu::take::KeypointSource;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let info = |uid: &str, name: &str| ehm_gpu::io::takes_json::TakeInfo {
        take_uid: uid.into(),
        take_name: name.into(),
        root_dir: format!("takes/{name}"),
        capture_name: None,
        timesync_start_idx: None,
        timesync_end_idx: None,
        frame_aligned_videos: vec![],
        cameras: vec![],
        best_exo: None,
    };
    ehm_gpu::io::takes_json::write_takes(
        root.join("takes.json"),
        &[
            info("u1", "cmu_a"),
            info("u2", "cmu_b"),
            info("u3", "cmu_c"),
        ],
    )
    .unwrap();
    std::fs::create_dir_all(root.join("annotations")).unwrap();
    std::fs::write(
        root.join("annotations/splits.json"),
        r#"{"take_uid_to_split": {"u1": "train", "u2": "val", "u3": "train"}, "split_to_take_uids": {}}"#,
    )
    .unwrap();
    let kp = root.join("kp");
    let kp_src = KeypointSource::Dir(kp.clone());
    let all = from_egoexo(root, None, None, &kp_src).unwrap();
    assert_eq!(all.len(), 3);
    assert_eq!(
        all[1].location,
        Location::EgoExo {
            root: root.into(),
            take: "cmu_b".into(),
            keypoints: KeypointSource::Dir(kp.join("cmu_b"))
        }
    );
    let kp = kp_src;
    let train = from_egoexo(root, None, Some("train"), &kp).unwrap();
    assert_eq!(
        train.iter().map(|t| t.name.as_str()).collect::<Vec<_>>(),
        ["cmu_a", "cmu_c"]
    );
    let list = root.join("names.txt");
    std::fs::write(&list, "# by uid or name\nu3\ncmu_a\n").unwrap();
    let named = from_egoexo(root, Some(&list), None, &kp).unwrap();
    assert_eq!(
        named.iter().map(|t| t.name.as_str()).collect::<Vec<_>>(),
        ["cmu_c", "cmu_a"]
    );
    std::fs::write(&list, "nope\n").unwrap();
    assert!(from_egoexo(root, Some(&list), None, &kp)
        .unwrap_err()
        .to_string()
        .contains("nope"));
}

/// An Ego-Exo4D release tree built from a synthetic take: takes.json, the capture's timesync and
/// trajectory, the take's gopro_calibs, and automatic body and hand pose annotations whose
/// annotation2D are the ground truth projected into each exo camera's undistorted new-K image
/// (balance 0.8, at the calibration's size) with 1.5 px of noise. Fitted from the annotations
/// alone (`--keypoints-from ego-pose-automatic`), and evaluated against their annotation3D.
fn egoexo_automatic_annotations_fit() {
    use ehm_gpu::io::ego_pose::{Annotation, Joint2d, Part};
    use ehm_gpu::io::manifest::SpaceSpec;
    use ehm_gpu::take::{KeypointSpace, Take};
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("synth");
    let frames = 24;
    ok(&[
        "synth",
        "--out",
        s(&synth),
        "--frames",
        &frames.to_string(),
        "--views",
        "3",
        "--seed",
        "6",
        "--no-bystander",
    ]);
    let take = Take::open(&synth).unwrap();
    let root = dir.path().join("release");
    let (uid, name, cap) = ("5e17-0006", "synth_walk_6", "synth_capture");
    let start = 15;
    let cams: Vec<String> = take
        .views
        .iter()
        .map(|v| format!(r#"{{"cam_id": "{}", "is_ego": false}}"#, v.name))
        .collect();
    std::fs::create_dir_all(&root).unwrap();
    std::fs::write(
        root.join("takes.json"),
        format!(
            r#"[{{"take_uid": "{uid}", "take_name": "{name}", "root_dir": "takes/{name}",
                 "timesync_start_idx": {start}, "timesync_end_idx": {},
                 "capture": {{"capture_name": "{cap}", "cameras": [{{"cam_id": "aria01", "is_ego": true}}, {}]}}}}]"#,
            start + frames + 1,
            cams.join(", ")
        ),
    )
    .unwrap();
    let take_dir = root.join("takes").join(name).join("trajectory");
    std::fs::create_dir_all(&take_dir).unwrap();
    std::fs::copy(
        synth.join("trajectory/gopro_calibs.csv"),
        take_dir.join("gopro_calibs.csv"),
    )
    .unwrap();
    let cap_dir = root.join("captures").join(cap);
    std::fs::create_dir_all(cap_dir.join("trajectory")).unwrap();
    std::fs::copy(synth.join("timesync.csv"), cap_dir.join("timesync.csv")).unwrap();
    std::fs::copy(
        synth.join("trajectory/closed_loop_trajectory.csv"),
        cap_dir.join("trajectory/closed_loop_trajectory.csv"),
    )
    .unwrap();
    // The exo cameras' undistorted new-K images, as the release's 2D annotations use.
    let spec = SpaceSpec::Undistorted {
        balance: 0.8,
        width: None,
        height: None,
    };
    let undistorted: Vec<(String, ehm_gpu::geometry::camera::Camera)> = take
        .views
        .iter()
        .map(|v| {
            let KeypointSpace::Undistorted { intrinsics } =
                KeypointSpace::from_spec(&spec, &v.calib, &v.name).unwrap()
            else {
                panic!("an undistorted space")
            };
            (
                v.name.clone(),
                ehm_gpu::geometry::camera::Camera {
                    intrinsics,
                    pose: v.calib.pose,
                },
            )
        })
        .collect();
    let gt = take.ground_truth.as_ref().unwrap();
    let mut noise = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        noise ^= noise << 13;
        noise ^= noise >> 7;
        noise ^= noise << 17;
        (noise >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let ann_dir = root.join("annotations/ego_pose/val");
    for (part, src) in [
        (Part::Body, gt.body.as_ref().unwrap()),
        (Part::Hand, gt.hand.as_ref().unwrap()),
    ] {
        let mut a = Annotation::new(part);
        for (&f, fa) in &src.frames {
            let mut fa = fa.clone();
            fa.joints2d.clear();
            for (cam_name, cam) in &undistorted {
                let joints = fa
                    .joints3d
                    .iter()
                    .map(|j| {
                        let p = j.as_ref()?.position;
                        let uv = cam.project(&nalgebra::Vector3::new(p[0], p[1], p[2]))?;
                        let inside = uv.x >= 0.0
                            && uv.y >= 0.0
                            && uv.x < cam.intrinsics.width as f64
                            && uv.y < cam.intrinsics.height as f64;
                        inside.then(|| Joint2d {
                            xy: [uv.x + 1.5 * next(), uv.y + 1.5 * next()],
                            placement: Some("auto".into()),
                        })
                    })
                    .collect();
                fa.joints2d.insert(cam_name.clone(), joints);
            }
            a.frames.insert(f, fa);
        }
        let folder = if part == Part::Body { "body" } else { "hand" };
        a.write(
            ann_dir
                .join(folder)
                .join("automatic")
                .join(format!("{uid}.json")),
        )
        .unwrap();
    }
    let out = dir.path().join("out");
    let text = ok(&[
        "fit",
        "--batch",
        "--egoexo",
        s(&root),
        "--keypoints-from",
        "ego-pose-automatic",
        "--out-dir",
        s(&out),
        "--backend",
        "cpu",
    ]);
    assert!(text.contains("hip adjustment is on"), "{text}");
    let line = &by_take(&summary(&out))[name];
    assert_eq!(line["status"], "ok", "{line}");
    assert_eq!(line["frames"], frames);
    assert_eq!(line["views"], 3);
    let report = dir.path().join("eval.json");
    ok(&[
        "eval",
        "--fit",
        s(&out.join(name).join("fit.npz")),
        "--gt",
        s(&ann_dir.join(format!("body/automatic/{uid}.json"))),
        "--gt",
        s(&ann_dir.join(format!("hand/automatic/{uid}.json"))),
        "--json",
        s(&report),
    ]);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let body = r["body"]["mpjpe"]["mean_mm"].as_f64().unwrap();
    let hands = r["hands"]["mpjpe"]["mean_mm"].as_f64().unwrap();
    println!("fit from the automatic 2D annotations: MPJPE body {body:.1} mm, hands {hands:.1} mm");
    // 1.5 px at 4K is a few millimetres at 3 m; the fit model's own error adds a few more.
    assert!(
        body < 10.0 && hands < 10.0,
        "body {body} mm, hands {hands} mm"
    );
}

/// A GPU backend whose device is destroyed (a real wgpu device loss) when its `lose_at`-th fit
/// batch starts.
struct LosesDevice {
    gpu: ehm_gpu::backend::GpuBackend,
    batches: std::sync::atomic::AtomicUsize,
    lose_at: usize,
}

impl ehm_gpu::backend::Backend for LosesDevice {
    fn name(&self) -> String {
        self.gpu.name()
    }
    fn is_gpu(&self) -> bool {
        true
    }
    fn skin(
        &self,
        model: &ehm_gpu::model::SmplhModel,
        motion: &ehm_gpu::model::Motion,
        output: ehm_gpu::backend::SkinOutput,
    ) -> ehm_gpu::Result<ehm_gpu::backend::Skinned> {
        self.gpu.skin(model, motion, output)
    }
    fn triangulate(
        &self,
        input: &ehm_gpu::triangulate::TriInput,
        opts: &ehm_gpu::triangulate::TriOptions,
        progress: &ehm_gpu::progress::Progress,
    ) -> ehm_gpu::Result<ehm_gpu::triangulate::TriOutput> {
        self.gpu.triangulate(input, opts, progress)
    }
    fn crop(
        &self,
        frame: &image::RgbImage,
        jobs: &[ehm_gpu::detect::crop::CropJob],
        model: &ehm_gpu::detect::config::ModelConfig,
    ) -> ehm_gpu::Result<Vec<f32>> {
        self.gpu.crop(frame, jobs, model)
    }
    fn fit_batch(
        &self,
        jobs: &[ehm_gpu::fit::FitJob],
        progress: &ehm_gpu::progress::Progress,
    ) -> ehm_gpu::Result<ehm_gpu::fit::FitBatch> {
        let n = self
            .batches
            .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        if n + 1 == self.lose_at {
            self.gpu.ctx.device.destroy();
        }
        self.gpu.fit_batch(jobs, progress)
    }
}

/// The device is lost mid-batch (destroyed while the second of three takes starts; one take per
/// engine batch): with the CPU fallback (`--backend auto`) the rest are fitted on the CPU, equal
/// to a CPU batch's byte for byte; without it (`--backend gpu`) they fail naming the loss.
fn gpu_lost_mid_batch() {
    use ehm_gpu::batch;
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let names = ["walk_a", "walk_b", "walk_c"];
    synth_takes(&takes, &names, 12);
    let refs = batch::source::from_folder(&takes).unwrap();
    let model = ehm_gpu::model::synth::model(0);
    let cfg = |out: &Path, cpu_fallback: bool| batch::BatchConfig {
        out_dir: out.to_path_buf(),
        shard: batch::shard::Shard::ALL,
        fail_fast: false,
        detector: ehm_gpu::confidence::Detector::Auto,
        explicit: Default::default(),
        model: &model,
        model_file: None,
        tri: ehm_gpu::triangulate::TriOptions::default(),
        fit: ehm_gpu::fit::FitOptions::default(),
        prior: None,
        quality: ehm_gpu::quality::QualityOptions::default(),
        options: serde_json::json!({}),
        cpu_fallback,
        group_takes: 1,
    };
    let losing = || {
        let req = ehm_gpu::backend::gpu::AdapterRequest::from_env(true).unwrap();
        Box::new(LosesDevice {
            gpu: ehm_gpu::backend::GpuBackend::new(&req).unwrap(),
            batches: Default::default(),
            lose_at: 2,
        })
    };
    let cpu_out = dir.path().join("cpu");
    let r = batch::run(
        Box::new(ehm_gpu::backend::CpuBackend::new()),
        &refs,
        &cfg(&cpu_out, false),
    )
    .unwrap();
    assert_eq!(r.ok, 3);
    // --backend auto: the first take on the GPU, the others on the CPU after the loss.
    let out = dir.path().join("auto");
    let r = batch::run(losing(), &refs, &cfg(&out, true)).unwrap();
    assert_eq!((r.ok, r.failed), (3, 0), "{r:?}");
    let lines = by_take(&summary(&out));
    let gpu_name = lines["walk_a"]["backend"].as_str().unwrap().to_string();
    assert!(gpu_name.starts_with("gpu"), "{gpu_name}");
    for name in &names[1..] {
        let l = &lines[*name];
        assert_eq!(l["status"], "ok", "{l}");
        assert!(l["backend"].as_str().unwrap().starts_with("cpu"), "{l}");
        let a = std::fs::read(cpu_out.join(name).join("fit.npz")).unwrap();
        let b = std::fs::read(out.join(name).join("fit.npz")).unwrap();
        assert!(
            a == b,
            "{name}: the fallback's fit.npz differs from the CPU batch's"
        );
    }
    // --backend gpu: no fallback; the takes after the loss fail with the device's error.
    let out = dir.path().join("gpu");
    let r = batch::run(losing(), &refs, &cfg(&out, false)).unwrap();
    assert_eq!((r.ok, r.failed), (1, 2), "{r:?}");
    let lines = by_take(&summary(&out));
    for name in &names[1..] {
        let l = &lines[*name];
        assert_eq!(l["status"], "failed", "{l}");
        let e = l["error"].as_str().unwrap();
        assert!(
            e.contains("lost"),
            "{name}: {e:?} should name the device loss"
        );
    }
}

/// `--detector auto` (the default) resolves each take's thresholds from its own confidences, as a
/// single `fit` does: an OpenPose-scored take and an ordinary one in one batch get OpenPose's and
/// the paper's thresholds, and each equals its single fit byte for byte; a threshold set in the
/// fit options stays.
fn auto_detector_per_take() {
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    synth_takes(&takes, &["plain"], 12);
    ok(&[
        "synth",
        "--out",
        s(&takes.join("openposey")),
        "--frames",
        "12",
        "--views",
        "3",
        "--seed",
        "2",
        "--conf-profile",
        "openpose",
    ]);
    let out = dir.path().join("out");
    ok(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&out),
        "--backend",
        "cpu",
    ]);
    let body_conf = |dir: &Path, name: &str| {
        fit_json_sans_time(&dir.join(name).join("fit.json"))["options"]["min_conf_body"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(body_conf(&out, "plain"), 0.4);
    assert_eq!(body_conf(&out, "openposey"), 0.2);
    for name in ["plain", "openposey"] {
        assert_equals_single_fit(dir.path(), &takes, &out, name, "cpu");
    }
    // A threshold the user sets stays, whatever the take's confidences.
    let opts = dir.path().join("opts.json");
    std::fs::write(&opts, r#"{"min_conf_body": 0.3}"#).unwrap();
    let given = dir.path().join("given");
    ok(&[
        "fit",
        "--batch",
        s(&takes),
        "--out-dir",
        s(&given),
        "--backend",
        "cpu",
        "--fit-options",
        s(&opts),
    ]);
    assert_eq!(body_conf(&given, "plain"), 0.3);
    assert_eq!(body_conf(&given, "openposey"), 0.3);
}

fn main() {
    let trials = vec![
        common::trial("batch_with_broken_takes [cpu]", &[], || {
            batch_with_broken_takes("cpu")
        }),
        common::trial("batch_with_broken_takes [gpu]", &[Need::Gpu], || {
            batch_with_broken_takes("gpu")
        }),
        common::trial("gpu_lost_mid_batch", &[Need::Gpu], gpu_lost_mid_batch),
        common::trial("auto_detector_per_take", &[], auto_detector_per_take),
        common::trial("kill_and_resume", &[], kill_and_resume),
        common::trial(
            "shards_cover_every_take_once",
            &[],
            shards_cover_every_take_once,
        ),
        common::trial("slurm_array", &[Need::Slurm], slurm_array),
        common::trial(
            "egoexo_release_names_and_split",
            &[],
            egoexo_release_names_and_split,
        ),
        common::trial(
            "headless_prints_no_false_errors",
            &[],
            headless_prints_no_false_errors,
        ),
        common::trial(
            "egoexo_automatic_annotations_fit",
            &[],
            egoexo_automatic_annotations_fit,
        ),
    ];
    common::run(trials);
}
