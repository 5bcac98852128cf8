//! `gopro_calibs.csv`, the static exo-camera calibration of MPS (spec/egoexo4d.md section 2).
//!
//! Columns are read by name; the legacy pilot names (`gopro_uid`, `tx_world_gopro`, ...) are
//! accepted too, and there `graph_uid`, `intrinsics_type`, `start_frame_idx`, `end_frame_idx` and
//! `quality` may be absent. Cameras whose `quality` is not 1 ("not localized") are left out and
//! listed in [`GoproCalibs::warnings`].

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Distortion, Intrinsics, Pose};
use crate::io::table::{write_csv, Col, CsvIn, Row};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use std::path::Path;

/// The header the writer produces, in the documented order.
pub const HEADER: [&str; 23] = [
    "cam_uid",
    "graph_uid",
    "tx_world_cam",
    "ty_world_cam",
    "tz_world_cam",
    "qx_world_cam",
    "qy_world_cam",
    "qz_world_cam",
    "qw_world_cam",
    "image_width",
    "image_height",
    "intrinsics_type",
    "intrinsics_0",
    "intrinsics_1",
    "intrinsics_2",
    "intrinsics_3",
    "intrinsics_4",
    "intrinsics_5",
    "intrinsics_6",
    "intrinsics_7",
    "start_frame_idx",
    "end_frame_idx",
    "quality",
];

/// The only intrinsics model MPS writes: OpenCV fisheye (KB4).
pub const INTRINSICS_TYPE: &str = "KANNALABRANDTK3";

/// One exo camera of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct ExoCalib {
    /// Camera id (`cam01`, `gp01`, ...), the key used by takes.json and the annotations.
    pub cam_uid: String,
    /// Id of the world frame (shared with the Aria trajectory).
    pub graph_uid: String,
    /// KB4 intrinsics at `image_width` x `image_height` and the world-to-camera pose.
    pub camera: Camera,
    /// First frame of the stationary interval, -1 if the pose holds for the whole video.
    pub start_frame_idx: i64,
    /// Last frame of the stationary interval, -1 if the pose holds for the whole video.
    pub end_frame_idx: i64,
    /// 1 = localized; other values are skipped by the reader.
    pub quality: f64,
}

/// The usable cameras of a `gopro_calibs.csv`, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoproCalibs {
    /// Cameras with quality 1.
    pub cameras: Vec<ExoCalib>,
    /// Ids of the cameras left out for their quality.
    pub skipped: Vec<String>,
    /// One line per camera left out, for the user.
    pub warnings: Vec<String>,
}

impl GoproCalibs {
    /// The camera with id `cam_uid`.
    pub fn get(&self, cam_uid: &str) -> Option<&ExoCalib> {
        self.cameras.iter().find(|c| c.cam_uid == cam_uid)
    }
}

/// The columns, by v2 name or legacy alias.
struct Cols {
    uid: Col,
    graph: Option<Col>,
    t: [Col; 3],
    q: [Col; 4],
    width: Col,
    height: Col,
    kind: Option<Col>,
    k: [Col; 8],
    start: Option<Col>,
    end: Option<Col>,
    quality: Option<Col>,
}

impl Cols {
    fn find(t: &CsvIn) -> Result<Self> {
        let legacy = t.opt_col(&["cam_uid"])?.is_none() && t.opt_col(&["gopro_uid"])?.is_some();
        let pose = |axis: &str| -> Result<Col> {
            t.col(&[
                &format!("{axis}_world_cam") as &str,
                &format!("{axis}_world_gopro"),
            ])
        };
        let needed = |name: &str| -> Result<Option<Col>> {
            if legacy {
                t.opt_col(&[name])
            } else {
                t.col(&[name]).map(Some)
            }
        };
        Ok(Cols {
            uid: t.col(&["cam_uid", "gopro_uid"])?,
            graph: needed("graph_uid")?,
            t: [pose("tx")?, pose("ty")?, pose("tz")?],
            q: [pose("qx")?, pose("qy")?, pose("qz")?, pose("qw")?],
            width: t.col(&["image_width"])?,
            height: t.col(&["image_height"])?,
            kind: needed("intrinsics_type")?,
            k: {
                let names: [String; 8] = std::array::from_fn(|i| format!("intrinsics_{i}"));
                t.cols(names.each_ref().map(String::as_str))?
            },
            start: needed("start_frame_idx")?,
            end: needed("end_frame_idx")?,
            quality: needed("quality")?,
        })
    }

    fn camera(&self, r: &Row) -> Result<Camera> {
        if let Some(c) = &self.kind {
            let kind = r.str(c);
            if kind != INTRINSICS_TYPE {
                return Err(r.err(c, format!("{INTRINSICS_TYPE}, found {kind:?}")));
            }
        }
        let size = |c: &Col| -> Result<u32> {
            let v = r.i64(c)?;
            u32::try_from(v)
                .ok()
                .filter(|&v| v > 0)
                .ok_or_else(|| r.err(c, format!("a positive image size, found {v}")))
        };
        let (width, height) = (size(&self.width)?, size(&self.height)?);
        let k: [f64; 8] = r.f64s(&self.k)?;
        for (v, c) in k[..2].iter().zip(&self.k) {
            if *v <= 0.0 {
                return Err(r.err(c, format!("a positive focal length, found {v}")));
            }
        }
        let t = r.f64s(&self.t)?;
        let q = r.unit_quaternion(&self.q)?;
        Ok(Camera {
            intrinsics: Intrinsics {
                width,
                height,
                fx: k[0],
                fy: k[1],
                cx: k[2],
                cy: k[3],
                distortion: Distortion::Fisheye([k[4], k[5], k[6], k[7]]),
            },
            pose: Pose::from_camera_to_world_quat(q, Vector3::from(t)),
        })
    }
}

/// Reads `gopro_calibs.csv`. Duplicate camera ids are an error; cameras with quality != 1 are
/// skipped (their other fields are not checked) and reported in the warnings.
pub fn read_gopro_calibs(path: impl AsRef<Path>) -> Result<GoproCalibs> {
    let mut t = CsvIn::open(path)?;
    let cols = Cols::find(&t)?;
    let file = t.file().to_string();
    let mut out = GoproCalibs::default();
    let mut seen: Vec<String> = vec![];
    t.for_each_row(|r| {
        let uid = r.nonempty(&cols.uid)?;
        if seen.contains(&uid) {
            return Err(r.err(&cols.uid, format!("unique camera ids, found {uid:?} again")));
        }
        seen.push(uid.clone());
        let quality = match &cols.quality {
            Some(c) => r.opt_f64(c)?.unwrap_or(-1.0),
            None => 1.0,
        };
        if quality != 1.0 {
            out.warnings.push(format!(
                "{file}: camera {uid} skipped: quality {quality} (only 1 = localized is used)"
            ));
            out.skipped.push(uid);
            return Ok(());
        }
        let int = |c: &Option<Col>| c.as_ref().map_or(Ok(-1), |c| r.i64(c));
        out.cameras.push(ExoCalib {
            camera: cols.camera(r)?,
            graph_uid: cols
                .graph
                .as_ref()
                .map(|c| r.str(c).to_string())
                .unwrap_or_default(),
            start_frame_idx: int(&cols.start)?,
            end_frame_idx: int(&cols.end)?,
            quality,
            cam_uid: uid,
        });
        Ok(())
    })?;
    Ok(out)
}

/// Writes `gopro_calibs.csv` with [`HEADER`]; every camera must have fisheye intrinsics.
pub fn write_gopro_calibs(path: impl AsRef<Path>, cameras: &[ExoCalib]) -> Result<()> {
    let mut rows = Vec::with_capacity(cameras.len());
    for c in cameras {
        let Distortion::Fisheye(d) = c.camera.intrinsics.distortion else {
            return Err(Error::usage(format!(
                "gopro_calibs.csv holds fisheye (KB4) cameras only; {} is {}",
                c.cam_uid,
                c.camera.intrinsics.distortion.name()
            )));
        };
        let i = &c.camera.intrinsics;
        let r_wc = c.camera.pose.r.transpose();
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r_wc));
        let p = c.camera.center();
        let nums = [p.x, p.y, p.z, q.i, q.j, q.k, q.w];
        let mut row: Vec<String> = vec![c.cam_uid.clone(), c.graph_uid.clone()];
        row.extend(nums.iter().map(f64::to_string));
        row.extend([
            i.width.to_string(),
            i.height.to_string(),
            INTRINSICS_TYPE.to_string(),
        ]);
        row.extend(
            [i.fx, i.fy, i.cx, i.cy, d[0], d[1], d[2], d[3]]
                .iter()
                .map(f64::to_string),
        );
        row.extend([
            c.start_frame_idx.to_string(),
            c.end_frame_idx.to_string(),
            c.quality.to_string(),
        ]);
        rows.push(row);
    }
    write_csv(path, &HEADER, rows)
}
