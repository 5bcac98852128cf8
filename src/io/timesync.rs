//! `captures/<capture>/timesync.csv` (spec/egoexo4d.md section 1.4) and the map from a take's
//! frame index to Aria device time.
//!
//! The file has, per exo camera, `<cam>_pts`, `<cam>_frame_number`, `<cam>_global_time`, and per
//! Aria stream `<aria>_<stream>_capture_timestamp_ns` and `<aria>_<stream>_frame_number`. Every
//! column is kept as numbers; empty and NaN cells are `None`. Values are stored as f64, exact for
//! integers below 2^53 (device-time nanoseconds up to about 104 days).
//!
//! Frame k of a take is row `timesync_start_idx + 1 + k` (0-based data rows), as the Ego-Exo4D
//! docs and tutorial say. CAVEAT: the Ego4d automatic pipeline uses row `timesync_start_idx + k`,
//! so released data may be shifted by one frame (33 ms) against this mapping; consumers should
//! tolerate +-1 frame.

use crate::error::{Error, Result};
use crate::io::table::{fmt_opt, write_csv, CsvIn};
use crate::io::trajectory::{Sample, Trajectory};
use std::path::Path;

/// The Aria RGB stream id.
pub const ARIA_RGB_STREAM: &str = "214-1";

/// The timestamp column of an Aria camera's RGB stream, e.g. `aria01_214-1_capture_timestamp_ns`.
pub fn aria_rgb_column(aria: &str) -> String {
    format!("{aria}_{ARIA_RGB_STREAM}_capture_timestamp_ns")
}

/// The timesync row of frame `k` of a take starting at `timesync_start_idx`.
pub fn frame_row(timesync_start_idx: usize, k: usize) -> usize {
    timesync_start_idx + 1 + k
}

/// The frame count of a take: `timesync_end_idx - timesync_start_idx - 1` (0 if negative).
pub fn frame_count(timesync_start_idx: usize, timesync_end_idx: usize) -> usize {
    timesync_end_idx.saturating_sub(timesync_start_idx + 1)
}

/// A timesync table: named numeric columns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Timesync {
    /// Source file (for messages).
    pub file: String,
    /// Column names and values, in file order.
    pub columns: Vec<(String, Vec<Option<f64>>)>,
}

impl Timesync {
    /// Reads a timesync CSV; every cell must be empty, NaN or a number.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let mut t = CsvIn::open(path)?;
        let cols = t
            .headers()
            .iter()
            .map(|h| t.col(&[h.as_str()]))
            .collect::<Result<Vec<_>>>()?;
        let mut columns: Vec<(String, Vec<Option<f64>>)> =
            t.headers().iter().map(|h| (h.clone(), vec![])).collect();
        t.for_each_row(|r| {
            for (c, (_, vals)) in cols.iter().zip(columns.iter_mut()) {
                vals.push(r.opt_f64(c)?);
            }
            Ok(())
        })?;
        Ok(Timesync {
            file: t.file().to_string(),
            columns,
        })
    }

    /// Writes the table (None as empty cells).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let header: Vec<&str> = self.columns.iter().map(|(n, _)| n.as_str()).collect();
        let rows = (0..self.rows()).map(|i| {
            self.columns
                .iter()
                .map(move |(_, v)| fmt_opt(v.get(i).copied().flatten()))
        });
        write_csv(path, &header, rows)
    }

    /// Number of data rows.
    pub fn rows(&self) -> usize {
        self.columns.iter().map(|(_, v)| v.len()).max().unwrap_or(0)
    }

    /// The column called `name`.
    pub fn column(&self, name: &str) -> Option<&[Option<f64>]> {
        self.columns
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }

    /// The Aria cameras that have an RGB timestamp column, e.g. `["aria01"]`.
    pub fn aria_cameras(&self) -> Vec<String> {
        let suffix = format!("_{ARIA_RGB_STREAM}_capture_timestamp_ns");
        self.columns
            .iter()
            .filter_map(|(n, _)| n.strip_suffix(&suffix).map(str::to_string))
            .collect()
    }

    /// The `<aria>_214-1_capture_timestamp_ns` column; an error naming it if absent.
    fn aria_column(&self, aria: &str) -> Result<&[Option<f64>]> {
        let name = aria_rgb_column(aria);
        self.column(&name).ok_or_else(|| {
            Error::invalid(
                &self.file,
                format!("column {name}"),
                format!(
                    "the Aria RGB timestamp column, but the Aria cameras here are [{}]",
                    self.aria_cameras().join(", ")
                ),
            )
        })
    }

    /// Device-time timestamps (ns) of `frames` take frames of Aria camera `aria`: frame k reads
    /// row `timesync_start_idx + 1 + k` of `<aria>_214-1_capture_timestamp_ns`. Empty/NaN cells
    /// and rows past the end are `None`. A missing column is an error.
    pub fn frame_timestamps_ns(
        &self,
        aria: &str,
        timesync_start_idx: usize,
        frames: usize,
    ) -> Result<Vec<Option<i64>>> {
        let col = self.aria_column(aria)?;
        Ok((0..frames)
            .map(|k| cell_ns(col, frame_row(timesync_start_idx, k)))
            .collect())
    }

    /// The trajectory sample of take frame `k`: row `timesync_start_idx + 1 + k` of
    /// `<aria>_214-1_capture_timestamp_ns`, then the sample with the nearest
    /// `tracking_timestamp_us * 1000`, if it is at most `max_gap_ns` away. `Ok(None)` where the
    /// timestamp is missing (empty/NaN cell or past the table).
    pub fn frame_sample<'a>(
        &self,
        trajectory: &'a Trajectory,
        aria: &str,
        timesync_start_idx: usize,
        k: usize,
        max_gap_ns: u64,
    ) -> Result<Option<&'a Sample>> {
        let col = self.aria_column(aria)?;
        Ok(cell_ns(col, frame_row(timesync_start_idx, k))
            .and_then(|t| trajectory.nearest_within(t, max_gap_ns)))
    }
}

/// A cell as integer nanoseconds.
fn cell_ns(col: &[Option<f64>], row: usize) -> Option<i64> {
    col.get(row).copied().flatten().map(|v| v.round() as i64)
}

/// Writes a timesync CSV for one Aria camera's RGB stream only (synthetic takes): one column
/// `<aria>_214-1_capture_timestamp_ns` with `timestamps_ns` as rows.
pub fn write_aria_timesync(
    path: impl AsRef<Path>,
    aria: &str,
    timestamps_ns: &[Option<i64>],
) -> Result<()> {
    let rows = timestamps_ns
        .iter()
        .map(|t| std::iter::once(t.map(|v| v.to_string()).unwrap_or_default()));
    write_csv(path, &[aria_rgb_column(aria).as_str()], rows)
}
