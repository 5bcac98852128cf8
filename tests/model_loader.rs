//! The SMPL-H loader on valid variants of the AMASS layout and on every kind of malformed file.

use ehm_gpu::io::npz::NpzOut;
use ehm_gpu::model::{synth, SmplhModel, PARENTS};
use ndarray::{Array2, ArrayD, IxDyn, ShapeBuilder};
use std::path::Path;
use std::sync::OnceLock;

fn base() -> &'static synth::SynthModel {
    static M: OnceLock<synth::SynthModel> = OnceLock::new();
    M.get_or_init(|| synth::generate(1))
}

/// How one key is written.
enum Entry {
    F64(ArrayD<f64>),
    F32(ArrayD<f64>),
    I64(ArrayD<i64>),
    I32(ArrayD<i64>),
    U32(ArrayD<i64>),
    Skip,
}

fn standard(key: &str) -> ArrayD<f64> {
    let m = base();
    match key {
        "v_template" => m.v_template.clone().into_dyn(),
        "J_regressor" => m.j_regressor.clone().into_dyn(),
        "weights" => m.weights.clone().into_dyn(),
        "shapedirs" => m.shapedirs.clone().into_dyn(),
        "posedirs" => m.posedirs.clone().into_dyn(),
        _ => unreachable!(),
    }
}

fn faces() -> ArrayD<i64> {
    let f = &base().faces;
    Array2::from_shape_fn((f.len(), 3), |(i, k)| f[i][k] as i64).into_dyn()
}

fn kintree(sentinel: i64) -> ArrayD<i64> {
    Array2::from_shape_fn((2, 52), |(r, j)| {
        if r == 1 {
            j as i64
        } else if j == 0 {
            sentinel
        } else {
            PARENTS[j] as i64
        }
    })
    .into_dyn()
}

/// Writes a model file; `pick` chooses each key's entry (None = the standard f32 one).
fn write(path: &Path, pick: impl Fn(&str) -> Option<Entry>) {
    let mut out = NpzOut::create(path).unwrap();
    for key in [
        "v_template",
        "f",
        "J_regressor",
        "kintree_table",
        "weights",
        "shapedirs",
        "posedirs",
    ] {
        let e = pick(key).unwrap_or_else(|| match key {
            "f" => Entry::U32(faces()),
            "kintree_table" => Entry::I64(kintree(4294967295)),
            k => Entry::F32(standard(k)),
        });
        match e {
            Entry::F64(a) => out.add(key, &a).unwrap(),
            Entry::F32(a) => out.add(key, &a.mapv(|x| x as f32)).unwrap(),
            Entry::I64(a) => out.add(key, &a).unwrap(),
            Entry::I32(a) => out.add(key, &a.mapv(|x| x as i32)).unwrap(),
            Entry::U32(a) => out.add(key, &a.mapv(|x| x as u32)).unwrap(),
            Entry::Skip => {}
        }
    }
    out.add_str("bs_style", "lbs").unwrap();
    out.add("J", &Array2::<f64>::zeros((24, 3))).unwrap();
    out.finish().unwrap();
}

fn load_err(name: &str, pick: impl Fn(&str) -> Option<Entry>) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(format!("{name}.npz"));
    write(&p, pick);
    let e = SmplhModel::load(&p).expect_err(name).to_string();
    assert!(
        e.contains(&format!("{name}.npz")),
        "error does not name the file: {e}"
    );
    e
}

#[test]
fn synthetic_model_round_trips_through_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("model.npz");
    base().save(&p).unwrap();
    let loaded = SmplhModel::load(&p).unwrap();
    let direct = base().to_model("x");
    assert_eq!(loaded.v_template, direct.v_template);
    assert_eq!(loaded.posedirs, direct.posedirs);
    assert_eq!(loaded.shapedirs, direct.shapedirs);
    assert_eq!(loaded.weights, direct.weights);
    assert_eq!(loaded.j_regressor, direct.j_regressor);
    assert_eq!(loaded.faces, direct.faces);
    assert_eq!(loaded.file_betas, 16);
}

#[test]
fn accepts_dtype_and_sentinel_variants() {
    let dir = tempfile::tempdir().unwrap();
    // f64 arrays, int32 kintree with -1, int64 faces, 10 betas.
    let p = dir.path().join("variant.npz");
    write(&p, |k| match k {
        "v_template" => Some(Entry::F64(standard(k))),
        "kintree_table" => Some(Entry::I32(kintree(-1))),
        "f" => Some(Entry::I64(faces())),
        "shapedirs" => Some(Entry::F64(
            standard(k)
                .slice_move(ndarray::s![.., .., 0..10])
                .into_dyn(),
        )),
        _ => None,
    });
    let m = SmplhModel::load(&p).unwrap();
    assert_eq!(m.file_betas, 10);
    assert!(m.shapedirs.column(12).iter().all(|&x| x == 0.0));
    // uint32 kintree with the 4294967295 sentinel (as written by default).
    let q = dir.path().join("uint.npz");
    write(&q, |k| {
        (k == "kintree_table").then(|| Entry::U32(kintree(4294967295)))
    });
    SmplhModel::load(&q).unwrap();
}

/// NumPy saves a transposed or column-indexed array (`J_regressor[:, perm]`) in Fortran order;
/// such a file loads as the same model, every array (f64 and f32, floats and integers) alike.
#[test]
fn accepts_fortran_ordered_arrays() {
    let dir = tempfile::tempdir().unwrap();
    let fortran = |a: ArrayD<f64>| {
        let mut f = ArrayD::zeros(IxDyn(a.shape()).f());
        f.assign(&a);
        assert!(!f.is_standard_layout() && a.ndim() > 1);
        f
    };
    let p = dir.path().join("fortran.npz");
    write(&p, |k| match k {
        "J_regressor" | "weights" => Some(Entry::F64(fortran(standard(k)))),
        "shapedirs" | "posedirs" | "v_template" => Some(Entry::F32(fortran(standard(k)))),
        "f" => {
            let mut f = ArrayD::zeros(IxDyn(faces().shape()).f());
            f.assign(&faces());
            Some(Entry::I64(f))
        }
        _ => None,
    });
    let q = dir.path().join("standard.npz");
    write(&q, |k| {
        matches!(k, "J_regressor" | "weights").then(|| Entry::F64(standard(k)))
    });
    let (a, b) = (SmplhModel::load(&p).unwrap(), SmplhModel::load(&q).unwrap());
    assert!(a.v_template == b.v_template, "v_template differs");
    assert!(a.j_regressor == b.j_regressor, "J_regressor differs");
    assert!(a.weights == b.weights, "weights differ");
    assert!(a.shapedirs == b.shapedirs, "shapedirs differ");
    assert!(a.posedirs == b.posedirs, "posedirs differ");
    assert!(a.faces == b.faces, "faces differ");
}

#[test]
fn rejects_missing_key() {
    let e = load_err("missing", |k| (k == "posedirs").then_some(Entry::Skip));
    assert!(e.contains("posedirs") && e.contains("required"), "{e}");
}

#[test]
fn rejects_wrong_shape() {
    let e = load_err("shape", |k| {
        (k == "posedirs").then(|| {
            Entry::F32(
                standard(k)
                    .slice_move(ndarray::s![.., .., 0..400])
                    .into_dyn(),
            )
        })
    });
    assert!(
        e.contains("posedirs") && e.contains("(6890, 3, 459)") && e.contains("(6890, 3, 400)"),
        "{e}"
    );
    let e = load_err("verts", |k| {
        (k == "v_template")
            .then(|| Entry::F32(standard(k).slice_move(ndarray::s![0..6000, ..]).into_dyn()))
    });
    assert!(e.contains("v_template") && e.contains("6000"), "{e}");
}

#[test]
fn rejects_nan() {
    let e = load_err("nan", |k| {
        (k == "v_template").then(|| {
            let mut a = standard(k);
            a[IxDyn(&[10, 1])] = f64::NAN;
            Entry::F32(a)
        })
    });
    assert!(e.contains("v_template") && e.contains("finite"), "{e}");
}

#[test]
fn rejects_wrong_dtype() {
    let e = load_err("dtype", |k| {
        (k == "J_regressor").then(|| Entry::I32(standard(k).mapv(|x| x as i64)))
    });
    assert!(
        e.contains("J_regressor") && e.contains("float") && e.contains("<i4"),
        "{e}"
    );
    let e = load_err("facedtype", |k| {
        (k == "f").then(|| Entry::F32(faces().mapv(|x| x as f64)))
    });
    assert!(e.contains(": f:") && e.contains("integer"), "{e}");
}

#[test]
fn rejects_bad_values() {
    let e = load_err("weights", |k| {
        (k == "weights").then(|| {
            let mut a = standard(k);
            a[IxDyn(&[5, 0])] += 0.5;
            Entry::F32(a)
        })
    });
    assert!(e.contains("weights") && e.contains("vertex 5"), "{e}");
    let e = load_err("tree", |k| {
        (k == "kintree_table").then(|| {
            let mut a = kintree(-1);
            a[IxDyn(&[0, 20])] = 30;
            Entry::I64(a)
        })
    });
    assert!(
        e.contains("kintree_table") && e.contains("parents[20]"),
        "{e}"
    );
    let e = load_err("faces", |k| {
        (k == "f").then(|| {
            let mut a = faces();
            a[IxDyn(&[7, 2])] = 7000;
            Entry::I64(a)
        })
    });
    assert!(e.contains(": f:") && e.contains("7000"), "{e}");
}

#[test]
fn rejects_truncated_and_non_archives() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("full.npz");
    write(&p, |_| None);
    let bytes = std::fs::read(&p).unwrap();
    for (name, len) in [
        ("truncated_end.npz", bytes.len() - 100),
        ("truncated_half.npz", bytes.len() / 2),
    ] {
        let q = dir.path().join(name);
        std::fs::write(&q, &bytes[..len]).unwrap();
        let e = SmplhModel::load(&q).expect_err(name).to_string();
        assert!(e.contains(name), "{e}");
    }
    let q = dir.path().join("text.npz");
    std::fs::write(&q, b"not a zip").unwrap();
    let e = SmplhModel::load(&q).unwrap_err().to_string();
    assert!(e.contains("text.npz") && e.contains("archive"), "{e}");
    let e = SmplhModel::load(dir.path().join("absent.npz"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent.npz"), "{e}");
}
