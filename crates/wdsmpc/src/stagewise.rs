//! The OCP in stage-wise form, for large networks and long horizons.
//!
//! The condensed OCP ([`crate::ocp`]) writes every input and level as a dense affine map of the
//! blocked null-space coordinates `z`; its matrices grow as `(Np · n_v)²` and fill the QP's KKT
//! system. Here nothing is condensed. The variables are
//!
//! ```text
//! x = [ b_0 … b_{nb−1} | y_0 … y_{Np−1} | ξ_lo | ξ_hi ]
//! ```
//!
//! with `b_i = N z_i` the blocked quantity of block `i` written in actuator flows (one entry per
//! actuator), `y_j` the levels after step `j` and the band slacks. The inputs are sparse affine
//! maps of `b` through the blocking matrix: `u_j = o_j + Σ_i S[j][i] b_i`, with
//! `o_j = P d_j (+ N v_{−1} for the delta strategies)`. Every row of the QP is sparse:
//!
//! ```text
//! E_r b_i = 0                                   junction balance (independent rows r of E)
//! y_j − y_{j−1} − F Σ_i S[j][i] b_i = F o_j + G d_j    tank dynamics (y_{−1} = h(k))
//! lo − o_j ≤ Σ_i S[j][i] b_i ≤ hi − o_j         actuator bounds (actuators with a free part)
//! level bounds, soft band and ξ ≥ 0 on y and ξ
//! ```
//!
//! The feasible set and the objective are those of the condensed OCP (`b_i` ranges over the null
//! space of `E` exactly as `N z_i` does), so both have the same solutions. The Hessian is
//! separable per actuator: on the `b` entries of actuator `a` it is the `nb × nb` matrix
//! `M_a = 2 w_Δ DᵀD + Σ_j c_j S_jᵀ S_j` (`D = ΔS`, `c_j` the pump curvature, for pumps only),
//! and diagonal on `y` and `ξ`. The pumps' negative curvature is kept as far as each `M_a` stays
//! positive definite (scaled by 1, ½, ¼, ⅛, else dropped; at a flow bound dropped at once), so
//! the QP is convex. Clarabel solves it with one symbolic factorisation for the structure.

mod reduced_kkt;

pub use reduced_kkt::ReducedKkt;

use std::sync::Arc;

use crate::blocking::BlockingMap;
use crate::linalg::{self, Mat};
use crate::model::{JunctionBalance, TankDynamics, Taylor2};
use crate::mpc::{SlackPenalty, Weights};
use crate::network::Network;
use crate::ocp::{
    add_negative_curvature, largest_fraction, Convexification, ObjectiveParts, OcpData, OcpPump,
};
use crate::solver::interior_point::{BarrierProblem, NewtonSystem, Unfinished, BARRIER_REFINEMENT};
use crate::solver::ordering::StagedOrdering;
use crate::solver::qp::{ClarabelQp, Constraints, QpOutcome, RowMajor};
use crate::solver::settings::{KktForm, QpSettings, SqpSettings};
use crate::solver::sparse_kkt::SparseKkt;
use crate::solver::sqp::SqpProblem;
use crate::solver::working_set::{upper_symmetric_mul, WorkingSetQp, WorkingSetStats};

/// What a constraint row of the stage-wise OCP says (its right-hand side depends on it).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Row {
    Balance,
    Dynamics { step: usize, tank: usize },
    InputUpper { step: usize, input: usize },
    InputLower { step: usize, input: usize },
    LevelUpper { tank: usize },
    LevelLower { tank: usize },
    BandUpper { tank: usize },
    BandLower { tank: usize },
    SlackNonNegative,
}

/// The structure of the stage-wise OCP: sizes, sparse rows and the Hessian pattern.
#[derive(Clone, Debug)]
pub struct StagewiseStructure {
    pub horizon: usize,
    pub n_tanks: usize,
    pub n_inputs: usize,
    pub n_blocks: usize,
    /// All variables: `nb · nu + 3 · Np · nt`.
    pub n_x: usize,
    pub map: BlockingMap,
    pub balance: JunctionBalance,
    pub dynamics: TankDynamics,
    pub pumps: Vec<OcpPump>,
    pub weights: Weights,
    pub slack: SlackPenalty,
    pub sample_time_h: f64,
    pub input_lo: Vec<f64>,
    pub input_hi: Vec<f64>,
    level_min: Vec<f64>,
    level_max: Vec<f64>,
    safety_min: Vec<f64>,
    safety_max: Vec<f64>,
    level_ref: Vec<f64>,
    /// Per step `j`, the nonzeros `(i, S[j][i])` of the blocking matrix.
    s_terms: Vec<Vec<(usize, f64)>>,
    /// The terms of `Σ_j c_j s_j s_jᵀ` entry by entry (see [`OuterTerms`]).
    outer_terms: OuterTerms,
    /// Per step `j`, the nonzeros `(i, D[j][i])` of `D = ΔS` (the map of `Δu`).
    d_terms: Vec<Vec<(usize, f64)>>,
    /// `2 w_Δ DᵀD` (nb × nb), the smoothness part of every `M_a`.
    smoothness_block: Mat,
    /// The constraint rows: `n_equalities` equalities first, then `A x ≤ b`; and the same
    /// rows stored row by row. Every start's interior-point run and reduced Newton system read
    /// these (a copy of each per start took 20–55 MiB of the Barcelona-size peak at Np = 168).
    pub constraints: Arc<Constraints>,
    pub row_major: Arc<RowMajor>,
    pub n_equalities: usize,
    rows: Vec<Row>,
    /// Upper-triangle CSC pattern of the Hessian.
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    /// For each pump (in `pumps` order) the rows `i ≤ k` of `M_a` in the pattern of column `k`.
    pump_pattern: Vec<Vec<usize>>,
    /// For each actuator that is not a pump, the same.
    other_pattern: Vec<Vec<usize>>,
    /// Actuator → index in `pumps`.
    pump_of_input: Vec<Option<usize>>,
    /// Per step and actuator (step-major), its lower and upper bound rows, if it has a free part.
    bound_rows: Vec<Option<(usize, usize)>>,
    /// Per row: whether it is a pump's flow bound, whose barrier term the interior-point
    /// Hessian carries ([`BarrierProblem::condensed_rows`]).
    pump_bound: Vec<bool>,
    /// The stages of the variables and the ordering chosen for the sparse KKT systems of this
    /// pattern, shared by every start's Newton system and working set.
    kkt_ordering: StagedOrdering,
}

/// Offsets and right-hand side of one horizon.
#[derive(Clone, Debug)]
pub struct StagewiseInstance {
    pub data: OcpData,
    /// `o_j` (Np · nu, step-major).
    offset: Vec<f64>,
    /// `o_j − o_{j−1}` with `o_{−1} = u(k−1)`.
    offset_delta: Vec<f64>,
    /// Right-hand side of every row.
    pub b: Vec<f64>,
    /// `w_e ψ_j Ts` per step.
    econ_weight: Vec<f64>,
}

impl StagewiseStructure {
    pub fn new(
        network: &Network,
        sample_time_h: f64,
        weights: &Weights,
        slack: &SlackPenalty,
        map: BlockingMap,
    ) -> Self {
        let balance = JunctionBalance::new(network);
        let dynamics = TankDynamics::new(network, sample_time_h);
        let (np, nt, nu) = (map.horizon, network.n_tanks(), network.n_inputs());
        let nb = map.n_blocks();
        let nonzeros = |m: &Mat, j: usize| -> Vec<(usize, f64)> {
            m.row(j)
                .iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(i, v)| (i, *v))
                .collect()
        };
        let s_terms: Vec<Vec<(usize, f64)>> = (0..np).map(|j| nonzeros(&map.s, j)).collect();
        let mut delta = map.s.clone();
        for j in (1..np).rev() {
            for i in 0..nb {
                delta[(j, i)] -= map.s[(j - 1, i)];
            }
        }
        let d_terms: Vec<Vec<(usize, f64)>> = (0..np).map(|j| nonzeros(&delta, j)).collect();
        let mut smoothness_block = delta.gram();
        for i in 0..nb {
            smoothness_block
                .row_mut(i)
                .iter_mut()
                .for_each(|v| *v *= 2.0 * weights.smoothness);
        }
        let pumps = OcpPump::of_network(network);
        let mut pump_of_input = vec![None; nu];
        for (k, p) in pumps.iter().enumerate() {
            pump_of_input[p.input] = Some(k);
        }
        let tanks = &network.tanks;
        let mut s = StagewiseStructure {
            horizon: np,
            n_tanks: nt,
            n_inputs: nu,
            n_blocks: nb,
            n_x: nb * nu + 3 * np * nt,
            map,
            balance,
            dynamics,
            pumps,
            weights: weights.clone(),
            slack: slack.clone(),
            sample_time_h,
            input_lo: network.input_lower(),
            input_hi: network.input_upper(),
            level_min: tanks.iter().map(|t| t.level_min_m).collect(),
            level_max: tanks.iter().map(|t| t.level_max_m).collect(),
            safety_min: tanks.iter().map(|t| t.safety_min_m).collect(),
            safety_max: tanks.iter().map(|t| t.safety_max_m).collect(),
            level_ref: tanks.iter().map(|t| t.level_ref_m).collect(),
            outer_terms: OuterTerms::of(&s_terms, nb),
            s_terms,
            d_terms,
            smoothness_block,
            constraints: Arc::new(Constraints::from_rows(0, &[])),
            row_major: Arc::new(Constraints::from_rows(0, &[]).rows()),
            n_equalities: 0,
            rows: Vec::new(),
            p_colptr: Vec::new(),
            p_rowval: Vec::new(),
            pump_pattern: Vec::new(),
            other_pattern: Vec::new(),
            pump_of_input,
            bound_rows: vec![None; np * nu],
            pump_bound: Vec::new(),
            kkt_ordering: StagedOrdering::new(Vec::new()),
        };
        s.build_constraints();
        s.build_hessian_pattern();
        s.kkt_ordering = StagedOrdering::new(s.variable_stages());
        s
    }

    fn b_col(&self, block: usize, input: usize) -> usize {
        block * self.n_inputs + input
    }

    fn n_b(&self) -> usize {
        self.n_blocks * self.n_inputs
    }

    /// Column of the level of tank `tank` after step `step`.
    pub fn y_col(&self, step: usize, tank: usize) -> usize {
        self.n_b() + step * self.n_tanks + tank
    }

    /// Column of the lower (`side = 0`) or upper (`side = 1`) band slack.
    pub fn slack_col(&self, side: usize, step: usize, tank: usize) -> usize {
        self.n_b() + (1 + side) * self.horizon * self.n_tanks + step * self.n_tanks + tank
    }

    /// The stage of each variable, for the ordering of the sparse KKT systems: a block's
    /// quantity at the first step of its block, a level and a band slack at their step.
    fn variable_stages(&self) -> Vec<usize> {
        let mut block_start = vec![self.horizon.saturating_sub(1); self.n_blocks];
        for (j, terms) in self.s_terms.iter().enumerate() {
            for &(i, _) in terms {
                block_start[i] = block_start[i].min(j);
            }
        }
        let mut stages = vec![0; self.n_x];
        for (c, stage) in stages.iter_mut().enumerate().take(self.n_b()) {
            *stage = block_start[c / self.n_inputs];
        }
        for j in 0..self.horizon {
            for t in 0..self.n_tanks {
                stages[self.y_col(j, t)] = j;
                stages[self.slack_col(0, j, t)] = j;
                stages[self.slack_col(1, j, t)] = j;
            }
        }
        stages
    }

    /// Whether actuator `a` has a free part (a nonzero row of `N`); the balance fixes the others.
    fn is_free(&self, a: usize) -> bool {
        self.balance.n.row(a).iter().any(|v| v.abs() > 1e-12)
    }

    fn build_constraints(&mut self) {
        let (np, nt, nu, nb) = (self.horizon, self.n_tanks, self.n_inputs, self.n_blocks);
        let mut rows: Vec<Vec<(usize, f64)>> = Vec::new();
        let mut kinds = Vec::new();
        let e = &self.balance.e;
        for i in 0..nb {
            for r in linalg::independent_rows(e) {
                rows.push(
                    (0..nu)
                        .filter(|&a| e[(r, a)] != 0.0)
                        .map(|a| (self.b_col(i, a), e[(r, a)]))
                        .collect(),
                );
                kinds.push(Row::Balance);
            }
        }
        let free: Vec<bool> = (0..nu).map(|a| self.is_free(a)).collect();
        let f = &self.dynamics.f_u;
        for j in 0..np {
            for t in 0..nt {
                let mut row = vec![(self.y_col(j, t), 1.0)];
                if j > 0 {
                    row.push((self.y_col(j - 1, t), -1.0));
                }
                for a in (0..nu).filter(|&a| free[a] && f[(t, a)] != 0.0) {
                    for &(i, sji) in &self.s_terms[j] {
                        row.push((self.b_col(i, a), -f[(t, a)] * sji));
                    }
                }
                rows.push(row);
                kinds.push(Row::Dynamics { step: j, tank: t });
            }
        }
        self.n_equalities = rows.len();
        for j in 0..np {
            for a in (0..nu).filter(|&a| free[a]) {
                let row: Vec<(usize, f64)> = self.s_terms[j]
                    .iter()
                    .map(|&(i, sji)| (self.b_col(i, a), sji))
                    .collect();
                self.bound_rows[j * nu + a] = Some((rows.len(), rows.len() + 1));
                rows.push(row.iter().map(|&(c, v)| (c, -v)).collect());
                kinds.push(Row::InputLower { step: j, input: a });
                rows.push(row);
                kinds.push(Row::InputUpper { step: j, input: a });
            }
        }
        for j in 0..np {
            for t in 0..nt {
                let y = self.y_col(j, t);
                rows.push(vec![(y, 1.0)]);
                kinds.push(Row::LevelUpper { tank: t });
                rows.push(vec![(y, -1.0)]);
                kinds.push(Row::LevelLower { tank: t });
                rows.push(vec![(y, -1.0), (self.slack_col(0, j, t), -1.0)]);
                kinds.push(Row::BandLower { tank: t });
                rows.push(vec![(y, 1.0), (self.slack_col(1, j, t), -1.0)]);
                kinds.push(Row::BandUpper { tank: t });
            }
        }
        for c in self.slack_col(0, 0, 0)..self.n_x {
            rows.push(vec![(c, -1.0)]);
            kinds.push(Row::SlackNonNegative);
        }
        let constraints = Constraints::from_rows(self.n_x, &rows);
        self.row_major = Arc::new(constraints.rows());
        self.constraints = Arc::new(constraints);
        self.pump_bound = kinds
            .iter()
            .map(|k| match *k {
                Row::InputLower { input, .. } | Row::InputUpper { input, .. } => {
                    self.pump_of_input[input].is_some()
                }
                _ => false,
            })
            .collect();
        self.rows = kinds;
    }

    /// The pattern of `M_a` column by column (rows `i ≤ k`): the smoothness block, the diagonal,
    /// and for pumps every pair of blocks that share a step.
    fn block_pattern(&self, pump: bool) -> Vec<Vec<usize>> {
        let nb = self.n_blocks;
        let mut mark = vec![vec![false; nb]; nb];
        for (k, col) in mark.iter_mut().enumerate() {
            col[k] = true;
            for (i, m) in col.iter_mut().enumerate().take(k) {
                *m |= self.smoothness_block[(i, k)] != 0.0;
            }
        }
        if pump {
            for terms in &self.s_terms {
                for &(k, _) in terms {
                    for &(i, _) in terms.iter().filter(|(i, _)| *i <= k) {
                        mark[k][i] = true;
                    }
                }
            }
        }
        mark.iter()
            .map(|col| (0..nb).filter(|&i| col[i]).collect())
            .collect()
    }

    fn build_hessian_pattern(&mut self) {
        self.pump_pattern = self.block_pattern(true);
        self.other_pattern = self.block_pattern(false);
        let (nu, nb) = (self.n_inputs, self.n_blocks);
        let mut colptr = vec![0];
        let mut rowval = Vec::new();
        for k in 0..nb {
            for a in 0..nu {
                let pattern = match self.pump_of_input[a] {
                    Some(_) => &self.pump_pattern[k],
                    None => &self.other_pattern[k],
                };
                rowval.extend(pattern.iter().map(|&i| self.b_col(i, a)));
                colptr.push(rowval.len());
            }
        }
        for c in self.n_b()..self.n_x {
            rowval.push(c);
            colptr.push(rowval.len());
        }
        self.p_colptr = colptr;
        self.p_rowval = rowval;
    }

    /// Offsets and right-hand side for one horizon.
    pub fn instance(&self, data: OcpData) -> StagewiseInstance {
        let (np, nt, nu) = (self.horizon, self.n_tanks, self.n_inputs);
        let carried = if self.map.cumulative {
            self.balance.n.mul_vec(&data.v_prev)
        } else {
            vec![0.0; nu]
        };
        let mut offset = Vec::with_capacity(np * nu);
        let mut free_change = Vec::with_capacity(np * nt);
        for d in &data.demands {
            let mut o = self.balance.p.mul_vec(d);
            linalg::axpy(1.0, &carried, &mut o);
            free_change.extend(self.dynamics.step(&vec![0.0; nt], &o, d));
            offset.extend(o);
        }
        let mut offset_delta = offset.clone();
        for j in 0..np {
            for a in 0..nu {
                offset_delta[j * nu + a] -= if j == 0 {
                    data.u_prev[a]
                } else {
                    offset[(j - 1) * nu + a]
                };
            }
        }
        let b = self
            .rows
            .iter()
            .map(|row| match *row {
                Row::Balance | Row::SlackNonNegative => 0.0,
                Row::Dynamics { step, tank } => {
                    free_change[step * nt + tank] + if step == 0 { data.level0[tank] } else { 0.0 }
                }
                Row::InputUpper { step, input } => self.input_hi[input] - offset[step * nu + input],
                Row::InputLower { step, input } => offset[step * nu + input] - self.input_lo[input],
                Row::LevelUpper { tank } => self.level_max[tank],
                Row::LevelLower { tank } => -self.level_min[tank],
                Row::BandUpper { tank } => self.safety_max[tank],
                Row::BandLower { tank } => -self.safety_min[tank],
            })
            .collect();
        let econ_weight = data
            .tariff
            .iter()
            .map(|psi| self.weights.economic * psi * self.sample_time_h)
            .collect();
        StagewiseInstance {
            data,
            offset,
            offset_delta,
            b,
            econ_weight,
        }
    }

    /// A fresh workspace for this structure, its SQP's QP backends to be made from `settings`
    /// at their first use.
    pub fn workspace(&self, settings: &QpSettings) -> StagewiseWorkspace {
        StagewiseWorkspace {
            qp_settings: settings.clone(),
            sqp_backends: None,
            barrier_kkt: None,
            p_values: vec![0.0; self.p_rowval.len()],
            block: Mat::zeros(self.n_blocks, self.n_blocks),
            base: Mat::zeros(self.n_blocks, self.n_blocks),
            negative: Mat::zeros(self.n_blocks, self.n_blocks),
            evaluation: Evaluation::default(),
            scratch: (Vec::new(), Vec::new()),
            lanes: Lanes::default(),
            convexification: Convexification::default(),
            exact_curvature: false,
            unfinished: None,
        }
    }

    /// The SQP's QP backends: Clarabel on the Hessian's pattern, and the working-set solver
    /// where `settings` asks for it. Each holds its own copy of the rows.
    fn sqp_backends(&self, settings: &QpSettings) -> SqpBackends {
        SqpBackends {
            qp: ClarabelQp::sparse(
                self.p_colptr.clone(),
                self.p_rowval.clone(),
                Constraints::clone(&self.constraints),
                self.n_equalities,
                settings.clone(),
            ),
            guess: self.working_set_enabled(settings).then(|| {
                WorkingSetQp::new(
                    self.p_colptr.clone(),
                    self.p_rowval.clone(),
                    Constraints::clone(&self.constraints),
                    self.n_equalities,
                    settings.tolerance,
                )
                .over_stages(self.kkt_ordering.clone())
            }),
        }
    }

    fn working_set_enabled(&self, settings: &QpSettings) -> bool {
        settings.working_set.enabled(self.constraints.n_rows())
    }
}

impl StagewiseWorkspace {
    /// What the working-set solves did (`None` where `qp.working_set` is off; all zero before
    /// the SQP's first QP).
    pub fn working_set_stats(&self, s: &StagewiseStructure) -> Option<WorkingSetStats> {
        match &self.sqp_backends {
            Some(backends) => backends.guess.as_ref().map(WorkingSetQp::stats),
            None => s
                .working_set_enabled(&self.qp_settings)
                .then(WorkingSetStats::default),
        }
    }
}

/// The SQP's QP backends of one workspace, made at the SQP's first QP: the interior point,
/// which solves the stage-wise OCP unless it fails, needs neither.
struct SqpBackends {
    qp: ClarabelQp,
    /// The last QP's working set, tried before Clarabel (`qp.working_set`).
    guess: Option<WorkingSetQp>,
}

/// One start's workspace: the interior point's Newton system and the SQP's QP backends, each
/// made at its first use, and the buffers reused at every iteration.
pub struct StagewiseWorkspace {
    /// The settings the SQP's QP backends are made with, and the backends once made.
    qp_settings: QpSettings,
    sqp_backends: Option<SqpBackends>,
    /// The interior-point method's Newton system, made at its first use.
    barrier_kkt: Option<BarrierKkt>,
    p_values: Vec<f64>,
    /// One `M_a` at a time, ...
    block: Mat,
    /// ... the block every actuator starts from, and the negative curvature kept apart.
    base: Mat,
    negative: Mat,
    /// What the objective, its gradient and the Hessian compute on their way.
    evaluation: Evaluation,
    /// Scratch space of the curvature rule: the interior point's, and the SQP's.
    scratch: (Vec<f64>, Vec<f64>),
    /// `LANES` pumps' weights and blocks at a time (see [`OuterTerms::add_to_lanes`]).
    lanes: Lanes,
    convexification: Convexification,
    /// Whether the interior point's next Hessian keeps all of the pumps' curvature.
    exact_curvature: bool,
    /// The interior-point run of this workspace's start that stopped at its iteration cap, to
    /// be continued (`interior_point_extra_iterations`).
    pub unfinished: Option<Unfinished>,
}

/// The inputs `u` and their increments `du` at one point (Np · nu each), and the objective's
/// gradient in `u`, kept from one evaluation to the next. The inputs and each pump's power
/// are those of the last point [`Evaluation::at`] was given: the objective, the gradient and
/// the Hessian each need them, an interior-point iteration takes all three at the point its
/// line search accepted, and so computes them once.
#[derive(Default)]
struct Evaluation {
    /// The point and the instance's input offsets `u` and `power` are of (compared bit for
    /// bit; empty before the first).
    x: Vec<f64>,
    offset: Vec<f64>,
    u: Vec<f64>,
    /// Per step `j` and pump `k` (in `pumps` order), at `j · n_pumps + k`.
    power: Vec<Taylor2>,
    du: Vec<f64>,
    gu: Vec<f64>,
}

impl Evaluation {
    /// Makes `u` and `power` those of `inst` at `x`, unless they are already.
    fn at(&mut self, s: &StagewiseStructure, inst: &StagewiseInstance, x: &[f64]) {
        if linalg::same_bits(&self.x, x) && linalg::same_bits(&self.offset, &inst.offset) {
            return;
        }
        self.x.clear();
        self.x.extend_from_slice(x);
        self.offset.clone_from(&inst.offset);
        inst.inputs_into(s, x, &mut self.u);
        self.power.clear();
        // At its size at once: grown by doubling, the large blocks it passed through raised the
        // peak resident memory at Np = 168 by some 14 MiB.
        self.power.reserve(s.horizon * s.pumps.len());
        for j in 0..s.horizon {
            for p in &s.pumps {
                let q = self.u[j * s.n_inputs + p.input];
                self.power.push(p.curve.power_kw_extended(q, p.lo, p.hi));
            }
        }
    }

    /// Pump `k`'s power at step `j` (after [`Self::at`]).
    fn power(&self, s: &StagewiseStructure, j: usize, k: usize) -> Taylor2 {
        self.power[j * s.pumps.len() + k]
    }
}

impl StagewiseInstance {
    /// The inputs over the horizon (Np · nu, step-major) of the variables `x`.
    pub fn inputs(&self, s: &StagewiseStructure, x: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.inputs_into(s, x, &mut out);
        out
    }

    /// [`Self::inputs`] into `out` (its storage kept).
    fn inputs_into(&self, s: &StagewiseStructure, x: &[f64], out: &mut Vec<f64>) {
        self.mapped_into(s, x, &s.s_terms, &self.offset, out);
    }

    /// The input increments `u_j − u_{j−1}` (Np · nu) into `out` (its storage kept).
    fn increments_into(&self, s: &StagewiseStructure, x: &[f64], out: &mut Vec<f64>) {
        self.mapped_into(s, x, &s.d_terms, &self.offset_delta, out);
    }

    /// `out = offset + Σ_i terms[j][i] x_i` per step `j` (Np · nu): the inputs or their
    /// increments, `out`'s storage kept.
    fn mapped_into(
        &self,
        s: &StagewiseStructure,
        x: &[f64],
        terms: &[Vec<(usize, f64)>],
        offset: &[f64],
        out: &mut Vec<f64>,
    ) {
        let nu = s.n_inputs;
        out.clear();
        out.extend_from_slice(offset);
        for (j, terms) in terms.iter().enumerate() {
            let uj = &mut out[j * nu..(j + 1) * nu];
            for &(i, c) in terms {
                linalg::axpy(c, &x[i * nu..(i + 1) * nu], uj);
            }
        }
    }

    /// The levels after each step (Np · nt) simulated from the inputs of `x`.
    pub fn simulated_levels(&self, s: &StagewiseStructure, x: &[f64]) -> Vec<f64> {
        let u = self.inputs(s, x);
        let mut level = self.data.level0.clone();
        let mut out = Vec::with_capacity(s.horizon * s.n_tanks);
        for (j, d) in self.data.demands.iter().enumerate() {
            level = s
                .dynamics
                .step(&level, &u[j * s.n_inputs..(j + 1) * s.n_inputs], d);
            out.extend_from_slice(&level);
        }
        out
    }

    /// The variables for reduced inputs `z` (n_blocks · n_v, as in [`crate::blocking`]): `b_i =
    /// N z_i`, the simulated levels and each slack at its optimal value.
    pub fn point_of(&self, s: &StagewiseStructure, z: &[f64]) -> Vec<f64> {
        let (nu, nv) = (s.n_inputs, s.balance.n_free());
        let mut x = vec![0.0; s.n_x];
        for i in 0..s.n_blocks {
            let bi = s.balance.n.mul_vec(&z[i * nv..(i + 1) * nv]);
            x[i * nu..(i + 1) * nu].copy_from_slice(&bi);
        }
        let levels = self.simulated_levels(s, &x);
        for j in 0..s.horizon {
            for t in 0..s.n_tanks {
                let h = levels[j * s.n_tanks + t];
                x[s.y_col(j, t)] = h;
                x[s.slack_col(0, j, t)] = (s.safety_min[t] - h).max(0.0);
                x[s.slack_col(1, j, t)] = (h - s.safety_max[t]).max(0.0);
            }
        }
        x
    }

    /// The reduced inputs `z_i = Nᵀ b_i` of `x` (exact when `b_i` is in the null space of `E`).
    pub fn reduced_inputs(&self, s: &StagewiseStructure, x: &[f64]) -> Vec<f64> {
        let nu = s.n_inputs;
        (0..s.n_blocks)
            .flat_map(|i| s.balance.free_coordinates(&x[i * nu..(i + 1) * nu]))
            .collect()
    }

    pub fn objective_parts(&self, s: &StagewiseStructure, x: &[f64]) -> ObjectiveParts {
        self.objective_parts_in(s, x, &mut Evaluation::default())
    }

    /// [`Self::objective_parts`], the inputs and their increments in `scratch`.
    fn objective_parts_in(
        &self,
        s: &StagewiseStructure,
        x: &[f64],
        scratch: &mut Evaluation,
    ) -> ObjectiveParts {
        scratch.at(s, self, x);
        let mut parts = ObjectiveParts::default();
        for j in 0..s.horizon {
            for k in 0..s.pumps.len() {
                parts.economic += self.econ_weight[j] * scratch.power(s, j, k).value;
            }
            for t in 0..s.n_tanks {
                let e = x[s.y_col(j, t)] - s.level_ref[t];
                parts.safety += s.weights.safety * e * e;
            }
        }
        self.increments_into(s, x, &mut scratch.du);
        let du = &scratch.du;
        parts.smoothness = s.weights.smoothness * linalg::dot(du, du);
        for &xi in &x[s.slack_col(0, 0, 0)..] {
            parts.slack += s.slack.linear * xi + s.slack.quadratic * xi * xi;
        }
        parts
    }

    pub fn gradient(&self, s: &StagewiseStructure, x: &[f64]) -> Vec<f64> {
        let mut g = Vec::new();
        self.gradient_into(s, x, &mut Evaluation::default(), &mut g);
        g
    }

    /// [`Self::gradient`] into `g`, its inputs, increments and their gradient in `scratch`.
    fn gradient_into(
        &self,
        s: &StagewiseStructure,
        x: &[f64],
        scratch: &mut Evaluation,
        g: &mut Vec<f64>,
    ) {
        let nu = s.n_inputs;
        scratch.at(s, self, x);
        self.increments_into(s, x, &mut scratch.du);
        let (power, du, gu) = (&scratch.power, &mut scratch.du, &mut scratch.gu);
        du.iter_mut().for_each(|v| *v *= 2.0 * s.weights.smoothness);
        // ∂f/∂u_j (economic part), then both pulled back onto b through S and D.
        gu.clear();
        gu.resize(s.horizon * nu, 0.0);
        let n_pumps = s.pumps.len();
        for j in 0..s.horizon {
            for (k, p) in s.pumps.iter().enumerate() {
                gu[j * nu + p.input] = self.econ_weight[j] * power[j * n_pumps + k].d1;
            }
        }
        g.clear();
        g.resize(s.n_x, 0.0);
        for j in 0..s.horizon {
            for &(i, c) in &s.s_terms[j] {
                linalg::axpy(c, &gu[j * nu..(j + 1) * nu], &mut g[i * nu..(i + 1) * nu]);
            }
            for &(i, c) in &s.d_terms[j] {
                linalg::axpy(c, &du[j * nu..(j + 1) * nu], &mut g[i * nu..(i + 1) * nu]);
            }
            for t in 0..s.n_tanks {
                let c = s.y_col(j, t);
                g[c] = 2.0 * s.weights.safety * (x[c] - s.level_ref[t]);
            }
        }
        for c in s.slack_col(0, 0, 0)..s.n_x {
            g[c] = s.slack.linear + 2.0 * s.slack.quadratic * x[c];
        }
    }

    /// The QP Hessian's upper triangle at `x` on the structure's pattern (see the module doc
    /// for the convexification), written into `ws.p_values`.
    ///
    /// With `barrier` (one weight `y_r / s_r` per row, for the interior-point method), each
    /// pump's block also carries the barrier terms `Σ_r w_r a_r a_rᵀ` of its own flow bounds,
    /// and the convexification keeps the negative curvature as far as that sum stays positive
    /// definite: near a bound the barrier's curvature makes room for the pump's, where the SQP
    /// has to drop it.
    fn fill_hessian(
        &self,
        s: &StagewiseStructure,
        x: &[f64],
        regularization: f64,
        barrier: Option<&[f64]>,
        ws: &mut StagewiseWorkspace,
    ) {
        let (nu, nb) = (s.n_inputs, s.n_blocks);
        ws.evaluation.at(s, self, x);
        let u = &ws.evaluation.u;
        // Column k of actuator a starts at p_colptr[k·nu + a].
        let write = |values: &mut [f64], m: &Mat, a: usize, pattern: &[Vec<usize>]| {
            for (k, rows) in pattern.iter().enumerate() {
                let start = s.p_colptr[k * nu + a];
                for (slot, &i) in rows.iter().enumerate() {
                    values[start + slot] = m[(i, k)];
                }
            }
        };
        let (base, negative) = (&mut ws.base, &mut ws.negative);
        base.clone_from(&s.smoothness_block);
        for i in 0..nb {
            base[(i, i)] += regularization;
        }
        for a in (0..nu).filter(|&a| s.pump_of_input[a].is_none()) {
            write(&mut ws.p_values, base, a, &s.other_pattern);
        }
        // The pumps in groups of `LANES`, whose blocks' sums over the steps are formed side by
        // side (`OuterTerms::add_to_lanes`), then each pump's curvature rule in pump order.
        let lanes = &mut ws.lanes;
        for (group, pumps) in s.pumps.chunks(LANES).enumerate() {
            lanes.positive.clear();
            lanes.positive.resize(s.horizon, [0.0; LANES]);
            lanes.concave.clear();
            lanes.concave.resize(s.horizon, [0.0; LANES]);
            let mut any_negative = [false; LANES];
            for (l, p) in pumps.iter().enumerate() {
                let k = group * LANES + l;
                for j in 0..s.horizon {
                    let q = u[j * nu + p.input];
                    let c = self.econ_weight[j] * ws.evaluation.power(s, j, k).d2;
                    let at_bound = barrier.is_none()
                        && (q - p.lo).abs().min((p.hi - q).abs()) <= 1e-6 * (p.hi - p.lo);
                    // This step's terms are multiples of s_j s_jᵀ: the barrier's and a
                    // positive curvature into the block, a negative curvature kept apart.
                    let mut weight = match (barrier, s.bound_rows[j * nu + p.input]) {
                        (Some(w), Some((lo, hi))) => w[lo] + w[hi],
                        _ => 0.0,
                    };
                    let mut negative_weight = 0.0;
                    if c > 0.0 {
                        weight += c;
                    } else if c < 0.0 && !at_bound {
                        any_negative[l] = true;
                        negative_weight = c;
                    }
                    lanes.positive[j][l] = weight;
                    lanes.concave[j][l] = negative_weight;
                }
            }
            lanes.blocks.clear();
            lanes
                .blocks
                .extend(base.as_slice().iter().map(|&v| [v; LANES]));
            s.outer_terms
                .add_to_lanes(&mut lanes.blocks, &lanes.positive);
            if any_negative.contains(&true) {
                lanes.negatives.clear();
                lanes.negatives.resize(nb * nb, [0.0; LANES]);
                s.outer_terms
                    .add_to_lanes(&mut lanes.negatives, &lanes.concave);
            }
            for (l, p) in pumps.iter().enumerate() {
                let any_negative = any_negative[l];
                copy_lane(&lanes.blocks, l, ws.block.as_mut_slice());
                if any_negative {
                    copy_lane(&lanes.negatives, l, negative.as_mut_slice());
                }
                if any_negative && barrier.is_some() && ws.exact_curvature {
                    linalg::axpy(1.0, negative.as_slice(), ws.block.as_mut_slice());
                } else if any_negative && barrier.is_some() {
                    let (trial, work) = (&mut ws.scratch.0, &mut ws.scratch.1);
                    keep_half_of_the_curvature(&mut ws.block, negative, trial, work);
                } else if any_negative {
                    // The search starts from θ = 1 here, its common answer on Barcelona.
                    ws.convexification.fraction_guess = 0;
                    add_negative_curvature(&mut ws.block, negative, &mut ws.convexification);
                }
                write(&mut ws.p_values, &ws.block, p.input, &s.pump_pattern);
            }
        }
        // Diagonal on the levels and the slacks, one entry per column in the pattern.
        let (first_y, first_slack) = (s.p_colptr[nb * nu], s.p_colptr[s.slack_col(0, 0, 0)]);
        ws.p_values[first_y..first_slack].fill(2.0 * s.weights.safety);
        ws.p_values[first_slack..].fill(2.0 * s.slack.quadratic);
    }
}

/// The interior-point method's Newton system, as [`SqpSettings::kkt_system`] chose it.
enum BarrierKkt {
    Full(Box<SparseKkt>),
    Reduced(Box<ReducedKkt>),
}

/// The stage-wise OCP of one horizon with its QP backend, for [`crate::solver::sqp`].
pub struct StagewiseSqp<'a> {
    pub s: &'a StagewiseStructure,
    pub inst: &'a StagewiseInstance,
    pub ws: &'a mut StagewiseWorkspace,
}

impl StagewiseSqp<'_> {
    /// The QP model of a step `d` at `x` (gradient `g`): `gᵀd + ½ dᵀBd` with `B` the
    /// convexified Hessian [`SqpProblem::qp_step`] builds there.
    pub fn qp_model(&mut self, x: &[f64], g: &[f64], d: &[f64], settings: &SqpSettings) -> f64 {
        let (s, inst) = (self.s, self.inst);
        inst.fill_hessian(s, x, settings.hessian_regularization, None, self.ws);
        let bd = upper_symmetric_mul(&s.p_colptr, &s.p_rowval, &self.ws.p_values, d);
        linalg::dot(g, d) + 0.5 * linalg::dot(d, &bd)
    }
}

impl SqpProblem for StagewiseSqp<'_> {
    /// A new start's first QP goes to Clarabel: its active rows differ from those of the last
    /// QP solved (of the previous step or another start) in too many places.
    fn begin(&mut self) {
        let backends = self.ws.sqp_backends.as_mut();
        if let Some(g) = backends.and_then(|b| b.guess.as_mut()) {
            g.forget();
        }
    }
    fn rows(&self) -> (&Constraints, &[f64], usize) {
        (&self.s.constraints, &self.inst.b, self.s.n_equalities)
    }
    fn objective_parts(&self, x: &[f64]) -> ObjectiveParts {
        self.inst.objective_parts(self.s, x)
    }
    fn evaluate_objective(&mut self, x: &[f64]) -> f64 {
        let evaluation = &mut self.ws.evaluation;
        self.inst.objective_parts_in(self.s, x, evaluation).total()
    }
    fn gradient(&self, x: &[f64]) -> Vec<f64> {
        self.inst.gradient(self.s, x)
    }
    fn gradient_into(&mut self, x: &[f64], out: &mut Vec<f64>) {
        self.inst
            .gradient_into(self.s, x, &mut self.ws.evaluation, out);
    }
    fn extrapolates(&self) -> bool {
        true
    }
    /// The QP in `x` itself, `min ½ xᵀBx + (g − B x_k)ᵀx s.t. the rows`, as Clarabel takes it
    /// best; returns the step `x − x_k`.
    fn qp_step(&mut self, x: &[f64], _: &[f64], g: &[f64], settings: &SqpSettings) -> QpOutcome {
        let (s, inst) = (self.s, self.inst);
        inst.fill_hessian(s, x, settings.hessian_regularization, None, self.ws);
        let bx = upper_symmetric_mul(&s.p_colptr, &s.p_rowval, &self.ws.p_values, x);
        let q: Vec<f64> = g.iter().zip(&bx).map(|(g, b)| g - b).collect();
        let ws = &mut *self.ws;
        let backends = ws
            .sqp_backends
            .get_or_insert_with(|| s.sqp_backends(&ws.qp_settings));
        let guessed = backends
            .guess
            .as_mut()
            .and_then(|g| g.solve(&ws.p_values, &q, &inst.b));
        let mut out = match guessed {
            Some(out) => out,
            None => {
                let out = backends.qp.solve_sparse(&ws.p_values, &q, &inst.b);
                if let Some(g) = backends.guess.as_mut() {
                    g.remember(&out, &inst.b);
                }
                out
            }
        };
        out.x.iter_mut().zip(x).for_each(|(d, x)| *d -= x);
        out
    }
}

impl BarrierProblem for StagewiseSqp<'_> {
    fn hessian(&mut self, x: &[f64], settings: &SqpSettings, barrier: &[f64], out: &mut Vec<f64>) {
        let reg = settings.hessian_regularization;
        self.inst
            .fill_hessian(self.s, x, reg, Some(barrier), self.ws);
        out.clone_from(&self.ws.p_values);
    }
    fn exact_hessian(
        &mut self,
        x: &[f64],
        settings: &SqpSettings,
        barrier: &[f64],
        out: &mut Vec<f64>,
    ) -> bool {
        self.ws.exact_curvature = true;
        self.hessian(x, settings, barrier, out);
        self.ws.exact_curvature = false;
        true
    }
    fn condensed_rows(&self) -> &[bool] {
        &self.s.pump_bound
    }
    fn shared_rows(&self) -> (Arc<Constraints>, Arc<RowMajor>) {
        (self.s.constraints.clone(), self.s.row_major.clone())
    }
    fn kkt(&mut self, settings: &SqpSettings) -> &mut dyn NewtonSystem {
        let s = self.s;
        let kkt = self.ws.barrier_kkt.get_or_insert_with(|| {
            match settings.kkt_system.resolve(s.n_blocks, s.horizon) {
                KktForm::Reduced => BarrierKkt::Reduced(Box::new(ReducedKkt::new(s))),
                _ => BarrierKkt::Full(Box::new(
                    SparseKkt::with_rows(
                        s.p_colptr.clone(),
                        s.p_rowval.clone(),
                        s.row_major.clone(),
                        s.n_x,
                        BARRIER_REFINEMENT,
                    )
                    .over_stages(s.kkt_ordering.clone()),
                )),
            }
        });
        match kkt {
            BarrierKkt::Full(k) => k.as_mut(),
            BarrierKkt::Reduced(k) => k.as_mut(),
        }
    }
}

/// The terms of `Σ_j c_j s_j s_jᵀ` (`s_j` the rows of the blocking matrix, or of its
/// cumulative sums in the reduced Newton system), entry by entry: each entry `(i, k)` of an
/// `nb × nb` block with the steps `j` where both `s_ji` and `s_jk` are nonzero, in step order.
/// [`OuterTerms::add_to_lanes`] adds the sum to a block one entry at a time, the entry kept in
/// a register over the steps, where step by step each entry went through memory once per step.
/// An entry `(i, k)` off the diagonal and its mirror `(k, i)` have the same steps, so they are
/// summed side by side over one list of terms, each as the step-by-step sum forms it
/// (`c_j s_ji s_jk` and `c_j s_jk s_ji`, which can differ in the last bit). Every entry sums
/// the same terms in the same order, so the block is the one the step-by-step sum gives (a unit
/// test below checks it to the bit).
#[derive(Clone, Debug, Default)]
struct OuterTerms {
    /// Per entry met on or above the diagonal: its index in the row-major block, its mirror's
    /// (the same on the diagonal) and the range of its terms.
    entries: Vec<(usize, usize, std::ops::Range<usize>)>,
    /// `(j, s_ji, s_jk)`, for the entry `(i, k)` on or above the diagonal.
    terms: Vec<(usize, f64, f64)>,
}

/// How many blocks [`OuterTerms::add_to_lanes`] sums side by side.
const LANES: usize = 4;

/// `LANES` blocks' step weights and entries, lane by lane in each element.
#[derive(Clone, Debug, Default)]
struct Lanes {
    /// Per step, each lane's weight of `s_j s_jᵀ` into its block, and of its concave part.
    positive: Vec<[f64; LANES]>,
    concave: Vec<[f64; LANES]>,
    /// Per entry of an `nb × nb` block (row-major), each lane's block and concave part.
    blocks: Vec<[f64; LANES]>,
    negatives: Vec<[f64; LANES]>,
}

/// Lane `l` of `lanes` into `out`, entry by entry.
fn copy_lane(lanes: &[[f64; LANES]], l: usize, out: &mut [f64]) {
    out.iter_mut().zip(lanes).for_each(|(v, lane)| *v = lane[l]);
}

impl OuterTerms {
    fn of(s_terms: &[Vec<(usize, f64)>], nb: usize) -> Self {
        let mut per_entry: Vec<Vec<(usize, f64, f64)>> = vec![Vec::new(); nb * nb];
        for (j, terms) in s_terms.iter().enumerate() {
            for &(i, si) in terms {
                for &(k, sk) in terms {
                    per_entry[i * nb + k].push((j, si, sk));
                }
            }
        }
        // Each row's entries are distinct, so an entry's mirror has its terms in the same order.
        for i in 0..nb {
            for k in i + 1..nb {
                let mirrored = per_entry[k * nb + i].iter().map(|&(j, sk, si)| (j, si, sk));
                assert!(mirrored.eq(per_entry[i * nb + k].iter().copied()));
            }
        }
        let mut outer = OuterTerms::default();
        for (entry, terms) in per_entry.into_iter().enumerate() {
            let (i, k) = (entry / nb, entry % nb);
            if i <= k && !terms.is_empty() {
                let start = outer.terms.len();
                outer.terms.extend(terms);
                outer
                    .entries
                    .push((entry, k * nb + i, start..outer.terms.len()));
            }
        }
        outer
    }

    /// `block += Σ_j c_j s_j s_jᵀ` on `LANES` row-major `nb × nb` blocks at once: lane `l` of
    /// `blocks` (per entry of the block) gains `Σ_j c[j][l] s_j s_jᵀ`. A block's entry is a chain
    /// of dependent additions, one per step; the lanes' chains are independent, so four of them
    /// take about as long as one (on Barcelona idib, the pumps' Hessian blocks and the tanks'
    /// `M_t` in the reduced system: 2.8 % fewer instructions in the interior point than one
    /// block at a time). A step with `c_j = 0` adds zeros: the block is the same as without its
    /// terms, up to the sign of an entry that is zero.
    fn add_to_lanes(&self, blocks: &mut [[f64; LANES]], c: &[[f64; LANES]]) {
        for (upper, lower, range) in &self.entries {
            let terms = &self.terms[range.clone()];
            if upper == lower {
                let mut sum = blocks[*upper];
                for &(j, si, sk) in terms {
                    for (s, c) in sum.iter_mut().zip(c[j]) {
                        *s += c * si * sk;
                    }
                }
                blocks[*upper] = sum;
            } else {
                let (mut above, mut below) = (blocks[*upper], blocks[*lower]);
                for &(j, si, sk) in terms {
                    for ((a, b), c) in above.iter_mut().zip(below.iter_mut()).zip(c[j]) {
                        *a += c * si * sk;
                        *b += c * sk * si;
                    }
                }
                blocks[*upper] = above;
                blocks[*lower] = below;
            }
        }
    }
}

/// Adds as much of the negative curvature `negative` to the positive definite `h` (all of it,
/// else ½, ¼, ⅛ of it, else none) as leaves at least half of `h`'s curvature in every
/// direction: `½ h + θ negative` positive definite. The interior-point method's rule; a margin
/// this wide keeps its Newton steps within the region where the model holds. `trial` and
/// `work` are scratch space.
fn keep_half_of_the_curvature(
    h: &mut Mat,
    negative: &Mat,
    trial: &mut Vec<f64>,
    work: &mut Vec<f64>,
) {
    let n = h.rows();
    let accepts = |theta: f64| {
        trial.clear();
        let pairs = h.as_slice().iter().zip(negative.as_slice());
        trial.extend(pairs.map(|(h, neg)| 0.5 * h + theta * neg));
        linalg::is_positive_definite_in(trial, n, work)
    };
    if let Some(theta) = largest_fraction(accepts) {
        linalg::axpy(theta, negative.as_slice(), h.as_mut_slice());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The inputs and pump powers an [`Evaluation`] keeps are those of the point and the
    /// instance asked for: the objective, gradient and Hessian through one workspace, over
    /// points and two instances in turn, are those of a new workspace, to the bit.
    #[test]
    fn a_kept_evaluation_is_that_of_the_point_and_instance_asked_for() {
        let problem = crate::Problem::reference();
        let (c, sc) = (&problem.controller, &problem.scenario);
        let strategy = crate::Strategy::Idib;
        let map = BlockingMap::new(strategy, c.horizon, c.block_lengths.as_deref()).unwrap();
        let s = StagewiseStructure::new(
            &problem.network,
            sc.sample_time_h,
            &c.weights,
            &c.slack_penalty,
            map,
        );
        let mpc = crate::mpc::Mpc::new(&problem.network, sc.sample_time_h, c, strategy).unwrap();
        let data_a = mpc
            .data_at(sc, 0, &sc.initial_levels_m, &sc.input_prev_m3h)
            .unwrap();
        // Another step from another previous input: other inputs at the same point.
        let u_prev: Vec<f64> = (problem.network.actuators.iter())
            .map(|a| 0.3 * a.flow_min_m3h + 0.7 * a.flow_max_m3h)
            .collect();
        let data_b = mpc.data_at(sc, 7, &sc.initial_levels_m, &u_prev).unwrap();
        let (a, b) = (s.instance(data_a), s.instance(data_b));
        let nz = s.n_blocks * s.balance.n_free();
        let x0 = a.point_of(&s, &vec![0.0; nz]);
        let z1: Vec<f64> = (0..nz).map(|i| 2.0 + 0.5 * i as f64).collect();
        let x1 = a.point_of(&s, &z1);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let economic = |inst: &StagewiseInstance| inst.objective_parts(&s, &x1).economic;
        assert_ne!(economic(&a).to_bits(), economic(&b).to_bits());
        let evaluate = |inst: &StagewiseInstance, x: &[f64], ws: &mut StagewiseWorkspace| {
            let parts = inst.objective_parts_in(&s, x, &mut ws.evaluation);
            let mut g = Vec::new();
            inst.gradient_into(&s, x, &mut ws.evaluation, &mut g);
            inst.fill_hessian(&s, x, 1e-8, None, ws);
            let mut out = bits(&[parts.economic, parts.safety, parts.smoothness, parts.slack]);
            out.extend(bits(&g));
            out.extend(bits(&ws.p_values));
            out
        };
        let mut kept = s.workspace(&c.solver.qp);
        for (inst, x) in [
            (&a, &x0),
            (&a, &x1),
            (&b, &x1),
            (&a, &x1),
            (&a, &x0),
            (&a, &x0),
        ] {
            let mut fresh = s.workspace(&c.solver.qp);
            assert_eq!(evaluate(inst, x, &mut kept), evaluate(inst, x, &mut fresh));
        }
    }

    /// `m += c_j s_j s_jᵀ` step by step, each term as `(c_j · s_ji) · s_jk`: the sum
    /// [`OuterTerms`] reorders.
    fn step_by_step(m: &mut Mat, c: &[f64], s_terms: &[Vec<(usize, f64)>]) {
        for (j, terms) in s_terms.iter().enumerate() {
            if c[j] == 0.0 {
                continue;
            }
            for &(i, si) in terms {
                for &(k, sk) in terms {
                    m[(i, k)] += c[j] * si * sk;
                }
            }
        }
    }

    /// On blocking rows of every shape (one nonzero, several, none) and weights that are zero
    /// at some steps, the entry-by-entry sum is the step-by-step one to the bit.
    #[test]
    fn outer_terms_sum_as_step_by_step() {
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for (nb, np) in [(1, 3), (4, 24), (6, 24), (9, 48)] {
            let mut s_terms: Vec<Vec<(usize, f64)>> = vec![Vec::new(); np];
            for row in &mut s_terms {
                for i in 0..nb {
                    if next() < 0.5 {
                        row.push((i, next() - 0.3));
                    }
                }
            }
            let c: Vec<f64> = (0..np)
                .map(|_| {
                    if next() < 0.2 {
                        0.0
                    } else {
                        1e3 * (next() - 0.4)
                    }
                })
                .collect();
            // Each lane its own weights (one lane's all zero) and its own block to start from.
            let lane_weights: Vec<Vec<f64>> = (0..LANES)
                .map(|l| match l {
                    0 => c.clone(),
                    1 => vec![0.0; np],
                    _ => c.iter().map(|v| v * next()).collect(),
                })
                .collect();
            let starts: Vec<Mat> = (0..LANES)
                .map(|_| {
                    let mut start = Mat::zeros(nb, nb);
                    start.as_mut_slice().iter_mut().for_each(|v| *v = next());
                    start
                })
                .collect();
            let mut blocks: Vec<[f64; LANES]> = (0..nb * nb)
                .map(|e| std::array::from_fn(|l| starts[l].as_slice()[e]))
                .collect();
            let weights: Vec<[f64; LANES]> = (0..np)
                .map(|j| std::array::from_fn(|l| lane_weights[l][j]))
                .collect();
            OuterTerms::of(&s_terms, nb).add_to_lanes(&mut blocks, &weights);
            for l in 0..LANES {
                let mut want = starts[l].clone();
                step_by_step(&mut want, &lane_weights[l], &s_terms);
                let got: Vec<f64> = blocks.iter().map(|v| v[l]).collect();
                let same = want
                    .as_slice()
                    .iter()
                    .zip(&got)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "nb {nb}, np {np}, lane {l}: {got:?} against {want:?}");
            }
        }
    }
}
