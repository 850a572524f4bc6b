//! What is allocated once per problem structure and reused at every SQP iteration and MPC step.

use std::cell::RefCell;

use super::active_set::ActiveSetQp;
use super::dense_ipm::DenseIpm;
use super::qp::{ClarabelQp, QpSolver};
use super::settings::{QpBackend, QpFormulation, SqpSettings};
use crate::linalg::Mat;
use crate::ocp::{Convexification, GradientScratch, OcpStructure, PumpPoint};

pub struct SqpWorkspace {
    pub qp: Box<dyn QpSolver + Send>,
    /// The dense block of the QP Hessian.
    pub h_dense: Mat,
    /// Whether the QP is lifted (its level term then lives on the level variables).
    pub lifted: bool,
    /// Whether the backend takes the QP in the step `d` rather than in `w`. Our dense IPM does:
    /// its tolerances then act on the step. Clarabel takes it in `w`: in the step form it was
    /// seen to stop at reduced accuracy near the solution (tight-tolerance convex test).
    pub step_form: bool,
    /// A point (in `w`) meeting the constraints, for the first QP of the next solve when its
    /// starting point is far from feasible (see [`super::qp::QpSolver::solve_near`]): another
    /// start's point. Taken by that QP.
    pub feasible_hint: Option<Vec<f64>>,
    /// The convexification's first guess and storage, kept from one QP to the next.
    pub convexification: Convexification,
    /// The QP's linear term and right-hand side, kept from one QP to the next.
    pub q: Vec<f64>,
    pub b: Vec<f64>,
    /// The gradient's intermediate vectors, likewise.
    pub gradient_scratch: GradientScratch,
    /// The pumps at the last point the objective, gradient or Hessian was evaluated at, for
    /// the next of them at the same point (behind a cell: the objective is evaluated through
    /// a shared reference).
    pub pumps: RefCell<PumpPoint>,
}

impl SqpWorkspace {
    pub fn new(structure: &OcpStructure, settings: &SqpSettings) -> Self {
        let backend = match settings.qp.backend {
            QpBackend::Auto => QpBackend::auto_for(
                structure.n_z,
                structure.constraints.n_rows(),
                settings.qp.formulation,
            ),
            chosen => chosen,
        };
        // `DenseIpm::new` only fails when a slack is not in exactly one group row and one bound
        // row, which `OcpStructure::groups` never holds (tests/qp_backends.rs checks the
        // groups against `A`); Clarabel takes the QP should that ever change.
        let (n_z, n_xi) = (structure.n_z, structure.n_w - structure.n_z);
        let rows = || structure.groups.clone();
        let (constraints, qp) = (structure.constraints.clone(), settings.qp.clone());
        let dense: Option<Box<dyn QpSolver + Send>> = match backend {
            QpBackend::Dense => boxed(DenseIpm::new(n_z, n_xi, rows(), constraints, qp)),
            QpBackend::ActiveSet => boxed(
                ActiveSetQp::new(n_z, n_xi, rows(), constraints, qp)
                    .map(|a| a.with_rows_one_step_later(structure.rows_one_step_later())),
            ),
            _ => None,
        };
        let lifted = settings.qp.formulation != QpFormulation::Condensed && dense.is_none();
        let step_form = dense.is_some();
        let qp: Box<dyn QpSolver + Send> = match dense {
            Some(dense) => dense,
            None if lifted => Box::new(ClarabelQp::lifted(
                structure.input_hessian_pattern(),
                structure.n_w,
                structure.lifted_constraints(),
                settings.qp.clone(),
            )),
            None => Box::new(ClarabelQp::new(
                structure.n_z,
                structure.n_w,
                structure.constraints.clone(),
                settings.qp.clone(),
            )),
        };
        SqpWorkspace {
            qp,
            h_dense: Mat::zeros(structure.n_z, structure.n_z),
            lifted,
            step_form,
            feasible_hint: None,
            convexification: Convexification::default(),
            q: Vec::new(),
            b: Vec::new(),
            gradient_scratch: GradientScratch::default(),
            pumps: RefCell::default(),
        }
    }
}

fn boxed<T: QpSolver + Send + 'static>(
    solver: Result<T, String>,
) -> Option<Box<dyn QpSolver + Send>> {
    solver.ok().map(|s| Box::new(s) as Box<dyn QpSolver + Send>)
}
