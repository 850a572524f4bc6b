//! Helpers shared by the tests: the property tests' configuration, random controller states and
//! closed-loop costs.

// Each test binary compiles this module and uses only part of it.
#![allow(dead_code)]

use proptest::test_runner::{Config as ProptestConfig, RngSeed};
use wdsmpc::mpc::{Mpc, MpcStep};
use wdsmpc::ocp::{OcpData, OcpInstance, OcpStructure};
use wdsmpc::solver::QpSettings;
use wdsmpc::{sim, Problem, Strategy};

/// The seed every property test draws its cases from, so that a run (CI's included) is a
/// function of the code alone. `PROPTEST_RNG_SEED=<n>` and `PROPTEST_CASES=<k>` explore other
/// cases; a failure found that way goes into the test's `.proptest-regressions` file.
pub const PROPTEST_SEED: u64 = 20_261_213;

/// `cases` cases drawn from [`PROPTEST_SEED`].
pub fn proptest_config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: RngSeed::Fixed(PROPTEST_SEED),
        ..ProptestConfig::default()
    }
}

/// Levels anywhere in the tanks (5 cm from the physical bounds) and previous inputs anywhere in
/// range, from fractions in [0, 1].
pub fn random_state(problem: &Problem, fill: &[f64], prev: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let net = &problem.network;
    let levels = net
        .tanks
        .iter()
        .zip(fill)
        .map(|(t, f)| t.level_min_m + 0.05 + f * (t.level_max_m - t.level_min_m - 0.1))
        .collect();
    let u_prev = net
        .actuators
        .iter()
        .zip(prev)
        .map(|(a, f)| a.flow_min_m3h + f * (a.flow_max_m3h - a.flow_min_m3h))
        .collect();
    (levels, u_prev)
}

/// A generated network of `tanks` tanks (seed `seed`), as a user's file would give it.
pub fn generated_problem(tanks: usize, seed: u64) -> Problem {
    let spec = wdsmpc::generate::generate(&wdsmpc::generate::GenerateSettings::scaled(tanks, seed))
        .unwrap();
    Problem::from_toml(&spec.to_toml()).unwrap()
}

/// A controller whose QP settings `qp` adjusts.
pub fn controller(problem: &Problem, strategy: Strategy, qp: impl Fn(&mut QpSettings)) -> Mpc {
    let mut settings = problem.controller.clone();
    qp(&mut settings.solver.qp);
    Mpc::new(
        &problem.network,
        problem.scenario.sample_time_h,
        &settings,
        strategy,
    )
    .unwrap()
}

/// The hold start (previous input held over the horizon, slacks at their optimum).
pub fn hold_start(s: &OcpStructure, inst: &OcpInstance, data: &OcpData) -> Vec<f64> {
    let v_hold: Vec<f64> = (0..s.horizon).flat_map(|_| data.v_prev.clone()).collect();
    inst.with_optimal_slacks(s, &s.map.reduce(&v_hold, &data.v_prev))
}

/// The SQP subproblem of the condensed OCP at `w` in the step form: `(H, h_diag, q, b − A w)`.
pub fn step_qp(
    s: &OcpStructure,
    inst: &OcpInstance,
    w: &[f64],
) -> (wdsmpc::linalg::Mat, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut h = wdsmpc::linalg::Mat::zeros(s.n_z, s.n_z);
    let h_diag = inst.convexified_hessian(s, w, 1e-8, true, &mut h, &mut Default::default());
    let q = inst.gradient(s, w);
    let aw = s.constraints.mul(w);
    let b = inst.b.iter().zip(&aw).map(|(b, a)| b - a).collect();
    (h, h_diag, q, b)
}

/// The OCP data of `mpc` at step 0, from the scenario's initial levels and previous input.
pub fn first_data(problem: &Problem, mpc: &Mpc) -> OcpData {
    let scenario = &problem.scenario;
    mpc.data_at(
        scenario,
        0,
        &scenario.initial_levels_m,
        &scenario.input_prev_m3h,
    )
    .unwrap()
}

/// One step of `mpc` from the scenario's initial levels and previous input, at step 0.
pub fn first_step(problem: &Problem, mpc: &mut Mpc) -> MpcStep {
    let data = first_data(problem, mpc);
    mpc.step(data)
}

/// Total cost of a closed loop of `steps` steps; every step must converge.
pub fn closed_loop_cost(problem: &Problem, mpc: Mpc, steps: usize) -> f64 {
    let mut problem = problem.clone();
    problem.scenario.simulation_steps = steps;
    let run = sim::run_closed_loop_with(&problem, mpc, |_| {}).unwrap();
    let unconverged: Vec<_> = run
        .records
        .iter()
        .filter(|r| r.outcome.label() != "converged")
        .map(|r| (r.step, r.outcome.clone()))
        .collect();
    assert!(
        unconverged.is_empty(),
        "steps not converged: {unconverged:?}"
    );
    run.records.iter().map(|r| r.stage_cost).sum()
}

/// The condensed QP `min ½ xᵀHx + qᵀx` with `H = blockdiag(h, diag(h_diag))`, for measuring
/// solutions that backends or forms returned.
pub struct CondensedQp<'a> {
    pub n_z: usize,
    pub h: &'a wdsmpc::linalg::Mat,
    pub h_diag: &'a [f64],
    pub q: &'a [f64],
}

impl CondensedQp<'_> {
    /// `H x`.
    pub fn h_mul(&self, x: &[f64]) -> Vec<f64> {
        let mut hx = self.h.mul_vec(&x[..self.n_z]);
        hx.extend(self.h_diag.iter().zip(&x[self.n_z..]).map(|(d, x)| d * x));
        hx
    }

    pub fn objective(&self, x: &[f64]) -> f64 {
        let hx = self.h_mul(x);
        x.iter()
            .zip(&hx)
            .zip(self.q)
            .map(|((x, h), q)| 0.5 * x * h + q * x)
            .sum()
    }

    /// `‖H x + q + Aᵀy‖∞` given `Aᵀy`, unscaled.
    pub fn stationarity(&self, x: &[f64], aty: &[f64]) -> f64 {
        self.h_mul(x)
            .iter()
            .zip(self.q)
            .zip(aty)
            .fold(0.0f64, |m, ((h, q), a)| m.max((h + q + a).abs()))
    }

    /// `½ (a − b)ᵀ H (a − b)`.
    pub fn h_distance(&self, a: &[f64], b: &[f64]) -> f64 {
        let diff: Vec<f64> = a.iter().zip(b).map(|(a, b)| a - b).collect();
        0.5 * diff
            .iter()
            .zip(&self.h_mul(&diff))
            .map(|(d, h)| d * h)
            .sum::<f64>()
    }
}

// H(q) = B q + C (positive on the range), η = ETA: P = γ/3.6e6 · (B q² + C q) / ETA.
pub const HEAD_B: f64 = 0.05;
pub const HEAD_C: f64 = 40.0;
pub const ETA: f64 = 0.7;

/// The reference problem with a convex pump power (see the constants), started from the held
/// input only, with tight tolerances.
pub fn convex_problem() -> Problem {
    let text = wdsmpc::config::DEFAULT_CONFIG_TOML
        .replace(
            "head_coeffs_abc = [-0.00032, 0.0, 55.0]",
            &format!("head_coeffs_abc = [0.0, {HEAD_B}, {HEAD_C}]"),
        )
        .replace(
            "head_coeffs_abc = [-0.0002, 0.0, 48.0]",
            &format!("head_coeffs_abc = [0.0, {HEAD_B}, {HEAD_C}]"),
        )
        .replace(
            "efficiency_coeffs_abc = [-2e-05, 0.006, 0.3]",
            &format!("efficiency_coeffs_abc = [0.0, 0.0, {ETA}]"),
        )
        .replace(
            "efficiency_coeffs_abc = [-1.25e-05, 0.0045, 0.35]",
            &format!("efficiency_coeffs_abc = [0.0, 0.0, {ETA}]"),
        );
    let mut p = Problem::from_toml(&text).unwrap();
    p.controller.solver.starts = vec![wdsmpc::solver::StartPoint::Hold];
    // Tight tolerances: with w_Δ = 0.001 some directions are flat, and the default KKT tolerance
    // (1e-6 on gradients) would leave the inputs about 1e-3 m³/h from the exact optimum.
    p.controller.solver.qp.tolerance = 1e-11;
    p.controller.solver.kkt_tolerance = 1e-10;
    p
}
