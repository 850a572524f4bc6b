//! The lifted QP (levels as variables, sparse KKT) and the condensed QP (levels as dense rows in
//! the inputs) are two forms of one problem: on random instances they give the same QP solution
//! and multipliers, and the SQP converges to the same plan with either.

mod common;

use proptest::prelude::*;
use wdsmpc::linalg::{self, Mat};
use wdsmpc::mpc::Mpc;
use wdsmpc::ocp::{OcpInstance, OcpStructure};
use wdsmpc::solver::dense_ipm::DenseIpm;
use wdsmpc::solver::qp::{ClarabelQp, QpSolver, QpStatus};
use wdsmpc::solver::{QpFormulation, QpSettings};
use wdsmpc::{Problem, Strategy};

/// A controller with the QP `formulation`, and the OCP data of a random state at `hour`.
fn controller_at(
    problem: &Problem,
    strategy: Strategy,
    formulation: QpFormulation,
    hour: usize,
    fill: &[f64],
    prev: &[f64],
) -> (Mpc, wdsmpc::ocp::OcpData) {
    let mpc = common::controller(problem, strategy, |qp| qp.formulation = formulation);
    let (levels, u_prev) = common::random_state(problem, fill, prev);
    let data = mpc
        .data_at(&problem.scenario, hour, &levels, &u_prev)
        .unwrap();
    (mpc, data)
}

/// What the two forms of one QP returned, measured on the condensed form.
struct Agreement {
    /// QP objective of each solution.
    objective: [f64; 2],
    /// `½ (x_c − x_l)ᵀ H (x_c − x_l)`: for a convex QP, at most the sum of both objective gaps.
    h_distance: f64,
    /// `‖H x + q + Aᵀy‖∞` of each (x, y), scaled by `1 + ‖q‖∞`.
    stationarity: [f64; 2],
    /// `max(A x − b)₊` of each.
    violation: [f64; 2],
    /// The duality gap `Σ_i |y_i (b − A x)_i|` of each, scaled by `1 + ‖Aᵀy‖∞` (as the dense
    /// interior point judges its own): it bounds how far the objective lies above the optimum.
    complementarity: [f64; 2],
    /// `max(−y)₊` of each, scaled by `1 + ‖q‖∞`.
    dual_violation: [f64; 2],
}

/// The QP of the first SQP iteration from the hold start, in both forms: the condensed Hessian is
/// the lifted one plus the level term `2 w_s GhᵀGh` written out densely.
fn both_qps(s: &OcpStructure, inst: &OcpInstance, w: &[f64]) -> Agreement {
    let mut h_inputs = Mat::zeros(s.n_z, s.n_z);
    let h_diag =
        inst.convexified_hessian(s, w, 1e-8, false, &mut h_inputs, &mut Default::default());
    let mut h_full = h_inputs.clone();
    let gram = s.gh.gram();
    for i in 0..s.n_z {
        for k in 0..s.n_z {
            h_full[(i, k)] += 2.0 * s.weights.safety * gram[(i, k)];
        }
    }
    // The SQP's first QP from `w`, in `w` itself: min ½ xᵀBx + (g − B w)ᵀx (as the SQP hands
    // it to Clarabel). With the bare gradient as linear term instead, the solution lies far
    // away and Clarabel on the lifted form ends at reduced accuracy (AlmostSolved, seen 0.7 %
    // off in value) on some states.
    let g = inst.gradient(s, w);
    let bw = h_full.mul_vec(&w[..s.n_z]);
    let q: Vec<f64> = g
        .iter()
        .enumerate()
        .map(|(i, g)| {
            g - if i < s.n_z {
                bw[i]
            } else {
                h_diag[i - s.n_z] * w[i]
            }
        })
        .collect();
    let settings = QpSettings {
        // Without refinement of its KKT solves, Clarabel on the lifted form was seen up to 2e-5
        // relative above the optimum on these QPs (the gradient as linear term puts the
        // solution far from the start); with refinement at 1e-10 it is within 1.1e-6.
        tolerance: 1e-10,
        iterative_refinement: true,
        ..QpSettings::default()
    };
    // The condensed form is solved by wdsmpc's dense interior point, which reaches a tighter
    // optimum on these QPs than Clarabel on the condensed form (seen 1e-6 relative above it).
    let mut condensed = DenseIpm::new(
        s.n_z,
        s.n_w - s.n_z,
        s.groups.clone(),
        s.constraints.clone(),
        settings.clone(),
    )
    .unwrap();
    let mut lifted = ClarabelQp::lifted(
        s.input_hessian_pattern(),
        s.n_w,
        s.lifted_constraints(),
        settings,
    );
    let a = condensed.solve(&h_full, &h_diag, &q, &inst.b);
    let b = lifted.solve(&h_inputs, &h_diag, &q, &inst.b);
    assert!(a.status.is_solved(), "condensed: {:?}", a.status);
    // Solved, not AlmostSolved (Clarabel's reduced accuracy, which it reports when it cannot
    // reach the tolerance: seen at 1e-12, with the value 0.7 % off).
    assert_eq!(b.status, QpStatus::Solved, "lifted");
    let qp = common::CondensedQp {
        n_z: s.n_z,
        h: &h_full,
        h_diag: &h_diag,
        q: &q,
    };
    let qscale = 1.0 + q.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let stationarity = |x: &[f64], y: &[f64]| qp.stationarity(x, &s.constraints.tmul(y)) / qscale;
    let complementarity = |x: &[f64], y: &[f64]| {
        let ax = s.constraints.mul(x);
        let gap: f64 = (0..ax.len())
            .map(|i| (y[i] * (inst.b[i] - ax[i])).abs())
            .sum();
        gap / (1.0 + linalg::norm_inf(&s.constraints.tmul(y)))
    };
    let dual_violation = |y: &[f64]| y.iter().fold(0.0f64, |m, v| m.max(-v)) / qscale;
    let h_distance = qp.h_distance(&a.x, &b.x);
    Agreement {
        objective: [qp.objective(&a.x), qp.objective(&b.x)],
        h_distance,
        stationarity: [stationarity(&a.x, &a.y), stationarity(&b.x, &b.y)],
        violation: [inst.violation(s, &a.x), inst.violation(s, &b.x)],
        complementarity: [complementarity(&a.x, &a.y), complementarity(&b.x, &b.y)],
        dual_violation: [dual_violation(&a.y), dual_violation(&b.y)],
    }
}

proptest! {
    #![proptest_config(common::proptest_config(32))]

    #[test]
    fn both_forms_of_one_qp_have_the_same_solution(
        strategy_index in 0usize..4,
        hour in 0usize..72,
        fill in proptest::collection::vec(0.0f64..1.0, 2),
        prev in proptest::collection::vec(0.0f64..1.0, 4),
    ) {
        let problem = Problem::reference();
        let strategy = Strategy::ALL[strategy_index];
        let (mpc, data) = controller_at(
            &problem, strategy, QpFormulation::Lifted, hour, &fill, &prev,
        );
        let s = mpc.condensed().expect("condensed formulation");
        let inst = s.instance(data.clone());
        let w = common::hold_start(s, &inst, &data);
        let r = both_qps(s, &inst, &w);
        let scale = 1.0 + r.objective[0].abs();
        // The same optimal value, and solutions within the optimality gap of each other in the
        // Hessian norm (directions of tiny curvature may differ a little in x, not in value).
        // The dense IPM lands on the optimum; Clarabel on the lifted
        // form stops within 1.1e-6 relative of it on the worst instance seen.
        prop_assert!((r.objective[0] - r.objective[1]).abs() < 1e-5 * scale, "objectives {:?}", r.objective);
        prop_assert!(r.h_distance < 1e-5 * scale, "H-distance {:e}", r.h_distance);
        // The duality gap bounds each form's distance to the optimum. The dense IPM stops at a
        // gap of 1e-10 (1 + ‖Aᵀy‖∞) and was seen at most 1e-10 in 400 cases. Clarabel judges
        // its gap in its own scaled problem: seen up to 1.2e-8 here (hour 44, idib, its value
        // 2.4e-9 relative above the dense IPM's), so its bound is 1e-6.
        prop_assert!(r.complementarity[0] < 1e-9, "duality gaps {:?}", r.complementarity);
        prop_assert!(r.complementarity[1] < 1e-6, "duality gaps {:?}", r.complementarity);
        for form in 0..2 {
            prop_assert!(r.dual_violation[form] < 1e-8, "negative multipliers {:?}", r.dual_violation);
        }
        // The lifted multipliers are multipliers of the condensed QP (what the SQP uses).
        for form in 0..2 {
            prop_assert!(r.stationarity[form] < 1e-6, "stationarity {:?}", r.stationarity);
            prop_assert!(r.violation[form] < 1e-7, "violation {:?}", r.violation);
        }
    }
}

/// The pump power is not convex, and the two forms convexify the QP Hessian differently (the
/// lifted one must be positive definite without the level term), so from one start they may
/// reach different local KKT points: one step from a random state was seen at 148.68 (lifted)
/// against 153.16 (condensed). What must not change is the closed loop: the same total cost.
#[test]
fn the_closed_loop_costs_the_same_with_either_form() {
    let problem = Problem::reference();
    let costs: Vec<f64> = [QpFormulation::Condensed, QpFormulation::Lifted]
        .into_iter()
        .map(|formulation| {
            let mpc = common::controller(&problem, Strategy::None, |qp| {
                qp.formulation = formulation;
                qp.backend = wdsmpc::solver::QpBackend::Clarabel;
            });
            common::closed_loop_cost(&problem, mpc, 24)
        })
        .collect();
    let rel = (costs[0] - costs[1]).abs() / costs[0];
    assert!(
        rel < 1e-6,
        "total costs {costs:?} (relative difference {rel:e})"
    );
}
