//! The SQP method for the OCP and its QP backend.
//!
//! One file per piece, as in Clarabel's solver layout: [`settings`], [`workspace`] (what is
//! allocated once per problem structure and reused), [`info`] (what a solve reports),
//! [`result`] (status and solution), [`sqp`] (the iteration itself) and [`qp`] (the subproblem
//! and the Clarabel backend).

pub mod active_set;
pub mod dense_ipm;
pub mod dual_active_set;
pub mod info;
pub mod interior_point;
pub mod ldl;
pub mod ordering;
pub mod qp;
pub mod result;
pub mod settings;
pub mod sparse_kkt;
pub mod sqp;
pub mod working_set;
pub mod workspace;

pub use info::{SqpInfo, StartReport};
pub use result::{SqpResult, SqpStatus};
pub use settings::{
    KktForm, NlpMethod, QpBackend, QpFormulation, QpSettings, SqpSettings, StartPoint, Switch,
    WorkingSetReuse,
};
pub use sqp::{solve, solve_from, CondensedSqp, SqpProblem};
pub use workspace::SqpWorkspace;
