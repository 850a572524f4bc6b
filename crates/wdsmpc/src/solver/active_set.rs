//! wdsmpc's active-set QP solver for the condensed subproblem (`backend = "active-set"`).
//!
//! The QP and its rows are those of [`super::dense_ipm`], taken in the step form, so `x = 0` is
//! the SQP's current point. When that point is feasible (every SQP iterate after a start's
//! first is), a primal active-set method starts there. Its first working set is the rows active
//! there that were in the previous QP's final working set. For a solve's first QP that is the
//! last solve's final working set moved one step in an MPC (see
//! [`ActiveSetQp::with_rows_one_step_later`]), else every row active there. Consecutive
//! subproblems of one SQP solve differ little, so the method typically changes a few rows and
//! stops; its solution is exact up to rounding.
//!
//! The slacks are not variables of the method. A slack `ξ` with band row `σ aᵀz − ξ ≤ b_r` and
//! bound row `−ξ ≤ b_s` is in one of three states, with `β = b_r − b_s` (the band's margin at
//! the current point) and `c = q_ξ − h_ξ b_s` (the penalty's slope at zero slack):
//!
//! - `Off`: on its bound, the band row inactive; `σ aᵀz ≤ β` is an inequality in `z`.
//! - `On`: equal to the band excess (band row active, bound inactive); its penalty becomes a
//!   quadratic in `z` (the term `h_ξ a aᵀ` in the Hessian) and `σ aᵀz ≥ β` an inequality.
//! - `Kink`: both rows active; the equality `σ aᵀz = β`, whose multiplier must lie in `[0, c]`.
//!
//! So the method works in `z` alone, on the Hessian `K = H_z + Σ_On h_ξ a aᵀ` (Cholesky factor
//! `L`) and the working rows `C`: with `V = L⁻¹ Cᵀ` it keeps the Cholesky factor of
//! `S = VᵀV`, extended by one row when a row joins and re-triangularised by Givens rotations
//! when one leaves. A slack that reaches its `Kink` from `On` keeps its penalty in `K` (on the
//! kink row the penalty is constant to first order, so the minimiser is the same; only the
//! row's multiplier is read through the penalty's slope): `K` changes, and is factored again,
//! only when a slack's penalty enters `K` from `Off` or leaves it for `Off`. Keeping it took
//! the reference `none` loop from 1.54e9 to 1.38e9 instructions.
//!
//! A hard row violated at the current point (a start's first subproblem may violate the level
//! bounds) gets the same treatment as a slack with a linear penalty `M` far above any multiplier
//! of the problem (an exact penalty), starting `On`; once the method ends with every such row
//! `Off` or `Kink`, the solution is that of the QP itself. With more than [`ELASTIC_LIMIT`]
//! violated rows the method begins at a feasible point the caller knows instead
//! ([`QpSolver::solve_near`]: another start's point; once such a point has not served, only
//! every [`HINT_RETRY_EVERY`]-th QP tries one, see [`HintRecord`]). Where there is none, or it
//! too violates more, the dual active-set method ([`super::dual_active_set`]) solves the QP: it
//! needs no feasible point, and costs about a quarter of the interior point on the reference
//! network's blocked QPs. It also takes over a solve's first QP once the method has spent
//! [`FIRST_QP_ITERATIONS_PER_VARIABLE`] `· n_z` iterations on it. Only where it fails (`H` not
//! positive definite, or an infeasible QP) does the interior point take such a QP.
//!
//! The QP goes to the interior-point method instead when a violated hard row is still violated
//! at the end (the QP may be infeasible, or `M` too small), a slope `c` is negative (then a slack
//! could rest strictly inside both rows, a state the method does not have), or the method meets
//! a degenerate working set or its iteration limit.

use std::cell::RefCell;

use super::dense_ipm::{slack_rows, DenseIpm, SlackRows};
use super::dual_active_set::DualActiveSet;
use super::qp::{Constraints, QpOutcome, QpSolver, QpStatus};
use super::settings::QpSettings;
use crate::linalg::{self, Mat};
use crate::ocp::RowGroups;

/// Where a soft row stands (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SlackState {
    Off,
    On,
    Kink,
}

/// A row of the working set: `sign · a_groupᵀ z = rhs`. The right-hand side is the row's
/// value when it joined (its bound up to rounding, or up to the activity tolerance for the
/// first working set), so that steps stay exactly on it and on rows identical to it.
#[derive(Clone, Copy, Debug)]
struct WorkingRow {
    group: usize,
    sign: f64,
    rhs: f64,
    member: Member,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Member {
    /// A row without slack (actuator or physical level bound).
    Hard { row: usize },
    /// The row of a soft row in the `Kink` state.
    Kink { soft: usize },
}

/// The inequality that stops a step.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Blocking {
    Hard {
        group: usize,
        row: usize,
        sign: f64,
    },
    /// An `Off` soft row becomes active.
    Band {
        soft: usize,
    },
    /// An `On` soft row's excess reaches zero.
    Bound {
        soft: usize,
    },
}

/// Why the method hands a QP to the interior-point method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Handover {
    /// A hard row violated at the current point is still violated at the end.
    Infeasible,
    /// More hard rows are violated at the current point than the elastic limit allows.
    TooManyViolations,
    /// A slack's penalty slope at zero is negative.
    NegativeSlope,
    /// A working row could not be kept independent, or the final point left a row it was
    /// meant to hold.
    Degenerate,
    /// The reduced Hessian `K` failed its Cholesky factorisation.
    NotPositiveDefinite,
    /// No solution within `15 n_z + 50` iterations (a QP that began with the last one's
    /// working set, or the method alone).
    IterationLimit,
    /// A QP without the last one's working set (a solve's first) not solved within
    /// [`FIRST_QP_ITERATIONS_PER_VARIABLE`] `· n_z` iterations: the dual method takes it.
    LongFirstWalk,
}

/// Counts of how the QPs of one solver were solved.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ActiveSetStats {
    /// By the active-set method.
    pub solved: usize,
    /// By the active-set method, from a current point that violated some hard rows (made
    /// elastic, or the method began at the given feasible point instead).
    pub from_infeasible_point: usize,
    /// By the dual active-set method ([`super::dual_active_set`]), because the current point
    /// (and the given one, if any) violated more hard rows than the elastic limit, or a
    /// solve's first QP took the method too long ([`Handover::LongFirstWalk`]).
    pub by_dual_method: usize,
    /// By the interior-point method, for the same reasons, where the dual method failed.
    pub far_from_feasible: usize,
    /// By the interior-point method for another reason (see [`Handover`]).
    pub handed_over: usize,
}

/// Rows active at the current point within this distance join the first working set.
const ACTIVE_TOLERANCE: f64 = 1e-9;
/// A hard row violated by more than this at the current point becomes soft (elastic).
const FEASIBILITY_TOLERANCE: f64 = 1e-9;
/// The penalty `M` of an elastic row, relative to `1 + ‖q‖∞`.
const ELASTIC_PENALTY: f64 = 1e6;
/// Most hard rows the current point may violate for the method to start there. Each violated
/// row costs a few iterations to bring back; with more (a hold start over a horizon that drains
/// a tank) another start's point or the dual method is faster. The starts of a step run side by
/// side, so what a step waits for is its slowest start, the hold start on the reference
/// network: its instructions over the 72-step reference loops (callgrind, its thread alone)
/// with limits of 0, 1, 2, 4 and 8 were, for idib, 145.1M, 144.1M, 153.8M, 162.9M and 178.4M,
/// and for `none` 657.1M, 611.7M, 625.6M, 667.0M and 848.4M (the warm start's within 1 %).
pub const ELASTIC_LIMIT: usize = 1;
/// A joining row is taken as dependent on the working set when the part of `L⁻¹c` outside
/// the span of `V` has a squared norm below this fraction of its own.
const DEPENDENCE_TOLERANCE: f64 = 1e-12;
/// The method hands over after this many iterations per variable (plus 50). An interior-point
/// solve costs about 15 Newton steps of `groups · n_z²`, an active-set iteration about
/// `groups · n_z`: past some 15 `n_z` iterations (long degenerate walks, seen on long horizons)
/// the interior point is the cheaper way to finish.
const ITERATION_LIMIT_PER_VARIABLE: usize = 15;
/// A solve's first QP, which starts without the last QP's working set, goes to the dual method
/// after this many iterations per variable in `z`: the dual method adds about one row per row
/// active at the solution, where the primal walk from a blocked start is long (idib's first QPs
/// took 56 iterations on average, with 2.9 slack changes that refactor `K`). On the
/// reference loops (72 steps, instructions) 2 did best of 0.5, 1, 1.5, 2, 3 and no limit:
/// dib 0.454e9 → 0.390e9, idib 0.562e9 → 0.529e9, ib 0.235e9 → 0.240e9, `none` unchanged.
const FIRST_QP_ITERATIONS_PER_VARIABLE: usize = 2;
/// Multipliers are accepted down to this fraction of their largest magnitude below zero.
const DUAL_TOLERANCE: f64 = 1e-10;

pub struct ActiveSetQp {
    n_z: usize,
    n_xi: usize,
    rows: RowGroups,
    slacks: Vec<SlackRows>,
    /// The rows without slack: `(group, row, sign)`.
    hard: Vec<(usize, usize, f64)>,
    /// `‖a_g‖₁` per group, the scale of the ratio test's threshold.
    norm1: Vec<f64>,
    /// The first column of `a_g` per group (`L⁻¹ a_g` is zero before it).
    first_column: Vec<usize>,
    /// For QPs far from feasible.
    dual: DualActiveSet,
    fallback: DenseIpm,
    stats: ActiveSetStats,
    /// Most hard rows the current point may violate for the method to start there.
    elastic_limit: usize,
    /// The rows of the last QP's final working set (within one SQP solve): the next QP starts
    /// with those of them active at its current point. Rows tight there but not in it (weakly
    /// active, or dependent on it) would only have to leave again.
    previous: Option<Vec<bool>>,
    /// The method's matrices, kept from one QP to the next (taken by a run, given back when it
    /// ends).
    buffers: RefCell<Buffers>,
    /// The Cholesky factor of the current QP's `h_dense`, when the caller gave it
    /// ([`QpSolver::hessian_factor`], `factor_given`): a run's first factorisation of `K` is
    /// then a copy where no slack is `On`.
    given_factor: Mat,
    factor_given: bool,
    /// For each row, the row of the same bound one step later in the horizon
    /// ([`crate::ocp::OcpStructure::rows_one_step_later`]), when the QPs are an MPC's: a solve's
    /// first QP then starts from the last solve's final working set, moved one step.
    one_step_later: Option<Vec<Option<usize>>>,
    /// Whether the next QP is the first of an SQP solve.
    first_of_solve: bool,
    /// Whether another start's point served this solver's last first QP that needed one.
    hint: HintRecord,
}

/// Whether another start's point served the last QP it was tried on ([`QpSolver::solve_near`]):
/// once it has not, it is tried again only every [`HINT_RETRY_EVERY`]-th time and the dual
/// method takes the QPs in between. From idib's hold start the walk from the warm start's point
/// is mostly long, and handed to the dual method after it. (Trying it every 8th time took the
/// reference idib loop from 0.401e9 to 0.367e9 instructions, both starts summed.) Measured on
/// the slowest start alone, the hold start (see [`ELASTIC_LIMIT`]; the limit at 1), every 8th,
/// 32nd, 64th and 1000th time gave idib 144.1M, 139.6M, 138.1M and 138.1M instructions, dib
/// 136.1M at 32nd and 134.4M at 64th against 141.1M before both changes, ib 95.0M against
/// 100.5M; `none` the same at every count.
#[derive(Clone, Copy, Debug, Default)]
struct HintRecord {
    failed: bool,
    /// QPs that needed a point since it was last tried.
    skipped: usize,
}

/// See [`HintRecord`].
const HINT_RETRY_EVERY: usize = 64;

impl HintRecord {
    /// Whether to try the point on this QP (counts a skip when not).
    fn worth_trying(&mut self) -> bool {
        if self.failed && self.skipped + 1 < HINT_RETRY_EVERY {
            self.skipped += 1;
            return false;
        }
        true
    }

    fn tried(&mut self, served: bool) {
        self.failed = !served;
        self.skipped = 0;
    }
}

/// What a run of the method works on: the `n_z × n_z` matrices and every vector, kept by the
/// solver between runs so that a QP allocates nothing once the sizes have been met.
#[derive(Default)]
struct Buffers {
    /// Where `K` is built before it is factored, its Cholesky factor, and the Cholesky factor
    /// of `S` (its leading `working.len()` rows).
    k: Mat,
    l: Mat,
    ls: Mat,
    /// The slacks (index `k` for slack `k`), then the elastic rows.
    soft: Vec<SoftRow>,
    state: Vec<SlackState>,
    /// Whether each soft row's penalty terms are in `K` and `l`: always when `On`, never when
    /// `Off`; at a `Kink` reached from `On` they stay (see [`Method::kink_shift`]).
    in_k: Vec<bool>,
    /// Whether each row is a hard row in the working set, or elastic.
    in_working_set: Vec<bool>,
    elastic: Vec<bool>,
    working: Vec<WorkingRow>,
    /// `L⁻¹ c_i` and `(L⁻¹ c_i)ᵀ L⁻¹ l` of each working row.
    v: Vec<Vec<f64>>,
    e: Vec<f64>,
    /// Rows of `v` no longer in use, for the next rows that join (and `push`'s products with
    /// the working rows, in the last of them).
    spare_rows: Vec<Vec<f64>>,
    /// The working rows while `factor` makes them join again on the new `K`.
    rejoining: Vec<WorkingRow>,
    /// `L⁻¹ l` (`l` the linear term of the objective in `z`).
    y_l: Vec<f64>,
    /// The point, and `a_gᵀ dz` per group.
    dz: Vec<f64>,
    t: Vec<f64>,
    /// The working rows' multipliers at the last equality-constrained minimiser.
    lambda: Vec<f64>,
    /// Inequalities found to depend on the working set, left out of the ratio test until a
    /// row leaves it.
    ignored: Vec<Blocking>,
    /// The vectors of [`Method::run`]'s iterations.
    scratch: Scratch,
}

impl ActiveSetQp {
    /// A solver for QPs with `n_z` dense variables, `n_xi` slacks and rows `rows` (in the step
    /// form; see the module documentation). Fails when a slack is not in exactly one group row
    /// and one bound row.
    pub fn new(
        n_z: usize,
        n_xi: usize,
        rows: RowGroups,
        constraints: Constraints,
        settings: QpSettings,
    ) -> Result<Self, String> {
        let slacks = slack_rows(&rows, n_xi)?;
        let mut hard = Vec::new();
        for (g, group) in rows.groups.iter().enumerate() {
            for m in group.members.iter().filter(|m| m.slack.is_none()) {
                hard.push((g, m.row, m.sign));
            }
        }
        let norm1 = rows
            .groups
            .iter()
            .map(|g| g.a.iter().map(|(_, v)| v.abs()).sum())
            .collect();
        let first_column = rows
            .groups
            .iter()
            .map(|g| g.a.iter().map(|&(c, _)| c).min().unwrap_or(n_z))
            .collect();
        let dual = DualActiveSet::new(n_z, n_xi, &rows)?;
        let fallback = DenseIpm::new(n_z, n_xi, rows.clone(), constraints, settings)?;
        Ok(ActiveSetQp {
            n_z,
            n_xi,
            rows,
            slacks,
            hard,
            norm1,
            first_column,
            dual,
            fallback,
            stats: ActiveSetStats::default(),
            elastic_limit: ELASTIC_LIMIT,
            previous: None,
            buffers: RefCell::default(),
            given_factor: Mat::default(),
            factor_given: false,
            one_step_later: None,
            first_of_solve: false,
            hint: HintRecord::default(),
        })
    }

    /// The same solver for the QPs of an MPC whose horizon moves one step between solves:
    /// `later[r]` is the row that stands for row `r` one step later, if any (see
    /// [`crate::ocp::OcpStructure::rows_one_step_later`]). A solve's first QP then starts with
    /// the rows active at its point that were in the last solve's final working set, moved one
    /// step (instead of every row active there): on the reference network's idib loop 14.6 %
    /// fewer instructions, its first QPs 14 primal iterations on average instead of 22.
    pub fn with_rows_one_step_later(mut self, later: Vec<Option<usize>>) -> Self {
        self.one_step_later = Some(later);
        self
    }

    /// The same solver with another elastic limit (default [`ELASTIC_LIMIT`]).
    pub fn with_elastic_limit(mut self, limit: usize) -> Self {
        self.elastic_limit = limit;
        self
    }

    /// How the QPs so far were solved.
    pub fn stats(&self) -> ActiveSetStats {
        self.stats
    }

    /// The dual method on a QP whose current point is far from feasible, with the given factor
    /// of `h_dense` or its own; `None` when it fails (the interior point then takes the QP).
    fn solve_dual(
        &mut self,
        h_dense: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
    ) -> Option<QpOutcome> {
        if !self.factor_given && !linalg::cholesky_to(h_dense, &mut self.given_factor) {
            return None;
        }
        self.dual.solve(&self.given_factor, h_diag, q, b).ok()
    }

    /// The active-set method alone (with its full iteration limit, also on a first QP): the
    /// solution and whether the current point violated hard rows, or why it handed over.
    pub fn solve_active_set(
        &self,
        h_dense: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
    ) -> Result<(QpOutcome, bool), Handover> {
        self.run(h_dense, h_diag, q, b, StartAt::Current(None), Walk::Full)
            .map(|(out, elastic, _)| (out, elastic))
    }

    /// The method from where `from` says, within the iterations `walk` allows; also returns
    /// the final working set, by row.
    fn run(
        &self,
        h_dense: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
        from: StartAt,
        walk: Walk,
    ) -> Result<(QpOutcome, bool, Vec<bool>), Handover> {
        let (previous, z0) = match from {
            StartAt::Current(previous) => (previous, None),
            StartAt::Point(z0) => (None, Some(z0)),
        };
        let mut method = Method::start(self, h_dense, h_diag, q, b, previous, z0)?;
        let iterations = match walk {
            Walk::FirstQp => method
                .run(FIRST_QP_ITERATIONS_PER_VARIABLE * self.n_z)
                .map_err(|e| match e {
                    Handover::IterationLimit => Handover::LongFirstWalk,
                    e => e,
                })?,
            Walk::Full => method.run(ITERATION_LIMIT_PER_VARIABLE * self.n_z + 50)?,
        };
        let elastic = method.run.soft.len() > self.n_xi;
        let out = method.outcome(iterations)?;
        Ok((out, elastic, method.working_rows()))
    }
}

impl QpSolver for ActiveSetQp {
    /// A new SQP solve: its first QP starts from the last solve's final working set moved one
    /// step, given the rows one step later (else from every row active at its point).
    fn begin(&mut self) {
        self.first_of_solve = true;
        self.previous = match (self.previous.take(), &self.one_step_later) {
            (Some(last), Some(later)) => {
                Some(later.iter().map(|r| r.is_some_and(|r| last[r])).collect())
            }
            _ => None,
        };
    }

    fn solve(&mut self, h_dense: &Mat, h_diag: &[f64], q: &[f64], b: &[f64]) -> QpOutcome {
        self.solve_near(h_dense, h_diag, q, b, None)
    }

    fn hessian_factor(&mut self, factor: &Mat) {
        self.given_factor.clone_from(factor);
        self.factor_given = true;
    }

    /// From the current point, or from `x0` when the current point violates more hard rows
    /// than the elastic limit (a start far from feasible, `x0` a feasible point such as
    /// another start).
    fn solve_near(
        &mut self,
        h_dense: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
        x0: Option<&[f64]>,
    ) -> QpOutcome {
        let previous = self.previous.take();
        // On a solve's first QP (its working set, if any, from the last solve), or one after
        // the interior point took the last, the dual method takes over after a short walk.
        let first = std::mem::take(&mut self.first_of_solve);
        let walk = if previous.is_none() || first {
            Walk::FirstQp
        } else {
            Walk::Full
        };
        let current = StartAt::Current(previous.as_deref());
        let mut result = self.run(h_dense, h_diag, q, b, current, walk);
        let mut from_hint = false;
        if let (Err(Handover::TooManyViolations), Some(x0)) = (&result, x0) {
            if self.hint.worth_trying() {
                from_hint = true;
                result = self.run(h_dense, h_diag, q, b, StartAt::Point(x0), Walk::FirstQp);
                self.hint.tried(result.is_ok());
            }
        }
        let out = match result {
            Ok((out, elastic, working)) => {
                self.previous = Some(working);
                self.stats.solved += 1;
                self.stats.from_infeasible_point += usize::from(elastic || from_hint);
                out
            }
            Err(Handover::TooManyViolations | Handover::LongFirstWalk) => {
                match self.solve_dual(h_dense, h_diag, q, b) {
                    Some(out) => {
                        self.stats.by_dual_method += 1;
                        // The next QP starts from its rows (those with a positive multiplier), as
                        // after a solve of the method itself: 7 % fewer instructions on the
                        // reference idib loop than starting from every row active at its point.
                        self.previous = Some(out.y.iter().map(|&y| y > 0.0).collect());
                        out
                    }
                    None => {
                        self.stats.far_from_feasible += 1;
                        self.fallback.solve(h_dense, h_diag, q, b)
                    }
                }
            }
            Err(_) => {
                // Counted as a rescue in the SQP's report: the method itself failed.
                self.stats.handed_over += 1;
                let mut out = self.fallback.solve(h_dense, h_diag, q, b);
                out.rescued = true;
                out
            }
        };
        self.factor_given = false;
        out
    }
}

/// Where a run of the method starts.
#[derive(Clone, Copy, Debug)]
enum StartAt<'a> {
    /// At the current point, with the first working set the last QP's final one allows (all
    /// rows active there when `None`).
    Current(Option<&'a [bool]>),
    /// At a given feasible point, with all rows active there.
    Point(&'a [f64]),
}

/// How many iterations a run of the method may take.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Walk {
    /// A QP without the last QP's working set (a solve's first) within the SQP:
    /// [`FIRST_QP_ITERATIONS_PER_VARIABLE`] `· n_z`, then [`Handover::LongFirstWalk`].
    FirstQp,
    /// `15 n_z + 50`, then [`Handover::IterationLimit`].
    Full,
}

/// A row with a penalised excess `ξ = σ aᵀz − β ≥ 0`: `½ h ξ² + c ξ`.
#[derive(Clone, Copy, Debug)]
struct SoftRow {
    group: usize,
    sign: f64,
    /// The row itself (a band row, or the hard row made elastic) and the slack's bound row
    /// (`None` for an elastic row).
    row: usize,
    bound_row: Option<usize>,
    margin: f64,
    slope: f64,
    h: f64,
}

/// The vectors of one iteration of [`Method::run`], kept for the next.
#[derive(Default)]
struct Scratch {
    /// The minimiser on the working set and its multipliers.
    z: Vec<f64>,
    lambda: Vec<f64>,
    delta: Vec<f64>,
    correction: Vec<f64>,
    /// The step to it, and `a_gᵀ p` per group.
    p: Vec<f64>,
    s: Vec<f64>,
}

/// One run of the method on one QP.
struct Method<'a> {
    qp: &'a ActiveSetQp,
    h_dense: &'a Mat,
    q: &'a [f64],
    b: &'a [f64],
    /// The matrices and vectors, taken from the solver and given back when the run ends.
    run: Buffers,
    /// Whether `K` was factored in this run (the given factor of `h_dense` serves the first
    /// time only: later `K` has changed).
    factored: bool,
    /// Whether `K`'s factor is the caller's (`qp.given_factor`), read there, rather than
    /// `run.l`.
    l_given: bool,
    /// Whether the last step was a zero step: then ties in the ratio test go to the lowest row
    /// index, and the first violated multiplier in working-set order leaves (Bland's rule).
    lowest_index: bool,
}

impl<'a> Method<'a> {
    fn start(
        qp: &'a ActiveSetQp,
        h_dense: &'a Mat,
        h_diag: &'a [f64],
        q: &'a [f64],
        b: &'a [f64],
        previous: Option<&[bool]>,
        z0: Option<&[f64]>,
    ) -> Result<Self, Handover> {
        let n_z = qp.n_z;
        // The storage comes from the solver, and goes back when `m` is dropped (also on the
        // early returns below).
        let mut m = Method::with_buffers(qp, h_dense, q, b, qp.buffers.take());
        // The starting point in z (the current point unless another is given) and each
        // group's value there; a row's room is `b − σ t`.
        match z0 {
            Some(z) => m.run.dz.extend_from_slice(&z[..n_z]),
            None => m.run.dz.resize(n_z, 0.0),
        }
        qp.rows.values_into(&m.run.dz, &mut m.run.t);
        let t = &m.run.t;
        let room = |group: usize, row: usize, sign: f64| b[row] - sign * t[group];
        for (k, s) in qp.slacks.iter().enumerate() {
            let c = q[n_z + k] - h_diag[k] * b[s.bound_row];
            if c < -1e-12 * (1.0 + q[n_z + k].abs()) {
                return Err(Handover::NegativeSlope);
            }
            m.run.soft.push(SoftRow {
                group: s.group,
                sign: s.sign,
                row: s.member_row,
                bound_row: Some(s.bound_row),
                margin: b[s.member_row] - b[s.bound_row],
                slope: c.max(0.0),
                h: h_diag[k],
            });
        }
        let violated = qp
            .hard
            .iter()
            .filter(|&&(g, row, sign)| room(g, row, sign) < -FEASIBILITY_TOLERANCE)
            .count();
        if violated > qp.elastic_limit {
            return Err(Handover::TooManyViolations);
        }
        let penalty = ELASTIC_PENALTY * (1.0 + linalg::norm_inf(q));
        m.run.elastic.resize(qp.rows.n_rows, false);
        for &(group, row, sign) in &qp.hard {
            if room(group, row, sign) < -FEASIBILITY_TOLERANCE {
                m.run.elastic[row] = true;
                m.run.soft.push(SoftRow {
                    group,
                    sign,
                    row,
                    bound_row: None,
                    margin: b[row],
                    slope: penalty,
                    h: 0.0,
                });
            }
        }
        m.run.state.extend(m.run.soft.iter().map(|s| {
            let below = s.margin - s.sign * t[s.group];
            if below > ACTIVE_TOLERANCE {
                SlackState::Off
            } else if below < -ACTIVE_TOLERANCE {
                SlackState::On
            } else {
                SlackState::Kink
            }
        }));
        m.run
            .in_k
            .extend(m.run.state.iter().map(|s| *s == SlackState::On));
        m.run.in_working_set.resize(qp.rows.n_rows, false);
        m.factor()?;
        // The first working set: the rows active at the current point that are independent
        // (and were in the last QP's final working set, when there is one).
        let allowed = |row: usize| previous.is_none_or(|p| p[row]);
        for k in 0..m.run.soft.len() {
            if m.run.state[k] == SlackState::Kink
                && !(allowed(m.run.soft[k].row) && m.push(m.kink_row(k)))
            {
                m.run.state[k] = SlackState::Off;
            }
        }
        for &(group, row, sign) in &qp.hard {
            let active = b[row] - sign * m.run.t[group] <= ACTIVE_TOLERANCE;
            if active && !m.run.elastic[row] && allowed(row) {
                m.push(WorkingRow {
                    group,
                    sign,
                    rhs: sign * m.run.t[group],
                    member: Member::Hard { row },
                });
            }
        }
        Ok(m)
    }

    /// A method on the solver's storage `run`, every vector emptied (their capacity kept) and
    /// `S`'s factor without rows (it grows row by row).
    fn with_buffers(
        qp: &'a ActiveSetQp,
        h_dense: &'a Mat,
        q: &'a [f64],
        b: &'a [f64],
        mut run: Buffers,
    ) -> Self {
        // Room for every row there can be: at most `n_z` working rows, and `push`'s two.
        run.spare_rows
            .reserve((qp.n_z + 2).saturating_sub(run.spare_rows.len()));
        run.spare_rows.append(&mut run.v);
        for list in [&mut run.e, &mut run.dz, &mut run.t, &mut run.lambda] {
            list.clear();
        }
        for list in [&mut run.in_k, &mut run.in_working_set, &mut run.elastic] {
            list.clear();
        }
        run.soft.clear();
        run.state.clear();
        run.working.clear();
        run.ignored.clear();
        // Of `S`'s factor only the working rows up to their diagonal are read, each written as
        // its row joins (`delete_from_cholesky` writes the entry past the diagonal it reads):
        // what an earlier run left is never read, so it is not cleared.
        run.ls.fit(qp.n_z, qp.n_z);
        Method {
            qp,
            h_dense,
            q,
            b,
            run,
            factored: false,
            l_given: false,
            lowest_index: false,
        }
    }

    /// The Cholesky factor `L` of `K`.
    fn l(&self) -> &Mat {
        if self.l_given {
            &self.qp.given_factor
        } else {
            &self.run.l
        }
    }

    /// Which rows are in the working set.
    fn working_rows(&self) -> Vec<bool> {
        let mut rows = vec![false; self.qp.rows.n_rows];
        for row in &self.run.working {
            match row.member {
                Member::Hard { row } => rows[row] = true,
                Member::Kink { soft } => rows[self.run.soft[soft].row] = true,
            }
        }
        rows
    }

    /// Soft row `soft` as a working row, held at its current value (its margin `β` up to the
    /// activity tolerance).
    fn kink_row(&self, soft: usize) -> WorkingRow {
        let s = &self.run.soft[soft];
        WorkingRow {
            group: s.group,
            sign: s.sign,
            rhs: s.sign * self.run.t[s.group],
            member: Member::Kink { soft },
        }
    }

    /// What to add to working row `row`'s multiplier on `K` and `l` to get the one of the QP:
    /// for a kink row whose penalty `½ h ξ² + c ξ` (`ξ = σ aᵀz − β`) is in `K` and `l`, the
    /// penalty's slope `h ξ + c` on the row (`ξ = rhs − β`, zero up to the activity
    /// tolerance); zero for other rows. On the working rows the penalty is constant to first
    /// order in the directions they leave free, so the minimiser is the same either way, and
    /// keeping it saves refactoring `K` where a slack passes through the kink and back.
    fn kink_shift(&self, row: &WorkingRow) -> f64 {
        match row.member {
            Member::Kink { soft } if self.run.in_k[soft] => {
                let s = &self.run.soft[soft];
                s.h * (row.rhs - s.margin) + s.slope
            }
            _ => 0.0,
        }
    }

    /// `σ a_g` as a dense vector in `z`, in a spare row.
    fn dense_row(&mut self, group: usize, sign: f64) -> Vec<f64> {
        let mut c = self.run.spare_rows.pop().unwrap_or_default();
        c.clear();
        c.resize(self.qp.n_z, 0.0);
        for &(col, v) in &self.qp.rows.groups[group].a {
            c[col] = sign * v;
        }
        c
    }

    /// Builds and factors `K` and `L⁻¹ l` for the current slack states, then rebuilds the
    /// working set's factors on them.
    fn factor(&mut self) -> Result<(), Handover> {
        let qp = self.qp;
        let on = |(s, in_k): (&SoftRow, &bool)| *in_k && s.h != 0.0;
        let any_on = self.run.soft.iter().zip(&self.run.in_k).any(on);
        if qp.factor_given && !self.factored && !any_on {
            // K = h_dense, whose factor the caller computed: read where it is.
            self.l_given = true;
        } else {
            self.l_given = false;
            let k = &mut self.run.k;
            k.clone_from(self.h_dense);
            for (s, _) in self.run.soft.iter().zip(&self.run.in_k).filter(|&p| on(p)) {
                let a = &qp.rows.groups[s.group].a;
                for &(i, ai) in a {
                    let row = k.row_mut(i);
                    for &(j, aj) in a {
                        row[j] += s.h * ai * aj;
                    }
                }
            }
            if !linalg::cholesky_to(k, &mut self.run.l) {
                return Err(Handover::NotPositiveDefinite);
            }
        }
        self.factored = true;
        self.linear_term();
        let mut rows = std::mem::take(&mut self.run.rejoining);
        rows.clear();
        rows.append(&mut self.run.working);
        self.run.spare_rows.append(&mut self.run.v);
        self.run.e.clear();
        let mut refactor = false;
        for &row in &rows {
            if self.push(row) {
                continue;
            }
            // Independent before, dependent to rounding now: the others hold it in place.
            match row.member {
                Member::Hard { row: r } => {
                    self.run.in_working_set[r] = false;
                    self.run.ignored.push(Blocking::Hard {
                        group: row.group,
                        row: r,
                        sign: row.sign,
                    });
                }
                Member::Kink { soft } => {
                    self.run.state[soft] = SlackState::Off;
                    self.run.ignored.push(Blocking::Band { soft });
                    // `Off` has no penalty in `K`: factor once more without it.
                    if std::mem::take(&mut self.run.in_k[soft]) && self.run.soft[soft].h != 0.0 {
                        refactor = true;
                    }
                }
            }
        }
        self.run.rejoining = rows;
        if refactor {
            return self.factor();
        }
        Ok(())
    }

    /// `L⁻¹ l` for the current states, with `l = q_z + Σ_On (c − h β) σ a` the linear term of
    /// the objective in `z` (from `½ h (σaᵀz − β)² + c (σaᵀz − β)`). Built afresh, not
    /// updated: an elastic row's `c` is large, and adding and removing it again would leave its
    /// rounding behind.
    fn linear_term(&mut self) {
        let n_z = self.qp.n_z;
        let mut l_term = std::mem::take(&mut self.run.y_l);
        l_term.clear();
        l_term.extend_from_slice(&self.q[..n_z]);
        for (s, in_k) in self.run.soft.iter().zip(&self.run.in_k) {
            if *in_k {
                let c = (s.slope - s.h * s.margin) * s.sign;
                for &(i, ai) in &self.qp.rows.groups[s.group].a {
                    l_term[i] += c * ai;
                }
            }
        }
        linalg::forward_substitute(self.l(), &mut l_term);
        self.run.y_l = l_term;
    }

    /// Soft row `soft`'s penalty terms enter or leave `K` and `l` (`in_k` says which). With
    /// no curvature (`h = 0`: elastic rows) only `l` changes, and with it each working row's
    /// `e`.
    fn on_changed(&mut self, soft: usize) -> Result<(), Handover> {
        if self.run.soft[soft].h != 0.0 {
            return self.factor();
        }
        self.linear_term();
        for (e, vi) in self.run.e.iter_mut().zip(&self.run.v) {
            *e = linalg::dot(vi, &self.run.y_l);
        }
        Ok(())
    }

    /// Adds `row` to the working set unless it depends on the rows there; says whether it did.
    fn push(&mut self, row: WorkingRow) -> bool {
        let n = self.run.working.len();
        if n == self.qp.n_z {
            return false;
        }
        let mut v = self.dense_row(row.group, row.sign);
        let first = self.qp.first_column[row.group];
        linalg::forward_substitute_from(self.l(), &mut v, first);
        let mut r = self.run.spare_rows.pop().unwrap_or_default();
        r.clear();
        r.extend(self.run.v.iter().map(|vi| linalg::dot(vi, &v)));
        linalg::forward_substitute(&self.run.ls, &mut r);
        let vv = linalg::dot(&v, &v);
        let d2 = vv - linalg::dot(&r, &r);
        // (A NaN counts as dependent.)
        if d2.is_nan() || d2 <= DEPENDENCE_TOLERANCE * vv {
            self.run.spare_rows.extend([r, v]);
            return false;
        }
        let ls_row = self.run.ls.row_mut(n);
        ls_row[..n].copy_from_slice(&r);
        ls_row[n] = d2.sqrt();
        self.run.spare_rows.push(r);
        self.run.e.push(linalg::dot(&v, &self.run.y_l));
        self.run.v.push(v);
        if let Member::Hard { row } = row.member {
            self.run.in_working_set[row] = true;
        }
        self.run.working.push(row);
        true
    }

    /// Removes the `j`-th working row, re-triangularising the factor of `S` by Givens
    /// rotations.
    fn remove(&mut self, j: usize) {
        delete_from_cholesky(&mut self.run.ls, self.run.working.len(), j);
        if let Member::Hard { row } = self.run.working[j].member {
            self.run.in_working_set[row] = false;
        }
        self.run.working.remove(j);
        let row = self.run.v.remove(j);
        self.run.spare_rows.push(row);
        self.run.e.remove(j);
    }

    /// The minimiser of the objective in `z` on the working rows as equalities, and their
    /// multipliers: `S λ = −(e + rhs)`, `z* = −L⁻ᵀ (L⁻¹ l + V λ)`, with one step of iterative
    /// refinement on the rows (`S` is the worse conditioned part of the solve).
    fn equality_minimiser(&self, sc: &mut Scratch) {
        let Scratch {
            z,
            lambda,
            delta,
            correction,
            ..
        } = sc;
        lambda.clear();
        lambda.extend(
            self.run
                .working
                .iter()
                .zip(&self.run.e)
                .map(|(row, e)| -(e + row.rhs)),
        );
        self.solve_s(lambda);
        self.z_of(lambda, z);
        // z*(λ + δ) = z*(λ) − K⁻¹Cᵀδ, so C z*(λ + δ) = rhs for S δ = C z*(λ) − rhs.
        delta.clear();
        delta.extend(
            self.run
                .working
                .iter()
                .map(|row| row.sign * self.qp.rows.groups[row.group].dot(z) - row.rhs),
        );
        self.solve_s(delta);
        correction.clear();
        correction.resize(self.qp.n_z, 0.0);
        for (vi, di) in self.run.v.iter().zip(delta.iter()) {
            linalg::axpy(*di, vi, correction);
        }
        linalg::back_substitute_transposed(self.l(), correction);
        linalg::axpy(-1.0, correction, z);
        linalg::axpy(1.0, delta, lambda);
    }

    /// Overwrites `x` with `S⁻¹ x`.
    fn solve_s(&self, x: &mut [f64]) {
        linalg::forward_substitute(&self.run.ls, x);
        linalg::back_substitute_transposed(&self.run.ls, x);
    }

    /// `z = −L⁻ᵀ (L⁻¹ l + V λ)`.
    fn z_of(&self, lambda: &[f64], z: &mut Vec<f64>) {
        z.clone_from(&self.run.y_l);
        for (vi, li) in self.run.v.iter().zip(lambda) {
            linalg::axpy(*li, vi, z);
        }
        linalg::back_substitute_transposed(self.l(), z);
        z.iter_mut().for_each(|v| *v = -*v);
    }

    /// Iterates to the solution; returns the iteration count.
    fn run(&mut self, max_iterations: usize) -> Result<u32, Handover> {
        let mut scratch = std::mem::take(&mut self.run.scratch);
        let result = self.run_with(&mut scratch, max_iterations);
        self.run.scratch = scratch;
        result
    }

    /// [`Self::run`] on the iterations' vectors `sc`.
    fn run_with(&mut self, sc: &mut Scratch, max_iterations: usize) -> Result<u32, Handover> {
        let qp = self.qp;
        for iteration in 0..max_iterations {
            self.equality_minimiser(sc);
            let z_star = &sc.z;
            sc.p.clear();
            sc.p.extend(z_star.iter().zip(&self.run.dz).map(|(a, b)| a - b));
            let p = &sc.p;
            // A step at rounding level is no step: go to the multipliers.
            let p_norm = linalg::norm_inf(p);
            let negligible = p_norm <= 1e-13 * (1.0 + linalg::norm_inf(&self.run.dz));
            qp.rows.values_into(p, &mut sc.s);
            let s = &sc.s;
            // Ratio test over the inequalities not in the working set.
            let threshold = |g: usize| 1e-12 * qp.norm1[g] * p_norm;
            let mut alpha = 1.0;
            let mut blocking: Option<(Blocking, usize)> = None;
            let ignored = &self.run.ignored;
            let lowest_index = self.lowest_index;
            let mut consider = |rise: f64, room: f64, g: usize, candidate: Blocking, id: usize| {
                if !negligible && rise > threshold(g) && !ignored.contains(&candidate) {
                    let a = (room / rise).max(0.0);
                    let tie = lowest_index
                        && a <= alpha
                        && blocking.is_some_and(|(_, best)| a == alpha && id < best);
                    if a < alpha || tie {
                        alpha = a;
                        blocking = Some((candidate, id));
                    }
                }
            };
            for &(group, row, sign) in &qp.hard {
                if !self.run.in_working_set[row] && !self.run.elastic[row] {
                    let room = self.b[row] - sign * self.run.t[group];
                    let candidate = Blocking::Hard { group, row, sign };
                    consider(sign * s[group], room, group, candidate, row);
                }
            }
            for (soft, (sr, state)) in self.run.soft.iter().zip(&self.run.state).enumerate() {
                let (g, sign) = (sr.group, sr.sign);
                let room = sr.margin - sign * self.run.t[g];
                match state {
                    SlackState::Off => {
                        consider(sign * s[g], room, g, Blocking::Band { soft }, sr.row)
                    }
                    SlackState::On => {
                        consider(-sign * s[g], -room, g, Blocking::Bound { soft }, sr.row)
                    }
                    SlackState::Kink => {}
                }
            }
            if let Some((blocking, _)) = blocking {
                // A zero step (a degenerate vertex) switches to the lowest-index rule until
                // the method moves again: it keeps drops and additions from cycling among the
                // rows that are tight together.
                self.lowest_index = alpha == 0.0;
                linalg::axpy(alpha, p, &mut self.run.dz);
                linalg::axpy(alpha, s, &mut self.run.t);
                let joined = match blocking {
                    Blocking::Hard { group, row, sign } => self.push(WorkingRow {
                        group,
                        sign,
                        rhs: sign * self.run.t[group],
                        member: Member::Hard { row },
                    }),
                    Blocking::Band { soft } | Blocking::Bound { soft } => {
                        let joined = self.push(self.kink_row(soft));
                        if joined {
                            self.run.state[soft] = SlackState::Kink;
                            // From `On`, a slack's penalty stays in `K` (it is constant on the
                            // kink row); an elastic row's large slope leaves `l` at once.
                            if self.run.in_k[soft] && self.run.soft[soft].h == 0.0 {
                                self.run.in_k[soft] = false;
                                self.on_changed(soft)?;
                            }
                        }
                        joined
                    }
                };
                if !joined {
                    // The row depends on the working set (to rounding): it stays where the
                    // working rows hold it, so it cannot block while they stay.
                    self.run.ignored.push(blocking);
                }
                continue;
            }
            std::mem::swap(&mut self.run.dz, &mut sc.z);
            linalg::axpy(1.0, &sc.s, &mut self.run.t);
            for (row, li) in self.run.working.iter().zip(sc.lambda.iter_mut()) {
                *li += self.kink_shift(row);
            }
            let lambda = &sc.lambda;
            // At the minimiser on the working set: is every multiplier of the right sign?
            let scale = lambda.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let tolerance = DUAL_TOLERANCE * (1.0 + scale);
            let mut worst: Option<(usize, f64)> = None;
            let id = |row: &WorkingRow| match row.member {
                Member::Hard { row } => row,
                Member::Kink { soft } => self.run.soft[soft].row,
            };
            for (i, (row, &li)) in self.run.working.iter().zip(lambda).enumerate() {
                let violation = match row.member {
                    Member::Hard { .. } => -li,
                    Member::Kink { soft } => (-li).max(li - self.run.soft[soft].slope),
                };
                let better = match worst {
                    None => true,
                    Some((j, _)) if self.lowest_index => id(row) < id(&self.run.working[j]),
                    Some((_, w)) => violation > w,
                };
                if violation > tolerance && better {
                    worst = Some((i, violation));
                }
            }
            let Some((i, _)) = worst else {
                self.run.lambda.clone_from(lambda);
                return Ok(iteration as u32 + 1);
            };
            self.run.ignored.clear();
            match self.run.working[i].member {
                Member::Hard { .. } => self.remove(i),
                Member::Kink { soft } => {
                    let leaving_below = sc.lambda[i] < 0.0;
                    self.remove(i);
                    self.run.state[soft] = if leaving_below {
                        SlackState::Off
                    } else {
                        SlackState::On
                    };
                    // The penalty is in `K` exactly when `On`.
                    let on = !leaving_below;
                    if self.run.in_k[soft] != on {
                        self.run.in_k[soft] = on;
                        self.on_changed(soft)?;
                    }
                }
            }
        }
        Err(Handover::IterationLimit)
    }

    /// The step `[z; ξ]` and the multipliers of every row; fails when an elastic row is still
    /// violated.
    fn outcome(&mut self, iterations: u32) -> Result<QpOutcome, Handover> {
        let mut t = std::mem::take(&mut self.run.scratch.s);
        self.qp.rows.values_into(&self.run.dz, &mut t);
        let out = self.outcome_at(iterations, &t);
        self.run.scratch.s = t;
        out
    }

    /// [`Self::outcome`], with `t` the groups' values at the solution.
    fn outcome_at(&self, iterations: u32, t: &[f64]) -> Result<QpOutcome, Handover> {
        let qp = self.qp;
        // Rows left out of the ratio test as dependent on the working set move only as far as
        // they are not quite dependent; should one have left its bound, the QP goes elsewhere.
        let violated = qp.hard.iter().any(|&(group, row, sign)| {
            !self.run.elastic[row] && sign * t[group] - self.b[row] > FEASIBILITY_TOLERANCE
        });
        let off_state = self.run.soft.iter().zip(&self.run.state).any(|(s, state)| {
            let excess = s.sign * t[s.group] - s.margin;
            match state {
                SlackState::Off => excess > FEASIBILITY_TOLERANCE,
                SlackState::On => excess < -FEASIBILITY_TOLERANCE,
                SlackState::Kink => false,
            }
        });
        if violated || off_state {
            return Err(Handover::Degenerate);
        }
        let mut x = Vec::with_capacity(qp.n_z + qp.n_xi);
        x.extend_from_slice(&self.run.dz);
        x.resize(qp.n_z + qp.n_xi, 0.0);
        let mut y = vec![0.0; qp.rows.n_rows];
        for (row, &li) in self.run.working.iter().zip(&self.run.lambda) {
            match row.member {
                Member::Hard { row } => y[row] = li,
                Member::Kink { soft } => {
                    let s = &self.run.soft[soft];
                    y[s.row] = li;
                    if let Some(bound) = s.bound_row {
                        y[bound] = s.slope - li;
                    }
                }
            }
        }
        for (k, (s, state)) in self.run.soft.iter().zip(&self.run.state).enumerate() {
            // The excess ξ = σ aᵀz − β, zero unless `On`.
            let excess = match state {
                SlackState::On => s.sign * t[s.group] - s.margin,
                SlackState::Off | SlackState::Kink => 0.0,
            };
            let Some(bound) = s.bound_row else {
                if *state == SlackState::On {
                    return Err(Handover::Infeasible);
                }
                continue;
            };
            // In the step form the slack moves from b_s to ξ.
            x[qp.n_z + k] = excess - self.b[bound];
            match state {
                SlackState::Off => y[bound] = s.slope,
                SlackState::On => y[s.row] = s.h * excess + s.slope,
                SlackState::Kink => {}
            }
        }
        let finite = x.iter().chain(&y).all(|v| v.is_finite());
        Ok(QpOutcome {
            status: if finite {
                QpStatus::Solved
            } else {
                QpStatus::Failed("non-finite solution".into())
            },
            x,
            y,
            iterations,
            rescued: false,
        })
    }
}

impl Drop for Method<'_> {
    /// Gives the storage back to the solver for its next QP.
    fn drop(&mut self) {
        self.qp.buffers.replace(std::mem::take(&mut self.run));
    }
}

/// Given the Cholesky factor `L` of an `n × n` matrix `S` in the leading rows and columns of
/// `ls`, overwrites it with the factor of `S` without row and column `j` (in `n − 1` rows):
/// deleting row `j` of `L` leaves rows that reach one column past the diagonal, which
/// rotations of the column pairs `(k, k + 1)` clear.
fn delete_from_cholesky(ls: &mut Mat, n: usize, j: usize) {
    for i in j..n - 1 {
        for c in 0..=i + 1 {
            ls[(i, c)] = ls[(i + 1, c)];
        }
    }
    for c in 0..n {
        ls[(n - 1, c)] = 0.0;
    }
    for k in j..n - 1 {
        let (a, b) = (ls[(k, k)], ls[(k, k + 1)]);
        let r = a.hypot(b);
        if r == 0.0 {
            continue;
        }
        let (c, s) = (a / r, b / r);
        for i in k..n - 1 {
            let (x, y) = (ls[(i, k)], ls[(i, k + 1)]);
            ls[(i, k)] = c * x + s * y;
            ls[(i, k + 1)] = -s * x + c * y;
        }
        ls[(k, k + 1)] = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_starts_point_that_failed_is_tried_again_every_nth_time() {
        let mut hint = HintRecord::default();
        assert!(hint.worth_trying() && hint.worth_trying());
        hint.tried(false);
        let pattern: Vec<bool> = (0..2 * HINT_RETRY_EVERY)
            .map(|_| {
                let now = hint.worth_trying();
                if now {
                    hint.tried(false);
                }
                now
            })
            .collect();
        let tries: Vec<usize> = (0..pattern.len()).filter(|&k| pattern[k]).collect();
        assert_eq!(tries, [HINT_RETRY_EVERY - 1, 2 * HINT_RETRY_EVERY - 1]);
        // Once it serves, it is tried every time.
        hint.tried(true);
        assert!((0..HINT_RETRY_EVERY).all(|_| hint.worth_trying()));
    }

    #[test]
    fn deleting_a_row_and_column_matches_the_factor_of_the_smaller_matrix() {
        let n = 6;
        // S = VᵀV + I for a fixed V: symmetric positive definite.
        let mut s = Mat::identity(n);
        for i in 0..n {
            for k in 0..n {
                let vi: Vec<f64> = (0..4)
                    .map(|r| ((r * 7 + i * 3) as f64 * 0.37).sin())
                    .collect();
                let vk: Vec<f64> = (0..4)
                    .map(|r| ((r * 7 + k * 3) as f64 * 0.37).sin())
                    .collect();
                s[(i, k)] += linalg::dot(&vi, &vk);
            }
        }
        for j in 0..n {
            let mut ls = linalg::cholesky(&s).unwrap();
            delete_from_cholesky(&mut ls, n, j);
            let keep: Vec<usize> = (0..n).filter(|&i| i != j).collect();
            let mut smaller = Mat::zeros(n - 1, n - 1);
            for (a, &i) in keep.iter().enumerate() {
                for (b, &k) in keep.iter().enumerate() {
                    smaller[(a, b)] = s[(i, k)];
                }
            }
            let direct = linalg::cholesky(&smaller).unwrap();
            for a in 0..n - 1 {
                for b in 0..n {
                    let want = if b < n - 1 { direct[(a, b)] } else { 0.0 };
                    assert!(
                        (ls[(a, b)] - want).abs() < 1e-12,
                        "j = {j}: ({a}, {b}) {} against {want}",
                        ls[(a, b)]
                    );
                }
            }
            assert!(ls.row(n - 1).iter().all(|v| *v == 0.0));
        }
    }
}
