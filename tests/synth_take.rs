//! Synthetic takes written to disk open with `Take::open` and give back what was generated.

mod common;

use common::cli::run as cli;
use ehm_gpu::geometry::camera::{Camera, Distortion};
use ehm_gpu::io::ego_pose::{Annotation, Part};
use ehm_gpu::io::manifest::TakeManifest;
use ehm_gpu::io::openpose::{Keypoints67, Layout, PersonSelect, EMPTY};
use ehm_gpu::model::{SmplhModel, NUM_KEYPOINTS};
use ehm_gpu::synth::{self, DetectOptions, SynthOptions, SynthTake, WriteOptions, WrittenTake};
use ehm_gpu::take::{KeypointSpace, Take};
use nalgebra::{Vector2, Vector3};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

fn model() -> &'static SmplhModel {
    static M: OnceLock<SmplhModel> = OnceLock::new();
    M.get_or_init(|| ehm_gpu::model::synth::model(0))
}

fn generate(seed: u64, views: usize) -> SynthTake {
    let o = SynthOptions {
        frames: 60,
        views,
        seed,
        ..SynthOptions::default()
    };
    synth::generate(model(), &o).expect("synthetic take")
}

fn write(take: &SynthTake, opts: &WriteOptions) -> (tempfile::TempDir, WrittenTake) {
    let dir = tempfile::tempdir().expect("temp dir");
    let w = synth::write_take(dir.path(), take, opts).expect("write take");
    (dir, w)
}

/// The wearer's detection in view `v` at frame `t`, or nobody.
fn wearer(s: &SynthTake, v: usize, t: usize) -> Keypoints67 {
    let d = &s.detections;
    d.wearer[v][t].map_or(EMPTY, |i| d.people[v][t][i])
}

fn read_keypoints(take: &Take, v: usize, t: usize) -> Keypoints67 {
    let mut k = EMPTY;
    for (j, p) in k.iter_mut().enumerate() {
        *p = std::array::from_fn(|c| take.keypoints[[v, t, j, c]] as f64);
    }
    k
}

/// Equal up to the f32 storage of `Take::keypoints`.
fn same_keypoints(a: &Keypoints67, b: &Keypoints67) -> bool {
    a.iter()
        .zip(b)
        .all(|(p, q)| (0..3).all(|c| (p[c] - q[c]).abs() <= 1e-3))
}

fn point(a: &ndarray::Array3<f64>, t: usize, k: usize) -> Vector3<f64> {
    Vector3::new(a[[t, k, 0]], a[[t, k, 1]], a[[t, k, 2]])
}

fn assert_same_camera(a: &Camera, b: &Camera, what: &str) {
    let (i, j) = (&a.intrinsics, &b.intrinsics);
    assert_eq!((i.width, i.height), (j.width, j.height), "{what}");
    let (Distortion::Fisheye(ka), Distortion::Fisheye(kb)) = (i.distortion, j.distortion) else {
        panic!("{what}: fisheye cameras expected");
    };
    let mut d = vec![i.fx - j.fx, i.fy - j.fy, i.cx - j.cx, i.cy - j.cy];
    d.extend(ka.iter().zip(kb).map(|(x, y)| x - y));
    d.extend((a.pose.r - b.pose.r).iter());
    d.extend((a.pose.t - b.pose.t).iter());
    assert!(d.iter().all(|x| x.abs() < 1e-9), "{what}: {d:?}");
}

#[test]
fn written_take_round_trips() {
    let s = generate(1, 4);
    let (dir, w) = write(&s, &WriteOptions::default());
    assert_eq!((w.views, w.frames, w.keypoint_files), (4, 60, 240));
    assert_eq!(w.files.len(), 8 + 240);
    let take = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
    assert!(take.warnings.is_empty(), "{:?}", take.warnings);
    assert_eq!(
        (take.name.as_str(), take.frames, take.fps),
        ("synth-s1", 60, 30.0)
    );
    assert_eq!(take.views.len(), 4);
    for (v, (name, cam)) in s.cameras.iter().enumerate() {
        let view = &take.views[v];
        assert_eq!(&view.name, name);
        assert_eq!(view.space, KeypointSpace::Raw);
        assert_same_camera(&view.calib, cam, name);
        for t in 0..60 {
            let got = read_keypoints(&take, v, t);
            assert!(same_keypoints(&got, &wearer(&s, v, t)), "{name} frame {t}");
        }
    }
    let head = take.head.as_ref().expect("head track");
    for (t, p) in s.device_poses.iter().enumerate() {
        let h = Vector3::from(head[t].expect("head position"));
        let d = (h - Vector3::from(p.t_world_device)).norm();
        assert!(d < 1e-3, "frame {t}: head {d} m from the device");
    }
    let gt = take.ground_truth.as_ref().expect("ground truth");
    for part in [Part::Body, Part::Hand] {
        let idx = part.keypoint_indices();
        for t in 0..60 {
            let joints = match part {
                Part::Body => gt.body_at(t),
                Part::Hand => gt.hand_at(t),
            }
            .expect("annotated frame");
            for (j, &k) in idx.iter().enumerate() {
                let a = joints[j].expect("every joint");
                assert_eq!(Vector3::from(a.position), point(&s.keypoints3d, t, k));
                let seen = (0..4).filter(|&v| s.detections.visible[[v, t, k]]).count();
                assert_eq!(a.num_views, Some(seen as u32));
            }
        }
    }
    assert_eq!(take.gt_motion.as_ref(), Some(&s.motion));
    let bystander = ehm_gpu::model::Motion::load(w.path("annotations/smplh_gt_bystander.npz"))
        .expect("bystander motion");
    assert_eq!(Some(&bystander), s.bystander.as_ref());
}

/// The paper's new_K of a calibration, computed here independently of the take.
fn paper_k(cam: &Camera) -> ehm_gpu::geometry::camera::Intrinsics {
    cam.intrinsics
        .new_camera_matrix(0.8, Some((1920, 1080)))
        .expect("new K")
}

/// A take written in each declared layout states it in take.json and opens as the Ego-Exo4D-HM
/// take does on the points that layout has (BlazePose's with Holistic's hands), the others
/// missing.
#[test]
fn declared_layouts_open_as_the_same_take() {
    use ehm_gpu::io::keypoint_layout::REMAPPED;
    let s = generate(3, 3);
    let (d67, _) = write(&s, &WriteOptions::default());
    let want = ehm_gpu::pipeline::open_take(d67.path()).expect("open");
    for l in REMAPPED {
        let opts = WriteOptions {
            layout: Layout::Declared(l),
            ..WriteOptions::default()
        };
        let (dir, _) = write(&s, &opts);
        let take = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
        assert_eq!(take.body_layout, l);
        let mut has: Vec<usize> = l.to_67().unwrap().iter().flatten().copied().collect();
        if l == ehm_gpu::io::keypoint_layout::BodyLayout::Blazepose33 {
            // MediaPipe Holistic's hands, in the hand arrays.
            use ehm_gpu::model::skeleton::kp;
            has.extend(kp::LEFT_HAND..kp::RIGHT_HAND + 21);
        }
        let mut seen = 0;
        for v in 0..take.views.len() {
            for t in 0..take.frames {
                let (a, b) = (read_keypoints(&take, v, t), read_keypoints(&want, v, t));
                for i in 0..a.len() {
                    let expect = if has.contains(&i) { b[i] } else { [0.0; 3] };
                    assert!(
                        (0..3).all(|c| (a[i][c] - expect[c]).abs() <= 1e-3),
                        "{}: view {v} frame {t} point {i}: {:?} against {expect:?}",
                        l.name(),
                        a[i]
                    );
                    seen += usize::from(a[i][2] > 0.0);
                }
            }
        }
        assert!(seen > 1000, "{}: {seen} points", l.name());
    }
}

#[test]
fn ground_truth_reprojects_in_both_spaces() {
    let s = generate(2, 3);
    for (space, layout) in [
        (WriteOptions::default().space, Layout::Hm67),
        (WriteOptions::paper_space(), Layout::Standard),
    ] {
        let raw = space == WriteOptions::default().space;
        let opts = WriteOptions {
            space,
            layout,
            ..WriteOptions::default()
        };
        let (dir, w) = write(&s, &opts);
        let take = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
        let body = Annotation::read(w.path("annotations/body.json"), Part::Body).expect("body");
        let idx = Part::Body.keypoint_indices();
        let mut compared = 0;
        for (v, (name, calib)) in s.cameras.iter().enumerate() {
            let k = paper_k(calib);
            if !raw {
                assert_eq!(
                    take.views[v].space,
                    KeypointSpace::Undistorted { intrinsics: k }
                );
            }
            // Raw pixels of the generator in the take's space.
            let in_space = |uv: Vector2<f64>| -> Option<Vector2<f64>> {
                if raw {
                    return Some(uv);
                }
                let n = calib.intrinsics.undistort_point(&uv)?;
                Some(Vector2::new(k.fx * n.x + k.cx, k.fy * n.y + k.cy))
            };
            for t in 0..60 {
                let cam = take.camera(v, t);
                let ann = &body.frames[&t].joints2d[name];
                for (j, &kp) in idx.iter().enumerate() {
                    let p = point(&s.keypoints3d, t, kp);
                    let proj = cam.project(&p);
                    assert_eq!(proj.is_some(), ann[j].is_some(), "{name} {t} {j}");
                    let Some(uv) = proj else { continue };
                    let a = ann[j].as_ref().expect("annotated").xy;
                    assert!(
                        (uv - Vector2::from(a)).norm() < 1e-3,
                        "annotation {name} {t}"
                    );
                    let c = s.detections.clean.slice(ndarray::s![v, t, kp, ..]);
                    let clean = in_space(Vector2::new(c[0], c[1])).expect("undistorts");
                    assert!((uv - clean).norm() < 1e-3, "clean {name} {t}: {uv} {clean}");
                    compared += 1;
                }
                // Keypoints: the wearer's detections converted into the space, dropped outside it.
                let mut want = wearer(&s, v, t);
                for p in want.iter_mut().filter(|p| p[2] > 0.0) {
                    match in_space(Vector2::new(p[0], p[1])).filter(|q| cam.in_image(q)) {
                        Some(q) => (p[0], p[1]) = (q.x, q.y),
                        None => *p = [0.0; 3],
                    }
                }
                if want.iter().all(|p| p[2] == 0.0) {
                    want = EMPTY;
                }
                let got = read_keypoints(&take, v, t);
                assert!(same_keypoints(&got, &want), "{name} frame {t}");
            }
        }
        assert!(compared > 2000, "{compared}");
        if raw {
            assert_eq!(w.dropped_keypoints, 0);
        }
    }
}

#[test]
fn head_selection_picks_the_wearer() {
    let mut highest_wrong = 0;
    let mut with_bystander = 0;
    for seed in [3, 4] {
        let s = generate(seed, 4);
        let (dir, _) = write(&s, &WriteOptions::default());
        let take = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
        let d = &s.detections;
        for v in 0..4 {
            for t in 0..60 {
                let bystander = d.people[v][t].len() > usize::from(d.wearer[v][t].is_some());
                if !bystander {
                    continue;
                }
                with_bystander += 1;
                // The wearer, or nobody when only the bystander was detected.
                let got = read_keypoints(&take, v, t);
                assert!(
                    same_keypoints(&got, &wearer(&s, v, t)),
                    "seed {seed} view {v} frame {t}"
                );
            }
        }
        // The default selection on the same files.
        let m_path = dir.path().join("take.json");
        let mut m = TakeManifest::read(&m_path).expect("take.json");
        assert_eq!(m.person, Some(PersonSelect::Head));
        m.person = None;
        m.write(&m_path).expect("rewrite take.json");
        let plain = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
        for v in 0..4 {
            for t in 0..60 {
                let got = read_keypoints(&plain, v, t);
                highest_wrong += usize::from(!same_keypoints(&got, &wearer(&s, v, t)));
            }
        }
    }
    assert!(
        with_bystander > 100,
        "bystander in {with_bystander} view-frames"
    );
    assert!(
        highest_wrong > 0,
        "the highest confidence never picked the bystander"
    );
}

/// Every file under `dir`, by relative path.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("inside").display().to_string();
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

/// FNV-1a over paths and contents.
fn fingerprint(t: &BTreeMap<String, Vec<u8>>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (k, v) in t {
        for b in k.bytes().chain([0]).chain(v.iter().copied()) {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

#[test]
fn same_seed_same_bytes() {
    let a = tree(write(&generate(5, 3), &WriteOptions::default()).0.path());
    let b = tree(write(&generate(5, 3), &WriteOptions::default()).0.path());
    let c = tree(write(&generate(6, 3), &WriteOptions::default()).0.path());
    assert_eq!(a.len(), 8 + 180);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(b[k] == *v, "{k} differs between two writes of one seed");
    }
    assert_eq!(fingerprint(&a), fingerprint(&b));
    assert_ne!(fingerprint(&a), fingerprint(&c));
    for f in [
        "trajectory/gopro_calibs.csv",
        "trajectory/closed_loop_trajectory.csv",
        "annotations/body.json",
        "annotations/smplh_gt.npz",
        "keypoints2d/cam01/000000_keypoints.json",
    ] {
        assert_ne!(a[f], c[f], "{f} is the same for another seed");
    }
}

#[test]
fn cli_synth_then_info() {
    let root = tempfile::tempdir().expect("temp dir");
    let dir = root.path().join("take");
    let d = dir.to_str().expect("utf-8 path");
    let args = [
        "synth", "--out", d, "--frames", "40", "--views", "3", "--seed", "7",
    ];
    let out = cli(&[
        &args[..],
        &["--space", "undistorted", "--layout", "standard"],
    ]
    .concat());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("40 frames") && text.contains("3 views"),
        "{text}"
    );
    assert!(text.contains("model: synthetic (seed 0)"), "{text}");

    let out = cli(&["info", "--take", d]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for want in [
        "take synth-s7: 40 frames at 30 fps",
        "3 views",
        "undistorted pinhole 1920x1080",
        "head track: 40/40 frames",
        "ground truth: 40 frames",
    ] {
        assert!(text.contains(want), "{want:?} not in\n{text}");
    }
    // A second take into the same folder is refused.
    let out = cli(&args);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not empty"));

    // A NaN in the calibration: the error names the file, the line and the column.
    let csv = dir.join("trajectory/gopro_calibs.csv");
    let text = std::fs::read_to_string(&csv).expect("csv");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut cells: Vec<&str> = lines[2].split(',').collect();
    cells[2] = "NaN";
    lines[2] = cells.join(",");
    std::fs::write(&csv, lines.join("\n") + "\n").expect("corrupt");
    let out = cli(&["info", "--take", d]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("gopro_calibs.csv") && err.contains("line 3, column tx_world_cam"),
        "{err}"
    );
}

#[test]
fn keypoint_files_hold_every_person() {
    // The bystander is written as a second person where detected; every frame has a file.
    let s = generate(3, 3);
    let (dir, w) = write(&s, &WriteOptions::default());
    let d = &s.detections;
    let entries: usize = d.people.iter().flatten().map(Vec::len).sum();
    assert_eq!(w.people, entries);
    let wearer = d.wearer.iter().flatten().flatten().count();
    assert_eq!(
        (w.wearer_entries, w.bystander_entries),
        (wearer, entries - wearer)
    );
    for (v, (name, _)) in s.cameras.iter().enumerate() {
        for t in 0..60 {
            let p = dir
                .path()
                .join(format!("keypoints2d/{name}/{t:06}_keypoints.json"));
            let (people, _) = ehm_gpu::io::openpose::read_people(&p).expect("keypoint file");
            assert_eq!(people.len(), d.people[v][t].len());
            for (a, b) in people.iter().zip(&d.people[v][t]) {
                assert_eq!(a.len(), NUM_KEYPOINTS);
                assert!(same_keypoints(a, b));
            }
        }
    }
}

/// Under heavy occlusion (3 views, 35% dropout with whole heads gone for several frames) the 2D
/// head test takes the bystander for the wearer in some view-frames; the check across views
/// (on by default, `wearer_check: false` turns it off) corrects most of them.
#[test]
fn wearer_check_across_views_corrects_the_head_test() {
    let o = SynthOptions {
        frames: 150,
        views: 3,
        seed: 5,
        detect: DetectOptions {
            dropout: 0.35,
            outliers: 0.1,
            ..DetectOptions::default()
        },
        ..SynthOptions::default()
    };
    let s = synth::generate(model(), &o).expect("synthetic take");
    let (dir, _) = write(&s, &WriteOptions::default());
    let checked = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
    assert!(
        checked.warnings.iter().any(|w| w.contains("wearer check")),
        "{:?}",
        checked.warnings
    );
    let m_path = dir.path().join("take.json");
    let mut m = TakeManifest::read(&m_path).expect("take.json");
    m.wearer_check = Some(false);
    m.write(&m_path).expect("rewrite take.json");
    let plain = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
    assert!(!plain.warnings.iter().any(|w| w.contains("wearer check")));
    let wrong = |take: &Take| {
        let mut n = 0;
        for v in 0..3 {
            for t in 0..150 {
                n += usize::from(!same_keypoints(
                    &read_keypoints(take, v, t),
                    &wearer(&s, v, t),
                ));
            }
        }
        n
    };
    let (before, after) = (wrong(&plain), wrong(&checked));
    println!("wrong picks: head test {before}, with the check {after} (of 450 view-frames)");
    assert!(
        before >= 10,
        "the head test erred in only {before} view-frames"
    );
    assert!(after * 3 <= before, "{before} -> {after}");
}

/// Without a head track (`person: "consensus"`), the bystander test takes: the highest
/// confidence takes the bystander in some view-frames; the consensus across views (tracked from
/// frame to frame) takes the person the other views see, the wearer, far more often.
#[test]
fn person_consensus_without_a_head_track() {
    for (seed, views) in [(5u64, 4usize), (8, 3)] {
        let o = SynthOptions {
            frames: 120,
            views,
            seed,
            detect: DetectOptions {
                dropout: 0.2,
                outliers: 0.05,
                ..DetectOptions::default()
            },
            ..SynthOptions::default()
        };
        let s = synth::generate(model(), &o).expect("synthetic take");
        let (dir, _) = write(&s, &WriteOptions::default());
        std::fs::remove_file(dir.path().join("trajectory/closed_loop_trajectory.csv")).unwrap();
        let m_path = dir.path().join("take.json");
        let mut m = TakeManifest::read(&m_path).expect("take.json");
        m.timesync = None;
        let wrong = |take: &Take| {
            let mut n = 0;
            for v in 0..views {
                for t in 0..120 {
                    let w = wearer(&s, v, t);
                    // Only view-frames where the wearer is detected and someone else too.
                    if w.iter().all(|p| p[2] == 0.0) || take.people[v][t].len() < 2 {
                        continue;
                    }
                    n += usize::from(!same_keypoints(&read_keypoints(take, v, t), &w));
                }
            }
            n
        };
        m.person = Some(ehm_gpu::io::openpose::PersonSelect::HighestConfidence);
        m.write(&m_path).unwrap();
        let plain = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
        m.person = Some(ehm_gpu::io::openpose::PersonSelect::Consensus);
        m.write(&m_path).unwrap();
        let agreed = ehm_gpu::pipeline::open_take(dir.path()).expect("open");
        let (before, after) = (wrong(&plain), wrong(&agreed));
        println!("seed {seed}, {views} views: wrong picks among crowded view-frames: highest confidence {before}, consensus {after}");
        assert!(
            before >= 5,
            "the highest confidence erred in only {before} view-frames"
        );
        assert!(after * 3 <= before, "{before} -> {after}");
    }
}
