//! Stage 3: whole-take SMPL-H fitting by Levenberg-Marquardt on analytic Jacobians.
//!
//! The unknowns ([`layout`]) are every frame's translation and 52 joint rotations and one shape per
//! take. The terms ([`system`]): 2D reprojection of the 67 keypoints in every view through the real
//! camera model (confidence-squared weights, Geman-McClure as IRLS weights), 3D distance to the
//! triangulated points, the wearer's head following the Aria track, temporal smoothness of the
//! parameters between neighbouring frames, pose-magnitude and joint-limit priors, an optional
//! Gaussian pose prior and a shape prior. Only smoothness couples frames and only the betas couple
//! all frames, so the normal equations are block-tridiagonal with a 16-wide border.

pub mod init;
pub mod kinematics;
pub mod layout;
pub mod options;
pub mod pcg;
pub mod points;
pub mod problem;
pub mod solver;
pub mod system;

pub use options::{FitOptions, PointSet, Stage, StageScope, Terms};
pub use pcg::{PcgOptions, PcgStats, Preconditioner};
pub use problem::{FitData, FitProblem, FitState, PosePrior};
pub use solver::{FitEngine, StageLog};

use crate::backend::Backend;
use crate::error::Result;
use crate::model::{Motion, SmplhModel};
use crate::progress::Progress;

/// The outcome of a fit.
#[derive(Clone, Debug)]
pub struct FitResult {
    /// The fitted motion (one shape for the take).
    pub motion: Motion,
    /// Per stage: iterations and costs.
    pub stages: Vec<StageLog>,
}

/// Fits `data` on `backend`: initialisation from the triangulated points, then the stages.
pub fn fit(
    backend: &dyn Backend,
    model: &SmplhModel,
    data: &FitData,
    opts: &FitOptions,
    prior: Option<PosePrior>,
    progress: &Progress,
) -> Result<FitResult> {
    let trace = std::env::var_os("EHM_FIT_TRACE").is_some();
    let t0 = std::time::Instant::now();
    let problem = FitProblem::new(model, data, opts, prior)?;
    let t1 = std::time::Instant::now();
    let start = init::initial_state(&problem)?;
    let t2 = std::time::Instant::now();
    let mut engine = backend.fit_engine(&problem, start)?;
    let stages = solver::run(engine.as_mut(), opts, progress)?;
    if trace {
        eprintln!(
            "fit: problem {:.3}s, init {:.3}s, solver {:.3}s",
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            t2.elapsed().as_secs_f64()
        );
    }
    let motion = engine.state()?.to_motion();
    Ok(FitResult { motion, stages })
}
