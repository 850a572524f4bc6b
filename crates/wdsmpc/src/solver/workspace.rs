//! What is allocated once per problem structure and reused at every SQP iteration and MPC step.

use super::qp::{ClarabelQp, QpSolver};
use super::settings::{QpBackend, SqpSettings};
use crate::linalg::Mat;
use crate::ocp::OcpStructure;

pub struct SqpWorkspace {
    pub qp: Box<dyn QpSolver>,
    /// The dense block of the QP Hessian.
    pub h_dense: Mat,
}

impl SqpWorkspace {
    pub fn new(structure: &OcpStructure, settings: &SqpSettings) -> Self {
        let qp: Box<dyn QpSolver> = match settings.qp.backend {
            QpBackend::Clarabel => Box::new(ClarabelQp::new(
                structure.n_z,
                structure.n_w,
                structure.constraints.clone(),
                settings.qp.clone(),
            )),
        };
        SqpWorkspace {
            qp,
            h_dense: Mat::zeros(structure.n_z, structure.n_z),
        }
    }
}
