//! The receding-horizon controller: builds each step's OCP from the measured levels, the forecast
//! and the last applied input, solves it from its starting points (the previous plan shifted
//! first), and returns the first input of the plan.
//!
//! A failed solve never stops the loop: the controller falls back to the previous plan shifted
//! (or the last input held), projected onto the actuator bounds and the junction balance, and
//! says so in its output.

use serde::{Deserialize, Serialize};

use crate::blocking::{BlockingError, BlockingMap, Strategy};
use crate::network::Network;
use crate::ocp::{KktResiduals, ObjectiveParts, OcpData, OcpInstance, OcpStructure};
use crate::scenario::Scenario;
use crate::solver::{self, qp, SqpResult, SqpSettings, SqpStatus, SqpWorkspace, StartPoint};

/// Weights of the objective's terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    pub economic: f64,
    pub safety: f64,
    pub smoothness: f64,
}

/// Penalty `linear·ξ + quadratic·ξ²` of a slack of the soft safety band.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlackPenalty {
    pub linear: f64,
    pub quadratic: f64,
}

/// Validated controller settings.
#[derive(Clone, Debug)]
pub struct ControllerSettings {
    pub horizon: usize,
    pub weights: Weights,
    pub slack_penalty: SlackPenalty,
    pub strategy: Strategy,
    /// Block lengths for the blocked strategies (validated to sum to the horizon).
    pub block_lengths: Option<Vec<usize>>,
    pub solver: SqpSettings,
}

/// How the controller's step ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepOutcome {
    /// The status of the kept SQP result.
    pub sqp_status: SqpStatus,
    /// Whether the applied input came from the fallback instead of a solve.
    pub fallback: bool,
    /// Why the fallback was used.
    pub reason: Option<String>,
}

impl StepOutcome {
    /// `converged`, `max_iterations`, …, or `fallback` when the plan was not used.
    pub fn label(&self) -> &'static str {
        if self.fallback {
            "fallback"
        } else {
            self.sqp_status.name()
        }
    }
}

/// The plan of one step: inputs and predicted levels over the horizon.
#[derive(Clone, Debug)]
pub struct Plan {
    pub start_step: usize,
    /// Np × nu.
    pub inputs: Vec<Vec<f64>>,
    /// Np × nt: levels after each step.
    pub levels: Vec<Vec<f64>>,
    pub demands: Vec<Vec<f64>>,
    pub tariff: Vec<f64>,
    pub objective: f64,
    pub parts: ObjectiveParts,
    pub kkt: KktResiduals,
}

/// What one controller step returns.
#[derive(Clone, Debug)]
pub struct MpcStep {
    /// The input to apply now.
    pub input: Vec<f64>,
    pub outcome: StepOutcome,
    pub plan: Plan,
    pub result: SqpResult,
}

#[derive(Debug, thiserror::Error)]
pub enum MpcError {
    #[error(transparent)]
    Blocking(#[from] BlockingError),
    #[error("step {step} needs data up to step {needed}, but the scenario has {available} steps")]
    HorizonBeyondScenario {
        step: usize,
        needed: usize,
        available: usize,
    },
}

/// A receding-horizon controller for one strategy.
pub struct Mpc {
    pub structure: OcpStructure,
    settings: SqpSettings,
    workspace: SqpWorkspace,
    /// The free-input sequence of the last plan (Np · n_v), for the warm start.
    last_plan_v: Option<Vec<f64>>,
}

impl Mpc {
    pub fn new(
        network: &Network,
        sample_time_h: f64,
        controller: &ControllerSettings,
        strategy: Strategy,
    ) -> Result<Mpc, MpcError> {
        let map = BlockingMap::new(
            strategy,
            controller.horizon,
            controller.block_lengths.as_deref(),
        )?;
        let structure = OcpStructure::new(
            network,
            sample_time_h,
            &controller.weights,
            &controller.slack_penalty,
            map,
        );
        let workspace = SqpWorkspace::new(&structure, &controller.solver);
        Ok(Mpc {
            structure,
            settings: controller.solver.clone(),
            workspace,
            last_plan_v: None,
        })
    }

    /// Replaces the QP backend (a seam for tests: a backend that fails on purpose).
    pub fn set_qp_solver(&mut self, qp: Box<dyn crate::solver::qp::QpSolver>) {
        self.workspace.qp = qp;
    }

    /// Forgets the previous plan (the next step starts cold).
    pub fn reset(&mut self) {
        self.last_plan_v = None;
    }

    /// The OCP data for the horizon starting at step `k`.
    pub fn data_at(
        &self,
        scenario: &Scenario,
        k: usize,
        levels: &[f64],
        u_prev: &[f64],
    ) -> Result<OcpData, MpcError> {
        let np = self.structure.horizon;
        if k + np > scenario.available_steps() {
            return Err(MpcError::HorizonBeyondScenario {
                step: k,
                needed: k + np,
                available: scenario.available_steps(),
            });
        }
        Ok(OcpData {
            start_step: k,
            level0: levels.to_vec(),
            u_prev: u_prev.to_vec(),
            v_prev: self.structure.balance.free_coordinates(u_prev),
            demands: (k..k + np).map(|j| scenario.demand_m3h(j)).collect(),
            tariff: (k..k + np)
                .map(|j| scenario.tariff_eur_per_kwh(j))
                .collect(),
        })
    }

    /// The free-input sequence (Np · n_v) a starting point proposes.
    fn start_sequence(&self, start: StartPoint, data: &OcpData) -> Vec<f64> {
        let s = &self.structure;
        let (np, nv) = (s.horizon, s.n_free);
        let hold: Vec<f64> = (0..np).flat_map(|_| data.v_prev.iter().copied()).collect();
        match start {
            StartPoint::Warm => match &self.last_plan_v {
                Some(v) => {
                    let mut shifted = v[nv..].to_vec();
                    shifted.extend_from_slice(&v[(np - 1) * nv..]);
                    shifted
                }
                None => hold,
            },
            StartPoint::Hold => hold,
            StartPoint::Midrange => {
                let mid: Vec<f64> = s
                    .input_lo
                    .iter()
                    .zip(&s.input_hi)
                    .map(|(lo, hi)| 0.5 * (lo + hi))
                    .collect();
                (0..np)
                    .flat_map(|j| {
                        let pd = s.balance.p.mul_vec(&data.demands[j]);
                        let diff: Vec<f64> = mid.iter().zip(&pd).map(|(m, p)| m - p).collect();
                        s.balance.free_coordinates(&diff)
                    })
                    .collect()
            }
        }
    }

    /// Solves the OCP for `data` and returns the input to apply.
    pub fn step(&mut self, data: OcpData) -> MpcStep {
        let inst = self.structure.instance(data);
        let s = &self.structure;
        let mut starts: Vec<(StartPoint, Vec<f64>)> = Vec::new();
        for &start in &self.settings.starts {
            let v = self.start_sequence(start, &inst.data);
            let z = s.map.reduce(&v, &inst.data.v_prev);
            let w0 = inst.with_optimal_slacks(s, &z);
            // Without a previous plan the warm start is the hold start: solve it once.
            if !starts.iter().any(|(_, w)| *w == w0) {
                starts.push((start, w0));
            }
        }
        let result = solver::solve(s, &inst, &starts, &self.settings, &mut self.workspace);
        let usable = match result.status {
            SqpStatus::Converged => true,
            // An unconverged but feasible iterate is a valid (if suboptimal) plan.
            SqpStatus::MaxIterations | SqpStatus::LineSearchFailed => {
                result.violation <= 1e-6 * (1.0 + crate::linalg::norm_inf(&inst.b))
            }
            SqpStatus::Infeasible | SqpStatus::QpFailed => false,
        };
        let mut plan = self.plan_of(&inst, &result.w);
        plan.kkt = result.kkt;
        if usable {
            self.last_plan_v = Some(s.map.expand(&result.w[..s.n_z], &inst.data.v_prev));
            return MpcStep {
                input: plan.inputs[0].clone(),
                outcome: StepOutcome {
                    sqp_status: result.status,
                    fallback: false,
                    reason: None,
                },
                plan,
                result,
            };
        }
        let reason = format!(
            "solver ended with {} ({}); applied the previous plan shifted, projected onto the bounds",
            result.status.name(),
            result.info.message.as_deref().unwrap_or("no message")
        );
        let input = self.fallback_input(&inst);
        MpcStep {
            input,
            outcome: StepOutcome {
                sqp_status: result.status,
                fallback: true,
                reason: Some(reason),
            },
            plan,
            result,
        }
    }

    /// The previous plan shifted (or the last input held), projected onto the bounds and the
    /// junction balance of the current demands.
    fn fallback_input(&mut self, inst: &OcpInstance) -> Vec<f64> {
        let s = &self.structure;
        let v_seq = self.start_sequence(StartPoint::Warm, &inst.data);
        let d0 = &inst.data.demands[0];
        let target = s.balance.input(d0, &v_seq[..s.n_free]);
        let input =
            qp::project_input(&s.balance, d0, &target, &s.input_lo, &s.input_hi).unwrap_or(target);
        // Keep the shifted plan as the next warm start.
        self.last_plan_v = Some(v_seq);
        input
    }

    /// Inputs and levels of `w` over the horizon, with the objective and KKT residuals.
    pub fn plan_of(&self, inst: &OcpInstance, w: &[f64]) -> Plan {
        let s = &self.structure;
        let u = inst.inputs(s, w);
        let h = inst.levels(s, w);
        let parts = inst.objective_parts(s, w);
        Plan {
            start_step: inst.data.start_step,
            inputs: u.chunks(s.n_inputs).map(|c| c.to_vec()).collect(),
            levels: h.chunks(s.n_tanks).map(|c| c.to_vec()).collect(),
            demands: inst.data.demands.clone(),
            tariff: inst.data.tariff.clone(),
            objective: parts.total(),
            parts,
            kkt: KktResiduals::default(),
        }
    }
}
