//! The charts `--plots` writes beside a fit's or an evaluation's JSON: the fit's cost per
//! iteration and stage (`OUT.cost.png`), the per-frame reprojection error per view
//! (`OUT.reprojection.png`), and the per-frame MPJPE against ground truth (`JSON.mpjpe.png`).

use crate::error::Result;
use crate::eval::EvalReport;
use crate::fit::engine::StageLog;
use crate::geometry::camera::CameraTable;
use crate::io::plot::{self, Chart, Series};
use crate::take::Take;
use ndarray::ArrayView3;
use std::path::{Path, PathBuf};

/// The cost of every kept iteration, one line per stage (each stage weighs its own terms, so
/// costs compare within a stage), iterations counted over the whole fit.
pub fn cost_chart(take: &str, stages: &[StageLog]) -> Chart {
    let mut x = 0usize;
    let mut series = Vec::new();
    let mut marks = Vec::new();
    for s in stages {
        marks.push((x as f64, s.scope.clone()));
        let points = s
            .costs
            .iter()
            .enumerate()
            .map(|(i, &c)| ((x + i) as f64, c))
            .collect();
        x += s.costs.len().saturating_sub(1).max(1);
        series.push(Series {
            name: format!("{} ({} it)", s.scope, s.iterations),
            points,
        });
    }
    Chart {
        title: format!("{take}: fit cost per iteration"),
        x_label: "iteration (all stages)".into(),
        y_label: "cost".into(),
        series,
        log_y: true,
        marks,
    }
}

/// Per view, the median per-frame distance between the detections above `min_conf` and the
/// reprojected `points`, in the take's keypoint pixels.
pub fn reprojection_chart(
    take: &Take,
    points: ArrayView3<f64>,
    cameras: &CameraTable,
    min_conf: f64,
) -> Result<Chart> {
    let px =
        crate::quality::reprojection_per_frame(points, take.keypoints.view(), cameras, min_conf)?;
    let series = take
        .views
        .iter()
        .enumerate()
        .map(|(v, view)| Series {
            name: view.name.clone(),
            points: (0..take.frames).map(|t| (t as f64, px[[v, t]])).collect(),
        })
        .collect();
    Ok(Chart {
        title: format!(
            "{}: reprojection error per frame (median over detections, conf > {min_conf})",
            take.name
        ),
        x_label: "frame".into(),
        y_label: "pixels".into(),
        series,
        log_y: false,
        marks: vec![],
    })
}

/// The per-frame MPJPE of the body and the hands.
pub fn mpjpe_chart(report: &EvalReport) -> Chart {
    let mut series = Vec::new();
    for (name, part) in [("body", &report.body), ("hands", &report.hands)] {
        if let Some(p) = part {
            series.push(Series {
                name: format!(
                    "{name} (mean {:.1} mm)",
                    p.mpjpe.mean_mm.unwrap_or(f64::NAN)
                ),
                points: p
                    .per_frame_mpjpe_mm
                    .iter()
                    .map(|&(t, e)| (t as f64, e))
                    .collect(),
            });
        }
    }
    Chart {
        title: format!(
            "{}MPJPE per frame",
            report
                .take
                .as_ref()
                .map(|t| format!("{t}: "))
                .unwrap_or_default()
        ),
        x_label: "frame".into(),
        y_label: "mm".into(),
        series,
        log_y: false,
        marks: vec![],
    }
}

/// `base` with its extension replaced by `suffix` (`fit.json` + `cost.png` -> `fit.cost.png`).
pub fn beside(base: &Path, suffix: &str) -> PathBuf {
    base.with_extension(suffix)
}

/// Writes the fit's charts beside `out` (fit.npz): returns their paths.
pub fn write_fit_charts(
    out: &Path,
    take: &Take,
    stages: &[StageLog],
    points: ArrayView3<f64>,
    cameras: &CameraTable,
    min_conf: f64,
) -> Result<Vec<PathBuf>> {
    let cost = beside(out, "cost.png");
    plot::write(&cost, &cost_chart(&take.name, stages))?;
    let reproj = beside(out, "reprojection.png");
    plot::write(
        &reproj,
        &reprojection_chart(take, points, cameras, min_conf)?,
    )?;
    Ok(vec![cost, reproj])
}
