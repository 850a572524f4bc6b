//! wdsmpc's own dense interior-point QP solver against Clarabel, the reference backend: on
//! random QPs of every strategy they reach the same optimal value, solutions within the
//! optimality gap of each other, valid multipliers; and a closed loop gives the same cost.

mod common;

use proptest::prelude::*;
use wdsmpc::linalg::Mat;
use wdsmpc::mpc::Mpc;
use wdsmpc::ocp::{OcpInstance, OcpStructure};
use wdsmpc::solver::dense_ipm::DenseIpm;
use wdsmpc::solver::qp::{ClarabelQp, QpSolver, QpStatus};
use wdsmpc::solver::{QpBackend, QpFormulation, QpSettings};
use wdsmpc::{Problem, Strategy};

fn controller(problem: &Problem, strategy: Strategy, backend: QpBackend) -> Mpc {
    common::controller(problem, strategy, |qp| {
        qp.backend = backend;
        qp.formulation = QpFormulation::Condensed;
    })
}

/// Measures of one QP solved by both backends, on the condensed QP.
struct Comparison {
    objective: [f64; 2],
    h_distance: f64,
    stationarity: [f64; 2],
    violation: [f64; 2],
    /// `max_i |y_i (b − A x)_i|`, scaled by `1 + ‖Aᵀy‖∞`, and `min y`.
    complementarity: [f64; 2],
    /// `1 + ‖Aᵀy‖∞` of the dense IPM's multipliers: the scale its duality gap is judged on.
    dual_scale: f64,
    /// Whether Clarabel reached its full accuracy (`Solved`, not `AlmostSolved`).
    reference_exact: bool,
}

fn compare(s: &OcpStructure, inst: &OcpInstance, w: &[f64], q_scale: f64) -> Comparison {
    let mut h = Mat::zeros(s.n_z, s.n_z);
    let h_diag = inst.convexified_hessian(s, w, 1e-8, true, &mut h, &mut Default::default());
    let q: Vec<f64> = inst.gradient(s, w).iter().map(|g| q_scale * g).collect();
    let settings = QpSettings {
        tolerance: 1e-10,
        ..QpSettings::default()
    };
    let mut clarabel = ClarabelQp::new(s.n_z, s.n_w, s.constraints.clone(), settings.clone());
    let mut dense = DenseIpm::new(
        s.n_z,
        s.n_w - s.n_z,
        s.groups.clone(),
        s.constraints.clone(),
        settings,
    )
    .unwrap();
    let a = clarabel.solve(&h, &h_diag, &q, &inst.b);
    let b = dense.solve(&h, &h_diag, &q, &inst.b);
    assert!(a.status.is_solved(), "clarabel: {:?}", a.status);
    assert!(b.status.is_solved(), "dense: {:?}", b.status);
    assert!(
        !b.rescued,
        "the dense IPM itself solved it (no rescue by Clarabel)"
    );
    let qp = common::CondensedQp {
        n_z: s.n_z,
        h: &h,
        h_diag: &h_diag,
        q: &q,
    };
    let stationarity = |x: &[f64], y: &[f64]| {
        let aty = s.constraints.tmul(y);
        let scale = 1.0 + aty.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        qp.stationarity(x, &aty) / scale
    };
    let complementarity = |x: &[f64], y: &[f64]| {
        let ax = s.constraints.mul(x);
        let aty = s.constraints.tmul(y);
        let scale = 1.0 + aty.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = (0..ax.len()).fold(0.0f64, |m, i| {
            m.max((y[i] * (inst.b[i] - ax[i])).abs()).max(-y[i])
        });
        worst / scale
    };
    let dual_scale = 1.0
        + s.constraints
            .tmul(&b.y)
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
    Comparison {
        reference_exact: a.status == QpStatus::Solved,
        dual_scale,
        complementarity: [complementarity(&a.x, &a.y), complementarity(&b.x, &b.y)],
        objective: [qp.objective(&a.x), qp.objective(&b.x)],
        h_distance: qp.h_distance(&a.x, &b.x),
        stationarity: [stationarity(&a.x, &a.y), stationarity(&b.x, &b.y)],
        violation: [inst.violation(s, &a.x), inst.violation(s, &b.x)],
    }
}

/// The row groups reproduce `A`: `A w` by groups (what the condensed SQP uses) is the
/// column-wise product to the last bit (`==`, so a zero's sign aside), at points with every
/// kind of entry nonzero; and `Aᵀ y` row by row over the rows with a multiplier is the
/// column-wise `Aᵀ y` to the last bit.
#[test]
fn row_groups_reproduce_the_constraint_matrix() {
    let problem = Problem::reference();
    for strategy in Strategy::ALL {
        let mpc = controller(&problem, strategy, QpBackend::Clarabel);
        let s = mpc.condensed().expect("condensed formulation");
        assert_eq!(s.groups.n_rows, s.constraints.n_rows());
        for scale in [10.0, 1e-3] {
            let x: Vec<f64> = (0..s.n_w)
                .map(|i| (i as f64 * 0.37).sin() * scale)
                .collect();
            let direct = s.constraints.mul(&x);
            let by_groups = s.row_values(&x);
            for (r, (a, b)) in direct.iter().zip(&by_groups).enumerate() {
                assert!(a == b, "{strategy} row {r}: {a:e} vs {b:e}");
            }
            // Multipliers on every third row, as on a working set.
            let y: Vec<f64> = (0..s.constraints.n_rows())
                .map(|r| {
                    if r % 3 == 0 {
                        (r as f64 * 0.71).cos().abs() * scale
                    } else {
                        0.0
                    }
                })
                .collect();
            let direct = s.constraints.tmul(&y);
            let by_rows = s.transposed_rows_times(&y);
            assert_eq!(direct.len(), by_rows.len());
            for (c, (a, b)) in direct.iter().zip(&by_rows).enumerate() {
                assert!(a == b, "{strategy} column {c}: {a:e} vs {b:e}");
            }
        }
    }
}

/// Each row's counterpart one step later bounds the same actuator or tank one step later (the
/// last step's rows stand for themselves), and a slack's bound row that of the same slack one
/// step later: what a solve's first QP takes from the last solve's working set.
#[test]
fn rows_one_step_later_bound_the_same_thing_a_step_later() {
    use wdsmpc::ocp::RowKind::*;
    let problem = Problem::reference();
    for strategy in Strategy::ALL {
        let mpc = controller(&problem, strategy, QpBackend::Clarabel);
        let s = mpc.condensed().expect("condensed formulation");
        let later = s.rows_one_step_later();
        assert_eq!(later.len(), s.rows.len());
        for (side, step, tank) in (0..2)
            .flat_map(|a| (0..s.horizon).flat_map(move |j| (0..s.n_tanks).map(move |t| (a, j, t))))
        {
            assert_eq!(
                s.slack_of_index(s.slack_index(side, step, tank)),
                (side, step, tank)
            );
        }
        let next = |j: usize| (j + 1).min(s.horizon - 1);
        for (r, kind) in s.rows.iter().enumerate() {
            let r2 = later[r].unwrap_or_else(|| panic!("{strategy}: row {r} ({kind:?}) has none"));
            let mut want = *kind;
            match &mut want {
                InputUpper { step, .. }
                | InputLower { step, .. }
                | LevelUpper { step, .. }
                | LevelLower { step, .. }
                | BandUpper { step, .. }
                | BandLower { step, .. } => *step = next(*step),
                SlackNonNegative { index } => {
                    let (side, step, tank) = s.slack_of_index(*index);
                    *index = s.slack_index(side, next(step), tank);
                }
            }
            assert_eq!(s.rows[r2], want, "{strategy}: row {r} ({kind:?})");
        }
    }
}

proptest! {
    #![proptest_config(common::proptest_config(48))]

    #[test]
    fn dense_ipm_and_clarabel_solve_the_same_qp(
        strategy_index in 0usize..4,
        hour in 0usize..72,
        fill in proptest::collection::vec(0.0f64..1.0, 2),
        prev in proptest::collection::vec(0.0f64..1.0, 4),
        q_scale in 0.1f64..10.0,
    ) {
        let problem = Problem::reference();
        let strategy = Strategy::ALL[strategy_index];
        let mpc = controller(&problem, strategy, QpBackend::Clarabel);
        let (levels, u_prev) = common::random_state(&problem, &fill, &prev);
        let data = mpc.data_at(&problem.scenario, hour, &levels, &u_prev).unwrap();
        let s = mpc.condensed().expect("condensed formulation");
        let inst = s.instance(data.clone());
        let w = common::hold_start(s, &inst, &data);
        let r = compare(s, &inst, &w, q_scale);
        let scale = 1.0 + r.objective[0].abs();
        // Clarabel stops at its own scaled tolerance (1e-10) and was seen up to 1.2e-6
        // relative above the optimum on these QPs (the gradient as linear term puts the
        // solution far from the start); the dense IPM lands on it. So: they agree to 1e-5
        // relative in value and in the Hessian norm (for a convex QP, ½‖x − x*‖²_H ≤
        // f(x) − f(x*)), the dense IPM is never worse than Clarabel beyond its own gap bound,
        // and each meets the QP's KKT conditions to 1e-7.
        let (reference, ours) = (r.objective[0], r.objective[1]);
        // The dense IPM stops at a duality gap of 1e-10 · (1 + ‖Aᵀy‖∞), which bounds how far
        // above the optimum its value can be; allow ten times that.
        prop_assert!(
            ours <= reference + 1e-7 * scale + 1e-9 * r.dual_scale,
            "objectives {:?} (dual scale {:e})", r.objective, r.dual_scale
        );
        // When Clarabel reports reduced accuracy (AlmostSolved; seen 1.5e-5 relative above the
        // optimum) its value is only an upper bound, checked just above.
        if r.reference_exact {
            prop_assert!((reference - ours).abs() < 1e-5 * scale, "objectives {:?}", r.objective);
            prop_assert!(r.h_distance < 1e-5 * scale, "H-distance {:e}", r.h_distance);
        }
        // The KKT conditions: always for the dense IPM, for Clarabel when it says Solved.
        let checked = if r.reference_exact { 0..2 } else { 1..2 };
        for backend in checked {
            prop_assert!(r.complementarity[backend] < 1e-7, "complementarity {:?}", r.complementarity);
            prop_assert!(r.stationarity[backend] < 1e-7, "stationarity {:?}", r.stationarity);
            prop_assert!(r.violation[backend] < 1e-7, "violation {:?}", r.violation);
        }
    }
}

#[test]
fn a_closed_loop_costs_the_same_with_either_backend() {
    let problem = Problem::reference();
    for strategy in [Strategy::Ib, Strategy::Idib] {
        let costs: Vec<f64> = [QpBackend::Clarabel, QpBackend::Dense]
            .into_iter()
            .map(|backend| {
                common::closed_loop_cost(&problem, controller(&problem, strategy, backend), 24)
            })
            .collect();
        let rel = (costs[0] - costs[1]).abs() / costs[0].abs();
        assert!(rel < 1e-6, "{strategy}: {costs:?}");
    }
}
