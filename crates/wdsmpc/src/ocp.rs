//! The optimal control problem over one horizon, condensed onto the blocked decision vector.
//!
//! Decision vector `w = [z; ξ_lo; ξ_hi]`: the reduced inputs `z` (see `blocking`) and one slack
//! per tank, side and step. With `u = P d + N v` and `v` affine in `z`, the inputs, the predicted
//! levels and the input increments are affine in `z`:
//!
//! ```text
//! u_j      = Gu_j z + gu_j          (j = 0 … Np−1)
//! h_{j+1}  = Gh_j z + gh_j          (levels after step j)
//! Δu_j     = Gd_j z + gd_j          (u_{−1} = the input applied last)
//! ```
//!
//! The objective is `Σ_j w_e ψ_j Ts Σ_p P_p(q_pj) + w_s ‖h_{j+1} − h_ref‖² + w_Δ ‖Δu_j‖²
//! + Σ (linear ξ + quadratic ξ²)`; the constraints `A w ≤ b` are linear: actuator bounds, physical
//! level bounds, the soft safety band and `ξ ≥ 0`. The matrices `G*` and `A` depend only on the
//! problem structure ([`OcpStructure`]); the offsets and `b` on the step's data ([`OcpData`]).
//! The junction balance holds exactly for every `w` by construction.

use crate::blocking::BlockingMap;
use crate::linalg::{self, Mat};
use crate::model::{JunctionBalance, PumpCurve, TankDynamics, Taylor2};
use crate::mpc::{SlackPenalty, Weights};
use crate::network::Network;
use crate::solver::qp::{Constraints, RowMajor};

/// A pump as the OCP sees it: its input index, curve and flow range.
#[derive(Clone, Debug)]
pub struct OcpPump {
    pub input: usize,
    pub curve: PumpCurve,
    pub lo: f64,
    pub hi: f64,
}

impl OcpPump {
    /// The pumps of `network`, in input order.
    pub fn of_network(network: &Network) -> Vec<OcpPump> {
        network
            .actuators
            .iter()
            .enumerate()
            .filter_map(|(i, a)| {
                a.pump_curve().map(|c| OcpPump {
                    input: i,
                    curve: c.clone(),
                    lo: a.flow_min_m3h,
                    hi: a.flow_max_m3h,
                })
            })
            .collect()
    }
}

/// What the convexification keeps from one call to the next: where its search for the fraction
/// of negative curvature begins (the last answer, see [`largest_fraction_from`]; it changes
/// only the tests taken, not the Hessian), its storage, and the Cholesky factor of the Hessian
/// it left, where its test computed one ([`Self::factor`]).
#[derive(Clone, Debug, Default)]
pub struct Convexification {
    pub fraction_guess: usize,
    negative: Mat,
    trial: Mat,
    margin: Vec<f64>,
    envelope: linalg::EnvelopeScratch,
    factor: Mat,
    /// Whether `factor` is that of the Hessian the last call left.
    factor_valid: bool,
}

impl Convexification {
    /// The Cholesky factor (lower triangle) of the Hessian the last convexification left, when
    /// its test of the accepted fraction computed it densely: what the active set would
    /// compute from that Hessian, to the bit.
    pub fn factor(&self) -> Option<&Mat> {
        self.factor_valid.then_some(&self.factor)
    }
}

/// Adds as much of the pumps' negative curvature `negative` to the positive definite `h` as
/// keeps it positive definite with a margin (every pivot of its Cholesky factorisation above
/// `1e-9 (1 + |h_ii|)`): all of it, else ½, ¼, ⅛ of it, else none. The convexification rule
/// of both OCP forms; `with` holds the search's first guess, the trials' storage and, after it,
/// the factor of the new `h` where the test took the dense factorisation.
pub(crate) fn add_negative_curvature(h: &mut Mat, negative: &Mat, with: &mut Convexification) {
    let n = h.rows();
    let Convexification {
        fraction_guess,
        trial,
        margin,
        envelope,
        factor,
        factor_valid,
        ..
    } = with;
    *factor_valid = false;
    margin.clear();
    margin.extend((0..n).map(|i| 1e-9 * (1.0 + h[(i, i)].abs())));
    // `h + θ negative`, into one buffer for every trial.
    trial.fit(n, n);
    let fill = |trial: &mut Mat, theta: f64| {
        let sums = h.as_slice().iter().zip(negative.as_slice());
        for (t, (h, neg)) in trial.as_mut_slice().iter_mut().zip(sums) {
            *t = h + theta * neg;
        }
    };
    // The factor of the largest accepted trial so far (the search may test a larger one
    // after it, which fails).
    let mut factored: Option<f64> = None;
    let Some(theta) = largest_fraction_from(fraction_guess, |theta| {
        fill(trial, theta);
        let accepted = linalg::has_pivots_above(trial, margin, envelope);
        if let Some(dense) = envelope.dense_factor().filter(|_| accepted) {
            std::mem::swap(factor, dense);
            factored = Some(theta);
        }
        accepted
    }) else {
        return;
    };
    fill(trial, theta);
    *factor_valid = factored == Some(theta);
    std::mem::swap(h, trial);
}

/// The largest of `θ = 1, ½, ¼, ⅛` that `accepts`, if any: how much of a negative curvature a
/// convexification keeps.
pub(crate) fn largest_fraction(accepts: impl FnMut(f64) -> bool) -> Option<f64> {
    largest_fraction_from(&mut 0, accepts)
}

/// The fractions [`largest_fraction`] tries, largest first.
const FRACTIONS: [f64; 4] = [1.0, 0.5, 0.25, 0.125];

/// [`largest_fraction`], the search beginning at `guess` (the index in [`FRACTIONS`] of the last
/// answer, `4` for none) and moving up or down from it; `guess` is set to this answer. The
/// answer is the same from any guess, since a convexification test that holds for one `θ` holds
/// for every smaller one (the negative part is negative semidefinite); where it repeats from
/// one call to the next, as between the QPs of one SQP solve, it takes one or two tests instead
/// of up to four.
pub(crate) fn largest_fraction_from(
    guess: &mut usize,
    mut accepts: impl FnMut(f64) -> bool,
) -> Option<f64> {
    let start = (*guess).min(FRACTIONS.len() - 1);
    let found = if accepts(FRACTIONS[start]) {
        let mut k = start;
        while k > 0 && accepts(FRACTIONS[k - 1]) {
            k -= 1;
        }
        k
    } else {
        let mut k = start + 1;
        while k < FRACTIONS.len() && !accepts(FRACTIONS[k]) {
            k += 1;
        }
        k
    };
    *guess = found;
    FRACTIONS.get(found).copied()
}

/// What a constraint row bounds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RowKind {
    InputUpper { step: usize, input: usize },
    InputLower { step: usize, input: usize },
    LevelUpper { step: usize, tank: usize },
    LevelLower { step: usize, tank: usize },
    BandUpper { step: usize, tank: usize },
    BandLower { step: usize, tank: usize },
    SlackNonNegative { index: usize },
}

/// The structure of the OCP: sizes, affine maps and the constraint matrix.
#[derive(Clone, Debug)]
pub struct OcpStructure {
    pub horizon: usize,
    pub n_tanks: usize,
    pub n_inputs: usize,
    pub n_demands: usize,
    /// Free directions per step.
    pub n_free: usize,
    /// Reduced inputs `z` (blocks × free directions).
    pub n_z: usize,
    /// All decision variables, `n_z + 2 · tanks · horizon`.
    pub n_w: usize,
    pub map: BlockingMap,
    pub balance: JunctionBalance,
    pub dynamics: TankDynamics,
    pub pumps: Vec<OcpPump>,
    pub weights: Weights,
    pub slack: SlackPenalty,
    pub sample_time_h: f64,
    pub input_lo: Vec<f64>,
    pub input_hi: Vec<f64>,
    pub level_min: Vec<f64>,
    pub level_max: Vec<f64>,
    pub safety_min: Vec<f64>,
    pub safety_max: Vec<f64>,
    pub level_ref: Vec<f64>,
    /// `Gu` (Np·nu × n_z), row `j·nu + i`.
    pub gu: Mat,
    /// `Gh` (Np·nt × n_z), row `j·nt + t`: level of tank t after step j.
    pub gh: Mat,
    /// `Gd` (Np·nu × n_z), row `j·nu + i`.
    pub gd: Mat,
    /// `Gu`, `Gh` and `Gd` by their nonzeros, for the products of every SQP iteration (the
    /// same values as the dense ones'; `Gu` has a few nonzeros per row).
    pub gu_rows: RowMajor,
    pub gh_rows: RowMajor,
    pub gd_rows: RowMajor,
    /// `2 (w_s GhᵀGh + w_Δ GdᵀGd)`: the exact Hessian of the quadratic parts (constant).
    pub h_quad: Mat,
    /// `2 w_Δ GdᵀGd`: the same without the level term, which the lifted QP carries on its
    /// level variables instead.
    pub h_quad_inputs: Mat,
    pub constraints: Constraints,
    pub rows: Vec<RowKind>,
    /// The rows of `constraints` by group (see [`RowGroups`]), for `A w` and the QP backends.
    pub groups: RowGroups,
    /// `constraints` row by row, for `Aᵀ y` over the rows with a multiplier.
    pub a_rows: RowMajor,
}

/// One row of a [`RowGroup`]: `sign · a·z − ξ_slack ≤ b_row` (without `ξ` when `slack` is
/// `None`); `slack` counts from the first slack (`w` index minus `n_z`).
#[derive(Clone, Debug, PartialEq)]
pub struct GroupMember {
    pub row: usize,
    pub sign: f64,
    pub slack: Option<usize>,
}

/// Rows of `A` that share one vector `a` in `z` up to sign: an actuator's upper and lower
/// bound at one step, or a tank's physical bounds and safety band at one step.
#[derive(Clone, Debug, PartialEq)]
pub struct RowGroup {
    /// Nonzeros of `a` (column in `z`, value).
    pub a: Vec<(usize, f64)>,
    pub members: Vec<GroupMember>,
}

/// The rows of `A` by group, for solvers that exploit them (see [`OcpStructure::groups`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RowGroups {
    pub n_rows: usize,
    pub groups: Vec<RowGroup>,
    /// `(row, slack)`: the rows `−ξ_slack ≤ 0`.
    pub slack_bounds: Vec<(usize, usize)>,
}

impl RowGroup {
    /// `aᵀ x` (`x` in `z`).
    pub fn dot(&self, x: &[f64]) -> f64 {
        self.a.iter().map(|&(c, v)| v * x[c]).sum()
    }
}

impl RowGroups {
    /// `a_gᵀ x` for every group `g`, into `out` (its storage kept).
    pub fn values_into(&self, x: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.extend(self.groups.iter().map(|g| g.dot(x)));
    }
}

/// The constraint matrix of the lifted QP and the Hessian of its extra variables (see
/// [`OcpStructure::lifted_constraints`]).
#[derive(Clone, Debug)]
pub struct LiftedConstraints {
    /// Over `[w; y]`: `n_equalities` equality rows first, then the inequality rows.
    pub constraints: Constraints,
    pub n_equalities: usize,
    /// Hessian diagonal of the lifted variables appended after `w` (`2 w_s` on the levels,
    /// 0 on the free inputs).
    pub lifted_hessian: Vec<f64>,
}

/// The data of one horizon starting at step `k`.
#[derive(Clone, Debug)]
pub struct OcpData {
    pub start_step: usize,
    pub level0: Vec<f64>,
    pub u_prev: Vec<f64>,
    /// `v_{−1} = Nᵀ u(k−1)`.
    pub v_prev: Vec<f64>,
    /// Demands per step (Np × nd, step-major).
    pub demands: Vec<Vec<f64>>,
    pub tariff: Vec<f64>,
}

/// Offsets and right-hand side derived from [`OcpData`].
#[derive(Clone, Debug)]
pub struct OcpInstance {
    pub data: OcpData,
    pub gu_off: Vec<f64>,
    pub gh_off: Vec<f64>,
    pub gd_off: Vec<f64>,
    pub b: Vec<f64>,
    /// `w_e ψ_j Ts` per step.
    pub econ_weight: Vec<f64>,
}

/// Objective split into its terms (weighted as in the objective).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ObjectiveParts {
    /// `w_e Σ ψ Ts P` (EUR when `w_e = 1`).
    pub economic: f64,
    pub safety: f64,
    pub smoothness: f64,
    pub slack: f64,
}

impl ObjectiveParts {
    pub fn total(&self) -> f64 {
        self.economic + self.safety + self.smoothness + self.slack
    }
}

/// Every pump's flow and power (value and derivatives) at every step, at one point: what the
/// objective, its gradient and the convexified Hessian each read. An SQP iteration takes all
/// three at the point its line search accepted, so [`PumpPoint::at`] keeps the last point's for
/// the next call at the same point (the same numbers, computed once).
#[derive(Clone, Debug, Default)]
pub struct PumpPoint {
    /// The point `z` and the instance's flow offsets they were computed at (compared bit for
    /// bit; empty before the first).
    z: Vec<f64>,
    gu_off: Vec<f64>,
    /// Per step `j` and pump `k` (in [`OcpStructure::pumps`] order), at `j · n_pumps + k`.
    flow: Vec<f64>,
    power: Vec<Taylor2>,
}

impl PumpPoint {
    /// The pumps of `inst` at `z` (the leading `n_z` entries of a decision vector), computed
    /// unless they are the ones held.
    pub fn at(&mut self, s: &OcpStructure, inst: &OcpInstance, z: &[f64]) -> &PumpPoint {
        let z = &z[..s.n_z];
        if !(linalg::same_bits(&self.z, z) && linalg::same_bits(&self.gu_off, &inst.gu_off)) {
            self.z.clear();
            self.z.extend_from_slice(z);
            self.gu_off.clone_from(&inst.gu_off);
            self.flow.clear();
            self.power.clear();
            self.flow.reserve(s.horizon * s.pumps.len());
            self.power.reserve(s.horizon * s.pumps.len());
            for j in 0..s.horizon {
                for p in &s.pumps {
                    let q = inst.pump_flow(s, z, j, p);
                    self.flow.push(q);
                    self.power.push(p.curve.power_kw_extended(q, p.lo, p.hi));
                }
            }
        }
        self
    }

    /// `(pump, flow, power)` at step `j`.
    fn step<'a>(
        &'a self,
        s: &'a OcpStructure,
        j: usize,
    ) -> impl Iterator<Item = (&'a OcpPump, f64, Taylor2)> + 'a {
        let first = j * s.pumps.len();
        s.pumps.iter().enumerate().map(move |(k, p)| {
            let i = first + k;
            (p, self.flow[i], self.power[i])
        })
    }
}

/// Scaled KKT residuals of `min f(w) s.t. A w ≤ b` at `(w, y)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct KktResiduals {
    /// `‖∇f + Aᵀy‖∞ / (1 + ‖∇f‖∞)`.
    pub stationarity: f64,
    /// `max(A w − b)₊ / (1 + ‖b‖∞)`.
    pub primal: f64,
    /// `max_i |y_i (b − A w)_i| / (1 + ‖∇f‖∞)`.
    pub complementarity: f64,
    /// `max(−y)₊ / (1 + ‖∇f‖∞)`.
    pub dual: f64,
}

impl KktResiduals {
    /// The residuals at gradient `g`, `Aᵀy`, row residuals `r = A x − b` and multipliers `y`,
    /// of which the first `n_equalities` rows are equalities (free multipliers, `|r|` counts);
    /// `b_norm` is `‖b‖∞` (for a caller that tests many points of one `b`).
    pub fn of(
        g: &[f64],
        aty: &[f64],
        r: &[f64],
        y: &[f64],
        n_equalities: usize,
        b_norm: f64,
    ) -> Self {
        Self::of_rows_scaled(g, aty, r.iter().copied(), y, n_equalities, b_norm)
    }

    /// [`Self::of`] with the row residuals `r` computed on the way (the same values, without
    /// a vector of them).
    pub fn of_rows(
        g: &[f64],
        aty: &[f64],
        r: impl Iterator<Item = f64>,
        y: &[f64],
        n_equalities: usize,
        b: &[f64],
    ) -> Self {
        Self::of_rows_scaled(g, aty, r, y, n_equalities, linalg::norm_inf(b))
    }

    fn of_rows_scaled(
        g: &[f64],
        aty: &[f64],
        r: impl Iterator<Item = f64>,
        y: &[f64],
        n_equalities: usize,
        b_norm: f64,
    ) -> Self {
        let gscale = 1.0 + linalg::norm_inf(g);
        let stationarity = g
            .iter()
            .zip(aty)
            .fold(0.0f64, |worst, (a, b)| worst.max((a + b).abs()));
        let (mut primal, mut comp, mut dual): (f64, f64, f64) = (0.0, 0.0, 0.0);
        let mut rows = r.zip(y);
        for (ri, _) in rows.by_ref().take(n_equalities) {
            primal = primal.max(ri.abs());
        }
        for (ri, &yi) in rows {
            primal = primal.max(ri);
            comp = comp.max((yi * ri).abs());
            dual = dual.max(-yi);
        }
        KktResiduals {
            stationarity: stationarity / gscale,
            primal: primal.max(0.0) / (1.0 + b_norm),
            complementarity: comp / gscale,
            dual: dual.max(0.0) / gscale,
        }
    }

    pub fn max(&self) -> f64 {
        self.stationarity
            .max(self.primal)
            .max(self.complementarity)
            .max(self.dual)
    }
}

impl OcpStructure {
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
        let nv = balance.n_free();
        let nb = map.n_blocks();
        let n_z = nb * nv;
        let n_w = n_z + 2 * nt * np;
        let n = &balance.n;
        let fn_ = dynamics.f_u.mul(n); // nt × nv: level change per unit of v

        // Levels after step j sum the inputs of steps 0..=j.
        let cumulative = crate::blocking::cumulative_sum(&map.s);
        let mut gu = Mat::zeros(np * nu, n_z);
        let mut gd = Mat::zeros(np * nu, n_z);
        let mut gh = Mat::zeros(np * nt, n_z);
        for j in 0..np {
            for i in 0..nb {
                let s = map.s[(j, i)];
                let ds = s - if j > 0 { map.s[(j - 1, i)] } else { 0.0 };
                let c = cumulative[(j, i)];
                for r in 0..nv {
                    for a in 0..nu {
                        gu[(j * nu + a, i * nv + r)] = s * n[(a, r)];
                        gd[(j * nu + a, i * nv + r)] = ds * n[(a, r)];
                    }
                    for t in 0..nt {
                        gh[(j * nt + t, i * nv + r)] = c * fn_[(t, r)];
                    }
                }
            }
        }
        // GdᵀGd and GhᵀGh from their Kronecker factors: Gd = ΔS ⊗ N, Gh = C ⊗ F N, and
        // (A ⊗ B)ᵀ(A ⊗ B) = AᵀA ⊗ BᵀB (n_z² work instead of rows · n_z²).
        let delta_s = {
            let mut d = map.s.clone();
            for j in (1..np).rev() {
                for i in 0..nb {
                    d[(j, i)] -= map.s[(j - 1, i)];
                }
            }
            d
        };
        let mut h_quad_inputs = linalg::kron(&delta_s.gram(), &n.gram());
        let mut h_quad = linalg::kron(&cumulative.gram(), &fn_.gram());
        for i in 0..n_z {
            for k in 0..n_z {
                h_quad_inputs[(i, k)] *= 2.0 * weights.smoothness;
                h_quad[(i, k)] = 2.0 * weights.safety * h_quad[(i, k)] + h_quad_inputs[(i, k)];
            }
        }

        let pumps = OcpPump::of_network(network);

        let tanks = &network.tanks;
        let mut structure = OcpStructure {
            horizon: np,
            n_tanks: nt,
            n_inputs: nu,
            n_demands: network.n_demands(),
            n_free: nv,
            n_z,
            n_w,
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
            gu_rows: RowMajor::of_dense(&gu),
            gh_rows: RowMajor::of_dense(&gh),
            gd_rows: RowMajor::of_dense(&gd),
            gu,
            gh,
            gd,
            h_quad,
            h_quad_inputs,
            constraints: Constraints::from_rows(0, &[]),
            rows: Vec::new(),
            groups: RowGroups::default(),
            a_rows: RowMajor::of_dense(&Mat::zeros(0, 0)),
        };
        structure.build_constraints();
        structure.groups = structure.row_groups();
        structure.a_rows = structure.constraints.rows();
        structure
    }

    /// `Aᵀ y`, from the rows whose multiplier is not zero, each added in row order: in every
    /// column the terms of [`Constraints::tmul`] in its order, without its zero ones, so the
    /// same values (up to the sign of a zero). A QP's multipliers are zero off its working
    /// set, so most rows are passed over.
    pub fn transposed_rows_times(&self, y: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.n_w];
        self.a_rows.tmul_add(y, &mut out);
        out
    }

    /// `A w`, one product `a_g · z` per group and from it each member row (`sign · a_g·z − ξ`):
    /// a row's entries are its group's `a` times its sign, in the same column order, so each
    /// value is the sum [`Constraints::mul`] forms (up to the sign of a zero), with a quarter
    /// of the products on the level rows (four rows share each tank's group).
    pub fn row_values(&self, w: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.row_values_into(w, &mut out);
        out
    }

    /// [`Self::row_values`] into `out` (its storage kept).
    pub fn row_values_into(&self, w: &[f64], out: &mut Vec<f64>) {
        let (z, xi) = w.split_at(self.n_z);
        out.clear();
        out.resize(self.groups.n_rows, 0.0);
        for group in &self.groups.groups {
            let value = group.dot(z);
            for m in &group.members {
                let row = if m.sign < 0.0 { -value } else { value };
                out[m.row] = match m.slack {
                    Some(k) => row - xi[k],
                    None => row,
                };
            }
        }
        for &(row, k) in &self.groups.slack_bounds {
            out[row] = -xi[k];
        }
    }

    /// For each row, the row of the same bound one step later (the last step's rows: their
    /// own), where there is one: what a row of the last plan stands for in the next step's
    /// OCP, whose horizon begins one step later.
    pub fn rows_one_step_later(&self) -> Vec<Option<usize>> {
        let index: std::collections::HashMap<RowKind, usize> =
            self.rows.iter().enumerate().map(|(r, k)| (*k, r)).collect();
        let later = |step: usize| (step + 1).min(self.horizon - 1);
        self.rows
            .iter()
            .map(|&kind| {
                let mut wanted = kind;
                match &mut wanted {
                    RowKind::InputUpper { step, .. }
                    | RowKind::InputLower { step, .. }
                    | RowKind::LevelUpper { step, .. }
                    | RowKind::LevelLower { step, .. }
                    | RowKind::BandUpper { step, .. }
                    | RowKind::BandLower { step, .. } => *step = later(*step),
                    RowKind::SlackNonNegative { index } => {
                        let (side, step, tank) = self.slack_of_index(*index);
                        *index = self.slack_index(side, later(step), tank);
                    }
                }
                index.get(&wanted).copied()
            })
            .collect()
    }

    /// `(side, step, tank)` of the slack at index `index` of `w` (see [`Self::slack_index`]).
    pub fn slack_of_index(&self, index: usize) -> (usize, usize, usize) {
        let k = index - self.n_z;
        let per_side = self.n_tanks * self.horizon;
        (
            k / per_side,
            (k % per_side) / self.n_tanks,
            k % self.n_tanks,
        )
    }

    /// Index in `w` of the lower (`side = 0`) or upper (`side = 1`) slack of tank `t` at step `j`.
    pub fn slack_index(&self, side: usize, step: usize, tank: usize) -> usize {
        self.n_z + side * self.n_tanks * self.horizon + step * self.n_tanks + tank
    }

    fn build_constraints(&mut self) {
        let (np, nt, nu) = (self.horizon, self.n_tanks, self.n_inputs);
        let mut rows: Vec<Vec<(usize, f64)>> = Vec::new();
        let mut kinds = Vec::new();
        let dense = |m: &Mat, r: usize, sign: f64| -> Vec<(usize, f64)> {
            m.row(r)
                .iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(c, v)| (c, sign * v))
                .collect()
        };
        for j in 0..np {
            for i in 0..nu {
                let r = j * nu + i;
                if self.gu.row(r).iter().all(|v| v.abs() <= 1e-14) {
                    continue; // fixed by the demands; validation checked it is within bounds
                }
                rows.push(dense(&self.gu, r, 1.0));
                kinds.push(RowKind::InputUpper { step: j, input: i });
                rows.push(dense(&self.gu, r, -1.0));
                kinds.push(RowKind::InputLower { step: j, input: i });
            }
        }
        for j in 0..np {
            for t in 0..nt {
                let r = j * nt + t;
                rows.push(dense(&self.gh, r, 1.0));
                kinds.push(RowKind::LevelUpper { step: j, tank: t });
                rows.push(dense(&self.gh, r, -1.0));
                kinds.push(RowKind::LevelLower { step: j, tank: t });
                let mut lo = dense(&self.gh, r, -1.0);
                lo.push((self.slack_index(0, j, t), -1.0));
                rows.push(lo);
                kinds.push(RowKind::BandLower { step: j, tank: t });
                let mut hi = dense(&self.gh, r, 1.0);
                hi.push((self.slack_index(1, j, t), -1.0));
                rows.push(hi);
                kinds.push(RowKind::BandUpper { step: j, tank: t });
            }
        }
        for index in self.n_z..self.n_w {
            rows.push(vec![(index, -1.0)]);
            kinds.push(RowKind::SlackNonNegative { index });
        }
        self.constraints = Constraints::from_rows(self.n_w, &rows);
        self.rows = kinds;
    }

    /// The constraints of the *lifted* QP, over `[w; y; ṽ]`: `y = Gh z`, the level changes
    /// (Np·nt, step-major), and for the delta strategies `ṽ_j = Σ_i S[j][i] z_i`, the free
    /// inputs without their offset (Np·n_v). The first rows are equalities (`= 0`), the
    /// stage-wise recursions
    ///
    /// ```text
    /// ṽ_j − ṽ_{j−1} − (D_j ⊗ I) z = 0        (delta strategies; ṽ_{−1} = 0, D = ΔS)
    /// y_j − y_{j−1} − F N v_j      = 0        (v_j = ṽ_j, or (S_j ⊗ I) z without ṽ)
    /// ```
    ///
    /// with `F N` the level change per unit of free input. The other rows are the rows of
    /// [`Self::constraints`] in the same order with the same right-hand side, the level and
    /// band rows written on `y` and (delta strategies) the input rows on `ṽ`, instead of on the
    /// dense `Gh z` and `Gu z`. Both QPs have the same solution and the same inequality
    /// multipliers; the lifted one has a sparse, banded KKT system.
    pub fn lifted_constraints(&self) -> LiftedConstraints {
        let (np, nt, nv) = (self.horizon, self.n_tanks, self.n_free);
        let n_y = np * nt;
        let n_v = if self.map.cumulative { np * nv } else { 0 };
        let y_col = |j: usize, t: usize| self.n_w + j * nt + t;
        let v_col = |j: usize, r: usize| self.n_w + n_y + j * nv + r;
        let fn_ = self.dynamics.f_u.mul(&self.balance.n);
        // Coefficients of v_j (free input r of step j) in terms of the columns of [w; y; ṽ].
        let v_terms = |j: usize, r: usize| -> Vec<(usize, f64)> {
            if self.map.cumulative {
                vec![(v_col(j, r), 1.0)]
            } else {
                (0..self.map.n_blocks())
                    .filter(|&i| self.map.s[(j, i)] != 0.0)
                    .map(|i| (i * nv + r, self.map.s[(j, i)]))
                    .collect()
            }
        };
        let mut rows: Vec<Vec<(usize, f64)>> = Vec::with_capacity(n_v + n_y + self.rows.len());
        if let Some(delta) = self.map.delta.as_ref().filter(|_| self.map.cumulative) {
            for j in 0..np {
                for r in 0..nv {
                    let mut row = vec![(v_col(j, r), 1.0)];
                    if j > 0 {
                        row.push((v_col(j - 1, r), -1.0));
                    }
                    for i in 0..self.map.n_blocks() {
                        if delta[(j, i)] != 0.0 {
                            row.push((i * nv + r, -delta[(j, i)]));
                        }
                    }
                    rows.push(row);
                }
            }
        }
        for j in 0..np {
            for t in 0..nt {
                let mut row = vec![(y_col(j, t), 1.0)];
                if j > 0 {
                    row.push((y_col(j - 1, t), -1.0));
                }
                for r in 0..nv {
                    if fn_[(t, r)] != 0.0 {
                        row.extend(
                            v_terms(j, r)
                                .into_iter()
                                .map(|(c, v)| (c, -v * fn_[(t, r)])),
                        );
                    }
                }
                rows.push(row);
            }
        }
        let n_equalities = rows.len();
        // The condensed rows, by row, to rewrite the level rows (and input rows on ṽ).
        let a = &self.constraints.a;
        let mut condensed: Vec<Vec<(usize, f64)>> = vec![Vec::new(); a.m];
        for c in 0..a.n {
            for k in a.colptr[c]..a.colptr[c + 1] {
                condensed[a.rowval[k]].push((c, a.nzval[k]));
            }
        }
        let slacks_only = |row: Vec<(usize, f64)>| -> Vec<(usize, f64)> {
            row.into_iter().filter(|&(c, _)| c >= self.n_z).collect()
        };
        for (kind, row) in self.rows.iter().zip(condensed) {
            rows.push(match *kind {
                RowKind::LevelUpper { step, tank } | RowKind::BandUpper { step, tank } => {
                    let mut lifted = slacks_only(row);
                    lifted.push((y_col(step, tank), 1.0));
                    lifted
                }
                RowKind::LevelLower { step, tank } | RowKind::BandLower { step, tank } => {
                    let mut lifted = slacks_only(row);
                    lifted.push((y_col(step, tank), -1.0));
                    lifted
                }
                RowKind::InputUpper { step, input } | RowKind::InputLower { step, input }
                    if self.map.cumulative =>
                {
                    let sign = if matches!(kind, RowKind::InputUpper { .. }) {
                        1.0
                    } else {
                        -1.0
                    };
                    (0..nv)
                        .filter(|&r| self.balance.n[(input, r)] != 0.0)
                        .map(|r| (v_col(step, r), sign * self.balance.n[(input, r)]))
                        .collect()
                }
                _ => row,
            });
        }
        let mut lifted_hessian = vec![2.0 * self.weights.safety; n_y];
        lifted_hessian.resize(n_y + n_v, 0.0);
        LiftedConstraints {
            constraints: Constraints::from_rows(self.n_w + n_y + n_v, &rows),
            n_equalities,
            lifted_hessian,
        }
    }

    /// The rows of [`Self::constraints`] grouped by their vector in `z` (see [`RowGroups`]):
    /// every row is a member of one group or a slack bound. Built once, into [`Self::groups`].
    fn row_groups(&self) -> RowGroups {
        let sparse = |m: &Mat, r: usize| -> Vec<(usize, f64)> {
            m.row(r)
                .iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(c, v)| (c, *v))
                .collect()
        };
        let mut index: std::collections::BTreeMap<(u8, usize, usize), usize> =
            std::collections::BTreeMap::new();
        let mut groups: Vec<RowGroup> = Vec::new();
        let mut slack_bounds = Vec::new();
        for (row, kind) in self.rows.iter().enumerate() {
            let (key, a_row, sign, slack) = match *kind {
                RowKind::InputUpper { step, input } => {
                    ((0, step, input), step * self.n_inputs + input, 1.0, None)
                }
                RowKind::InputLower { step, input } => {
                    ((0, step, input), step * self.n_inputs + input, -1.0, None)
                }
                RowKind::LevelUpper { step, tank } => {
                    ((1, step, tank), step * self.n_tanks + tank, 1.0, None)
                }
                RowKind::LevelLower { step, tank } => {
                    ((1, step, tank), step * self.n_tanks + tank, -1.0, None)
                }
                RowKind::BandUpper { step, tank } => (
                    (1, step, tank),
                    step * self.n_tanks + tank,
                    1.0,
                    Some(self.slack_index(1, step, tank) - self.n_z),
                ),
                RowKind::BandLower { step, tank } => (
                    (1, step, tank),
                    step * self.n_tanks + tank,
                    -1.0,
                    Some(self.slack_index(0, step, tank) - self.n_z),
                ),
                RowKind::SlackNonNegative { index } => {
                    slack_bounds.push((row, index - self.n_z));
                    continue;
                }
            };
            let g = *index.entry(key).or_insert_with(|| {
                let a = if key.0 == 0 {
                    sparse(&self.gu, a_row)
                } else {
                    sparse(&self.gh, a_row)
                };
                groups.push(RowGroup {
                    a,
                    members: Vec::new(),
                });
                groups.len() - 1
            });
            groups[g].members.push(GroupMember { row, sign, slack });
        }
        RowGroups {
            n_rows: self.rows.len(),
            groups,
            slack_bounds,
        }
    }

    /// For each column `c` of the `z` block, the rows `r ≤ c` where the Hessian without the
    /// level term ([`Self::h_quad_inputs`] plus the pump curvature) can be nonzero: the sparse
    /// pattern the lifted QP hands to its backend. The diagonal is always included.
    pub fn input_hessian_pattern(&self) -> Vec<Vec<usize>> {
        let mut mark = vec![vec![false; self.n_z]; self.n_z];
        for (c, col) in mark.iter_mut().enumerate() {
            col[c] = true;
            for (r, m) in col.iter_mut().enumerate().take(c) {
                *m |= self.h_quad_inputs[(r, c)] != 0.0;
            }
        }
        for j in 0..self.horizon {
            for p in &self.pumps {
                let row = self.gu.row(j * self.n_inputs + p.input);
                let nz: Vec<usize> = (0..self.n_z).filter(|&i| row[i] != 0.0).collect();
                for &c in &nz {
                    for &r in nz.iter().filter(|&&r| r <= c) {
                        mark[c][r] = true;
                    }
                }
            }
        }
        mark.iter()
            .map(|col| (0..col.len()).filter(|&r| col[r]).collect())
            .collect()
    }

    /// Offsets and right-hand side for one horizon.
    pub fn instance(&self, data: OcpData) -> OcpInstance {
        let (np, nt, nu) = (self.horizon, self.n_tanks, self.n_inputs);
        let mut gu_off = vec![0.0; np * nu];
        let mut gd_off = vec![0.0; np * nu];
        let mut gh_off = vec![0.0; np * nt];
        let v_part = if self.map.cumulative {
            self.balance.n.mul_vec(&data.v_prev)
        } else {
            vec![0.0; nu]
        };
        let mut level = data.level0.clone();
        for j in 0..np {
            let d = &data.demands[j];
            let mut u = self.balance.p.mul_vec(d);
            linalg::axpy(1.0, &v_part, &mut u);
            let prev = if j == 0 {
                data.u_prev.clone()
            } else {
                gu_off[(j - 1) * nu..j * nu].to_vec()
            };
            for i in 0..nu {
                gd_off[j * nu + i] = u[i] - prev[i];
            }
            level = self.dynamics.step(&level, &u, d);
            gu_off[j * nu..(j + 1) * nu].copy_from_slice(&u);
            gh_off[j * nt..(j + 1) * nt].copy_from_slice(&level);
        }
        let mut b = Vec::with_capacity(self.rows.len());
        for kind in &self.rows {
            b.push(match *kind {
                RowKind::InputUpper { step, input } => {
                    self.input_hi[input] - gu_off[step * nu + input]
                }
                RowKind::InputLower { step, input } => {
                    gu_off[step * nu + input] - self.input_lo[input]
                }
                RowKind::LevelUpper { step, tank } => {
                    self.level_max[tank] - gh_off[step * nt + tank]
                }
                RowKind::LevelLower { step, tank } => {
                    gh_off[step * nt + tank] - self.level_min[tank]
                }
                RowKind::BandUpper { step, tank } => {
                    self.safety_max[tank] - gh_off[step * nt + tank]
                }
                RowKind::BandLower { step, tank } => {
                    gh_off[step * nt + tank] - self.safety_min[tank]
                }
                RowKind::SlackNonNegative { .. } => 0.0,
            });
        }
        let econ_weight = data
            .tariff
            .iter()
            .map(|psi| self.weights.economic * psi * self.sample_time_h)
            .collect();
        OcpInstance {
            data,
            gu_off,
            gh_off,
            gd_off,
            b,
            econ_weight,
        }
    }
}

impl OcpInstance {
    /// Inputs over the horizon (Np·nu, step-major).
    pub fn inputs(&self, s: &OcpStructure, w: &[f64]) -> Vec<f64> {
        affine(&s.gu_rows, &w[..s.n_z], &self.gu_off)
    }

    /// Predicted levels after each step (Np·nt, step-major).
    pub fn levels(&self, s: &OcpStructure, w: &[f64]) -> Vec<f64> {
        affine(&s.gh_rows, &w[..s.n_z], &self.gh_off)
    }

    fn pump_flow(&self, s: &OcpStructure, z: &[f64], step: usize, pump: &OcpPump) -> f64 {
        let r = step * s.n_inputs + pump.input;
        s.gu_rows.row_dot(r, z) + self.gu_off[r]
    }

    pub fn objective_parts(&self, s: &OcpStructure, w: &[f64]) -> ObjectiveParts {
        self.objective_parts_with(s, w, PumpPoint::default().at(s, self, w))
    }

    /// [`Self::objective_parts`] with the pumps at `w` (see [`PumpPoint`]).
    pub fn objective_parts_with(
        &self,
        s: &OcpStructure,
        w: &[f64],
        pumps: &PumpPoint,
    ) -> ObjectiveParts {
        let z = &w[..s.n_z];
        let mut parts = ObjectiveParts::default();
        for j in 0..s.horizon {
            for (_, _, power) in pumps.step(s, j) {
                parts.economic += self.econ_weight[j] * power.value;
            }
        }
        for (idx, h) in affine_rows(&s.gh_rows, z, &self.gh_off).enumerate() {
            let e = h - s.level_ref[idx % s.n_tanks];
            parts.safety += s.weights.safety * e * e;
        }
        let du2: f64 = affine_rows(&s.gd_rows, z, &self.gd_off)
            .map(|du| du * du)
            .sum();
        parts.smoothness = s.weights.smoothness * du2;
        for &xi in &w[s.n_z..] {
            parts.slack += s.slack.linear * xi + s.slack.quadratic * xi * xi;
        }
        parts
    }

    pub fn objective(&self, s: &OcpStructure, w: &[f64]) -> f64 {
        self.objective_parts(s, w).total()
    }

    /// Gradient of the objective.
    pub fn gradient(&self, s: &OcpStructure, w: &[f64]) -> Vec<f64> {
        let mut g = Vec::new();
        self.gradient_into(s, w, &mut g, &mut GradientScratch::default());
        g
    }

    /// [`Self::gradient`] into `g`, its intermediate vectors in `scratch` (both kept by the
    /// caller from one iterate to the next).
    pub fn gradient_into(
        &self,
        s: &OcpStructure,
        w: &[f64],
        g: &mut Vec<f64>,
        scratch: &mut GradientScratch,
    ) {
        let mut pumps = PumpPoint::default();
        self.gradient_into_with(s, w, g, scratch, pumps.at(s, self, w));
    }

    /// [`Self::gradient_into`] with the pumps at `w` (see [`PumpPoint`]).
    pub fn gradient_into_with(
        &self,
        s: &OcpStructure,
        w: &[f64],
        g: &mut Vec<f64>,
        scratch: &mut GradientScratch,
        pumps: &PumpPoint,
    ) {
        let z = &w[..s.n_z];
        g.clear();
        g.resize(s.n_w, 0.0);
        let GradientScratch { rows, column_sums } = scratch;
        {
            let gz = &mut g[..s.n_z];
            for j in 0..s.horizon {
                for (p, _, power) in pumps.step(s, j) {
                    let scale = self.econ_weight[j] * power.d1;
                    let (cols, vals) = s.gu_rows.row(j * s.n_inputs + p.input);
                    for (&c, v) in cols.iter().zip(vals) {
                        gz[c] += scale * v;
                    }
                }
            }
            // The levels' term: e = 2 w_s (h − h_ref), then Ghᵀ e.
            affine_into(&s.gh_rows, z, &self.gh_off, rows);
            for (idx, v) in rows.iter_mut().enumerate() {
                *v = 2.0 * s.weights.safety * (*v - s.level_ref[idx % s.n_tanks]);
            }
            transposed_times_into(&s.gh_rows, rows, s.n_z, column_sums);
            linalg::axpy(1.0, column_sums, gz);
            // The input changes' term: 2 w_d Gdᵀ Δu.
            affine_into(&s.gd_rows, z, &self.gd_off, rows);
            rows.iter_mut()
                .for_each(|v| *v *= 2.0 * s.weights.smoothness);
            transposed_times_into(&s.gd_rows, rows, s.n_z, column_sums);
            linalg::axpy(1.0, column_sums, gz);
        }
        for i in s.n_z..s.n_w {
            g[i] = s.slack.linear + 2.0 * s.slack.quadratic * w[i];
        }
    }

    /// The QP Hessian at `w`, positive definite by construction. It is the exact Hessian of the
    /// quadratic terms plus the pump power's curvature `Σ c_j P''(q) g gᵀ`, where the negative
    /// curvature is kept as far as the sum stays positive definite: fully when it does (then the
    /// model is exact and SQP converges fast), else scaled by 1/2, 1/4, … and finally dropped (a
    /// convexification). Negative curvature of a pump sitting at a flow bound is dropped at once,
    /// as it lies along an active constraint. `regularization` is added to the diagonal of the `z`
    /// block. Returns the diagonal of the slack block; the dense `z` block goes to `h_dense`.
    /// With `with_levels == false` the level term `2 w_s GhᵀGh` is left out (the lifted QP
    /// carries it on its level variables) and the rest is made positive definite on its own.
    /// `convexification` carries where the search for the fraction begins
    /// ([`largest_fraction_from`]; any value gives the same Hessian) and the storage it uses.
    pub fn convexified_hessian(
        &self,
        s: &OcpStructure,
        w: &[f64],
        regularization: f64,
        with_levels: bool,
        h_dense: &mut Mat,
        convexification: &mut Convexification,
    ) -> Vec<f64> {
        let mut pumps = PumpPoint::default();
        let pumps = pumps.at(s, self, w);
        let hessian = (regularization, with_levels);
        self.convexified_hessian_with(s, hessian, pumps, h_dense, convexification)
    }

    /// [`Self::convexified_hessian`] (with its `(regularization, with_levels)`) with the pumps
    /// at the point (see [`PumpPoint`]).
    pub fn convexified_hessian_with(
        &self,
        s: &OcpStructure,
        (regularization, with_levels): (f64, bool),
        pumps: &PumpPoint,
        h_dense: &mut Mat,
        convexification: &mut Convexification,
    ) -> Vec<f64> {
        h_dense.clone_from(if with_levels {
            &s.h_quad
        } else {
            &s.h_quad_inputs
        });
        convexification.factor_valid = false;
        let mut negative = std::mem::take(&mut convexification.negative);
        negative.reset(s.n_z, s.n_z);
        let mut any_negative = false;
        for j in 0..s.horizon {
            for (p, q, power) in pumps.step(s, j) {
                let at_bound = (q - p.lo).abs().min((p.hi - q).abs()) <= 1e-6 * (p.hi - p.lo);
                let c = self.econ_weight[j] * power.d2;
                let target = if c > 0.0 {
                    &mut *h_dense
                } else if c < 0.0 && !at_bound {
                    any_negative = true;
                    &mut negative
                } else {
                    continue;
                };
                let (cols, vals) = s.gu_rows.row(j * s.n_inputs + p.input);
                for (&a, ra) in cols.iter().zip(vals) {
                    let (scale, target_row) = (c * ra, target.row_mut(a));
                    for (&b, rb) in cols.iter().zip(vals) {
                        target_row[b] += scale * rb;
                    }
                }
            }
        }
        for i in 0..s.n_z {
            h_dense[(i, i)] += regularization;
        }
        if any_negative {
            add_negative_curvature(h_dense, &negative, convexification);
        }
        convexification.negative = negative;
        vec![2.0 * s.slack.quadratic; s.n_w - s.n_z]
    }

    /// `max(A w − b)₊`, the largest constraint violation.
    pub fn violation(&self, s: &OcpStructure, w: &[f64]) -> f64 {
        s.constraints.violation(w, &self.b, 0)
    }

    /// The decision vector for reduced inputs `z`, with each slack at its optimal value for those
    /// inputs (the band violation, or zero).
    pub fn with_optimal_slacks(&self, s: &OcpStructure, z: &[f64]) -> Vec<f64> {
        let mut w = vec![0.0; s.n_w];
        w[..s.n_z].copy_from_slice(z);
        let levels = self.levels(s, &w);
        for j in 0..s.horizon {
            for t in 0..s.n_tanks {
                let h = levels[j * s.n_tanks + t];
                w[s.slack_index(0, j, t)] = (s.safety_min[t] - h).max(0.0);
                w[s.slack_index(1, j, t)] = (h - s.safety_max[t]).max(0.0);
            }
        }
        w
    }
}

/// `m z + offset`.
fn affine(m: &RowMajor, z: &[f64], offset: &[f64]) -> Vec<f64> {
    let mut out = Vec::new();
    affine_into(m, z, offset, &mut out);
    out
}

/// [`affine`] into `out`.
fn affine_into(m: &RowMajor, z: &[f64], offset: &[f64], out: &mut Vec<f64>) {
    out.clear();
    out.extend(affine_rows(m, z, offset));
}

/// The entries of `m z + offset`, row by row, without a vector of them.
fn affine_rows<'a>(
    m: &'a RowMajor,
    z: &'a [f64],
    offset: &'a [f64],
) -> impl Iterator<Item = f64> + 'a {
    offset
        .iter()
        .enumerate()
        .map(move |(r, off)| m.row_dot(r, z) + off)
}

/// `mᵀ x` (`n` columns) into `out`.
fn transposed_times_into(m: &RowMajor, x: &[f64], n: usize, out: &mut Vec<f64>) {
    out.clear();
    out.resize(n, 0.0);
    m.tmul_add(x, out);
}

/// The intermediate vectors of [`OcpInstance::gradient_into`]: a value per row of `Gh` or
/// `Gd`, and their columns' sums.
#[derive(Clone, Debug, Default)]
pub struct GradientScratch {
    rows: Vec<f64>,
    column_sums: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// From every guess, the search finds what the search from the largest fraction down
    /// finds, for every threshold of a monotone test (none passes, up to all pass), and leaves
    /// the answer as the next guess; a repeated answer costs one or two tests.
    #[test]
    fn the_fraction_search_gives_the_same_answer_from_any_guess() {
        let thresholds = [0.0, 0.125, 0.25, 0.5, 1.0];
        for threshold in thresholds {
            let want = FRACTIONS.iter().copied().find(|&theta| theta <= threshold);
            let index = want.map_or(FRACTIONS.len(), |w| {
                FRACTIONS.iter().position(|&f| f == w).expect("a fraction")
            });
            for start in 0..=FRACTIONS.len() {
                let mut guess = start;
                let mut tests = 0;
                let got = largest_fraction_from(&mut guess, |theta| {
                    tests += 1;
                    theta <= threshold
                });
                assert_eq!(got, want, "threshold {threshold}, guess {start}");
                assert_eq!(guess, index, "threshold {threshold}, guess {start}");
                if start == index {
                    assert!(
                        tests <= 2,
                        "threshold {threshold}: {tests} tests from its own answer"
                    );
                }
            }
            assert_eq!(largest_fraction(|theta| theta <= threshold), want);
        }
    }
}
