//! `ehm-gpu info`: adapters, limits and features; or a model or take summary.

use ehm_gpu::backend::gpu::{self, context, AdapterRequest, GpuContext};
use ehm_gpu::model::SmplhModel;
use ehm_gpu::Result;
use std::path::PathBuf;

/// Arguments of `info`.
#[derive(clap::Args)]
pub struct InfoArgs {
    /// Summarise this SMPL-H model.npz instead.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Summarise this take folder (views, frames, coverage, head track, ground truth, warnings)
    /// instead.
    #[arg(long, conflicts_with = "model")]
    take: Option<PathBuf>,
}

pub fn run(a: &InfoArgs) -> Result<()> {
    if let Some(m) = &a.model {
        let model = SmplhModel::load(m)?;
        println!("{}", model_summary(&model));
        return Ok(());
    }
    if let Some(t) = &a.take {
        print!("{}", ehm_gpu::pipeline::open_take(t)?.summary());
        return Ok(());
    }
    adapters()
}

fn model_summary(m: &SmplhModel) -> String {
    let lo = (0..3)
        .map(|c| {
            m.v_template
                .column(c)
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min)
        })
        .collect::<Vec<_>>();
    let hi = (0..3)
        .map(|c| {
            m.v_template
                .column(c)
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .collect::<Vec<_>>();
    format!(
        "model {}\n  vertices {}, faces {}, joints 52 + 21 vertex keypoints, betas {} in file (16 used)\n  rest pose extent x [{:.3}, {:.3}] y [{:.3}, {:.3}] z [{:.3}, {:.3}] m (height {:.3} m)\n  skinning: up to {} joints per vertex; regressor: up to {} vertices per joint",
        m.source,
        m.num_vertices(),
        m.faces.len(),
        m.file_betas,
        lo[0], hi[0], lo[1], hi[1], lo[2], hi[2],
        hi[1] - lo[1],
        m.weights.max_row_len(),
        m.j_regressor.max_row_len(),
    )
}

fn adapters() -> Result<()> {
    let req = AdapterRequest::from_env(true)?;
    let all = context::list_adapters(&req);
    println!("GPU adapters ({}):", all.len());
    for i in &all {
        println!(
            "  - {} [{:?}, {:?}{}] driver {} {}",
            i.name,
            i.backend,
            i.device_type,
            if context::is_software(i) {
                ", software"
            } else {
                ""
            },
            i.driver,
            i.driver_info
        );
    }
    let auto = GpuContext::new(&AdapterRequest::from_env(false)?);
    match &auto {
        Ok(c) => println!("--backend auto: {}", c.describe()),
        Err(e) => println!("--backend auto: cpu ({e})"),
    }
    let chosen = match auto {
        Ok(c) => Some(c),
        Err(_) => GpuContext::new(&req).ok(),
    };
    match chosen {
        Some(c) => {
            println!("--backend gpu: {}", c.describe());
            let l = &c.limits;
            println!("limits:");
            println!(
                "  max_buffer_size                     {}",
                l.max_buffer_size
            );
            println!(
                "  max_storage_buffer_binding_size     {}",
                l.max_storage_buffer_binding_size
            );
            println!(
                "  max_storage_buffers_per_shader_stage {}",
                l.max_storage_buffers_per_shader_stage
            );
            println!(
                "  max_compute_workgroups_per_dimension {}",
                l.max_compute_workgroups_per_dimension
            );
            println!(
                "  max_compute_invocations_per_workgroup {}",
                l.max_compute_invocations_per_workgroup
            );
            println!(
                "  max_compute_workgroup_storage_size  {}",
                l.max_compute_workgroup_storage_size
            );
            println!("features: {:?}", c.device.features());
            println!(
                "skinning chunk: {} frames per dispatch group",
                gpu::skin::chunk_frames(&c, ehm_gpu::model::NUM_VERTICES)
            );
        }
        None => println!("--backend gpu: no adapter"),
    }
    println!("cpu: {} threads", rayon::current_num_threads());
    Ok(())
}
