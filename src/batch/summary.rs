//! `summary.jsonl`: one line per take and run, appended under a lock file so that processes
//! sharing an output folder (a SLURM array on a network file system, where appends are not
//! atomic) never interleave or lose a line; and the table `ehm-gpu batch-summary` prints.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// The summary's file name in the output folder.
pub const SUMMARY: &str = "summary.jsonl";
/// A lock older than this is left over from a killed process and is broken.
pub const STALE_LOCK: Duration = Duration::from_secs(30);

/// What became of a take.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Fitted and written.
    Ok,
    /// Not fitted; `error` says why.
    Failed,
    /// Its outputs exist with the same fingerprint.
    Skipped,
}

/// One line of the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Line {
    /// The take's name.
    pub take: String,
    /// What became of it.
    pub status: Status,
    /// The full error message, when failed.
    pub error: Option<String>,
    /// Frames (when the take could be read).
    pub frames: Option<usize>,
    /// Views.
    pub views: Option<usize>,
    /// Seconds spent on the take (reading, triangulating, fitting, writing; its share of a batch).
    pub seconds: f64,
    /// The backend that fitted it.
    pub backend: String,
    /// The quality filter's verdict.
    pub quality_passed: Option<bool>,
    /// Global MPJPE against the take's ground truth, mm.
    pub mpjpe_body_mm: Option<f64>,
    /// The same for the hands.
    pub mpjpe_hands_mm: Option<f64>,
    /// The shard that wrote the line (`I/N`).
    pub shard: String,
    /// Seconds since the Unix epoch when the line was written.
    pub time: f64,
}

/// Holds `path` (a lock file) while alive: created exclusively, removed on drop.
struct Lock(PathBuf);

impl Lock {
    fn acquire(path: PathBuf) -> Result<Self> {
        let start = SystemTime::now();
        loop {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    let _ = writeln!(f, "{}", std::process::id());
                    return Ok(Lock(path));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let age = std::fs::metadata(&path)
                        .and_then(|m| m.modified())
                        .ok()
                        .and_then(|m| SystemTime::now().duration_since(m).ok());
                    if age.is_some_and(|a| a > STALE_LOCK) {
                        let _ = std::fs::remove_file(&path);
                        continue;
                    }
                    if start.elapsed().unwrap_or_default() > 4 * STALE_LOCK {
                        return Err(Error::io(
                            &path,
                            std::io::Error::other("could not take the summary lock in 2 minutes"),
                        ));
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(e) => return Err(Error::io(&path, e)),
            }
        }
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Appends `line` to `dir/summary.jsonl` under `dir/summary.jsonl.lock`, flushed to disk
/// before the lock goes.
pub fn append(dir: &Path, line: &Line) -> Result<()> {
    let path = dir.join(SUMMARY);
    let mut text =
        serde_json::to_string(line).map_err(|e| Error::usage(format!("summary line: {e}")))?;
    text.push('\n');
    let _lock = Lock::acquire(dir.join(format!("{SUMMARY}.lock")))?;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| Error::io(&path, e))?;
    f.write_all(text.as_bytes())
        .map_err(|e| Error::io(&path, e))?;
    f.sync_data().map_err(|e| Error::io(&path, e))?;
    Ok(())
}

/// Every line of `dir/summary.jsonl`, in order. A line that does not parse (a file another tool
/// wrote into) is an error naming its number.
pub fn read(dir: &Path) -> Result<Vec<Line>> {
    let path = dir.join(SUMMARY);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| {
                Error::invalid(
                    path.display(),
                    format!("line {}", i + 1),
                    format!("a summary line ({e})"),
                )
            })
        })
        .collect()
}

/// Each take's latest line, by take name.
pub fn latest(lines: Vec<Line>) -> BTreeMap<String, Line> {
    let mut m = BTreeMap::new();
    for l in lines {
        m.insert(l.take.clone(), l);
    }
    m
}

/// The cause of a failure for grouping: its message up to the first path-like or numeric detail
/// is too fine, so failures group by the message with the take's own folder removed.
fn cause(line: &Line) -> String {
    let e = line.error.as_deref().unwrap_or("unknown");
    // Messages start with the file they concern; the take's part of it differs per take.
    let tail = e.split_once(": ").map_or(e, |(_, rest)| rest);
    tail.to_string()
}

/// The table `ehm-gpu batch-summary` prints, from each take's latest line.
pub fn table(lines: Vec<Line>) -> String {
    let latest = latest(lines);
    let count = |s: Status| latest.values().filter(|l| l.status == s).count();
    let (ok, failed, skipped) = (
        count(Status::Ok),
        count(Status::Failed),
        count(Status::Skipped),
    );
    let done: Vec<&Line> = latest
        .values()
        .filter(|l| l.status != Status::Failed)
        .collect();
    let frames: usize = done.iter().filter_map(|l| l.frames).sum();
    let fitted: Vec<&Line> = latest.values().filter(|l| l.status == Status::Ok).collect();
    let fit_frames: usize = fitted.iter().filter_map(|l| l.frames).sum();
    let fit_seconds: f64 = fitted.iter().map(|l| l.seconds).sum();
    let passed = fitted
        .iter()
        .filter(|l| l.quality_passed == Some(true))
        .count();
    let mut out = String::new();
    use std::fmt::Write as _;
    let _ = writeln!(out, "takes           {:>8}", latest.len());
    let _ = writeln!(out, "  ok            {ok:>8}   (quality passed: {passed})");
    let _ = writeln!(
        out,
        "  skipped       {skipped:>8}   (outputs already there)"
    );
    let _ = writeln!(out, "  failed        {failed:>8}");
    let _ = writeln!(out, "frames          {frames:>8}   (ok and skipped takes)");
    if fit_seconds > 0.0 {
        let _ = writeln!(
            out,
            "fitting         {fit_frames:>8} frames in {fit_seconds:.1} s of take time: {:.1} frames/s",
            fit_frames as f64 / fit_seconds
        );
    }
    let mpjpe = |f: fn(&Line) -> Option<f64>| {
        let v: Vec<f64> = fitted
            .iter()
            .filter_map(|l| f(l))
            .filter(|x| x.is_finite())
            .collect();
        (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64, v.len()))
    };
    if let (Some((b, nb)), Some((h, _))) = (mpjpe(|l| l.mpjpe_body_mm), mpjpe(|l| l.mpjpe_hands_mm))
    {
        let _ = writeln!(out, "MPJPE           body {b:.1} mm, hands {h:.1} mm (mean over {nb} takes with ground truth)");
    }
    if failed > 0 {
        let mut causes: BTreeMap<String, Vec<&str>> = BTreeMap::new();
        for l in latest.values().filter(|l| l.status == Status::Failed) {
            causes.entry(cause(l)).or_default().push(&l.take);
        }
        let mut causes: Vec<_> = causes.into_iter().collect();
        causes.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
        let _ = writeln!(out, "failures by cause:");
        for (c, takes) in causes {
            let shown: Vec<&str> = takes.iter().take(5).copied().collect();
            let more = if takes.len() > 5 {
                format!(", ... ({} more)", takes.len() - 5)
            } else {
                String::new()
            };
            let _ = writeln!(
                out,
                "  {:>5}  {c}\n         takes: {}{more}",
                takes.len(),
                shown.join(", ")
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(take: &str, status: Status, error: Option<&str>) -> Line {
        Line {
            take: take.into(),
            status,
            error: error.map(str::to_string),
            frames: Some(10),
            views: Some(4),
            seconds: 1.0,
            backend: "cpu".into(),
            quality_passed: Some(true),
            mpjpe_body_mm: None,
            mpjpe_hands_mm: None,
            shard: "0/1".into(),
            time: 0.0,
        }
    }

    #[test]
    fn threads_appending_lose_no_line() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_path_buf();
        let handles: Vec<_> = (0..4)
            .map(|w| {
                let d = d.clone();
                std::thread::spawn(move || {
                    for i in 0..50 {
                        append(&d, &line(&format!("w{w}_{i}"), Status::Ok, None)).unwrap();
                    }
                })
            })
            .collect();
        for h in handles {
            h.join().unwrap();
        }
        let lines = read(&d).unwrap();
        assert_eq!(lines.len(), 200);
        assert_eq!(latest(lines).len(), 200);
        assert!(!d.join("summary.jsonl.lock").exists());
    }

    #[test]
    fn a_stale_lock_is_broken() {
        let dir = tempfile::tempdir().unwrap();
        let lock = dir.path().join("summary.jsonl.lock");
        std::fs::write(&lock, "1").unwrap();
        let old = SystemTime::now() - 2 * STALE_LOCK;
        std::fs::File::options()
            .write(true)
            .open(&lock)
            .unwrap()
            .set_modified(old)
            .unwrap();
        append(dir.path(), &line("a", Status::Ok, None)).unwrap();
        assert_eq!(read(dir.path()).unwrap().len(), 1);
    }

    #[test]
    fn the_table_uses_each_takes_latest_line() {
        let lines = vec![
            line("a", Status::Failed, Some("a/x.csv: line 3: bad")),
            line("a", Status::Ok, None),
            line("b", Status::Failed, Some("b/x.csv: line 3: bad")),
            line("c", Status::Failed, Some("c/x.csv: line 3: bad")),
            line("d", Status::Skipped, None),
        ];
        let t = table(lines);
        assert!(t.contains("  ok                   1"), "{t}");
        assert!(t.contains("  failed               2"), "{t}");
        assert!(t.contains("  skipped              1"), "{t}");
        assert!(t.contains("2  line 3: bad"), "{t}");
    }
}
