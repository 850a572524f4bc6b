//! What a solve reports besides its solution.

use super::result::SqpStatus;
use super::settings::StartPoint;

/// The outcome of the SQP from one starting point.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StartReport {
    pub start: StartPoint,
    /// `"sqp"` or `"interior-point"`.
    pub method: &'static str,
    pub status: SqpStatus,
    pub objective: f64,
    pub iterations: usize,
    pub kkt_residual: f64,
}

/// Counters of a (multi-start) solve.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SqpInfo {
    /// SQP iterations summed over all starts.
    pub iterations: usize,
    /// QP iterations (interior-point or active-set) summed over all SQP iterations.
    pub qp_iterations: usize,
    /// QPs the chosen backend failed on and a second one solved.
    pub qp_rescues: usize,
    /// Starts the interior-point method did not converge from, solved again by the SQP.
    pub sqp_fallbacks: usize,
    /// Starts the interior-point method went on with past `interior_point_max_iterations`
    /// (when no start converged within them).
    pub interior_point_continuations: usize,
    /// Wall time of the whole solve [s].
    pub solve_time_s: f64,
    pub starts: Vec<StartReport>,
    /// Why the solve failed, when it did.
    pub message: Option<String>,
}
