//! The ending of a solve and its solution.

use crate::ocp::{KktResiduals, ObjectiveParts};

use super::info::SqpInfo;
use super::settings::StartPoint;

/// How an SQP solve ended. An outcome, not an error: every status comes with the last iterate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SqpStatus {
    /// The scaled KKT residual fell below the tolerance.
    Converged,
    /// The iteration limit was reached first; the iterate may still be feasible.
    MaxIterations,
    /// No step length gave sufficient decrease of the merit function.
    LineSearchFailed,
    /// A QP subproblem was infeasible (the constraints admit no point).
    Infeasible,
    /// A QP subproblem failed numerically.
    QpFailed,
}

impl SqpStatus {
    pub fn name(self) -> &'static str {
        match self {
            SqpStatus::Converged => "converged",
            SqpStatus::MaxIterations => "max_iterations",
            SqpStatus::LineSearchFailed => "line_search_failed",
            SqpStatus::Infeasible => "infeasible",
            SqpStatus::QpFailed => "qp_failed",
        }
    }
}

/// The result of a solve: the decision vector `w`, the multipliers `y` of `A w ≤ b`, and how
/// good they are.
#[derive(Clone, Debug)]
pub struct SqpResult {
    pub status: SqpStatus,
    pub w: Vec<f64>,
    pub y: Vec<f64>,
    pub objective: f64,
    pub parts: ObjectiveParts,
    pub kkt: KktResiduals,
    /// Largest constraint violation `max(A w − b)₊`.
    pub violation: f64,
    /// The start the kept result came from.
    pub start: StartPoint,
    pub info: SqpInfo,
}
