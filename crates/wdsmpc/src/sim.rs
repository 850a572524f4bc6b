//! The closed loop: the plant (the same tank model, stepped with RK4) driven by the controller
//! for the scenario's simulation length, with a record of every step.

use std::time::Instant;

use crate::blocking::Strategy;
use crate::config::Problem;
use crate::model::{JunctionBalance, TankDynamics};
use crate::mpc::{Mpc, MpcError, StepOutcome};
use crate::network::Network;

/// Everything recorded about one closed-loop step `k`.
#[derive(Clone, Debug)]
pub struct StepRecord {
    pub step: usize,
    pub hour: f64,
    /// Levels measured at the start of the step [m].
    pub levels: Vec<f64>,
    /// Levels at the end of the step, after the input was applied [m].
    pub levels_next: Vec<f64>,
    /// The applied input [m³/h].
    pub inputs: Vec<f64>,
    pub demands: Vec<f64>,
    pub tariff: f64,
    /// Realised pump energy cost of the step [EUR].
    pub energy_cost_eur: f64,
    /// Energy drawn by the pumps over the step [kWh].
    pub energy_kwh: f64,
    /// The realised stage cost (see `metrics::stage_cost`).
    pub stage_cost: f64,
    /// Realised violation of each tank's safety band at the end of the step [m].
    pub band_violation: Vec<f64>,
    pub solve_time_s: f64,
    pub sqp_iterations: usize,
    pub qp_iterations: usize,
    /// QPs the chosen backend failed on and a second one solved (see `solver::dense_ipm`).
    pub qp_rescues: usize,
    /// Starts the interior-point method did not converge from (solved by the SQP instead).
    pub sqp_fallbacks: usize,
    pub outcome: StepOutcome,
    /// KKT residual of the kept solution.
    pub kkt_residual: f64,
    /// `‖E u + Λ d‖∞` of the applied input [m³/h].
    pub mass_balance_residual_m3h: f64,
    /// Predicted objective of the step's plan.
    pub plan_objective: f64,
}

/// A whole closed-loop run of one strategy.
#[derive(Clone, Debug)]
pub struct ClosedLoopResult {
    pub strategy: Strategy,
    pub records: Vec<StepRecord>,
    pub final_levels: Vec<f64>,
    /// Wall time of the whole run [s].
    pub wall_time_s: f64,
}

/// Pump energy [kWh] and its cost [EUR] of input `u` held for one sample at price `tariff`.
pub fn energy_of(network: &Network, u: &[f64], tariff: f64, ts: f64) -> (f64, f64) {
    let kwh: f64 = network
        .actuators
        .iter()
        .zip(u)
        .filter_map(|(a, &q)| {
            a.pump_curve()
                .map(|c| c.power_kw_extended(q, a.flow_min_m3h, a.flow_max_m3h).value * ts)
        })
        .sum();
    (kwh, kwh * tariff)
}

/// Runs the closed loop of `problem` under `strategy`; `observer` sees each record as it is made
/// (for a progress bar).
pub fn run_closed_loop(
    problem: &Problem,
    strategy: Strategy,
    observer: impl FnMut(&StepRecord),
) -> Result<ClosedLoopResult, MpcError> {
    let mpc = Mpc::new(
        &problem.network,
        problem.scenario.sample_time_h,
        &problem.controller,
        strategy,
    )?;
    run_closed_loop_with(problem, mpc, observer)
}

/// Runs the closed loop with a controller built by the caller.
pub fn run_closed_loop_with(
    problem: &Problem,
    mut mpc: Mpc,
    mut observer: impl FnMut(&StepRecord),
) -> Result<ClosedLoopResult, MpcError> {
    let clock = Instant::now();
    let (network, scenario, controller) =
        (&problem.network, &problem.scenario, &problem.controller);
    let strategy = mpc.map().strategy;
    let plant = TankDynamics::new(network, scenario.sample_time_h);
    let balance = JunctionBalance::new(network);
    let mut levels = scenario.initial_levels_m.clone();
    let mut u_prev = scenario.input_prev_m3h.clone();
    let mut records = Vec::with_capacity(scenario.simulation_steps);
    for k in 0..scenario.simulation_steps {
        let data = mpc.data_at(scenario, k, &levels, &u_prev)?;
        let demands = data.demands[0].clone();
        let tariff = data.tariff[0];
        let step = mpc.step(data);
        let u = step.input;
        let next = plant.rk4_step(&levels, &u, &demands);
        let (energy_kwh, energy_cost_eur) = energy_of(network, &u, tariff, scenario.sample_time_h);
        let band_violation: Vec<f64> = network
            .tanks
            .iter()
            .zip(&next)
            .map(|(t, &h)| t.band_violation_m(h))
            .collect();
        let stage_cost =
            crate::metrics::stage_cost(network, controller, energy_cost_eur, &next, &u, &u_prev);
        let record = StepRecord {
            step: k,
            hour: scenario.hour_of(k),
            levels: levels.clone(),
            levels_next: next.clone(),
            inputs: u.clone(),
            demands: demands.clone(),
            tariff,
            energy_cost_eur,
            energy_kwh,
            stage_cost,
            band_violation,
            solve_time_s: step.result.info.solve_time_s,
            sqp_iterations: step.result.info.iterations,
            qp_iterations: step.result.info.qp_iterations,
            qp_rescues: step.result.info.qp_rescues,
            sqp_fallbacks: step.result.info.sqp_fallbacks,
            kkt_residual: step.result.kkt.max(),
            mass_balance_residual_m3h: balance.residual(&u, &demands),
            plan_objective: step.plan.objective,
            outcome: step.outcome,
        };
        observer(&record);
        records.push(record);
        levels = next;
        u_prev = u;
    }
    Ok(ClosedLoopResult {
        strategy,
        records,
        final_levels: levels,
        wall_time_s: clock.elapsed().as_secs_f64(),
    })
}
