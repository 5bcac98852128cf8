//! `ehm-gpu refine-cameras`: a rig's camera poses re-estimated from a take's keypoints, written
//! as a Pose2Sim calibration for later takes on the same rig.

use super::args::{TakeArgs, TriArgs};
use ehm_gpu::io::{json::write_json, pose2sim_calib};
use ehm_gpu::rig::{self, RigOptions};
use ehm_gpu::{Error, Result};
use std::path::PathBuf;

/// Arguments of `refine-cameras`.
#[derive(clap::Args)]
pub struct RefineArgs {
    #[command(flatten)]
    take: TakeArgs,
    /// Output calibration: a Pose2Sim TOML (Calib*.toml), the take's intrinsics with the refined
    /// poses.
    #[arg(long)]
    out: PathBuf,
    /// More takes of the same rig (folders; same views, same calibration) whose keypoints are
    /// pooled with --take's: the refined poses then follow no one take's detector and person.
    #[arg(long, value_name = "DIR")]
    also: Vec<PathBuf>,
    /// Also write the per-view report (before / after medians, the poses' changes) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Most alternations of triangulation and pose steps.
    #[arg(long, default_value_t = RigOptions::default().rounds)]
    rounds: usize,
    /// Huber scale of the pose steps, pixels at a 1920 px long side.
    #[arg(long = "pose-huber-px", default_value_t = RigOptions::default().huber_px)]
    pose_huber_px: f64,
    #[command(flatten)]
    tri: TriArgs,
}

pub fn run(a: &RefineArgs) -> Result<()> {
    let ext_ok = a
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
    if !ext_ok {
        return Err(Error::usage(format!(
            "--out {}: the refined calibration is a Pose2Sim .toml file",
            a.out.display()
        )));
    }
    let mut takes = vec![a.take.open_inputs()?];
    for d in &a.also {
        takes.push(ehm_gpu::pipeline::open_take_as(d, false, a.take.sync)?);
    }
    let sources: Vec<rig::Source> = takes
        .iter()
        .map(|t| rig::Source {
            take: t,
            tri: a.tri.options_with(&a.tri.preset(t)),
        })
        .collect();
    let opts = RigOptions {
        rounds: a.rounds,
        huber_px: a.pose_huber_px,
        ..RigOptions::default()
    };
    let r = rig::refine(&sources, &opts)?;
    let take_names: Vec<&str> = takes.iter().map(|t| t.name.as_str()).collect();
    let names = take_names.join(", ");
    let frames: usize = takes.iter().map(|t| t.frames).sum();
    println!(
        "refined {} cameras of {names} from their keypoints ({frames} frames, {} rounds): median reprojection of the confident observations of the points triangulated, px",
        r.cameras.len(),
        r.rounds
    );
    println!(
        "  {:<14} {:>12} {:>8} {:>8} {:>12} {:>12}",
        "view", "observations", "before", "after", "rotation", "centre"
    );
    for v in &r.views {
        println!(
            "  {:<14} {:>12} {:>8.2} {:>8.2} {:>10.3} deg {:>9.1} mm",
            v.view, v.observations, v.before_px, v.after_px, v.rotation_deg, v.center_mm
        );
    }
    println!(
        "  {:<14} {:>12} {:>8.2} {:>8.2}",
        "overall",
        r.views.iter().map(|v| v.observations).sum::<usize>(),
        r.overall_before_px,
        r.overall_after_px
    );
    let header = format!(
        "Camera poses refined by ehm-gpu {} refine-cameras from the keypoints of {names} ({frames} frames);\nintrinsics and distortion as calibrated. Median reprojection {:.2} -> {:.2} px.",
        env!("CARGO_PKG_VERSION"),
        r.overall_before_px,
        r.overall_after_px
    );
    pose2sim_calib::write(&a.out, &r.cameras, &header)?;
    if let Some(j) = &a.json {
        let report = serde_json::json!({
            "takes": take_names,
            "frames": frames,
            "rounds": r.rounds,
            "views": r.views,
            "overall": {"before_px": r.overall_before_px, "after_px": r.overall_after_px},
        });
        write_json(j, &report, true)?;
    }
    println!("wrote {}", a.out.display());
    Ok(())
}
