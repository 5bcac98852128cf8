//! A mutation fuzzer over every reader, on stable Rust: real sample files (a synthetic take folder
//! in the real formats, a triangulation, a takes.json; npz archives through the motion and
//! triangulation readers) are mutated (bit flips, special
//! bytes, huge or negative or non-finite numbers spliced in, deletions, duplications,
//! truncation) and read again; a reader must return `Ok` or `Err`, never panic or abort (an
//! abort, such as a huge allocation, kills the test). `EHM_FUZZ_SECONDS` sets the time per
//! reader (default 2; CI uses more), `EHM_FUZZ_SEED` the seed. Crashing inputs are kept under
//! `target/fuzz-crashes/`.

use ehm_gpu::io;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A small deterministic generator (xorshift64*).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: &[&str] = &[
    "99999999999999999999",
    "1000000000000",
    "4294967296",
    "-1",
    "-0",
    "0",
    "NaN",
    "Infinity",
    "-Infinity",
    "1e308",
    "-1e308",
    "1e-320",
    "null",
    "true",
    "\"\"",
    "[]",
    "{}",
    "[[",
    "]]",
    "\"x\"",
    ",",
    ":",
    "\n",
    "\r\n",
    "\"",
    "\u{feff}",
    "\u{0}",
    "é",
    "18446744073709551615",
];

/// One to four mutations of `data`.
fn mutate(data: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut d = data.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = d.len();
        match rng.below(7) {
            0 if n > 0 => {
                let i = rng.below(n);
                d[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                d[i] = b"{}[]\",:-.e9 0\n\r\x00\xff"[rng.below(17)];
            }
            2 => {
                let i = rng.below(n + 1);
                let t = TOKENS[rng.below(TOKENS.len())].as_bytes();
                d.splice(i..i, t.iter().copied());
            }
            3 if n > 0 => {
                // Replace a run of digits (a number) by a token.
                let i = rng.below(n);
                let mut j = i;
                while j < n && (d[j].is_ascii_digit() || d[j] == b'.') {
                    j += 1;
                }
                let t = TOKENS[rng.below(TOKENS.len())].as_bytes();
                d.splice(i..j.max(i + 1).min(n), t.iter().copied());
            }
            4 if n > 1 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(64));
                d.drain(i..i + len);
            }
            5 if n > 1 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(256));
                let chunk: Vec<u8> = d[i..i + len].to_vec();
                let at = rng.below(n + 1);
                d.splice(at..at, chunk);
            }
            _ => d.truncate(rng.below(n + 1)),
        }
    }
    d
}

/// A reader under test: the sample file's name (the reader may look at it) and the call.
type Reader = Box<dyn Fn(&Path) -> bool>;

/// Mutates `sample` for the time budget and runs `read` on each input; returns executions, and
/// panics with the saved inputs if any crashed.
fn fuzz(name: &str, sample: &Path, read: Reader, budget: Duration, seed: u64) -> usize {
    let data = std::fs::read(sample).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join(sample.file_name().unwrap());
    let mut rng = Rng(seed ^ ehm_gpu::batch::shard::stable_hash(name.as_bytes()) | 1);
    let (mut runs, mut crashes) = (0usize, Vec::<PathBuf>::new());
    let start = Instant::now();
    // The sample itself must read.
    std::fs::write(&target, &data).unwrap();
    assert!(read(&target), "{name}: the unmutated sample does not read");
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    while start.elapsed() < budget {
        let input = mutate(&data, &mut rng);
        std::fs::write(&target, &input).unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&target)));
        runs += 1;
        if r.is_err() {
            let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../fuzz-crashes");
            std::fs::create_dir_all(&out).unwrap();
            let p = out.join(format!(
                "{name}-{runs}-{}",
                sample.file_name().unwrap().to_string_lossy()
            ));
            std::fs::write(&p, &input).unwrap();
            crashes.push(p);
        }
    }
    std::panic::set_hook(hook);
    assert!(
        crashes.is_empty(),
        "{name}: {} of {runs} inputs panicked; kept: {crashes:?}",
        crashes.len()
    );
    runs
}

#[test]
fn readers_survive_mutated_inputs() {
    let budget = Duration::from_secs_f64(
        std::env::var("EHM_FUZZ_SECONDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(2.0),
    );
    let seed: u64 = std::env::var("EHM_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x5eed);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // Samples: a small synthetic take folder in the real formats, and the files made from it.
    let model = ehm_gpu::model::synth::model(0);
    let opts = ehm_gpu::synth::SynthOptions {
        frames: 4,
        views: 3,
        ..Default::default()
    };
    let take = ehm_gpu::synth::generate(&model, &opts).unwrap();
    let t = root.join("take");
    ehm_gpu::synth::write_take(&t, &take, &ehm_gpu::synth::WriteOptions::default()).unwrap();
    let opened = ehm_gpu::take::Take::open(&t).unwrap();
    let tri = root.join("tri.npz");
    io::tri_npz::write(
        &tri,
        &ehm_gpu::triangulate::TriOutput::empty(opened.frames, opened.views.len()),
        &vec![0.0; opened.views.len()],
    )
    .unwrap();
    let takes = root.join("takes.json");
    let info = |uid: &str, name: &str| io::takes_json::TakeInfo {
        take_uid: uid.into(),
        take_name: name.into(),
        root_dir: format!("takes/{name}"),
        capture_name: Some("cap".into()),
        timesync_start_idx: Some(3),
        timesync_end_idx: Some(9),
        frame_aligned_videos: vec!["cam01".into()],
        cameras: vec![],
        best_exo: Some("cam01".into()),
    };
    io::takes_json::write_takes(&takes, &[info("u1", "a"), info("u2", "b")]).unwrap();
    let frames = opened.frames;
    let views = opened.views.len();
    let kp = t
        .join("keypoints2d")
        .join(&opened.views[0].name)
        .join("000001_keypoints.json");
    // A Pose2Sim calibration (two cameras, one fisheye) and a hand PCA basis.
    let toml = root.join("Calib_test.toml");
    std::fs::write(
        &toml,
        "[cam_01]\nname = \"cam_01\"\nsize = [ 1088.0, 1920.0]\n\
         matrix = [ [ 1681.2, 0.0, 532.9], [ 0.0, 1681.0, 948.1], [ 0.0, 0.0, 1.0]]\n\
         distortions = [ -0.0007, 0.0021, 9.5e-06, 1.07e-05]\nrotation = [ 1.688, 1.048, -0.419]\n\
         translation = [ 0.321, 0.956, 2.890]\nfisheye = false\n\n[cam_02]\nsize = [ 3840, 2160]\n\
         matrix = [ [ 1800.0, 0.0, 1920.0], [ 0.0, 1800.0, 1080.0], [ 0.0, 0.0, 1.0]]\n\
         distortions = [ 0.04, -0.01, 0.002, -0.0004]\nrotation = [ 0.1, -2.0, 0.3]\n\
         translation = [ 0.5, 1.0, 3.0]\nfisheye = true\n\n[metadata]\nadjusted = false\nerror = 0.0\n",
    )
    .unwrap();
    // Caliscope's camera_array.toml (a 3 x 3 rotation, a Rodrigues vector, an ignored camera)
    // and its tracked points (Holistic ids: body, a hand, the face).
    let caliscope_toml = root.join("camera_array.toml");
    std::fs::write(
        &caliscope_toml,
        "[cameras.0]\ncam_id = 0\nsize = [1280, 720]\n\
         matrix = [[894.5, 0.0, 624.0], [0.0, 896.9, 361.3], [0.0, 0.0, 1.0]]\n\
         distortions = [-0.338, 0.0967, -0.00135, 0.00316, -0.00375]\n\
         translation = [-0.64, 0.26, 1.45]\n\
         rotation = [[0.0284544582747, -0.820000519134, 0.571655046706], [-0.991577857717, -0.0954406312087, -0.0875467760628], [0.126347520311, -0.564349390479, -0.815810069549]]\n\n\
         [cameras.1]\ncam_id = 1\nsize = [1280, 720]\n\
         matrix = [[704.0, 0.0, 626.0], [0.0, 706.2, 348.9], [0.0, 0.0, 1.0]]\n\
         distortions = [0.192, -0.256, 0.0028, -0.0052, 0.115]\ntranslation = [0.0, 0.0, 0.0]\n\
         rotation = [0.1, -0.2, 0.3]\nfisheye = false\n\n[cameras.2]\ncam_id = 2\nignore = true\n",
    )
    .unwrap();
    assert!(io::pose2sim_calib::read_pose2sim_calib(&caliscope_toml).is_ok());
    let caliscope_xy = root.join("xy_HOLISTIC.csv");
    let mut xy = String::from(
        "sync_index,cam_id,frame_index,frame_time,point_id,img_loc_x,img_loc_y,obj_loc_x,obj_loc_y\n",
    );
    for f in 0..12 {
        for (c, id) in [
            (0, 0),
            (0, 11),
            (0, 23),
            (1, 12),
            (1, 105),
            (1, 210),
            (0, 600),
        ] {
            xy += &format!(
                "{f},{c},{f},{},{id},{},{},,\n",
                10.0 + f as f64 / 30.0,
                500 + id,
                200 + f
            );
        }
    }
    std::fs::write(&caliscope_xy, xy).unwrap();
    let blazepose = io::keypoint_layout::BodyLayout::Blazepose33;
    assert!(io::caliscope_points::read_caliscope_points(&caliscope_xy, blazepose).is_ok());
    // A Qualisys calibration export (a video camera and a marker camera), as Pose2Sim's demos ship.
    let qca = root.join("Calib.qca.txt");
    std::fs::write(
        &qca,
        "<?xml version='1.0' encoding='ASCII'?>\n<calibration type=\"regular\">\n<cameras>\n\
         <camera active=\"1\" model=\"none\" serial=\"cam01\" viewrotation=\"0\">\n\
         <fov_video bottom=\"1919\" left=\"0\" right=\"1087\" top=\"0\"/>\n\
         <transform r11=\"0.5536380477336265\" r12=\"0.8046719867383512\" r13=\"0.2144479094331626\" \
         r21=\"-0.4345300743838753\" r22=\"0.05946489349975602\" r23=\"0.8986921279821063\" \
         r31=\"0.7104002579937896\" r32=\"-0.5907342212870501\" r33=\"0.3825762057979294\" \
         x=\"1460.23\" y=\"-1909.16\" z=\"1896.51\"/>\n\
         <intrinsic centerPointU=\"34110.3\" centerPointV=\"60680.8\" focalLengthU=\"107599.7\" \
         focalLengthV=\"107588.8\" radialDistortion1=\"-0.046\" radialDistortion2=\"0.14\" \
         radialDistortion3=\"0\" skew=\"0\" tangentalDistortion1=\"0.0006\" tangentalDistortion2=\"0.0007\"/>\n\
         </camera>\n<camera model=\"Miqus M3\" serial=\"m1\"/>\n</cameras>\n</calibration>\n",
    )
    .unwrap();
    assert!(io::qualisys_calib::read_qualisys_calib(&qca).is_ok());
    let pca = root.join("hand_pca.npz");
    {
        let mut out = io::npz::NpzOut::create(&pca).unwrap();
        let c =
            ndarray::Array2::<f64>::from_shape_fn((45, 45), |(i, j)| f64::from(u8::from(i == j)));
        let m = ndarray::Array1::<f64>::from_elem(45, 0.1);
        out.add("hands_componentsl", &c).unwrap();
        out.add("hands_componentsr", &c).unwrap();
        out.add("hands_meanl", &m).unwrap();
        out.add("hands_meanr", &m).unwrap();
        out.finish().unwrap();
    }
    let offsets = root.join("offsets.npz");
    {
        let mut out = io::npz::NpzOut::create(&offsets).unwrap();
        let o = ndarray::Array2::<f32>::from_shape_fn((67, 3), |(k, c)| 0.001 * (k + c) as f32);
        out.add("keypoint_offsets", &o).unwrap();
        out.finish().unwrap();
    }
    assert!(ehm_gpu::fit::calibrate::read_offsets(&offsets).is_ok());
    // The detect stage's models config, every section filled.
    let models = root.join("models.toml");
    std::fs::write(
        &models,
        format!(
            "{}\n[detector]\nfile = \"det.onnx\"\nlayout = \"nchw\"\nsize = [320, 320]\ncrop = {{ rule = \"whole\" }}\noutput = {{ kind = \"boxes\", output = \"dets\", min_score = 0.5, class = 0 }}\n\n[palm]\nfile = \"palm.onnx\"\nlayout = \"nhwc\"\nsize = [192, 192]\ncrop = {{ rule = \"palm\" }}\noutput = {{ kind = \"mediapipe_palm\", boxes = \"Identity\", scores = \"Identity_1\", min_score = 0.5, strides = [8, 16, 16, 16] }}\n",
            ehm_gpu::detect::config::DEFAULT_CONFIG
        ),
    )
    .unwrap();
    assert!(ehm_gpu::detect::config::Config::read(Some(&models)).is_ok());
    let readers: Vec<(&str, PathBuf, Reader)> = vec![
        (
            "models_toml",
            models,
            Box::new(|p| ehm_gpu::detect::config::Config::read(Some(p)).is_ok()),
        ),
        (
            "pose2sim_calib",
            toml,
            Box::new(|p| io::pose2sim_calib::read_pose2sim_calib(p).is_ok()),
        ),
        (
            "caliscope_calib",
            caliscope_toml,
            Box::new(|p| io::pose2sim_calib::read_pose2sim_calib(p).is_ok()),
        ),
        (
            "caliscope_points",
            caliscope_xy,
            Box::new(move |p| io::caliscope_points::read_caliscope_points(p, blazepose).is_ok()),
        ),
        (
            "qualisys_calib",
            qca,
            Box::new(|p| io::qualisys_calib::read_qualisys_calib(p).is_ok()),
        ),
        (
            "keypoint_offsets",
            offsets,
            Box::new(|p| ehm_gpu::fit::calibrate::read_offsets(p).is_ok()),
        ),
        (
            "hand_pca",
            pca,
            Box::new(|p| ehm_gpu::model::hand_pca::HandPca::load(p).is_ok()),
        ),
        (
            "openpose",
            kp,
            // Every declared layout reads the same bytes without panicking (the seed is BODY_25).
            Box::new(|p| {
                for l in io::keypoint_layout::REMAPPED {
                    let _ = io::openpose::read_people_as(p, l);
                }
                io::openpose::read_people(p).is_ok()
            }),
        ),
        (
            "gopro_calibs",
            t.join("trajectory/gopro_calibs.csv"),
            Box::new(|p| io::gopro_calibs::read_gopro_calibs(p).is_ok()),
        ),
        (
            "trajectory",
            t.join("trajectory/closed_loop_trajectory.csv"),
            Box::new(|p| io::trajectory::Trajectory::read(p).is_ok()),
        ),
        (
            "timesync",
            t.join("timesync.csv"),
            Box::new(|p| io::timesync::Timesync::read(p).is_ok()),
        ),
        (
            "take_json",
            t.join("take.json"),
            Box::new(|p| io::manifest::TakeManifest::read(p).is_ok()),
        ),
        (
            "ego_pose_body",
            t.join("annotations/body.json"),
            Box::new(|p| io::ego_pose::Annotation::read(p, io::ego_pose::Part::Body).is_ok()),
        ),
        (
            "ego_pose_hand_3d",
            t.join("annotations/hand.json"),
            Box::new(|p| io::ego_pose::Annotation::read_3d(p, io::ego_pose::Part::Hand).is_ok()),
        ),
        (
            "takes_json",
            takes,
            Box::new(|p| io::takes_json::read_takes(p).is_ok()),
        ),
        (
            "motion_npz",
            t.join("annotations/smplh_gt.npz"),
            Box::new(|p| ehm_gpu::model::Motion::load(p).is_ok()),
        ),
        (
            "tri_npz",
            tri,
            Box::new(move |p| io::tri_npz::read(p, frames, views, &[]).is_ok()),
        ),
    ];
    let mut total = 0;
    for (name, sample, read) in readers {
        let n = fuzz(name, &sample, read, budget, seed);
        println!("{name:<18} {n:>8} mutated inputs, no panic");
        total += n;
    }
    // The take reader as a whole: each run mutates one file of the take folder.
    let files: Vec<PathBuf> = [
        "take.json",
        "timesync.csv",
        "trajectory/gopro_calibs.csv",
        "annotations/body.json",
    ]
    .iter()
    .map(|f| t.join(f))
    .collect();
    for f in files {
        let original = std::fs::read(&f).unwrap();
        let restore = original.clone();
        let dir_t = t.clone();
        let dst = f.clone();
        let n = fuzz(
            &format!("take_open_{}", f.file_name().unwrap().to_string_lossy()),
            &f,
            Box::new(move |p| {
                // Mutated in a copy beside the take: put it in place for the reader.
                let bytes = std::fs::read(p).unwrap();
                std::fs::write(&dst, &bytes).unwrap();
                let ok = ehm_gpu::pipeline::open_take(&dir_t).is_ok();
                ok || bytes != original
            }),
            budget / 2,
            seed,
        );
        std::fs::write(&f, restore).unwrap();
        total += n;
        println!("take_open          {n:>8} mutated inputs, no panic");
    }
    println!("fuzz: {total} executions over every reader, no panic");
}
