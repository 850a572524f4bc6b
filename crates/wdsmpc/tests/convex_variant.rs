//! On a convex variant of the reference problem (linear head, constant efficiency, so the pump
//! power is a convex quadratic) the SQP's answer equals one direct QP solve to 1e-6. The direct
//! QP is built here from scratch in a different formulation: every input and level is a variable,
//! the dynamics and the junction balance are equality constraints, and there is no null-space
//! parametrisation or condensing. Both the condensed (lifted QP) and the stage-wise formulation
//! of the SQP are checked.

mod common;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use common::{convex_problem, ETA, HEAD_B, HEAD_C};
use wdsmpc::mpc::Mpc;
use wdsmpc::network::NodeRef;
use wdsmpc::solver::{KktForm, NlpMethod, QpFormulation};
use wdsmpc::{Problem, Strategy};

/// Triplet builder for an upper-triangular P and a constraint matrix.
#[derive(Default)]
struct Triplets {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl Triplets {
    fn add(&mut self, r: usize, c: usize, v: f64) {
        self.rows.push(r);
        self.cols.push(c);
        self.vals.push(v);
    }
    fn csc(self, m: usize, n: usize) -> CscMatrix<f64> {
        CscMatrix::new_from_triplets(m, n, self.rows, self.cols, self.vals)
    }
}

/// Solves the horizon from `(k, h0, u_prev)` directly; returns (objective, inputs per step).
fn direct_qp(p: &Problem, k: usize, h0: &[f64], u_prev: &[f64]) -> (f64, Vec<Vec<f64>>) {
    let net = &p.network;
    let sc = &p.scenario;
    let c = &p.controller;
    let (np, nu, nt) = (c.horizon, net.actuators.len(), net.tanks.len());
    let per_step = nu + nt + 2 * nt;
    let n = np * per_step;
    let iu = |j: usize, i: usize| j * per_step + i;
    let ih = |j: usize, t: usize| j * per_step + nu + t;
    let ilo = |j: usize, t: usize| j * per_step + nu + nt + t;
    let ihi = |j: usize, t: usize| j * per_step + nu + 2 * nt + t;
    let kpow = net.gamma_n_per_m3 / 3.6e6 / ETA;

    let mut pm = Triplets::default();
    let mut q = vec![0.0; n];
    let mut constant = 0.0;
    for j in 0..np {
        let psi = sc.tariff_eur_per_kwh(k + j) * sc.sample_time_h * c.weights.economic;
        for (i, a) in net.actuators.iter().enumerate() {
            if a.pump_curve().is_some() {
                pm.add(iu(j, i), iu(j, i), 2.0 * psi * kpow * HEAD_B);
                q[iu(j, i)] += psi * kpow * HEAD_C;
            }
            // Smoothness w (u_j − u_{j−1})².
            let wd = c.weights.smoothness;
            pm.add(iu(j, i), iu(j, i), 2.0 * wd);
            if j == 0 {
                q[iu(0, i)] -= 2.0 * wd * u_prev[i];
                constant += wd * u_prev[i] * u_prev[i];
            } else {
                pm.add(iu(j - 1, i), iu(j - 1, i), 2.0 * wd);
                pm.add(iu(j - 1, i), iu(j, i), -2.0 * wd);
            }
        }
        for (t, tank) in net.tanks.iter().enumerate() {
            pm.add(ih(j, t), ih(j, t), 2.0 * c.weights.safety);
            q[ih(j, t)] -= 2.0 * c.weights.safety * tank.level_ref_m;
            constant += c.weights.safety * tank.level_ref_m * tank.level_ref_m;
            for idx in [ilo(j, t), ihi(j, t)] {
                pm.add(idx, idx, 2.0 * c.slack_penalty.quadratic);
                q[idx] += c.slack_penalty.linear;
            }
        }
    }

    // Equalities first (zero cone), then inequalities (nonnegative cone): A x + s = b.
    let mut a = Triplets::default();
    let mut b = Vec::new();
    let mut row = 0;
    for j in 0..np {
        let d = sc.demand_m3h(k + j);
        // Junction balance: Σ in − Σ out − demands = 0.
        for jn in 0..net.junctions.len() {
            for (i, act) in net.actuators.iter().enumerate() {
                if act.to == NodeRef::Junction(jn) {
                    a.add(row, iu(j, i), 1.0);
                }
                if act.from == NodeRef::Junction(jn) {
                    a.add(row, iu(j, i), -1.0);
                }
            }
            let dem: f64 = net
                .demands
                .iter()
                .zip(&d)
                .filter(|(dm, _)| dm.node == NodeRef::Junction(jn))
                .map(|(_, v)| v)
                .sum();
            b.push(dem);
            row += 1;
        }
        // Dynamics: A_t (h_{j+1} − h_j) / Ts − Σ in + Σ out = −demands at the tank.
        for (t, tank) in net.tanks.iter().enumerate() {
            let scale = tank.area_m2 / sc.sample_time_h;
            a.add(row, ih(j, t), scale);
            let mut rhs = 0.0;
            if j == 0 {
                rhs += scale * h0[t];
            } else {
                a.add(row, ih(j - 1, t), -scale);
            }
            for (i, act) in net.actuators.iter().enumerate() {
                if act.to == NodeRef::Tank(t) {
                    a.add(row, iu(j, i), -1.0);
                }
                if act.from == NodeRef::Tank(t) {
                    a.add(row, iu(j, i), 1.0);
                }
            }
            rhs -= net
                .demands
                .iter()
                .zip(&d)
                .filter(|(dm, _)| dm.node == NodeRef::Tank(t))
                .map(|(_, v)| v)
                .sum::<f64>();
            b.push(rhs);
            row += 1;
        }
    }
    let n_eq = row;
    let mut ineq = |a: &mut Triplets, b: &mut Vec<f64>, entries: &[(usize, f64)], rhs: f64| {
        for &(col, v) in entries {
            a.add(row, col, v);
        }
        b.push(rhs);
        row += 1;
    };
    for j in 0..np {
        for (i, act) in net.actuators.iter().enumerate() {
            ineq(&mut a, &mut b, &[(iu(j, i), 1.0)], act.flow_max_m3h);
            ineq(&mut a, &mut b, &[(iu(j, i), -1.0)], -act.flow_min_m3h);
        }
        for (t, tank) in net.tanks.iter().enumerate() {
            ineq(&mut a, &mut b, &[(ih(j, t), 1.0)], tank.level_max_m);
            ineq(&mut a, &mut b, &[(ih(j, t), -1.0)], -tank.level_min_m);
            ineq(
                &mut a,
                &mut b,
                &[(ih(j, t), -1.0), (ilo(j, t), -1.0)],
                -tank.safety_min_m,
            );
            ineq(
                &mut a,
                &mut b,
                &[(ih(j, t), 1.0), (ihi(j, t), -1.0)],
                tank.safety_max_m,
            );
            ineq(&mut a, &mut b, &[(ilo(j, t), -1.0)], 0.0);
            ineq(&mut a, &mut b, &[(ihi(j, t), -1.0)], 0.0);
        }
    }
    let m = row;
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-11)
        .tol_gap_rel(1e-11)
        .tol_feas(1e-11)
        .build()
        .unwrap();
    let cones = [
        SupportedConeT::ZeroConeT(n_eq),
        SupportedConeT::NonnegativeConeT(m - n_eq),
    ];
    let mut solver =
        DefaultSolver::new(&pm.csc(n, n), &q, &a.csc(m, n), &b, &cones, settings).unwrap();
    solver.solve();
    assert_eq!(solver.solution.status, SolverStatus::Solved);
    let x = &solver.solution.x;
    let inputs = (0..np)
        .map(|j| (0..nu).map(|i| x[iu(j, i)]).collect())
        .collect();
    (solver.solution.obj_val + constant, inputs)
}

#[test]
fn sqp_equals_one_direct_qp_on_the_convex_variant() {
    let p = convex_problem();
    let sc = &p.scenario;
    for (k, h0, u_prev) in [
        (0usize, vec![2.8, 3.2], vec![40.0, 110.0, 90.0, 60.0]),
        (9, vec![1.3, 5.4], vec![0.0, 150.0, 200.0, 10.0]),
    ] {
        for (formulation, method, kkt_system) in [
            (QpFormulation::Lifted, NlpMethod::Sqp, KktForm::Auto),
            (QpFormulation::Stagewise, NlpMethod::Sqp, KktForm::Auto),
            (
                QpFormulation::Stagewise,
                NlpMethod::InteriorPoint,
                KktForm::Full,
            ),
            (
                QpFormulation::Stagewise,
                NlpMethod::InteriorPoint,
                KktForm::Reduced,
            ),
        ] {
            let (direct_obj, direct_u) = direct_qp(&p, k, &h0, &u_prev);
            let mut controller = p.controller.clone();
            controller.solver.qp.formulation = formulation;
            controller.solver.method = method;
            controller.solver.kkt_system = kkt_system;
            let mut mpc =
                Mpc::new(&p.network, sc.sample_time_h, &controller, Strategy::None).unwrap();
            let data = mpc.data_at(sc, k, &h0, &u_prev).unwrap();
            let step = mpc.step(data);
            assert_eq!(step.outcome.label(), "converged");
            let rel = (step.plan.objective - direct_obj).abs() / direct_obj.abs();
            assert!(
                rel < 1e-6,
                "step {k} ({formulation:?}, {method:?}, {kkt_system:?}): {} vs direct {direct_obj} \
                 (rel {rel:e})",
                step.plan.objective
            );
            let mut max_diff: f64 = 0.0;
            for (a, b) in step.plan.inputs.iter().zip(&direct_u) {
                for (x, y) in a.iter().zip(b) {
                    max_diff = max_diff.max((x - y).abs());
                }
            }
            // Inputs are in m³/h with ranges up to 320: 1e-6 relative to the largest bound.
            assert!(
                max_diff < 1e-6 * 320.0,
                "step {k} ({formulation:?}, {method:?}, {kkt_system:?}): inputs differ by {max_diff:e}"
            );
            // A convex problem with an exact Hessian takes the SQP few iterations.
            if method == NlpMethod::Sqp {
                assert!(
                    step.result.info.iterations <= 3,
                    "iterations {}",
                    step.result.info.iterations
                );
            }
        }
    }
}
