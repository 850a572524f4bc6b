//! The receding-horizon controller: builds each step's OCP from the measured levels, the forecast
//! and the last applied input, solves it from its starting points (the previous plan shifted
//! first), and returns the first input of the plan. The OCP is held in the form the solver
//! settings choose (`qp.formulation`): condensed on the blocked inputs ([`crate::ocp`]) or
//! stage-wise in the actuator flows ([`crate::stagewise`]); both give the same plans.
//!
//! A failed solve never stops the loop: the controller falls back to the previous plan shifted
//! (or the last input held), projected onto the actuator bounds and the junction balance, and
//! says so in its output.

use serde::{Deserialize, Serialize};

use crate::blocking::{BlockingError, BlockingMap, Strategy};
use crate::helper_thread::HelperThread;
use crate::model::JunctionBalance;
use crate::network::Network;
use crate::ocp::{KktResiduals, ObjectiveParts, OcpData, OcpStructure};
use crate::scenario::Scenario;
use crate::solver::sqp::best_of;
use crate::solver::working_set::WorkingSetStats;
use crate::solver::{
    self, interior_point, qp, CondensedSqp, QpFormulation, SqpResult, SqpSettings, SqpStatus,
    SqpWorkspace, StartPoint,
};
use crate::stagewise::{StagewiseSqp, StagewiseStructure, StagewiseWorkspace};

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

/// The OCP in the form the settings chose, with its solver workspace.
enum Formulation {
    /// In the blocked inputs ([`OcpStructure`]): condensed or lifted QP, dense or Clarabel.
    Condensed {
        structure: Box<OcpStructure>,
        /// One per starting point, so that the starts can run on threads of their own.
        workspaces: Vec<SqpWorkspace>,
    },
    /// In the actuator flows, nothing condensed ([`StagewiseStructure`]).
    Stagewise {
        structure: Box<StagewiseStructure>,
        /// One per starting point, so that the starts can run on threads of their own.
        workspaces: Vec<StagewiseWorkspace>,
    },
}

/// A receding-horizon controller for one strategy.
pub struct Mpc {
    form: Formulation,
    settings: SqpSettings,
    /// The free-input sequence of the last plan (Np · n_v), for the warm start.
    last_plan_v: Option<Vec<f64>>,
    /// Wall time of the last step's solve, to decide whether its starts are worth threads.
    last_solve_s: f64,
    /// The thread that solves every second start beside this one, once a step uses it, and
    /// whether the system refused it (the starts then run one after the other).
    helper: Option<HelperThread>,
    helper_refused: bool,
}

// A controller may move to another thread (its helper thread included).
const _: () = {
    const fn is_send<T: Send>() {}
    is_send::<Mpc>();
};

/// What both formulations share, by reference.
struct Common<'a> {
    map: &'a BlockingMap,
    balance: &'a JunctionBalance,
    input_lo: &'a [f64],
    input_hi: &'a [f64],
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
        let (weights, slack) = (&controller.weights, &controller.slack_penalty);
        let n_z = map.n_blocks() * JunctionBalance::new(network).n_free();
        let qp = &controller.solver.qp;
        // The condensed OCP where it may be chosen, and its rows decide.
        let condensed = QpFormulation::may_condense(qp, n_z)
            .then(|| OcpStructure::new(network, sample_time_h, weights, slack, map.clone()))
            .filter(|s| !QpFormulation::is_stagewise(qp, n_z, s.constraints.n_rows()));
        let form = if let Some(structure) = condensed {
            let workspaces = (0..controller.solver.starts.len())
                .map(|_| SqpWorkspace::new(&structure, &controller.solver))
                .collect();
            Formulation::Condensed {
                structure: Box::new(structure),
                workspaces,
            }
        } else {
            let structure = StagewiseStructure::new(network, sample_time_h, weights, slack, map);
            let workspaces = (0..controller.solver.starts.len())
                .map(|_| structure.workspace(&controller.solver.qp))
                .collect();
            Formulation::Stagewise {
                structure: Box::new(structure),
                workspaces,
            }
        };
        Ok(Mpc {
            form,
            settings: controller.solver.clone(),
            last_plan_v: None,
            last_solve_s: 0.0,
            helper: None,
            helper_refused: false,
        })
    }

    /// The blocking map of the controller's strategy.
    pub fn map(&self) -> &BlockingMap {
        self.common().map
    }

    /// The condensed OCP, unless the stage-wise formulation was chosen.
    pub fn condensed(&self) -> Option<&OcpStructure> {
        match &self.form {
            Formulation::Condensed { structure, .. } => Some(structure),
            Formulation::Stagewise { .. } => None,
        }
    }

    /// The stage-wise OCP, when that formulation was chosen.
    pub fn stagewise(&self) -> Option<&StagewiseStructure> {
        match &self.form {
            Formulation::Stagewise { structure, .. } => Some(structure),
            Formulation::Condensed { .. } => None,
        }
    }

    /// What the working-set solves of the stage-wise QPs did, summed over the starts (`None`
    /// for the condensed form or where `qp.working_set` is off).
    pub fn working_set_stats(&self) -> Option<WorkingSetStats> {
        let Formulation::Stagewise {
            structure,
            workspaces,
        } = &self.form
        else {
            return None;
        };
        workspaces
            .iter()
            .map(|ws| ws.working_set_stats(structure))
            .sum()
    }

    /// Number of variables of the OCP as solved (blocked inputs and slacks when condensed; all
    /// flows, levels and slacks when stage-wise).
    pub fn n_variables(&self) -> usize {
        match &self.form {
            Formulation::Condensed { structure, .. } => structure.n_w,
            Formulation::Stagewise { structure, .. } => structure.n_x,
        }
    }

    fn common(&self) -> Common<'_> {
        match &self.form {
            Formulation::Condensed { structure: s, .. } => Common {
                map: &s.map,
                balance: &s.balance,
                input_lo: &s.input_lo,
                input_hi: &s.input_hi,
            },
            Formulation::Stagewise { structure: s, .. } => Common {
                map: &s.map,
                balance: &s.balance,
                input_lo: &s.input_lo,
                input_hi: &s.input_hi,
            },
        }
    }

    /// Replaces the QP backend of the condensed formulation by what `make` builds, one per
    /// start (a seam for tests: a backend that fails on purpose). Does nothing for the
    /// stage-wise formulation.
    pub fn set_qp_solver(
        &mut self,
        make: impl Fn() -> Box<dyn crate::solver::qp::QpSolver + Send>,
    ) {
        if let Formulation::Condensed { workspaces, .. } = &mut self.form {
            for ws in workspaces {
                ws.qp = make();
            }
        }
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
        let np = self.map().horizon;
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
            v_prev: self.common().balance.free_coordinates(u_prev),
            demands: (k..k + np).map(|j| scenario.demand_m3h(j)).collect(),
            tariff: (k..k + np)
                .map(|j| scenario.tariff_eur_per_kwh(j))
                .collect(),
        })
    }

    /// The free-input sequence (Np · n_v) a starting point proposes.
    fn start_sequence(&self, start: StartPoint, data: &OcpData) -> Vec<f64> {
        let s = self.common();
        let (np, nv) = (s.map.horizon, s.balance.n_free());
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
                    .zip(s.input_hi)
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
        let starts_z: Vec<(StartPoint, Vec<f64>)> = self
            .settings
            .starts
            .iter()
            .map(|&start| {
                let v = self.start_sequence(start, &data);
                (start, self.map().reduce(&v, &data.v_prev))
            })
            .collect();
        let threads = self.settings.parallel_starts
            && 1e3 * self.last_solve_s >= self.settings.parallel_min_step_ms;
        if threads && self.helper.is_none() && !self.helper_refused {
            self.helper = HelperThread::start();
            self.helper_refused = self.helper.is_none();
        }
        let helper = self.helper.as_mut().filter(|_| threads);
        let (result, plan, b_scale, z) = match &mut self.form {
            Formulation::Condensed {
                structure,
                workspaces,
            } => {
                let s: &OcpStructure = structure;
                let inst = s.instance(data.clone());
                let starts = distinct(
                    starts_z
                        .iter()
                        .map(|(p, z)| (*p, inst.with_optimal_slacks(s, z))),
                );
                // Each start's first QP may begin at another start's point if its own is far
                // from feasible (the hold start often drains a tank; the warm start rarely).
                for (i, ws) in workspaces.iter_mut().enumerate().take(starts.len()) {
                    ws.feasible_hint = starts
                        .iter()
                        .enumerate()
                        .find(|(j, _)| *j != i)
                        .map(|(_, (_, w))| w.clone());
                }
                let result = solve_starts(&starts, workspaces, helper, |(p, w0), ws| {
                    let mut problem = CondensedSqp { s, inst: &inst, ws };
                    solver::solve_from(&mut problem, w0, *p, &self.settings)
                });
                let plan = Plan::new(
                    &inst.data,
                    inst.inputs(s, &result.w),
                    inst.levels(s, &result.w),
                    (s.n_inputs, s.n_tanks),
                    inst.objective_parts(s, &result.w),
                );
                let z = result.w[..s.n_z].to_vec();
                (result, plan, crate::linalg::norm_inf(&inst.b), z)
            }
            Formulation::Stagewise {
                structure,
                workspaces,
            } => {
                let s: &StagewiseStructure = structure;
                let inst = s.instance(data.clone());
                let starts = distinct(starts_z.iter().map(|(p, z)| (*p, inst.point_of(s, z))));
                let settings = &self.settings;
                let mut helper = helper;
                let mut solve_all = |attempt: Attempt, workspaces: &mut [StagewiseWorkspace]| {
                    let each =
                        solve_each(&starts, workspaces, helper.as_deref_mut(), |(p, x0), ws| {
                            let unfinished = ws.unfinished.take();
                            let mut problem = StagewiseSqp { s, inst: &inst, ws };
                            let (result, unfinished) = match attempt {
                                Attempt::InteriorPoint => {
                                    interior_point::solve_resumable(&mut problem, x0, *p, settings)
                                }
                                Attempt::Continue => {
                                    let more = settings.interior_point_extra_iterations;
                                    match unfinished {
                                        Some(from) => {
                                            let (mut result, unfinished) = interior_point::resume(
                                                &mut problem,
                                                from,
                                                more,
                                                settings,
                                            );
                                            result.info.interior_point_continuations = 1;
                                            (result, unfinished)
                                        }
                                        // This start did not stop at the cap: nothing to go on with.
                                        None => return None,
                                    }
                                }
                                Attempt::Sqp => {
                                    (solver::solve_from(&mut problem, x0, *p, settings), None)
                                }
                            };
                            ws.unfinished = unfinished;
                            Some(result)
                        });
                    each.into_iter().flatten().collect::<Vec<_>>()
                };
                let clock = std::time::Instant::now();
                let elapsed = || clock.elapsed().as_secs_f64();
                let result = if settings.method.interior_point() {
                    let mut attempts = vec![best_of(
                        solve_all(Attempt::InteriorPoint, workspaces),
                        elapsed(),
                    )];
                    // No start converged: those that stopped at the cap go on from where they
                    // stopped, then every start goes to the SQP from its starting point if none
                    // converged still. The report keeps every attempt. (Where one start converged
                    // the others are not solved again: on Barcelona at Np = 168 the SQP took 59 s
                    // for one.)
                    let converged = |attempts: &[SqpResult]| {
                        attempts.iter().any(|r| r.status == SqpStatus::Converged)
                    };
                    if !converged(&attempts) && settings.interior_point_extra_iterations > 0 {
                        let continued = solve_all(Attempt::Continue, workspaces);
                        if !continued.is_empty() {
                            attempts.push(best_of(continued, elapsed()));
                        }
                    }
                    if !converged(&attempts) {
                        let mut again = best_of(solve_all(Attempt::Sqp, workspaces), elapsed());
                        again.info.sqp_fallbacks += starts.len();
                        attempts.push(again);
                    }
                    // A start stopped at the cap is not continued once the step has its plan.
                    for ws in workspaces.iter_mut() {
                        ws.unfinished = None;
                    }
                    best_of(attempts, elapsed())
                } else {
                    best_of(solve_all(Attempt::Sqp, workspaces), elapsed())
                };
                let plan = Plan::new(
                    &inst.data,
                    inst.inputs(s, &result.w),
                    inst.simulated_levels(s, &result.w),
                    (s.n_inputs, s.n_tanks),
                    inst.objective_parts(s, &result.w),
                );
                let z = inst.reduced_inputs(s, &result.w);
                (result, plan, crate::linalg::norm_inf(&inst.b), z)
            }
        };
        let mut plan = plan;
        plan.kkt = result.kkt;
        self.last_solve_s = result.info.solve_time_s;
        let usable = match result.status {
            SqpStatus::Converged => true,
            // An unconverged but feasible iterate is a valid (if suboptimal) plan.
            SqpStatus::MaxIterations | SqpStatus::LineSearchFailed => {
                result.violation <= 1e-6 * (1.0 + b_scale)
            }
            SqpStatus::Infeasible | SqpStatus::QpFailed => false,
        };
        if usable {
            self.last_plan_v = Some(self.map().expand(&z, &data.v_prev));
            // The plan meets the bounds up to the solver's rounding (an actuator at a bound
            // can come out a few 1e-13 beyond it); the command itself is kept inside.
            let common = self.common();
            let input = plan.inputs[0]
                .iter()
                .zip(common.input_lo.iter().zip(common.input_hi))
                .map(|(u, (lo, hi))| u.clamp(*lo, *hi))
                .collect();
            return MpcStep {
                input,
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
        let input = self.fallback_input(&data);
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
    fn fallback_input(&mut self, data: &OcpData) -> Vec<f64> {
        let v_seq = self.start_sequence(StartPoint::Warm, data);
        let s = self.common();
        let d0 = &data.demands[0];
        let target = s.balance.input(d0, &v_seq[..s.balance.n_free()]);
        let input =
            qp::project_input(s.balance, d0, &target, s.input_lo, s.input_hi).unwrap_or(target);
        // Keep the shifted plan as the next warm start.
        self.last_plan_v = Some(v_seq);
        input
    }
}

impl Plan {
    /// The plan of inputs `u` and levels `h` (step-major, `sizes = (nu, nt)`).
    fn new(
        data: &OcpData,
        u: Vec<f64>,
        h: Vec<f64>,
        sizes: (usize, usize),
        parts: ObjectiveParts,
    ) -> Plan {
        Plan {
            start_step: data.start_step,
            inputs: u.chunks(sizes.0).map(|c| c.to_vec()).collect(),
            levels: h.chunks(sizes.1).map(|c| c.to_vec()).collect(),
            demands: data.demands.clone(),
            tariff: data.tariff.clone(),
            objective: parts.total(),
            parts,
            kkt: KktResiduals::default(),
        }
    }
}

/// The SQP from every start with `run`, each on its own workspace, every second one on the
/// `helper` thread when there is one (the starts are independent and a workspace carries no
/// state from one solve to the next that changes a result, so the kept result is the one of
/// one start after the other), and the best of them.
fn solve_starts<W: Send>(
    starts: &[Start],
    workspaces: &mut [W],
    helper: Option<&mut HelperThread>,
    run: impl Fn(&Start, &mut W) -> SqpResult + Sync,
) -> SqpResult {
    let clock = std::time::Instant::now();
    let results = solve_each(starts, workspaces, helper, run);
    best_of(results, clock.elapsed().as_secs_f64())
}

/// `run` on every start, each on its own workspace, every second one on the `helper` thread
/// when there is one; the outcomes in the order of the starts.
fn solve_each<W: Send, R: Send>(
    starts: &[Start],
    workspaces: &mut [W],
    helper: Option<&mut HelperThread>,
    run: impl Fn(&Start, &mut W) -> R + Sync,
) -> Vec<R> {
    let run = &run;
    let pairs = starts.iter().zip(workspaces.iter_mut());
    match helper {
        Some(helper) if starts.len() > 1 => {
            // The helper takes every second start, this thread the others.
            let (here, beside): (Vec<_>, Vec<_>) = pairs.enumerate().partition(|(i, _)| i % 2 == 0);
            let solve = |pairs: Vec<(usize, (&Start, &mut W))>| {
                let solved = pairs
                    .into_iter()
                    .map(|(i, (start, ws))| (i, run(start, ws)));
                solved.collect::<Vec<_>>()
            };
            let (mut all, here) = helper.run_beside(|| solve(beside), || solve(here));
            all.extend(here);
            all.sort_by_key(|(i, _)| *i);
            all.into_iter().map(|(_, result)| result).collect()
        }
        _ => pairs.map(|(start, ws)| run(start, ws)).collect(),
    }
}

/// What [`Mpc::step`] asks of each start of the stage-wise OCP.
#[derive(Clone, Copy)]
enum Attempt {
    /// The interior-point method from the start.
    InteriorPoint,
    /// The interior-point run that stopped at its cap, continued.
    Continue,
    /// The SQP from the start.
    Sqp,
}

/// A starting point and the first iterate from it.
type Start = (StartPoint, Vec<f64>);

/// The starting points without repeats (without a previous plan the warm start is the hold
/// start: it is solved once).
fn distinct(starts: impl Iterator<Item = (StartPoint, Vec<f64>)>) -> Vec<(StartPoint, Vec<f64>)> {
    let mut out: Vec<(StartPoint, Vec<f64>)> = Vec::new();
    for (start, x) in starts {
        if !out.iter().any(|(_, y)| *y == x) {
            out.push((start, x));
        }
    }
    out
}
