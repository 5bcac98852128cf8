//! Qualisys Track Manager's calibration export (`*.qca.txt`, XML), the calibration Pose2Sim's
//! demos ship and its `calibration` step converts into a `Calib_qualisys.toml`:
//!
//! ```xml
//! <calibration ...>
//!   <cameras>
//!     <camera active="1" serial="cam01" model="none" ...>
//!       <fov_video left="0" top="0" right="1087" bottom="1919"/>
//!       <transform x="..." y="..." z="..." r11="..." ... r33="..."/>
//!       <intrinsic focalLengthU="..." focalLengthV="..." centerPointU="..." centerPointV="..."
//!                  skew="0" radialDistortion1="..." radialDistortion2="..." radialDistortion3="..."
//!                  tangentalDistortion1="..." tangentalDistortion2="..."/>
//!     </camera>
//!   </cameras>
//! </calibration>
//! ```
//!
//! Read as Pose2Sim reads it, so a take gets the cameras Pose2Sim's own conversion gives
//! (`tests/real_capture.rs` checks that against the TOML of the same rig):
//! - only video cameras (`model` containing "video" or "none"; marker cameras are skipped), named
//!   by `serial`;
//! - the image is `fov_video` (width right - left + 1, height bottom - top + 1);
//! - the intrinsics are in 1/64 pixels: f = focalLength / 64, c = centerPoint / 64 less the field
//!   of view's left or top; the distortion coefficients (OpenCV k1, k2, p1, p2, and k3) are divided
//!   by 64 as well, as Pose2Sim does;
//! - `transform` holds the camera's position (millimetres) and the rotation whose rows are
//!   r11..r13, r21..r23, r31..r33: world to camera is R' = F A and t' = -F A x with A that matrix,
//!   x the position in metres and F = diag(1, -1, -1) (Pose2Sim turns Qualisys's camera frame,
//!   y up and looking down its -z, into OpenCV's, y down and looking down +z).
//!
//! Every attribute is checked (presence, finiteness, ranges, a rotation that is one); errors name
//! the file, the camera and the attribute.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Distortion, Intrinsics, Pose};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::path::Path;

/// The largest accepted image side, pixels.
const MAX_SIDE: f64 = 65536.0;
/// Qualisys's subpixel factor: intrinsics are stored in 1/64 pixels.
const SUBPIXELS: f64 = 64.0;
/// How far the transform's rotation may be from orthonormal (|A A^T - I|, largest entry); the
/// export prints about 16 digits, so a larger gap is a broken file, not rounding.
const ROTATION_TOL: f64 = 1e-4;

/// Whether `path` names a Qualisys calibration export (`*.qca.txt`, any case).
pub fn is_qca(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.to_ascii_lowercase().ends_with(".qca.txt"))
}

/// The video cameras of a Qualisys calibration export, in file order, named by `serial`.
pub fn read_qualisys_calib(path: impl AsRef<Path>) -> Result<Vec<(String, Camera)>> {
    let path = path.as_ref();
    let text = super::read_text(path, 64 << 20, "a calibration")?;
    parse(&text, &path.display().to_string())
}

/// Parses the text of an export; `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<Vec<(String, Camera)>> {
    let doc =
        roxmltree::Document::parse(text).map_err(|e| Error::invalid(file, "XML", e.to_string()))?;
    let root = doc.root_element();
    if root.tag_name().name() != "calibration" {
        return Err(Error::invalid(
            file,
            "root element",
            format!("<calibration>, found <{}>", root.tag_name().name()),
        ));
    }
    let cameras = child(root, "cameras", file, "calibration")?;
    let mut out = Vec::new();
    let mut seen = 0;
    for (i, cam) in cameras
        .children()
        .filter(|n| n.has_tag_name("camera"))
        .enumerate()
    {
        seen += 1;
        let model = cam.attribute("model").unwrap_or("").to_ascii_lowercase();
        if !(model.contains("video") || model.contains("none")) {
            continue;
        }
        out.push(camera(cam, i, file)?);
    }
    if out.is_empty() {
        return Err(Error::invalid(
            file,
            "cameras",
            format!(
                "at least one video camera (model \"none\" or naming video); found {seen} camera elements, none of them video"
            ),
        ));
    }
    super::pose2sim_calib::unique_names(&out, file, "serial")?;
    Ok(out)
}

/// The one `<name>` child element of `node` (`at` names `node` in errors).
fn child<'a, 'i>(
    node: roxmltree::Node<'a, 'i>,
    name: &str,
    file: &str,
    at: &str,
) -> Result<roxmltree::Node<'a, 'i>> {
    let mut found = node.children().filter(|n| n.has_tag_name(name));
    match (found.next(), found.next()) {
        (Some(n), None) => Ok(n),
        (None, _) => Err(Error::invalid(
            file,
            format!("{at}/{name}"),
            "present (one element)",
        )),
        (Some(_), Some(_)) => Err(Error::invalid(
            file,
            format!("{at}/{name}"),
            "one element, found several",
        )),
    }
}

/// Attribute `name` of `node` as a finite number.
fn number(node: roxmltree::Node, name: &str, file: &str, at: &str) -> Result<f64> {
    let field = format!("{at}/{}@{name}", node.tag_name().name());
    let v = node
        .attribute(name)
        .ok_or_else(|| Error::invalid(file, &field, "present"))?;
    match v.trim().parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(Error::invalid(
            file,
            &field,
            format!("a finite number, found {v:?}"),
        )),
    }
}

fn camera(cam: roxmltree::Node, index: usize, file: &str) -> Result<(String, Camera)> {
    let name = cam
        .attribute("serial")
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .ok_or_else(|| {
            Error::invalid(
                file,
                format!("cameras/camera[{index}]@serial"),
                "a non-empty camera serial",
            )
        })?
        .to_string();
    let at = format!("camera {name:?}");
    let fov = child(cam, "fov_video", file, &at)?;
    let [left, top, right, bottom] =
        ["left", "top", "right", "bottom"].map(|a| number(fov, a, file, &at));
    let (left, top, right, bottom) = (left?, top?, right?, bottom?);
    let (width, height) = (right - left + 1.0, bottom - top + 1.0);
    if [left, top, right, bottom]
        .iter()
        .any(|&v| v < 0.0 || v.fract() != 0.0)
        || !(1.0..=MAX_SIDE).contains(&width)
        || !(1.0..=MAX_SIDE).contains(&height)
    {
        return Err(Error::invalid(
            file,
            format!("{at}/fov_video"),
            format!(
                "whole pixels 0 <= left <= right and 0 <= top <= bottom, at most {MAX_SIDE} wide and high; found left {left}, top {top}, right {right}, bottom {bottom}"
            ),
        ));
    }
    let int = child(cam, "intrinsic", file, &at)?;
    let [fu, fv, cu, cv, skew, k1, k2, k3, p1, p2] = [
        "focalLengthU",
        "focalLengthV",
        "centerPointU",
        "centerPointV",
        "skew",
        "radialDistortion1",
        "radialDistortion2",
        "radialDistortion3",
        "tangentalDistortion1",
        "tangentalDistortion2",
    ]
    .map(|a| number(int, a, file, &at));
    let (fx, fy) = (fu? / SUBPIXELS, fv? / SUBPIXELS);
    if !(fx > 0.0 && fy > 0.0) {
        return Err(Error::invalid(
            file,
            format!("{at}/intrinsic@focalLengthU, focalLengthV"),
            format!("positive focal lengths, found {fx} and {fy} px"),
        ));
    }
    if skew?.abs() > 1e-6 * fx * SUBPIXELS {
        return Err(Error::invalid(
            file,
            format!("{at}/intrinsic@skew"),
            "0 (skewed pixels are not supported)",
        ));
    }
    let (cx, cy) = (cu? / SUBPIXELS - left, cv? / SUBPIXELS - top);
    let d = [k1?, k2?, p1?, p2?, k3?].map(|x| x / SUBPIXELS);
    let distortion = if d.iter().all(|&x| x == 0.0) {
        Distortion::None
    } else {
        Distortion::RadTan(d)
    };
    let tr = child(cam, "transform", file, &at)?;
    let mut a = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            a[(r, c)] = number(tr, &format!("r{}{}", r + 1, c + 1), file, &at)?;
        }
    }
    let gap = (a * a.transpose() - Matrix3::identity()).abs().max();
    if !(gap <= ROTATION_TOL && a.determinant() > 0.0) {
        return Err(Error::invalid(
            file,
            format!("{at}/transform@r11..r33"),
            format!("a rotation (orthonormal within {ROTATION_TOL}, determinant +1); |A A^T - I| is {gap:.2e}"),
        ));
    }
    let a = Rotation3::from_matrix(&a).into_inner();
    let [x, y, z] = ["x", "y", "z"].map(|c| number(tr, c, file, &at));
    let position = Vector3::new(x?, y?, z?) / 1000.0;
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let r = flip * a;
    Ok((
        name,
        Camera {
            intrinsics: Intrinsics {
                width: width as u32,
                height: height as u32,
                fx,
                fy,
                cx,
                cy,
                distortion,
            },
            pose: Pose {
                r,
                t: -(r * position),
            },
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One camera of the Pose2Sim demos' calibration (cam01), with a marker camera beside it.
    const ONE: &str = r#"<?xml version='1.0' encoding='ASCII'?>
<calibration created="sometimes ago" type="regular">
  <results min-max-diff="0." std-dev="0."/>
  <cameras>
    <camera active="1" model="Miqus M3" serial="m1" viewrotation="0">
      <fov_video bottom="1023" left="0" right="1023" top="0"/>
    </camera>
    <camera active="1" avg-residual="0.402000" model="none" serial="cam01" viewrotation="0">
      <fov_marker bottom="1919" left="0" right="1087" top="0"/>
      <fov_video bottom="1919" left="0" right="1087" top="0"/>
      <transform r11="0.5536380477336265" r12="0.8046719867383512" r13="0.2144479094331626" r21="-0.4345300743838753" r22="0.05946489349975602" r23="0.8986921279821063" r31="0.7104002579937896" r32="-0.5907342212870501" r33="0.3825762057979294" x="1460.2323709212087" y="-1909.1590482454608" z="1896.5058524092062"/>
      <intrinsic centerPointU="34110.316406" centerPointV="60680.792969" focalLengthU="107599.671875" focalLengthV="107588.828125" focallength="9.314096596679686" radialDistortion1="-0.046183" radialDistortion2="0.139983" radialDistortion3="0.000000" sensorMaxU="69568" sensorMaxV="122816" sensorMinU="0.000000" sensorMinV="0.000000" skew="0.000000" tangentalDistortion1="0.000608" tangentalDistortion2="0.00069"/>
    </camera>
  </cameras>
</calibration>
"#;

    #[test]
    fn reads_a_video_camera_as_pose2sim_converts_it() {
        let cams = parse(ONE, "c.qca.txt").unwrap();
        assert_eq!(cams.len(), 1, "the marker camera is skipped");
        let (name, c) = &cams[0];
        assert_eq!(name, "cam01");
        let i = &c.intrinsics;
        assert_eq!((i.width, i.height), (1088, 1920));
        // Pose2Sim's Calib_qualisys.toml for this camera (its demos' calibration):
        // matrix [[1681.244873046875, 0, 532.97369384375], [0, 1681.075439453125,
        // 948.137390140625], ...], distortions [-0.000721609375, 0.002187234375, 9.5e-06,
        // 1.078125e-05], rotation [1.68827548, 1.04832205, -0.41955852], translation
        // [0.32110489, 0.95633206, 2.89071305].
        assert!((i.fx - 1681.244873046875).abs() < 1e-9);
        assert!((i.fy - 1681.075439453125).abs() < 1e-9);
        assert!((i.cx - 532.97369384375).abs() < 1e-9);
        assert!((i.cy - 948.137390140625).abs() < 1e-9);
        let Distortion::RadTan(d) = i.distortion else {
            panic!("radial-tangential distortion expected");
        };
        for (a, b) in d
            .iter()
            .zip([-0.000721609375, 0.002187234375, 9.5e-06, 1.078125e-05, 0.0])
        {
            assert!((a - b).abs() < 1e-12, "{d:?}");
        }
        let rv = Rotation3::from_matrix_unchecked(c.pose.r).scaled_axis();
        let want = Vector3::new(1.68827548, 1.04832205, -0.41955852);
        assert!((rv - want).norm() < 1e-7, "{rv}");
        let t = Vector3::new(0.32110489, 0.95633206, 2.89071305);
        assert!((c.pose.t - t).norm() < 1e-7, "{}", c.pose.t);
    }

    #[test]
    fn a_field_of_view_offset_moves_the_centre() {
        let text = ONE.replace(
            r#"<fov_video bottom="1919" left="0" right="1087" top="0"/>"#,
            r#"<fov_video bottom="1819" left="8" right="1087" top="100"/>"#,
        );
        let cams = parse(&text, "c.qca.txt").unwrap();
        let i = &cams[0].1.intrinsics;
        assert_eq!((i.width, i.height), (1080, 1720));
        assert!((i.cx - (532.97369384375 - 8.0)).abs() < 1e-9);
        assert!((i.cy - (948.137390140625 - 100.0)).abs() < 1e-9);
    }

    #[test]
    fn bad_fields_are_named() {
        for (from, to, field) in [
            (r#"serial="cam01""#, r#"serial=" ""#, "camera[1]@serial"),
            (
                r#"right="1087" top="0"/>
      <transform"#,
                r#"right="-3" top="0"/>
      <transform"#,
                "camera \"cam01\"/fov_video",
            ),
            (
                r#"focalLengthU="107599.671875""#,
                r#"focalLengthU="-1""#,
                "focalLengthU",
            ),
            (
                r#"centerPointV="60680.792969""#,
                r#"centerPointV="nan""#,
                "intrinsic@centerPointV",
            ),
            (
                r#"centerPointV="60680.792969""#,
                "",
                "intrinsic@centerPointV",
            ),
            (r#"skew="0.000000""#, r#"skew="12.5""#, "intrinsic@skew"),
            (
                r#"r11="0.5536380477336265""#,
                r#"r11="0.6""#,
                "transform@r11..r33",
            ),
            (r#"x="1460.2323709212087""#, r#"x="inf""#, "transform@x"),
            ("<intrinsic ", "<intrinsic_ ", "camera \"cam01\"/intrinsic"),
            (
                r#"model="none""#,
                r#"model="Miqus M5""#,
                "at least one video camera",
            ),
        ] {
            let text = ONE.replace(from, to);
            assert_ne!(text, ONE, "{from}");
            let e = parse(&text, "c.qca.txt").unwrap_err().to_string();
            assert!(e.contains("c.qca.txt") && e.contains(field), "{to}: {e}");
        }
        let two = ONE.replace(
            "  </cameras>",
            &format!(
                "{}  </cameras>",
                &ONE[ONE.find(r#"    <camera active="1" avg"#).unwrap()
                    ..ONE.find("  </cameras>").unwrap()]
            ),
        );
        let e = parse(&two, "c.qca.txt").unwrap_err().to_string();
        assert!(e.contains("twice"), "{e}");
        for bad in ["<calibration", "<other/>", "<calibration/>", "not xml"] {
            let e = parse(bad, "c.qca.txt").unwrap_err().to_string();
            assert!(e.contains("c.qca.txt"), "{bad}: {e}");
        }
        let dtd = "<?xml version=\"1.0\"?><!DOCTYPE a [<!ENTITY x \"y\">]><calibration/>";
        assert!(parse(dtd, "c.qca.txt").is_err());
    }

    #[test]
    fn qca_names() {
        assert!(is_qca(Path::new("calibration/Calib.qca.txt")));
        assert!(is_qca(Path::new("X.QCA.TXT")));
        assert!(!is_qca(Path::new("Calib.txt")));
        assert!(!is_qca(Path::new("Calib.toml")));
    }
}
