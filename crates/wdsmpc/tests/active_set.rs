//! wdsmpc's active-set QP solvers (the primal method and the dual one) against exact
//! hand-solved QPs, against Clarabel (the reference backend) on random SQP subproblems of every
//! strategy, from feasible points and from points that violate hard rows, and in closed loop
//! against the dense interior-point method.

mod common;

use proptest::prelude::*;
use wdsmpc::linalg::Mat;
use wdsmpc::ocp::{Convexification, GroupMember, OcpStructure, RowGroup, RowGroups};
use wdsmpc::solver::active_set::ActiveSetQp;
use wdsmpc::solver::dense_ipm::DenseIpm;
use wdsmpc::solver::dual_active_set::{DualActiveSet, DualFailure};
use wdsmpc::solver::qp::{ClarabelQp, Constraints, QpOutcome, QpSolver, QpStatus};
use wdsmpc::solver::{QpBackend, QpFormulation, QpSettings};
use wdsmpc::{Problem, Strategy};

/// The rows of [`hand_qp`].
fn hand_qp_rows() -> RowGroups {
    RowGroups {
        n_rows: 3,
        groups: vec![
            RowGroup {
                a: vec![(0, 1.0)],
                members: vec![GroupMember {
                    row: 0,
                    sign: 1.0,
                    slack: None,
                }],
            },
            RowGroup {
                a: vec![(0, 1.0), (1, 1.0)],
                members: vec![GroupMember {
                    row: 1,
                    sign: 1.0,
                    slack: Some(0),
                }],
            },
        ],
        slack_bounds: vec![(2, 0)],
    }
}

/// The active-set solver of the rows of [`hand_qp_rows`] (in `z₁, z₂, ξ`).
fn hand_qp_solver() -> ActiveSetQp {
    let constraints = Constraints::from_rows(
        3,
        &[
            vec![(0, 1.0)],
            vec![(0, 1.0), (1, 1.0), (2, -1.0)],
            vec![(2, -1.0)],
        ],
    );
    ActiveSetQp::new(2, 1, hand_qp_rows(), constraints, QpSettings::default()).unwrap()
}

/// `min ½‖z‖² − 2 z₁ − 2 z₂ + ξ² + ξ` s.t. `z₁ ≤ 0.5`, `z₁ + z₂ − ξ ≤ 1`, `ξ ≥ 0`, in the step
/// form at the point `(z₁, z₂, ξ) = (z1_now, 0, 0)`. By hand: `z = (0.5, 2/3)`, `ξ = 1/6` (the
/// band is exceeded), multipliers `(1/6, 4/3, 0)`: stationarity in `z₂` gives
/// `z₂ − 2 + y₁ = 0` with `y₁ = 2ξ + 1`, and `ξ = z₁ + z₂ − 1`.
fn hand_qp(z1_now: f64) -> (ActiveSetQp, Mat, Vec<f64>, Vec<f64>, Vec<f64>) {
    let solver = hand_qp_solver();
    let h = Mat::identity(2);
    let h_diag = vec![2.0];
    // Gradient at the point and b − A·point.
    let q = vec![z1_now - 2.0, -2.0, 1.0];
    let b = vec![0.5 - z1_now, 1.0 - z1_now, 0.0];
    (solver, h, h_diag, q, b)
}

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() < 1e-12, "{what}[{i}]: {g} against {w}");
    }
}

#[test]
fn the_hand_solved_qp_from_a_feasible_point() {
    let (solver, h, h_diag, q, b) = hand_qp(0.0);
    let (out, elastic) = solver.solve_active_set(&h, &h_diag, &q, &b).unwrap();
    assert!(!elastic);
    assert_close("x", &out.x, &[0.5, 2.0 / 3.0, 1.0 / 6.0]);
    assert_close("y", &out.y, &[1.0 / 6.0, 4.0 / 3.0, 0.0]);
}

#[test]
fn the_hand_solved_qp_from_a_point_violating_a_hard_row() {
    // At z₁ = 1 the row z₁ ≤ 0.5 is violated: the method starts with it elastic.
    let (solver, h, h_diag, q, b) = hand_qp(1.0);
    let (out, elastic) = solver.solve_active_set(&h, &h_diag, &q, &b).unwrap();
    assert!(elastic);
    assert_close("x", &out.x, &[-0.5, 2.0 / 3.0, 1.0 / 6.0]);
    assert_close("y", &out.y, &[1.0 / 6.0, 4.0 / 3.0, 0.0]);
}

/// The rows of [`hand_qp`] with `min ½‖z‖² − z₁ − 0.8 z₂ + ξ² + ξ`, from the point
/// `(z₁, z₂, ξ) = (0, 1.5, 0)`, where the band `z₁ + z₂ ≤ 1` is exceeded (the slack starts
/// `On`). By hand the optimum is at the kink: `z = (0.5, 0.5)`, `ξ = 0`, with multipliers
/// `(0.2, 0.3, 0.7)`: `z₂ − 0.8 + y₁ = 0`, `z₁ − 1 + y₀ + y₁ = 0`, and `y₁ + y₂ = 1` (the
/// slack's slope at zero) with `y₁` inside `[0, 1]`. The method reaches the kink from `On`
/// and keeps the penalty's curvature there, so the band row's multiplier is read through the
/// penalty's slope on it.
#[test]
fn a_slack_that_ends_at_its_kink_from_on() {
    let solver = hand_qp_solver();
    let (h, h_diag) = (Mat::identity(2), vec![2.0]);
    let q = vec![0.0 - 1.0, 1.5 - 0.8, 1.0];
    let b = vec![0.5, 1.0 - 1.5, 0.0];
    let (out, elastic) = solver.solve_active_set(&h, &h_diag, &q, &b).unwrap();
    assert!(!elastic);
    assert_close("x", &out.x, &[0.5, -1.0, 0.0]);
    assert_close("y", &out.y, &[0.2, 0.3, 0.7]);
    // Two steps (the slack's bound joins: the kink; then the hard row, reached exactly) and
    // the minimiser there. Read without the penalty's slope, the band row's multiplier would be −0.7: the
    // row would leave and join again (five iterations, the same solution).
    assert_eq!(out.iterations, 3);
}

#[test]
fn the_dual_method_solves_the_hand_qp_from_either_point() {
    // The dual method needs no feasible point: the same solution from both.
    for z1_now in [0.0, 1.0] {
        let (_, h, h_diag, q, b) = hand_qp(z1_now);
        let rows = hand_qp_rows();
        let mut dual = DualActiveSet::new(2, 1, &rows).unwrap();
        let out = dual
            .solve(&wdsmpc::linalg::cholesky(&h).unwrap(), &h_diag, &q, &b)
            .unwrap();
        assert_close("x", &out.x, &[0.5 - z1_now, 2.0 / 3.0, 1.0 / 6.0]);
        assert_close("y", &out.y, &[1.0 / 6.0, 4.0 / 3.0, 0.0]);
    }
}

#[test]
fn the_dual_method_reports_an_infeasible_qp() {
    // z₁ ≤ 0.5 and −z₁ ≤ −1: the second row cannot join once the first holds, and the first
    // cannot leave (its multiplier would turn negative).
    let rows = two_conflicting_rows();
    let mut dual = DualActiveSet::new(1, 0, &rows).unwrap();
    let l = Mat::identity(1);
    assert_eq!(
        dual.solve(&l, &[], &[0.0], &[0.5, -1.0]).unwrap_err(),
        DualFailure::Infeasible
    );
    // Without the conflict (−z₁ ≤ −0.25), the solution z₁ = 0.25 with multiplier 0.25 on it.
    let out = dual.solve(&l, &[], &[0.0], &[0.5, -0.25]).unwrap();
    assert_close("x", &out.x, &[0.25]);
    assert_close("y", &out.y, &[0.0, 0.25]);
    // A slack Hessian that is not positive: refused.
    let rows = hand_qp_rows();
    let mut dual = DualActiveSet::new(2, 1, &rows).unwrap();
    let (_, h, _, q, b) = hand_qp(0.0);
    assert_eq!(
        dual.solve(&wdsmpc::linalg::cholesky(&h).unwrap(), &[0.0], &q, &b)
            .unwrap_err(),
        DualFailure::NotPositiveDefinite
    );
}

#[test]
fn a_given_factor_of_the_hessian_serves_the_next_solve_only() {
    // The hand QP with a smaller linear term: its minimiser z = (0.2, 0.2) leaves every row
    // inactive, so the solution is −K⁻¹ q with the first K factored.
    let (mut solver, h, h_diag, _, b) = hand_qp(0.0);
    let q = vec![-0.2, -0.2, 1.0];
    let own = solver.solve(&h, &h_diag, &q, &b);
    assert_close("own factor", &own.x, &[0.2, 0.2, 0.0]);
    // The factor of H itself: the same solution, to the bit.
    solver.hessian_factor(&wdsmpc::linalg::cholesky(&h).unwrap());
    let given = solver.solve(&h, &h_diag, &q, &b);
    assert_eq!(given.x, own.x);
    assert_eq!(given.y, own.y);
    // A factor of 4 H is taken as given (the caller vouches for it), and for one solve only.
    solver.hessian_factor(&Mat::from_rows(&[vec![2.0, 0.0], vec![0.0, 2.0]]));
    assert_close(
        "factor of 4 H",
        &solver.solve(&h, &h_diag, &q, &b).x,
        &[0.05, 0.05, 0.0],
    );
    assert_eq!(solver.solve(&h, &h_diag, &q, &b).x, own.x);
}

/// `z₁ ≤ b₀` and `−z₁ ≤ b₁`, one group.
fn two_conflicting_rows() -> RowGroups {
    RowGroups {
        n_rows: 2,
        groups: vec![RowGroup {
            a: vec![(0, 1.0)],
            members: vec![
                GroupMember {
                    row: 0,
                    sign: 1.0,
                    slack: None,
                },
                GroupMember {
                    row: 1,
                    sign: -1.0,
                    slack: None,
                },
            ],
        }],
        slack_bounds: vec![],
    }
}

#[test]
fn an_infeasible_qp_is_handed_to_the_interior_point_method() {
    // z₁ ≤ 0.5 and −z₁ ≤ −1 together: no solution; the elastic row stays violated.
    let rows = two_conflicting_rows();
    let constraints = Constraints::from_rows(1, &[vec![(0, 1.0)], vec![(0, -1.0)]]);
    let mut solver = ActiveSetQp::new(1, 0, rows, constraints, QpSettings::default()).unwrap();
    let h = Mat::identity(1);
    assert!(solver
        .solve_active_set(&h, &[], &[0.0], &[0.5, -1.0])
        .is_err());
    let out = solver.solve(&h, &[], &[0.0], &[0.5, -1.0]);
    assert!(!out.status.is_solved(), "{:?}", out.status);
    assert_eq!(solver.stats().handed_over, 1);
}

/// Checks the active-set solution of the step-form QP against its KKT conditions and against
/// Clarabel's solution.
fn check_against_clarabel(
    s: &OcpStructure,
    qp_data: &(Mat, Vec<f64>, Vec<f64>, Vec<f64>),
    ours: &QpOutcome,
) -> Result<(), TestCaseError> {
    let (h, h_diag, q, b) = qp_data;
    let settings = QpSettings {
        tolerance: 1e-10,
        ..QpSettings::default()
    };
    let mut clarabel = ClarabelQp::new(s.n_z, s.n_w, s.constraints.clone(), settings);
    let reference = clarabel.solve(h, h_diag, q, b);
    prop_assert!(reference.status.is_solved(), "{:?}", reference.status);
    let qp = common::CondensedQp {
        n_z: s.n_z,
        h,
        h_diag,
        q,
    };
    let aty = s.constraints.tmul(&ours.y);
    let dual_scale = 1.0 + aty.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let residual = s.constraints.residuals(&ours.x, b);
    let violation = residual.iter().fold(0.0f64, |m, v| m.max(*v));
    let complementarity = residual
        .iter()
        .zip(&ours.y)
        .fold(0.0f64, |m, (r, y)| m.max((r * y).abs()));
    let lowest_y = ours.y.iter().fold(0.0f64, |m, v| m.min(*v));
    let worst_row = (0..residual.len()).max_by(|&i, &j| residual[i].total_cmp(&residual[j]));
    prop_assert!(
        violation < 1e-8,
        "violation {violation:e} of row {:?} (multiplier {:?})",
        worst_row.map(|r| s.rows[r]),
        worst_row.map(|r| ours.y[r])
    );
    prop_assert!(lowest_y > -1e-9 * dual_scale, "multiplier {lowest_y:e}");
    prop_assert!(
        qp.stationarity(&ours.x, &aty) < 1e-9 * dual_scale,
        "stationarity {:e}",
        qp.stationarity(&ours.x, &aty)
    );
    prop_assert!(
        complementarity < 1e-9 * dual_scale,
        "complementarity {complementarity:e}"
    );
    // Clarabel stops at its tolerance, above the optimum or slightly outside the feasible set
    // (below it by up to about its tolerance times the multipliers); the active set is exact
    // (its KKT conditions were just checked to 1e-9).
    let (value, reference_value) = (qp.objective(&ours.x), qp.objective(&reference.x));
    let scale = 1.0 + reference_value.abs();
    prop_assert!(
        value <= reference_value + 1e-7 * scale,
        "objectives {value} against Clarabel's {reference_value}"
    );
    if reference.status == QpStatus::Solved {
        prop_assert!(
            reference_value - value < 1e-5 * scale,
            "objectives {value} against Clarabel's {reference_value}"
        );
        prop_assert!(qp.h_distance(&ours.x, &reference.x) < 1e-5 * scale);
    }
    Ok(())
}

fn label(what: &str, e: TestCaseError) -> TestCaseError {
    TestCaseError::fail(format!("{what}: {e}"))
}

proptest! {
    #![proptest_config(common::proptest_config(48))]

    /// From the hold start (which often violates level bounds: the elastic path) and from the
    /// point the first QP leads to (feasible: the method must solve it itself), on random
    /// states of every strategy.
    #[test]
    fn active_set_and_clarabel_solve_the_same_qp(
        strategy_index in 0usize..4,
        hour in 0usize..72,
        fill in proptest::collection::vec(0.0f64..1.0, 2),
        prev in proptest::collection::vec(0.0f64..1.0, 4),
    ) {
        let problem = Problem::reference();
        let strategy = Strategy::ALL[strategy_index];
        let mpc = common::controller(&problem, strategy, |qp| {
            qp.backend = QpBackend::Clarabel;
            qp.formulation = QpFormulation::Condensed;
        });
        let (levels, u_prev) = common::random_state(&problem, &fill, &prev);
        let data = mpc.data_at(&problem.scenario, hour, &levels, &u_prev).unwrap();
        let s = mpc.condensed().expect("condensed formulation");
        let inst = s.instance(data.clone());
        let n_xi = s.n_w - s.n_z;
        let new_solver = || {
            ActiveSetQp::new(s.n_z, n_xi, s.groups.clone(), s.constraints.clone(), QpSettings::default())
                .unwrap()
        };
        let solver = new_solver().with_elastic_limit(usize::MAX);
        let hold = common::hold_start(s, &inst, &data);
        let first = common::step_qp(s, &inst, &hold);
        // The factor the convexification leaves is that of the Hessian it leaves, to the bit.
        let mut convexification = Convexification::default();
        let mut h = Mat::zeros(s.n_z, s.n_z);
        inst.convexified_hessian(s, &hold, 1e-8, true, &mut h, &mut convexification);
        prop_assert_eq!(&h, &first.0);
        if let Some(factor) = convexification.factor() {
            let direct = wdsmpc::linalg::cholesky(&h).expect("convex QP");
            for i in 0..s.n_z {
                prop_assert_eq!(&factor.row(i)[..=i], &direct.row(i)[..=i]);
            }
        }
        // Unlimited elastic rows: when the method solves the QP its solution must be right;
        // it may hand over (iteration limit on long degenerate walks, or a penalty too small).
        if let Ok((out, _)) = solver.solve_active_set(&first.0, &first.1, &first.2, &first.3) {
            check_against_clarabel(s, &first, &out).map_err(|e| label("elastic", e))?;
        }
        // As the SQP uses it (elastic limit and interior-point fallback): always right.
        let mut production = new_solver();
        let out = production.solve(&first.0, &first.1, &first.2, &first.3);
        if !out.status.is_solved() {
            // The hold start can make the QP infeasible; then the reference says so too.
            let mut clarabel =
                ClarabelQp::new(s.n_z, s.n_w, s.constraints.clone(), QpSettings::default());
            let reference = clarabel.solve(&first.0, &first.1, &first.2, &first.3);
            prop_assert!(!reference.status.is_solved(), "{:?}", out.status);
            return Ok(());
        }
        check_against_clarabel(s, &first, &out).map_err(|e| label("first QP", e))?;
        // The dual method needs no feasible point: from the hold start itself, always right.
        let mut dual = DualActiveSet::new(s.n_z, n_xi, &s.groups).unwrap();
        let l_first = wdsmpc::linalg::cholesky(&first.0).expect("convex QP");
        let by_dual = dual
            .solve(&l_first, &first.1, &first.2, &first.3)
            .map_err(|e| TestCaseError::fail(format!("dual method: {e:?}")))?;
        check_against_clarabel(s, &first, &by_dual).map_err(|e| label("dual, first QP", e))?;
        // With its Hessian's factor given, as the SQP gives the convexification's: the same
        // solution, to the bit.
        let mut factored = new_solver();
        factored.hessian_factor(&wdsmpc::linalg::cholesky(&first.0).expect("convex QP"));
        let again = factored.solve(&first.0, &first.1, &first.2, &first.3);
        prop_assert_eq!(&again.x, &out.x);
        prop_assert_eq!(&again.y, &out.y);
        let mut ipm = DenseIpm::new(
            s.n_z, n_xi, s.groups.clone(), s.constraints.clone(), QpSettings::default(),
        )
        .unwrap();
        let step = ipm.solve(&first.0, &first.1, &first.2, &first.3);
        // Given a feasible point (the IPM's solution, as another start's point would be), the
        // method starts there however far the hold start is from feasible.
        let mut hinted = new_solver();
        let out = hinted.solve_near(&first.0, &first.1, &first.2, &first.3, Some(&step.x));
        prop_assert_eq!(hinted.stats().far_from_feasible, 0);
        prop_assert_eq!(hinted.stats().handed_over, 0);
        check_against_clarabel(s, &first, &out).map_err(|e| label("hinted first QP", e))?;
        let mut w = hold.clone();
        wdsmpc::linalg::axpy(1.0, &step.x, &mut w);
        let second = common::step_qp(s, &inst, &w);
        let (out, elastic) = solver
            .solve_active_set(&second.0, &second.1, &second.2, &second.3)
            .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
        prop_assert!(!elastic, "the point a QP led to is feasible");
        check_against_clarabel(s, &second, &out).map_err(|e| label("second QP", e))?;
        let l_second = wdsmpc::linalg::cholesky(&second.0).expect("convex QP");
        let by_dual = dual
            .solve(&l_second, &second.1, &second.2, &second.3)
            .map_err(|e| TestCaseError::fail(format!("dual method: {e:?}")))?;
        check_against_clarabel(s, &second, &by_dual).map_err(|e| label("dual, second QP", e))?;
    }
}

#[test]
fn a_closed_loop_costs_the_same_with_the_active_set_and_the_interior_point_method() {
    let problem = Problem::reference();
    for strategy in Strategy::ALL {
        let costs: Vec<f64> = [QpBackend::Dense, QpBackend::ActiveSet]
            .into_iter()
            .map(|backend| {
                let mpc = common::controller(&problem, strategy, |qp| {
                    qp.backend = backend;
                    qp.formulation = QpFormulation::Condensed;
                });
                common::closed_loop_cost(&problem, mpc, 24)
            })
            .collect();
        let rel = (costs[0] - costs[1]).abs() / costs[0].abs();
        assert!(rel < 1e-6, "{strategy}: {costs:?}");
    }
}
