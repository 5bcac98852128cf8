//! Aria MPS `closed_loop_trajectory.csv` (spec/egoexo4d.md section 3).
//!
//! Required columns: `graph_uid`, `tracking_timestamp_us`, `utc_timestamp_ns` and the pose
//! `{t,q}{x,y,z[,w]}_world_device`. Velocities, gravity and `quality_score` are optional (missing
//! columns or empty/NaN cells read as `None`); other columns (ECEF, ...) are ignored. Samples are
//! sorted by `tracking_timestamp_us` after reading; equal timestamps are kept.

use crate::error::Result;
use crate::geometry::camera::Pose;
use crate::io::table::{fmt_opt, write_csv, Col, CsvIn, Row};
use nalgebra::Vector3;
use std::path::Path;

/// The header the writer produces.
pub const HEADER: [&str; 20] = [
    "graph_uid",
    "tracking_timestamp_us",
    "utc_timestamp_ns",
    "tx_world_device",
    "ty_world_device",
    "tz_world_device",
    "qx_world_device",
    "qy_world_device",
    "qz_world_device",
    "qw_world_device",
    "device_linear_velocity_x_device",
    "device_linear_velocity_y_device",
    "device_linear_velocity_z_device",
    "angular_velocity_x_device",
    "angular_velocity_y_device",
    "angular_velocity_z_device",
    "gravity_x_world",
    "gravity_y_world",
    "gravity_z_world",
    "quality_score",
];

/// One trajectory sample: the pose of the Aria device (its left SLAM camera) in world.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// World frame id.
    pub graph_uid: String,
    /// Aria device clock, microseconds.
    pub tracking_timestamp_us: i64,
    /// UTC, nanoseconds; -1 when unknown.
    pub utc_timestamp_ns: i64,
    /// Device position in world, metres.
    pub t_world_device: [f64; 3],
    /// Device-to-world rotation, unit quaternion (x, y, z, w).
    pub q_world_device: [f64; 4],
    /// Linear velocity in the device frame, m/s.
    pub linear_velocity_device: Option<[f64; 3]>,
    /// Angular velocity in the device frame, rad/s.
    pub angular_velocity_device: Option<[f64; 3]>,
    /// Gravity in world, m/s^2.
    pub gravity_world: Option<[f64; 3]>,
    /// Tracking quality in 0..1.
    pub quality_score: Option<f64>,
}

impl Sample {
    /// The head position used by ehm-gpu: the device translation in world.
    pub fn head(&self) -> [f64; 3] {
        self.t_world_device
    }

    /// The world-to-device transform.
    pub fn world_to_device(&self) -> Pose {
        Pose::from_camera_to_world_quat(self.q_world_device, Vector3::from(self.t_world_device))
    }

    /// The sample's time on the device clock in nanoseconds.
    pub fn timestamp_ns(&self) -> i64 {
        self.tracking_timestamp_us.saturating_mul(1000)
    }
}

/// A trajectory: samples sorted by device time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// Samples, ascending `tracking_timestamp_us`.
    pub samples: Vec<Sample>,
}

/// Three optional columns read together; `None` if a column is missing or any cell is empty/NaN.
fn opt3(r: &Row, cols: &Option<[Col; 3]>) -> Result<Option<[f64; 3]>> {
    let Some(cols) = cols else { return Ok(None) };
    let mut v = [0.0; 3];
    for (x, c) in v.iter_mut().zip(cols) {
        match r.opt_f64(c)? {
            Some(a) => *x = a,
            None => return Ok(None),
        }
    }
    Ok(Some(v))
}

impl Trajectory {
    /// Builds a trajectory from samples (sorted here).
    pub fn new(mut samples: Vec<Sample>) -> Self {
        samples.sort_by_key(|s| s.tracking_timestamp_us);
        Trajectory { samples }
    }

    /// Reads `closed_loop_trajectory.csv`.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let mut t = CsvIn::open(path)?;
        let [graph, ts, utc] =
            t.cols(["graph_uid", "tracking_timestamp_us", "utc_timestamp_ns"])?;
        let tr = t.cols(["tx_world_device", "ty_world_device", "tz_world_device"])?;
        let q = t.cols([
            "qx_world_device",
            "qy_world_device",
            "qz_world_device",
            "qw_world_device",
        ])?;
        let opt = |names: [&str; 3]| -> Result<Option<[Col; 3]>> {
            let cols = [
                t.opt_col(&[names[0]])?,
                t.opt_col(&[names[1]])?,
                t.opt_col(&[names[2]])?,
            ];
            Ok(match cols {
                [Some(a), Some(b), Some(c)] => Some([a, b, c]),
                _ => None,
            })
        };
        let vel = opt([HEADER[10], HEADER[11], HEADER[12]])?;
        let ang = opt([HEADER[13], HEADER[14], HEADER[15]])?;
        let grav = opt([HEADER[16], HEADER[17], HEADER[18]])?;
        let quality = t.opt_col(&["quality_score"])?;
        let mut samples = vec![];
        t.for_each_row(|r| {
            let p = r.f64s(&tr)?;
            let qv = r.unit_quaternion(&q)?;
            samples.push(Sample {
                graph_uid: r.str(&graph).to_string(),
                tracking_timestamp_us: r.i64(&ts)?,
                utc_timestamp_ns: r.opt_i64(&utc)?.unwrap_or(-1),
                t_world_device: p,
                q_world_device: qv,
                linear_velocity_device: opt3(r, &vel)?,
                angular_velocity_device: opt3(r, &ang)?,
                gravity_world: opt3(r, &grav)?,
                quality_score: match &quality {
                    Some(c) => r.opt_f64(c)?,
                    None => None,
                },
            });
            Ok(())
        })?;
        Ok(Trajectory::new(samples))
    }

    /// Writes the file with [`HEADER`] (absent optional values as empty cells).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let rows = self.samples.iter().map(|s| {
            let mut row = vec![
                s.graph_uid.clone(),
                s.tracking_timestamp_us.to_string(),
                s.utc_timestamp_ns.to_string(),
            ];
            row.extend(s.t_world_device.iter().map(f64::to_string));
            row.extend(s.q_world_device.iter().map(f64::to_string));
            for v in [
                s.linear_velocity_device,
                s.angular_velocity_device,
                s.gravity_world,
            ] {
                row.extend((0..3).map(|k| fmt_opt(v.map(|a| a[k]))));
            }
            row.push(fmt_opt(s.quality_score));
            row
        });
        write_csv(path, &HEADER, rows)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The sample whose `tracking_timestamp_us * 1000` is nearest `timestamp_ns` (the earlier
    /// on a tie); `None` only for an empty trajectory. Binary search.
    pub fn nearest(&self, timestamp_ns: i64) -> Option<&Sample> {
        let i = self
            .samples
            .partition_point(|s| s.timestamp_ns() < timestamp_ns);
        let after = self.samples.get(i);
        let before = i.checked_sub(1).and_then(|j| self.samples.get(j));
        match (before, after) {
            (Some(b), Some(a)) => {
                let db = timestamp_ns.abs_diff(b.timestamp_ns());
                let da = a.timestamp_ns().abs_diff(timestamp_ns);
                Some(if da < db { a } else { b })
            }
            (b, a) => b.or(a),
        }
    }

    /// [`Trajectory::nearest`], but only if that sample is at most `max_gap_ns` away.
    pub fn nearest_within(&self, timestamp_ns: i64, max_gap_ns: u64) -> Option<&Sample> {
        self.nearest(timestamp_ns)
            .filter(|s| s.timestamp_ns().abs_diff(timestamp_ns) <= max_gap_ns)
    }

    /// The head position (device translation) at the sample nearest `timestamp_ns`.
    pub fn head_at(&self, timestamp_ns: i64) -> Option<[f64; 3]> {
        self.nearest(timestamp_ns).map(Sample::head)
    }
}
