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

/// Parses the text of a calibration; `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<Vec<(String, Camera)>> {
    let doc: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| Error::invalid(file, "TOML", e.message().to_string()))?;
    let mut out = Vec::new();
    for (key, value) in &doc {
        if key == "metadata" {
            continue;
        }
        let Some(t) = value.as_table() else {
            return Err(Error::invalid(file, key, "a camera table ([cam_01] ...)"));
        };
        out.push(camera(t, key, file)?);
    }
    if out.is_empty() {
        return Err(Error::invalid(file, "cameras", "at least one camera table"));
    }
    unique_names(&out, file, "name")?;
    Ok(out)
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

fn camera(t: &toml::Table, key: &str, file: &str) -> Result<(String, Camera)> {
    let name = match t.get("name") {
        None => key.to_string(),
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
    let rows = t
        .get("matrix")
        .ok_or_else(|| Error::invalid(file, &at, "present"))?
        .as_array()
        .filter(|r| r.len() == 3)
        .ok_or_else(|| Error::invalid(file, &at, "3 rows"))?;
    let mut k = Matrix3::zeros();
    for (r, row) in rows.iter().enumerate() {
        let row_table: toml::Table = [("row".to_string(), row.clone())].into_iter().collect();
        let v = numbers(&row_table, key, "row", file, &[3])
            .map_err(|_| Error::invalid(file, format!("{at}[{r}]"), "3 finite numbers"))?;
        for c in 0..3 {
            k[(r, c)] = v[c];
        }
    }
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
    let rv = numbers(t, key, "rotation", file, &[3])?;
    if Vector3::new(rv[0], rv[1], rv[2]).norm() > 4.0 * std::f64::consts::PI {
        return Err(Error::invalid(
            file,
            format!("[{key}].rotation"),
            "a Rodrigues vector (angle at most 4 pi)",
        ));
    }
    let tv = numbers(t, key, "translation", file, &[3])?;
    let r = Rotation3::new(Vector3::new(rv[0], rv[1], rv[2])).into_inner();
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
}
