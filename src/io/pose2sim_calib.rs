//! Pose2Sim's TOML calibration (`Calib*.toml`, also written by Caliscope and Sports2D): one table
//! per camera,
//!
//! ```toml
//! [cam_01]
//! name = "cam_01"
//! size = [ 1088.0, 1920.0]                 # width, height in pixels
//! matrix = [ [ fx, 0.0, cx], [ 0.0, fy, cy], [ 0.0, 0.0, 1.0]]
//! distortions = [ k1, k2, p1, p2]          # OpenCV radial-tangential (k3 as a fifth value)
//! rotation = [ rx, ry, rz]                 # Rodrigues vector, world to camera
//! translation = [ tx, ty, tz]              # metres, world to camera: x_cam = R x_world + t
//! fisheye = false                          # true: distortions are OpenCV fisheye k1..k4
//! ```
//!
//! and an optional `[metadata]` table (ignored). Every field is checked (shape, finiteness,
//! ranges); errors name the file and `[table].field`.
//!
//! Caliscope's own `camera_array.toml` (its project's calibration) is read too: a `[cameras.N]`
//! table per camera with the same `size`, `matrix`, `distortions`, `translation` and `fisheye`,
//! `rotation` as a Rodrigues vector or (its earlier releases) a 3 x 3 matrix, both world to
//! camera; the camera is named `cam_N`, as Caliscope names its recordings (`cam_N.mp4`);
//! cameras marked `ignore = true` are left out. Its `rotation_count` only turns the preview:
//! Caliscope calibrates and tracks in the sensor's orientation.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Distortion, Intrinsics, Pose};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::path::Path;

/// The largest accepted image side, pixels.
const MAX_SIDE: f64 = 65536.0;

/// The cameras of a Pose2Sim calibration, in file order, with their `name` (default: the table's
/// key).
pub fn read_pose2sim_calib(path: impl AsRef<Path>) -> Result<Vec<(String, Camera)>> {
    let path = path.as_ref();
    let text = super::read_text(path, 64 << 20, "a calibration")?;
    parse(&text, &path.display().to_string())
}

/// The text of a Pose2Sim calibration of `cams` (one `[name]` table each, in the order given;
/// the layout of the module docs, every number in full precision), after `header` as comment
/// lines. Distortion: radial-tangential as its five values, fisheye as its four with
/// `fisheye = true`, none as four zeros. [`parse`] reads it back to the same cameras.
pub fn format(cams: &[(String, Camera)], header: &str) -> Result<String> {
    unique_names(cams, "the calibration to write", "name")?;
    let mut doc = toml::Table::new();
    let num = |x: f64| toml::Value::Float(x);
    let arr = |v: &[f64]| toml::Value::Array(v.iter().map(|&x| num(x)).collect());
    for (name, cam) in cams {
        let i = &cam.intrinsics;
        let (dist, fisheye) = match i.distortion {
            Distortion::None => (vec![0.0; 4], false),
            Distortion::RadTan(d) => (d.to_vec(), false),
            Distortion::Fisheye(d) => (d.to_vec(), true),
        };
        let k = i.k_matrix();
        let rv = Rotation3::from_matrix_unchecked(cam.pose.r).scaled_axis();
        if !k
            .iter()
            .chain(rv.iter())
            .chain(cam.pose.t.iter())
            .all(|x| x.is_finite())
        {
            return Err(Error::usage(format!(
                "camera {name}: a non-finite intrinsic or pose value cannot be written"
            )));
        }
        let mut t = toml::Table::new();
        t.insert("name".into(), toml::Value::String(name.clone()));
        t.insert("size".into(), arr(&[i.width as f64, i.height as f64]));
        t.insert(
            "matrix".into(),
            toml::Value::Array(
                (0..3)
                    .map(|r| arr(&[k[(r, 0)], k[(r, 1)], k[(r, 2)]]))
                    .collect(),
            ),
        );
        t.insert("distortions".into(), arr(&dist));
        t.insert("rotation".into(), arr(&[rv.x, rv.y, rv.z]));
        t.insert(
            "translation".into(),
            arr(&[cam.pose.t.x, cam.pose.t.y, cam.pose.t.z]),
        );
        t.insert("fisheye".into(), toml::Value::Boolean(fisheye));
        doc.insert(name.clone(), toml::Value::Table(t));
    }
    let body =
        toml::to_string(&doc).map_err(|e| Error::usage(format!("writing the calibration: {e}")))?;
    let mut out = String::new();
    for line in header.lines() {
        out.push_str("# ");
        out.push_str(line);
        out.push('\n');
    }
    out.push_str(&body);
    Ok(out)
}

/// Writes [`format`]'s text to `path` atomically.
pub fn write(path: impl AsRef<Path>, cams: &[(String, Camera)], header: &str) -> Result<()> {
    super::atomic::write_string(path, &format(cams, header)?)
}

/// Parses the text of a calibration; `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<Vec<(String, Camera)>> {
    let doc: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| Error::invalid(file, "TOML", e.message().to_string()))?;
    let mut out = Vec::new();
    if let Some(cams) = doc.get("cameras").and_then(|c| c.as_table()) {
        return caliscope(cams, file);
    }
    for (key, value) in &doc {
        if key == "metadata" {
            continue;
        }
        let Some(t) = value.as_table() else {
            return Err(Error::invalid(file, key, "a camera table ([cam_01] ...)"));
        };
        out.push(camera(t, key, key, Rotation::Rodrigues, file)?);
    }
    if out.is_empty() {
        return Err(Error::invalid(file, "cameras", "at least one camera table"));
    }
    unique_names(&out, file, "name")?;
    Ok(out)
}

/// The cameras of Caliscope's `camera_array.toml` (the module docs), by camera id.
fn caliscope(cams: &toml::Table, file: &str) -> Result<Vec<(String, Camera)>> {
    let mut out = Vec::new();
    for (id, value) in cams {
        let key = format!("cameras.{id}");
        let Some(t) = value.as_table() else {
            return Err(Error::invalid(
                file,
                &key,
                "a camera table ([cameras.0] ...)",
            ));
        };
        let n: u32 = id
            .parse()
            .map_err(|_| Error::invalid(file, &key, "a camera id 0, 1, ... as the table's name"))?;
        match t.get("ignore").map(|v| v.as_bool()) {
            None | Some(Some(false)) => {}
            Some(Some(true)) => continue,
            Some(None) => {
                return Err(Error::invalid(
                    file,
                    format!("[{key}].ignore"),
                    "true or false",
                ))
            }
        }
        if !(t.contains_key("rotation") && t.contains_key("translation")) {
            return Err(Error::invalid(
                file,
                &key,
                "a rotation and a translation (run Caliscope's extrinsic calibration, or set ignore = true)",
            ));
        }
        out.push(camera(
            t,
            &key,
            &format!("cam_{n}"),
            Rotation::RodriguesOrMatrix,
            file,
        )?);
    }
    if out.is_empty() {
        return Err(Error::invalid(
            file,
            "cameras",
            "at least one camera not ignored",
        ));
    }
    unique_names(&out, file, "cameras")?;
    Ok(out)
}

/// How a camera table writes its rotation (world to camera).
#[derive(Clone, Copy, PartialEq)]
enum Rotation {
    /// A Rodrigues vector (Pose2Sim).
    Rodrigues,
    /// A Rodrigues vector or a 3 x 3 rotation matrix (Caliscope).
    RodriguesOrMatrix,
}

/// A 3 x 3 array of finite numbers at `[key].field`.
fn matrix3(t: &toml::Table, key: &str, field: &str, file: &str) -> Result<Matrix3<f64>> {
    let at = format!("[{key}].{field}");
    let rows = t
        .get(field)
        .ok_or_else(|| Error::invalid(file, &at, "present"))?
        .as_array()
        .filter(|r| r.len() == 3)
        .ok_or_else(|| Error::invalid(file, &at, "3 rows"))?;
    let mut m = Matrix3::zeros();
    for (r, row) in rows.iter().enumerate() {
        let row_table: toml::Table = [("row".to_string(), row.clone())].into_iter().collect();
        let v = numbers(&row_table, key, "row", file, &[3])
            .map_err(|_| Error::invalid(file, format!("{at}[{r}]"), "3 finite numbers"))?;
        for c in 0..3 {
            m[(r, c)] = v[c];
        }
    }
    Ok(m)
}

/// The world-to-camera rotation of a camera table.
fn rotation(t: &toml::Table, key: &str, form: Rotation, file: &str) -> Result<Matrix3<f64>> {
    let is_matrix = t
        .get("rotation")
        .and_then(|v| v.as_array())
        .is_some_and(|a| a.first().is_some_and(|r| r.is_array()));
    if form == Rotation::RodriguesOrMatrix && is_matrix {
        let r = matrix3(t, key, "rotation", file)?;
        let off = (r.transpose() * r - Matrix3::identity()).abs().max();
        if off > 1e-6 || r.determinant() < 0.0 {
            return Err(Error::invalid(
                file,
                format!("[{key}].rotation"),
                format!("a rotation matrix (orthonormal to 1e-6, determinant +1); R^T R is {off:.1e} off the identity, det {:.6}", r.determinant()),
            ));
        }
        return Ok(r);
    }
    let rv = numbers(t, key, "rotation", file, &[3])?;
    if Vector3::new(rv[0], rv[1], rv[2]).norm() > 4.0 * std::f64::consts::PI {
        return Err(Error::invalid(
            file,
            format!("[{key}].rotation"),
            "a Rodrigues vector (angle at most 4 pi)",
        ));
    }
    Ok(Rotation3::new(Vector3::new(rv[0], rv[1], rv[2])).into_inner())
}

/// Refuses a calibration naming a camera twice (`field` names the names' field in the error).
pub fn unique_names(cams: &[(String, Camera)], file: &str, field: &str) -> Result<()> {
    let mut names: Vec<&str> = cams.iter().map(|(n, _)| n.as_str()).collect();
    names.sort_unstable();
    match names.windows(2).find(|w| w[0] == w[1]) {
        Some(w) => Err(Error::invalid(
            file,
            field,
            format!("unique camera names, {:?} twice", w[0]),
        )),
        None => Ok(()),
    }
}

fn numbers(t: &toml::Table, key: &str, field: &str, file: &str, n: &[usize]) -> Result<Vec<f64>> {
    let at = format!("[{key}].{field}");
    let arr = t
        .get(field)
        .ok_or_else(|| Error::invalid(file, &at, "present"))?
        .as_array()
        .ok_or_else(|| Error::invalid(file, &at, "an array of numbers"))?;
    if !n.contains(&arr.len()) {
        return Err(Error::invalid(
            file,
            &at,
            format!(
                "{} numbers, found {}",
                n.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(" or "),
                arr.len()
            ),
        ));
    }
    arr.iter()
        .enumerate()
        .map(|(i, v)| {
            let x = v
                .as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .ok_or_else(|| Error::invalid(file, format!("{at}[{i}]"), "a number"))?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(Error::invalid(
                    file,
                    format!("{at}[{i}]"),
                    "a finite number",
                ))
            }
        })
        .collect()
}

fn camera(
    t: &toml::Table,
    key: &str,
    default_name: &str,
    form: Rotation,
    file: &str,
) -> Result<(String, Camera)> {
    let name = match t.get("name") {
        None => default_name.to_string(),
        Some(v) => v
            .as_str()
            .filter(|s| !s.trim().is_empty())
            .ok_or_else(|| Error::invalid(file, format!("[{key}].name"), "a non-empty string"))?
            .to_string(),
    };
    let size = numbers(t, key, "size", file, &[2])?;
    if size
        .iter()
        .any(|&s| !((1.0..=MAX_SIDE).contains(&s) && s.fract() == 0.0))
    {
        return Err(Error::invalid(
            file,
            format!("[{key}].size"),
            format!("[width, height] in whole pixels 1..={MAX_SIDE}, found {size:?}"),
        ));
    }
    let at = format!("[{key}].matrix");
    let k = matrix3(t, key, "matrix", file)?;
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    if !(fx > 0.0 && fy > 0.0)
        || k[(1, 0)] != 0.0
        || k[(2, 0)] != 0.0
        || k[(2, 1)] != 0.0
        || (k[(2, 2)] - 1.0).abs() > 1e-9
        || k[(0, 1)].abs() > 1e-6 * fx
    {
        return Err(Error::invalid(
            file,
            &at,
            "an upper-triangular K with positive focal lengths, no skew and K[2][2] = 1",
        ));
    }
    let fisheye = match t.get("fisheye") {
        None => false,
        Some(v) => v
            .as_bool()
            .ok_or_else(|| Error::invalid(file, format!("[{key}].fisheye"), "true or false"))?,
    };
    let d = numbers(
        t,
        key,
        "distortions",
        file,
        if fisheye { &[4] } else { &[4, 5] },
    )?;
    let distortion = if fisheye {
        Distortion::Fisheye([d[0], d[1], d[2], d[3]])
    } else if d.iter().all(|&x| x == 0.0) {
        Distortion::None
    } else {
        Distortion::RadTan([d[0], d[1], d[2], d[3], d.get(4).copied().unwrap_or(0.0)])
    };
    let r = rotation(t, key, form, file)?;
    let tv = numbers(t, key, "translation", file, &[3])?;
    Ok((
        name,
        Camera {
            intrinsics: Intrinsics {
                width: size[0] as u32,
                height: size[1] as u32,
                fx,
                fy,
                cx,
                cy,
                distortion,
            },
            pose: Pose {
                r,
                t: Vector3::new(tv[0], tv[1], tv[2]),
            },
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: &str = r#"
[cam_01]
name = "cam_01"
size = [ 1088.0, 1920.0]
matrix = [ [ 1681.2, 0.0, 532.9], [ 0.0, 1681.0, 948.1], [ 0.0, 0.0, 1.0]]
distortions = [ -0.0007, 0.0021, 9.5e-06, 1.07e-05]
rotation = [ 1.688, 1.048, -0.419]
translation = [ 0.321, 0.956, 2.890]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"#;

    #[test]
    fn reads_a_camera() {
        let cams = parse(ONE, "c.toml").unwrap();
        assert_eq!(cams.len(), 1);
        let (name, c) = &cams[0];
        assert_eq!(name, "cam_01");
        assert_eq!((c.intrinsics.width, c.intrinsics.height), (1088, 1920));
        assert!(matches!(c.intrinsics.distortion, Distortion::RadTan(d) if d[4] == 0.0));
        // The Rodrigues vector's rotation: R r = r, angle |r|.
        let rv = Vector3::new(1.688, 1.048, -0.419);
        assert!((c.pose.r * rv - rv).norm() < 1e-12);
        let angle = ((c.pose.r.trace() - 1.0) / 2.0).acos();
        assert!((angle - rv.norm()).abs() < 1e-9);
    }

    #[test]
    fn written_calibrations_read_back_the_same() {
        let one = parse(ONE, "c.toml").unwrap().remove(0).1;
        let with = |name: &str, distortion| {
            let mut c = one;
            c.intrinsics.distortion = distortion;
            (name.to_string(), c)
        };
        let cams = vec![
            with(
                "cam 01",
                Distortion::RadTan([-0.1, 0.02, 1e-4, -2e-5, 0.003]),
            ),
            with(
                "cam02_json",
                Distortion::Fisheye([0.01, -0.002, 3e-4, -1e-5]),
            ),
            with("cam03", Distortion::None),
        ];
        let text = format(&cams, "refined\nfrom a take").unwrap();
        assert!(text.starts_with("# refined\n# from a take\n"), "{text}");
        let back = parse(&text, "w.toml").unwrap();
        assert_eq!(back.len(), 3);
        for ((na, a), (nb, b)) in back.iter().zip(&cams) {
            assert_eq!((na, a.intrinsics), (nb, b.intrinsics));
            assert!((a.pose.r - b.pose.r).norm() < 1e-14 && (a.pose.t - b.pose.t).norm() < 1e-15);
        }
        let mut bad = cams.clone();
        bad[1].1.pose.t.x = f64::NAN;
        assert!(format(&bad, "")
            .unwrap_err()
            .to_string()
            .contains("cam02_json"));
        bad[1] = cams[0].clone();
        assert!(format(&bad, "").is_err(), "two cameras named alike");
    }

    #[test]
    fn bad_fields_are_named() {
        for (from, to, field) in [
            (
                "size = [ 1088.0, 1920.0]",
                "size = [ 1088.0]",
                "[cam_01].size",
            ),
            (
                "size = [ 1088.0, 1920.0]",
                "size = [ -5.0, 1920.0]",
                "[cam_01].size",
            ),
            ("[ 0.0, 0.0, 1.0]]", "[ 0.0, 0.0, 2.0]]", "[cam_01].matrix"),
            ("0.0, 1681.0, 948.1]", "0.0, nan, 948.1]", "[cam_01].matrix"),
            (
                "rotation = [ 1.688, 1.048, -0.419]",
                "rotation = \"x\"",
                "[cam_01].rotation",
            ),
            (
                "translation = [ 0.321, 0.956, 2.890]",
                "",
                "[cam_01].translation",
            ),
            ("fisheye = false", "fisheye = 3", "[cam_01].fisheye"),
            (
                "fisheye = false",
                "fisheye = true\n",
                "[cam_01].distortions",
            ),
        ] {
            let text = ONE.replace(from, to);
            if to.starts_with("fisheye = true") {
                // Five coefficients are not a fisheye model.
                let t = text.replace("1.07e-05]", "1.07e-05, 0.1]");
                let e = parse(&t, "c.toml").unwrap_err().to_string();
                assert!(e.contains(field), "{e}");
                continue;
            }
            let e = parse(&text, "c.toml").unwrap_err().to_string();
            assert!(e.contains("c.toml") && e.contains(field), "{to}: {e}");
        }
        let e = parse("not toml [", "c.toml").unwrap_err().to_string();
        assert!(e.contains("c.toml"), "{e}");
        let e = parse("[metadata]\nadjusted = false\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least one camera"), "{e}");
    }

    /// Caliscope's camera_array.toml, as its releases write it: cam 0 with a 3 x 3 rotation
    /// (before 0.8), cam 1 a Rodrigues vector (later), cam 2 ignored.
    const CALISCOPE: &str = r#"
[cameras.0]
cam_id = 0
rotation_count = 0
error = 0.19
size = [1280, 720]
matrix = [[894.5, 0.0, 624.0], [0.0, 896.9, 361.3], [0.0, 0.0, 1.0]]
distortions = [-0.338, 0.0967, -0.00135, 0.00316, -0.00375]
translation = [-0.6425, 0.2629, 1.4515]
rotation = [[0.028454458274723926, -0.8200005191342249, 0.571655046705523], [-0.9915778577174362, -0.0954406312087065, -0.0875467760627629], [0.12634752031121108, -0.5643493904790591, -0.8158100695487417]]

[cameras.1]
cam_id = 1
rotation_count = -1
size = [1280, 720]
matrix = [[704.0, 0.0, 626.0], [0.0, 706.2, 348.9], [0.0, 0.0, 1.0]]
distortions = [0.192, -0.256, 0.0028, -0.0052, 0.115]
translation = [0.0, 0.0, 0.0]
rotation = [0.1, -0.2, 0.3]
fisheye = false

[cameras.2]
cam_id = 2
ignore = true
size = [1280, 720]
"#;

    #[test]
    fn reads_caliscopes_camera_array() {
        let cams = parse(CALISCOPE, "camera_array.toml").unwrap();
        let names: Vec<&str> = cams.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["cam_0", "cam_1"], "cam 2 is ignored");
        let c0 = &cams[0].1;
        assert_eq!((c0.intrinsics.width, c0.intrinsics.height), (1280, 720));
        assert!(matches!(c0.intrinsics.distortion, Distortion::RadTan(d) if d[4] == -0.00375));
        assert!(
            (c0.pose.r[(1, 0)] + 0.9915778577174362).abs() < 1e-15,
            "the matrix as written"
        );
        assert_eq!(c0.pose.t, Vector3::new(-0.6425, 0.2629, 1.4515));
        let rv = Vector3::new(0.1, -0.2, 0.3);
        assert!(
            (cams[1].1.pose.r * rv - rv).norm() < 1e-12,
            "a Rodrigues vector"
        );
        // Errors name the camera's table and field.
        for (from, to, want) in [
            (
                "[0.12634752031121108, -0.5643493904790591, -0.8158100695487417]]",
                "[0.2, -0.5643493904790591, -0.8158100695487417]]",
                "[cameras.0].rotation",
            ),
            (
                "translation = [0.0, 0.0, 0.0]\n",
                "",
                "extrinsic calibration",
            ),
            ("ignore = true", "ignore = 1", "[cameras.2].ignore"),
            ("[cameras.1]", "[cameras.x]", "cameras.x"),
            (
                "size = [1280, 720]\nmatrix = [[704.0",
                "size = [1280]\nmatrix = [[704.0",
                "[cameras.1].size",
            ),
        ] {
            assert!(CALISCOPE.contains(from), "{from}");
            let e = parse(&CALISCOPE.replace(from, to), "camera_array.toml")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(want) && e.contains("camera_array.toml"),
                "{to}: {e}"
            );
        }
        let none = CALISCOPE
            .replace("cam_id = 0\n", "cam_id = 0\nignore = true\n")
            .replace("cam_id = 1\n", "cam_id = 1\nignore = true\n");
        let e = parse(&none, "camera_array.toml").unwrap_err().to_string();
        assert!(e.contains("not ignored"), "{e}");
    }
}
