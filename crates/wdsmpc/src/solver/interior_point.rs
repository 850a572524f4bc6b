//! A primal–dual interior-point method on the nonlinear OCP itself, for the stage-wise form.
//!
//! The SQP ([`super::sqp`]) solves one QP per iteration, and on large networks each QP is an
//! interior-point solve of its own: on the Barcelona-size network some 17 SQP iterations of
//! about 26 factorisations each per start and step. Here the barrier iteration runs on the
//! nonlinear problem directly,
//!
//! ```text
//! min f(x)  s.t.  A_E x = b_E,  A_I x + s = b_I,  s ≥ 0
//! ```
//!
//! with one factorisation per iteration (40 to 130 iterations per start there). Each iteration
//! linearises the perturbed KKT conditions (`∇f + Aᵀy = 0`, the rows, `s_r y_r = σμ`) and solves
//! the symmetric system
//!
//! ```text
//! [ B   Aᵀ ] [ dx ]   [ −(∇f + Aᵀy)              ]
//! [ A  −D  ] [ dy ] = [ −r_p + (s∘y − σμ + c)/y  ]    D = 0 on A_E, s/y on A_I
//! ```
//!
//! on a [`NewtonSystem`]: the fixed pattern of [`SparseKkt`], or a system the problem brings
//! (the stage-wise OCP's reduced one); either with one ordering and symbolic analysis per
//! structure.
//!
//! - **The Hessian.** `B` is the objective's Hessian with the barrier terms `(y/s) a aᵀ` of the
//!   problem's [`BarrierProblem::condensed_rows`] added, those rows being left out of the system
//!   (their `dy` follows from `dx`). In the stage-wise OCP these are the pumps' flow bounds, so
//!   each pump's block is convexified together with its own barrier: near a bound the barrier's
//!   curvature makes room for the pump's negative curvature, which the SQP has to drop. Near
//!   the end (the barrier target within `EXACT_NEAR_END` times its floor) the exact Hessian
//!   ([`BarrierProblem::exact_hessian`]) is factored first and kept where every pivot has its
//!   sign ([`NewtonSystem::inertia_is_right`]): there the convexified one converges linearly.
//! - **The step.** A predictor (towards `μ = 0`) sets `σ = (μ_aff/μ)³` (at least
//!   `SIGMA_MIN`) by Mehrotra's rule; a corrector with the second-order term `c = ds∘dy`
//!   follows on the same factorisation, or the plain Newton step towards `σμ` where the
//!   correction spoils descent. On a system whose solves are cheap next to its factorisation
//!   ([`NewtonSystem::solves_are_cheap`]), up to two centrality correctors (Gondzio) follow
//!   where the step is cut short: they aim the products `s_r y_r` that stop it back into a band
//!   around the target at a longer step. The primal step is cut to the boundary and then to
//!   sufficient decrease of the merit `f − σμ Σ log s + ν ‖r_p‖₁`; the dual step to the
//!   boundary alone.
//!   Once the barrier has settled at its floor and the full step is taken, the iteration
//!   converges linearly where the pump curvature was cut; there the step is extended (primal and
//!   dual) to the minimiser of the merit's parabola along it, up to 10 times and inside the
//!   boundary, when the merit is lower there (10 % fewer iterations over a 12-step Barcelona
//!   closed loop, the same cost to 7e-7).
//! - **The stop test** is the SQP's own ([`KktResiduals`] with `y` as the multipliers), so a
//!   converged result meets the same KKT tolerance, and also the duality gap `Σ s_r y_r` within
//!   the tolerance relative to the objective (`gap_allowed`).
//! - **Past the cap.** A run that reaches its iteration cap can be continued from where it
//!   stopped ([`solve_resumable`], [`resume`]), with the same iterates as one longer run. When
//!   no start of a step converges within `interior_point_max_iterations`, the MPC continues
//!   those for `interior_point_extra_iterations`, and only then hands every start to the SQP
//!   ([`crate::mpc`]).

use std::sync::Arc;
use std::time::Instant;

use super::info::SqpInfo;
use super::qp::{Constraints, RowMajor};
use super::result::{SqpResult, SqpStatus};
use super::settings::{SqpSettings, StartPoint};
use super::sparse_kkt::{FactorisationFailed, Refinement, RowTerm, SparseKkt};
use super::sqp::{finish, SolveEnd, SqpProblem};
use crate::linalg;
use crate::ocp::KktResiduals;

/// How the interior-point method's KKT solves are refined: its steps need far less accuracy
/// than the working set's final solution.
pub const BARRIER_REFINEMENT: Refinement = Refinement {
    tolerance: 1e-10,
    max_steps: 1,
};

/// Fraction of the distance to the boundary a step may go.
const TO_BOUNDARY: f64 = 0.995;

/// Where the first iterate's slacks and multipliers start, relative to the row's scale. A
/// start well inside (a tenth of each row's scale) rather than at the starting point's own
/// active rows: on the Barcelona-size network it took fewer iterations and reached lower
/// objectives than 1e-2 or 1e-3, whose iterates stay in the start's basin.
const INITIAL_SLACK: f64 = 1e-1;

/// The smallest centring parameter: Mehrotra's `σ = (μ_aff / μ)³` alone let the iterates reach
/// the boundary too early on this nonconvex problem (steps cut to 1e-3 of their length).
const SIGMA_MIN: f64 = 0.2;

/// The barrier target's floor, relative to the duality gap the stop test allows per row
/// (`gap_allowed`).
const MU_FLOOR: f64 = 1e-2;

/// Centrality correctors per iteration at most, ...
const CENTRALITY_CORRECTORS: usize = 2;
/// ... each aiming at the step `a α + b` (`α` the step so far) ...
const CORRECTOR_REACH: (f64, f64) = (1.5, 0.1);
/// ... the products `s_r y_r` there into `[lo, hi]` times the target, ...
const CENTRALITY_BAND: (f64, f64) = (0.1, 10.0);
/// ... and kept when the step grows by at least this fraction of the aimed-for growth.
const CORRECTOR_GAIN: f64 = 0.1;

/// Where the exact Hessian is tried: the barrier target within this factor of its floor.
const EXACT_NEAR_END: f64 = 10.0;

/// How far each multiplier may stray from `μ / s` (as in IPOPT's `κ_Σ`).
const MULTIPLIER_SPREAD: f64 = 1e10;

/// What the interior-point method needs beyond the SQP's problem: the convexified Hessian on a
/// fixed pattern and the KKT system of that pattern.
pub trait BarrierProblem: SqpProblem {
    /// The upper triangle of the convexified Hessian at `x` on the pattern of [`Self::kkt`],
    /// with the barrier terms `Σ_r w_r a_r a_rᵀ` of the [`Self::condensed_rows`] added
    /// (`barrier[r] = y_r / s_r`), into `out`.
    fn hessian(&mut self, x: &[f64], settings: &SqpSettings, barrier: &[f64], out: &mut Vec<f64>);
    /// The same Hessian without convexification into `out`, where the problem has one to
    /// offer (`false` where not).
    fn exact_hessian(
        &mut self,
        _x: &[f64],
        _settings: &SqpSettings,
        _barrier: &[f64],
        _out: &mut Vec<f64>,
    ) -> bool {
        false
    }
    /// The rows whose barrier term the Hessian carries; they are left out of the KKT system
    /// and their step recovered from `dx`.
    fn condensed_rows(&self) -> &[bool];
    /// The matrix of [`SqpProblem::rows`], column by column and row by row, shared: a run
    /// reads them while it changes the problem's own state.
    fn shared_rows(&self) -> (Arc<Constraints>, Arc<RowMajor>);
    /// The KKT system of the Hessian's pattern and the rows (of the form `settings` asks for),
    /// kept from solve to solve.
    fn kkt(&mut self, settings: &SqpSettings) -> &mut dyn NewtonSystem;
}

/// The Newton system of one iteration, `[B Aᵀ; A −D]` over `x` and every row (a row that is not
/// coupled has its diagonal alone): factored once per iteration, solved for the predictor and
/// the corrector. [`SparseKkt`] is the general one; a problem with structure may bring its own.
pub trait NewtonSystem {
    /// Factors the system of the Hessian `p_values` (upper triangle on the problem's pattern),
    /// row `r` entering as `terms[r]`.
    fn factor(&mut self, p_values: &[f64], terms: &[RowTerm]) -> Result<(), FactorisationFailed>;
    /// Solves the last factored system for `rhs` (`n + m`) into `sol` (resized, its storage
    /// kept); `false` when the solution is not finite. `terms` are those the system was
    /// factored with (a system may read them again rather than keep a copy).
    fn solve_into(&mut self, terms: &[RowTerm], rhs: &[f64], sol: &mut Vec<f64>) -> bool;
    /// [`Self::solve_into`] into a new vector; `None` when the solution is not finite.
    fn solve(&mut self, terms: &[RowTerm], rhs: &[f64]) -> Option<Vec<f64>> {
        let mut sol = Vec::new();
        self.solve_into(terms, rhs, &mut sol).then_some(sol)
    }
    /// Whether a solve costs little next to a factorisation, so that the centrality correctors
    /// (one solve each) pay for themselves.
    fn solves_are_cheap(&self) -> bool;
    /// Whether the last factorisation had the inertia of a convex step (every pivot of the
    /// sign its variable or row asks for).
    fn inertia_is_right(&self) -> bool;
    /// Whether trying the exact Hessian near the end pays on this system (for
    /// `exact_curvature = "auto"`).
    fn exact_curvature_pays(&self) -> bool;
    /// `a_r dx` of the last solve's `dx` for every inequality row `r` (indexed `r − n_eq`), where
    /// the solve computes them on its way (the reduced system recovers each row's multiplier
    /// from them); `None` where it does not, and the interior point computes them itself.
    fn inequality_row_products(&self) -> Option<&[f64]> {
        None
    }
}

impl NewtonSystem for SparseKkt {
    fn factor(&mut self, p_values: &[f64], terms: &[RowTerm]) -> Result<(), FactorisationFailed> {
        SparseKkt::factor(self, p_values, |r| terms[r])
    }
    /// The rows' terms are in the factored system.
    fn solve_into(&mut self, _: &[RowTerm], rhs: &[f64], sol: &mut Vec<f64>) -> bool {
        SparseKkt::solve_into(self, rhs, sol)
    }
    /// On the Barcelona-size network without blocking the factorisation takes 45 % of an
    /// iteration and the two solves 13 %: the correctors cut the interior point's instructions
    /// by 12 % over four plans.
    fn solves_are_cheap(&self) -> bool {
        true
    }
    fn inertia_is_right(&self) -> bool {
        SparseKkt::inertia_is_right(self)
    }
    /// On the Barcelona-size network without blocking, every exact Hessian tried was refused
    /// (16 plans: the same iterations, 7 % more instructions for the refused factorisations).
    fn exact_curvature_pays(&self) -> bool {
        false
    }
}

/// The iterate: `x`, the inequality slacks `s` and one multiplier per row (`s` and `y` are
/// indexed by row; `s` is unused on the equality rows).
struct Iterate {
    x: Vec<f64>,
    s: Vec<f64>,
    y: Vec<f64>,
}

/// Runs the interior-point method from `x0`.
pub fn solve_from<P: BarrierProblem>(
    p: &mut P,
    x0: &[f64],
    start: StartPoint,
    settings: &SqpSettings,
) -> SqpResult {
    solve_resumable(p, x0, start, settings).0
}

/// Where a run stopped at its iteration cap without converging, for [`resume`]: the iterate
/// and everything else the iteration carries from one iteration to the next (the merit's
/// weight, the objective and `Σ ln s_r` at the iterate). The problem's own state (its
/// workspace) must not change in between.
pub struct Unfinished {
    start: StartPoint,
    it: Iterate,
    objective: f64,
    log_slacks: f64,
    merit_weight: f64,
    /// Iterations done in all, over every run so far.
    iterations: usize,
}

/// [`solve_from`], with where it stopped when it reached `interior_point_max_iterations`
/// without converging.
pub fn solve_resumable<P: BarrierProblem>(
    p: &mut P,
    x0: &[f64],
    start: StartPoint,
    settings: &SqpSettings,
) -> (SqpResult, Option<Unfinished>) {
    let clock = Instant::now();
    let (a, b, n_eq) = p.rows();
    let it = initial_iterate(a, b, n_eq, x0, &p.gradient(x0));
    let objective = p.objective(&it.x);
    let log_slacks = log_sum(&it.s[n_eq..]);
    let from = Unfinished {
        start,
        it,
        objective,
        log_slacks,
        merit_weight: 0.0,
        iterations: 0,
    };
    run(
        p,
        from,
        settings.interior_point_max_iterations,
        settings,
        clock,
    )
}

/// Continues an [`Unfinished`] run for up to `more` iterations: the same iterates as one run
/// with that many more allowed. The result counts the iterations of this run only.
pub fn resume<P: BarrierProblem>(
    p: &mut P,
    from: Unfinished,
    more: usize,
    settings: &SqpSettings,
) -> (SqpResult, Option<Unfinished>) {
    let cap = from.iterations + more;
    run(p, from, cap, settings, Instant::now())
}

/// The iteration from `from` until it converges, fails or has done `cap` iterations in all.
fn run<P: BarrierProblem>(
    p: &mut P,
    from: Unfinished,
    cap: usize,
    settings: &SqpSettings,
    clock: Instant,
) -> (SqpResult, Option<Unfinished>) {
    let (_, b, n_eq) = p.rows();
    let b = b.to_vec();
    let (shared_a, shared_rows) = p.shared_rows();
    let (a, rows) = (&*shared_a, &*shared_rows);
    let m = b.len();
    let n_ineq = (m - n_eq).max(1) as f64;
    let Unfinished {
        start,
        mut it,
        // The objective and `Σ ln s_r` at the iterate, carried over from the line search that
        // accepted it.
        mut objective,
        mut log_slacks,
        mut merit_weight,
        mut iterations,
    } = from;
    let mut info = SqpInfo::default();
    let mut status = SqpStatus::MaxIterations;
    let b_norm = linalg::norm_inf(&b);
    let condensed = p.condensed_rows().to_vec();
    let condensed_list: Vec<usize> = (0..m).filter(|&r| condensed[r]).collect();
    let mut kkt: KktResiduals;
    let mut converged = false;
    // The iteration's vectors, kept from one iteration to the next.
    let (mut dual, mut residual) = (Vec::new(), Vec::new());
    let (mut weight, mut primal, mut terms) = (Vec::new(), Vec::new(), Vec::new());
    let mut work = NewtonWork::default();
    let (mut affine, mut step, mut candidate) = (Step::default(), Step::default(), Step::default());
    let (mut aim, mut other_aim, mut trial_y) = (Vec::new(), Vec::new(), Vec::new());
    let (mut x_try, mut s_try, mut x_far, mut s_far) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut g, mut hessian) = (Vec::new(), Vec::new());
    loop {
        // The SQP's stop test at the iterate, with `y` as the multipliers, and the duality gap.
        p.gradient_into(&it.x, &mut g);
        rows.residuals_into(&it.x, &b, &mut residual);
        a.tmul_into(&it.y, &mut dual);
        kkt = KktResiduals::of(&g, &dual, &residual, &it.y, n_eq, b_norm);
        let allowed = gap_allowed(objective, settings.kkt_tolerance);
        let gap_now = gap(&it, n_eq);
        if kkt.max() <= settings.kkt_tolerance && gap_now <= allowed {
            converged = true;
            break;
        }
        if iterations == cap {
            break;
        }
        iterations += 1;
        info.iterations += 1;
        let floor = MU_FLOOR * allowed / n_ineq;
        let (s_ineq, y_ineq) = (&it.s[n_eq..], &it.y[n_eq..]);
        weight.clear();
        weight.resize(n_eq, 0.0);
        weight.extend(y_ineq.iter().zip(s_ineq).map(|(y, s)| y / s));
        // The primal residual `A x − b + s` (no slack on the equality rows: `+ 0`, which also
        // makes a residual of −0 a +0, as the sum with a slack would).
        primal.clear();
        primal.extend(residual[..n_eq].iter().map(|r| r + 0.0));
        primal.extend(residual[n_eq..].iter().zip(s_ineq).map(|(r, s)| r + s));
        dual.iter_mut().zip(&g).for_each(|(d, g)| *d += g);
        let mu = gap_now / n_ineq;
        // How each row enters the Newton system: a condensed row is left out, an equality row
        // has no diagonal, an inequality row `s_r / y_r`.
        terms.clear();
        let rows_s_y = condensed.iter().zip(&it.s).zip(&it.y).enumerate();
        terms.extend(rows_s_y.map(|(r, ((&left_out, s), y))| {
            if left_out {
                RowTerm {
                    coupled: false,
                    diagonal: 1.0,
                }
            } else {
                RowTerm {
                    coupled: true,
                    diagonal: if r < n_eq { 0.0 } else { s / y },
                }
            }
        }));
        // Near the end, the Hessian with all of the pumps' curvature where the factorisation
        // shows the step convex (the convexified one converges linearly there); else, or when
        // refused, the convexified one.
        let near_end = mu <= EXACT_NEAR_END * floor;
        let mut exact_taken = false;
        if near_end {
            let exact_pays = p.kkt(settings).exact_curvature_pays();
            if settings.exact_curvature.resolve(exact_pays)
                && p.exact_hessian(&it.x, settings, &weight, &mut hessian)
            {
                let kkt_system = p.kkt(settings);
                exact_taken =
                    kkt_system.factor(&hessian, &terms).is_ok() && kkt_system.inertia_is_right();
            }
        }
        if !exact_taken {
            p.hessian(&it.x, settings, &weight, &mut hessian);
            if p.kkt(settings).factor(&hessian, &terms).is_err() {
                status = SqpStatus::QpFailed;
                info.message = Some("interior-point KKT factorisation failed".into());
                break;
            }
        }
        let kkt_system = p.kkt(settings);
        let correctors = if settings
            .centrality_correctors
            .resolve(kkt_system.solves_are_cheap())
        {
            CENTRALITY_CORRECTORS
        } else {
            0
        };
        let mut newton = |aim: &[f64], step: &mut Step, work: &mut NewtonWork| {
            newton_step(
                &mut *kkt_system,
                &terms,
                rows,
                &it,
                &primal,
                &dual,
                (n_eq, &condensed_list, &weight),
                aim,
                work,
                step,
            )
        };
        // Predictor: the Newton step towards μ = 0.
        if !newton(&it.s, &mut affine, &mut work) {
            status = SqpStatus::QpFailed;
            info.message = Some("interior-point step not finite".into());
            break;
        }
        let alpha_p = to_boundary(&it.s[n_eq..], &affine.ds[n_eq..], 1.0);
        let alpha_d = to_boundary(&it.y[n_eq..], &affine.dy()[n_eq..], 1.0);
        let mu_affine = inequalities(&it, &affine, n_eq)
            .map(|(s, y, ds, dy)| (s + alpha_p * ds) * (y + alpha_d * dy))
            .sum::<f64>()
            / n_ineq;
        let sigma = (mu_affine / mu).clamp(0.0, 1.0).powi(3).max(SIGMA_MIN);
        // No lower than the duality gap the stop test needs: below it the iterates only crowd
        // the boundary while stationarity still converges.
        let target = (sigma * mu).max(floor);
        // Corrector: towards σμ, with the predictor's second-order term; where the correction
        // spoils descent, the plain Newton step towards σμ.
        fill_aims(
            &mut aim,
            n_eq,
            inequalities(&it, &affine, n_eq).map(|(s, y, ds, dy)| s + (ds * dy - target) / y),
        );
        let mut solved =
            newton(&aim, &mut step, &mut work) && descends(&g, &mut step, &it.s, target, n_eq);
        if !solved {
            let s_y = it.s[n_eq..].iter().zip(&it.y[n_eq..]);
            fill_aims(&mut aim, n_eq, s_y.map(|(s, y)| s - target / y));
            solved = newton(&aim, &mut step, &mut work);
        }
        if !solved {
            status = SqpStatus::QpFailed;
            info.message = Some("interior-point step not finite".into());
            break;
        }
        // The primal and dual step lengths to the boundary.
        let reach = |step: &Step| {
            (
                to_boundary(&it.s[n_eq..], &step.ds[n_eq..], TO_BOUNDARY),
                to_boundary(&it.y[n_eq..], &step.dy()[n_eq..], TO_BOUNDARY),
            )
        };
        let (mut alpha_p, mut alpha_d) = reach(&step);
        // Centrality correctors (Gondzio): where a few rows' products s_r y_r, far from the
        // target, stop the step short, aim those products back into a band around the target at
        // a longer step, on the same factorisation; kept while the step grows.
        for _ in 0..correctors {
            let alpha = alpha_p.min(alpha_d);
            if alpha >= 1.0 {
                break;
            }
            let trial = (CORRECTOR_REACH.0 * alpha + CORRECTOR_REACH.1).min(1.0);
            let (low, high) = (CENTRALITY_BAND.0 * target, CENTRALITY_BAND.1 * target);
            let rows = inequalities(&it, &step, n_eq).zip(&aim[n_eq..]);
            fill_aims(
                &mut other_aim,
                n_eq,
                rows.map(|((s, y, ds, dy), aim)| {
                    let v = (s + trial * ds) * (y + trial * dy);
                    let t = if v < low {
                        low - v
                    } else if v > high {
                        (high - v).max(-high)
                    } else {
                        0.0
                    };
                    aim - t / y
                }),
            );
            if !(newton(&other_aim, &mut candidate, &mut work)
                && descends(&g, &mut candidate, &it.s, target, n_eq))
            {
                break;
            }
            let (candidate_p, candidate_d) = reach(&candidate);
            let grows = candidate_p.min(candidate_d) >= alpha + CORRECTOR_GAIN * (trial - alpha);
            if !grows {
                break;
            }
            std::mem::swap(&mut step, &mut candidate);
            std::mem::swap(&mut aim, &mut other_aim);
            (alpha_p, alpha_d) = (candidate_p, candidate_d);
        }
        info.qp_iterations += 1;
        // Sufficient decrease of the merit along the primal step.
        axpy_into(&it.y, alpha_d, step.dy(), &mut trial_y);
        merit_weight = merit_weight.max(1.1 * linalg::norm_inf(&trial_y));
        let violation = violation_of(&primal);
        // The merit from the objective `f` and `Σ ln s_r`.
        let merit_at = |f: f64, log_s: f64, scale: f64| -> f64 {
            f - target * log_s + merit_weight * scale * violation
        };
        // The merit at a trial point, with the objective and `Σ ln s_r` there.
        let mut merit = |x: &[f64], s: &[f64], scale: f64| {
            let (f, log_s) = (p.evaluate_objective(x), log_sum(&s[n_eq..]));
            (merit_at(f, log_s, scale), f, log_s)
        };
        let phi0 = merit_at(objective, log_slacks, 1.0);
        let (objective_slope, barrier_slope) = step.descent(&g, &it.s, n_eq);
        let slope = objective_slope - target * barrier_slope - merit_weight * violation;
        // The merit, objective and `Σ ln s_r` at the accepted point, which is in `x_try`,
        // `s_try`.
        let mut accepted: Option<(f64, f64, f64)> = None;
        for _ in 0..=settings.max_backtracks {
            axpy_into(&it.x, alpha_p, step.dx(), &mut x_try);
            axpy_into(&it.s, alpha_p, &step.ds, &mut s_try);
            let (phi, f, log_s) = merit(&x_try, &s_try, 1.0 - alpha_p);
            if phi.is_finite() && (slope >= 0.0 || phi <= phi0 + settings.armijo * alpha_p * slope)
            {
                accepted = Some((phi, f, log_s));
                break;
            }
            alpha_p *= 0.5;
        }
        let settled = alpha_p == 1.0 && alpha_d == 1.0 && target == floor && slope < 0.0;
        if let Some((phi1, _, _)) = accepted.filter(|_| settled) {
            // The barrier has settled and the full step was taken: where the merit is flatter
            // along the step than the model, the step converges linearly; go to the minimiser
            // of the merit's parabola along it, primal and dual alike, inside the boundary.
            let curvature = 2.0 * (phi1 - phi0 - slope);
            let longest = to_boundary_within(
                &it.s[n_eq..],
                &step.ds[n_eq..],
                TO_BOUNDARY,
                MAX_EXTRAPOLATION,
            )
            .min(to_boundary_within(
                &it.y[n_eq..],
                &step.dy()[n_eq..],
                TO_BOUNDARY,
                MAX_EXTRAPOLATION,
            ));
            let alpha = if curvature > 0.0 {
                (-slope / curvature).min(longest)
            } else {
                longest
            };
            if alpha > 1.25 {
                axpy_into(&it.x, alpha, step.dx(), &mut x_far);
                axpy_into(&it.s, alpha, &step.ds, &mut s_far);
                let (phi, f, log_s) = merit(&x_far, &s_far, (1.0 - alpha).abs());
                if phi.is_finite() && phi < phi1 {
                    axpy_into(&it.y, alpha, step.dy(), &mut trial_y);
                    std::mem::swap(&mut x_try, &mut x_far);
                    std::mem::swap(&mut s_try, &mut s_far);
                    accepted = Some((phi, f, log_s));
                }
            }
        }
        let Some((_, f, log_s)) = accepted else {
            status = SqpStatus::LineSearchFailed;
            info.message = Some(format!(
                "interior point: no sufficient decrease (directional derivative {slope:.3e})"
            ));
            break;
        };
        (objective, log_slacks) = (f, log_s);
        std::mem::swap(&mut it.x, &mut x_try);
        std::mem::swap(&mut it.s, &mut s_try);
        std::mem::swap(&mut it.y, &mut trial_y);
        // Keep each multiplier within a factor of μ / s (the rows' s keep the equality's 0).
        let mu_new = gap(&it, n_eq) / n_ineq;
        keep_multipliers_near_central(&it.s[n_eq..], &mut it.y[n_eq..], mu_new);
    }
    if converged {
        status = SqpStatus::Converged;
    }
    if !it.x.iter().all(|v| v.is_finite()) {
        status = SqpStatus::QpFailed;
        info.message = Some("non-finite iterate".into());
    }
    info.solve_time_s = clock.elapsed().as_secs_f64();
    // The result takes `x` and `y`; the slacks are needed only to go on.
    let unfinished = (status == SqpStatus::MaxIterations).then(|| Unfinished {
        start,
        it: Iterate {
            x: it.x.clone(),
            s: std::mem::take(&mut it.s),
            y: it.y.clone(),
        },
        objective,
        log_slacks,
        merit_weight,
        iterations,
    });
    let end = SolveEnd {
        status,
        kkt,
        start,
        method: "interior-point",
    };
    (finish(p, it.x, it.y, end, info), unfinished)
}

/// `x0` with each slack at its row's distance to the bound, but at least [`INITIAL_SLACK`]
/// of the row's scale, and each multiplier at the scale of the gradient over that slack's
/// scale (so that `s_r y_r` starts alike on every row).
fn initial_iterate(a: &Constraints, b: &[f64], n_eq: usize, x0: &[f64], g0: &[f64]) -> Iterate {
    let ax = a.mul(x0);
    let m = b.len();
    let gscale = 1.0 + linalg::norm_inf(g0);
    let mut s = vec![0.0; m];
    let mut y = vec![0.0; m];
    for r in n_eq..m {
        let floor = INITIAL_SLACK * (1.0 + b[r].abs());
        s[r] = (b[r] - ax[r]).max(floor);
        y[r] = INITIAL_SLACK * gscale * floor / s[r];
    }
    Iterate {
        x: x0.to_vec(),
        s,
        y,
    }
}

/// A step in every part of the iterate: `dx` and `dy` as the Newton system's solution holds
/// them (`[dx; dy]`), `ds` beside.
#[derive(Default)]
struct Step {
    solution: Vec<f64>,
    n: usize,
    ds: Vec<f64>,
    /// [`Step::descent`], once computed.
    descent: Option<(f64, f64)>,
}

impl Step {
    fn dx(&self) -> &[f64] {
        &self.solution[..self.n]
    }
    fn dy(&self) -> &[f64] {
        &self.solution[self.n..]
    }
    /// The merit's slopes along the step at the iterate with gradient `g` and slacks `s`:
    /// `∇fᵀdx` and `Σ ds_r / s_r` over the inequality rows (computed once per step).
    fn descent(&mut self, g: &[f64], s: &[f64], n_eq: usize) -> (f64, f64) {
        *self.descent.get_or_insert_with(|| {
            let barrier = self.ds[n_eq..]
                .iter()
                .zip(&s[n_eq..])
                .map(|(d, s)| d / s)
                .sum();
            (linalg::dot(g, &self.solution[..self.n]), barrier)
        })
    }
}

/// What [`newton_step`] writes on its way, kept from one step to the next.
#[derive(Default)]
struct NewtonWork {
    /// The condensed rows' right-hand sides, in the order of their list.
    condensed_rhs: Vec<f64>,
    rhs: Vec<f64>,
    /// `a_r dx` on the inequality rows, where the system does not hand them over.
    adx: Vec<f64>,
}

/// Solves the factored system for the step whose inequality rows aim at `s_r = aim(r)` in the
/// linearised complementarity (`aim(r) = (s∘y − target + correction)_r / y_r`), into `step`;
/// `false` when the solve fails. `rows = (n_eq, condensed, weight)`, `condensed` the rows
/// eliminated (in order): such a row's term `w_r a_r a_rᵀ` is in the Hessian, so its
/// right-hand side moves into the `x` block and its `dy_r = w_r (a_r dx − rhs_r)` follows from
/// `dx`. `terms` are the rows' terms the system was factored with.
#[allow(clippy::too_many_arguments)]
fn newton_step(
    kkt: &mut dyn NewtonSystem,
    terms: &[RowTerm],
    rows_of_a: &RowMajor,
    it: &Iterate,
    primal: &[f64],
    dual: &[f64],
    rows: (usize, &[usize], &[f64]),
    aim: &[f64],
    work: &mut NewtonWork,
    step: &mut Step,
) -> bool {
    let (n_eq, condensed, weight) = rows;
    let n = it.x.len();
    let NewtonWork {
        condensed_rhs,
        rhs,
        adx,
    } = work;
    // `[−dual; row right-hand sides]`, the equality rows' `−r_p` and the inequality rows'
    // `−r_p + aim`.
    rhs.clear();
    rhs.extend(dual.iter().map(|d| -d));
    rhs.extend(primal[..n_eq].iter().map(|p| -p));
    rhs.extend(primal[n_eq..].iter().zip(&aim[n_eq..]).map(|(p, a)| -p + a));
    // The condensed rows' right-hand sides, carried into the x block (Σ_r w_r rhs_r a_r) and
    // kept for their `dy` below; their own entries are zero.
    condensed_rhs.clear();
    for &r in condensed {
        let row_rhs = rhs[n + r];
        condensed_rhs.push(row_rhs);
        let (cols, vals) = rows_of_a.row(r);
        let carried = weight[r] * row_rhs;
        for (&c, v) in cols.iter().zip(vals) {
            rhs[c] += v * carried;
        }
        rhs[n + r] = 0.0;
    }
    step.n = n;
    step.descent = None;
    if !kkt.solve_into(terms, rhs, &mut step.solution) {
        return false;
    }
    // `a_r dx` on the inequality rows alone (the equality rows' steps in `s` are zero), taken
    // from the solve where it computed them.
    let (dx, dy) = step.solution.split_at_mut(n);
    let products: &[f64] = match kkt.inequality_row_products() {
        Some(known) => known,
        None => {
            adx.clear();
            adx.extend(
                rows_of_a.start[n_eq..]
                    .windows(2)
                    .map(|range| rows_of_a.entries_dot(range[0]..range[1], dx)),
            );
            adx
        }
    };
    for (&r, row_rhs) in condensed.iter().zip(condensed_rhs.iter()) {
        let product = if r < n_eq { 0.0 } else { products[r - n_eq] };
        dy[r] = weight[r] * (product - row_rhs);
    }
    step.ds.clear();
    step.ds.resize(n_eq, 0.0);
    step.ds
        .extend(primal[n_eq..].iter().zip(products).map(|(p, a)| -p - a));
    true
}

/// `buf` the `aims` of the inequality rows `n_eq..m` in order, after zeros on the equality rows
/// (which have no aim).
fn fill_aims(buf: &mut Vec<f64>, n_eq: usize, aims: impl Iterator<Item = f64>) {
    buf.clear();
    buf.resize(n_eq, 0.0);
    buf.extend(aims);
}

/// `(s_r, y_r, ds_r, dy_r)` of the iterate and the step on the inequality rows `n_eq..`, in
/// row order.
fn inequalities<'a>(
    it: &'a Iterate,
    step: &'a Step,
    n_eq: usize,
) -> impl Iterator<Item = (f64, f64, f64, f64)> + 'a {
    let (s, y) = (&it.s[n_eq..], &it.y[n_eq..]);
    let (ds, dy) = (&step.ds[n_eq..], &step.dy()[n_eq..]);
    s.iter()
        .zip(y)
        .zip(ds.iter().zip(dy))
        .map(|((&s, &y), (&ds, &dy))| (s, y, ds, dy))
}

/// The longest step [`solve_from`] extrapolates to, in multiples of the Newton step.
const MAX_EXTRAPOLATION: f64 = 10.0;

/// How far inside its bounds a row's product `s_r y_r` must be for the clamp below to skip the
/// divisions that give the bounds exactly: far above the few units of rounding in either.
const SURELY_INSIDE: f64 = 1e-6;

/// Each multiplier `y_r` clamped to `[c / MULTIPLIER_SPREAD, c · MULTIPLIER_SPREAD]`,
/// `c = μ / s_r`. A row whose product `s_r y_r` lies well inside `[μ / spread, μ · spread]`
/// (by [`SURELY_INSIDE`]) is inside its bounds, whatever their rounding, and keeps its
/// multiplier without the two divisions; the others are clamped to the bounds as computed. So
/// every multiplier is the one the plain clamp gives, to the bit; on Barcelona idib the pass
/// takes 13 ms of a 12-step loop against 33.
fn keep_multipliers_near_central(s: &[f64], y: &mut [f64], mu: f64) {
    let low = mu / MULTIPLIER_SPREAD * (1.0 + SURELY_INSIDE);
    let high = mu * MULTIPLIER_SPREAD * (1.0 - SURELY_INSIDE);
    // Where the bounds are subnormal or not finite, every row is clamped.
    let fast = low.is_normal() && high.is_normal();
    for (s, y) in s.iter().zip(y) {
        let product = s * *y;
        if !(fast && product > low && product < high) {
            let central = mu / s;
            *y = y.clamp(central / MULTIPLIER_SPREAD, central * MULTIPLIER_SPREAD);
        }
    }
}

/// The largest `α ≤ cap` with `v + α dv ≥ (1 − fraction) v`. Every entry gives a candidate
/// (`∞` where `dv` does not decrease), without a branch per entry: skipping the division of
/// the candidates that cannot be the least (by a test with a margin, as the multipliers' clamp
/// does) took twice as long on Barcelona idib.
fn to_boundary_within(v: &[f64], dv: &[f64], fraction: f64, cap: f64) -> f64 {
    v.iter()
        .zip(dv)
        .map(|(v, &d)| {
            if d < 0.0 {
                -fraction * v / d
            } else {
                f64::INFINITY
            }
        })
        .fold(cap, f64::min)
}

/// The largest `α ≤ 1` with `v + α dv ≥ (1 − fraction) v`, i.e. `fraction` of the way to zero.
fn to_boundary(v: &[f64], dv: &[f64], fraction: f64) -> f64 {
    to_boundary_within(v, dv, fraction, 1.0)
}

/// `out = x + α d` (its storage kept).
fn axpy_into(x: &[f64], alpha: f64, d: &[f64], out: &mut Vec<f64>) {
    out.clear();
    out.extend(x.iter().zip(d).map(|(x, d)| x + alpha * d));
}

/// The duality gap `Σ s_r y_r` over the inequality rows: how far the objective may be above the
/// barrier problem's minimum.
fn gap(it: &Iterate, n_eq: usize) -> f64 {
    it.s[n_eq..]
        .iter()
        .zip(&it.y[n_eq..])
        .map(|(s, y)| s * y)
        .sum()
}

/// The duality gap a converged result may have: the KKT tolerance relative to the objective,
/// so that the objective is within that of the optimum (besides the stop test's own residuals,
/// which bound each row's `s_r y_r` but not their sum over thousands of rows).
fn gap_allowed(objective: f64, tolerance: f64) -> f64 {
    tolerance * (1.0 + objective.abs())
}

/// `Σ ln v` over positive `v`, with one logarithm per 64 entries: the mantissas (in [1, 2))
/// are multiplied and the binary exponents summed. As exact as the plain sum to rounding; the
/// plain sum where an entry is not a positive normal number (its `−∞` or NaN included).
///
/// The check and the exponents take one pass of integer operations; then four chunks are
/// multiplied side by side, each in its own order, so that their products do not wait on one
/// another, and the logarithms are added chunk by chunk, in order: the same sum as one chunk
/// after the other, to the bit, in less than half the time (20 000 entries: 42 µs against 86).
fn log_sum(v: &[f64]) -> f64 {
    const CHUNK: usize = 64;
    const SIDE_BY_SIDE: usize = 4;
    const MANTISSA_MASK: u64 = (1 << 52) - 1;
    const ONE: u64 = 1023 << 52;
    // The smallest positive normal number's bits, and the span up to the largest finite one.
    const LOWEST_NORMAL: u64 = 1 << 52;
    const NORMAL_SPAN: u64 = (0x7ff << 52) - LOWEST_NORMAL;
    // Every entry a positive normal number, and the binary exponents summed (a pass of integer
    // operations alone).
    let mut normal = true;
    let mut exponents: i64 = 0;
    for &x in v {
        let bits = x.to_bits();
        normal &= bits.wrapping_sub(LOWEST_NORMAL) < NORMAL_SPAN;
        exponents += (bits >> 52) as i64 - 1023;
    }
    if !normal {
        return v.iter().map(|x| x.ln()).sum();
    }
    let mantissa = |x: f64| f64::from_bits((x.to_bits() & MANTISSA_MASK) | ONE);
    let mut logs = 0.0;
    let mut groups = v.chunks_exact(CHUNK * SIDE_BY_SIDE);
    for group in &mut groups {
        let mut products = [1.0; SIDE_BY_SIDE];
        for i in 0..CHUNK {
            for (k, product) in products.iter_mut().enumerate() {
                *product *= mantissa(group[k * CHUNK + i]);
            }
        }
        for product in products {
            logs += product.ln();
        }
    }
    for chunk in groups.remainder().chunks(CHUNK) {
        let product = chunk.iter().fold(1.0, |p, &x| p * mantissa(x));
        logs += product.ln();
    }
    logs + exponents as f64 * std::f64::consts::LN_2
}

fn violation_of(primal: &[f64]) -> f64 {
    primal.iter().map(|v| v.abs()).sum()
}

/// Whether `step` descends on the barrier part of the merit, `∇fᵀdx − target Σ ds_r / s_r < 0`
/// (the violation term `−ν ‖r_p‖₁` only adds to the descent).
fn descends(g: &[f64], step: &mut Step, s: &[f64], target: f64, n_eq: usize) -> bool {
    let (objective, barrier) = step.descent(g, s, n_eq);
    objective - target * barrier < 0.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ocp::ObjectiveParts;
    use crate::solver::qp::QpOutcome;

    /// `min (x₀ − 3)² + (x₁ − 3)²` s.t. `x₀ + x₁ = 2`, `x₀ ≤ 0.5`, `−x₁ ≤ 0`. By hand: the
    /// bound holds, `x = (0.5, 1.5)`; stationarity `2(x₀ − 3) + λ + μ = 0`, `2(x₁ − 3) + λ = 0`
    /// gives `λ = 3` and `μ = 2`; `x₁ ≥ 0` is inactive. With `condense`, the bound's barrier
    /// term sits in the Hessian and its row is left out of the KKT system.
    struct HandProblem {
        a: Constraints,
        b: Vec<f64>,
        condensed: Vec<bool>,
        kkt: SparseKkt,
    }

    impl HandProblem {
        fn new(condense: bool) -> Self {
            let rows = vec![vec![(0, 1.0), (1, 1.0)], vec![(0, 1.0)], vec![(1, -1.0)]];
            let a = Constraints::from_rows(2, &rows);
            let kkt = SparseKkt::new(vec![0, 1, 2], vec![0, 1], &a, BARRIER_REFINEMENT);
            HandProblem {
                a,
                b: vec![2.0, 0.5, 0.0],
                condensed: vec![false, condense, false],
                kkt,
            }
        }
    }

    impl SqpProblem for HandProblem {
        fn rows(&self) -> (&Constraints, &[f64], usize) {
            (&self.a, &self.b, 1)
        }
        fn objective_parts(&self, x: &[f64]) -> ObjectiveParts {
            ObjectiveParts {
                economic: (x[0] - 3.0).powi(2) + (x[1] - 3.0).powi(2),
                ..ObjectiveParts::default()
            }
        }
        fn gradient(&self, x: &[f64]) -> Vec<f64> {
            vec![2.0 * (x[0] - 3.0), 2.0 * (x[1] - 3.0)]
        }
        fn qp_step(&mut self, _: &[f64], _: &[f64], _: &[f64], _: &SqpSettings) -> QpOutcome {
            unreachable!("the interior-point method solves no QP")
        }
    }

    impl BarrierProblem for HandProblem {
        fn hessian(&mut self, _: &[f64], _: &SqpSettings, barrier: &[f64], out: &mut Vec<f64>) {
            let carried = if self.condensed[1] { barrier[1] } else { 0.0 };
            *out = vec![2.0 + carried, 2.0];
        }
        fn condensed_rows(&self) -> &[bool] {
            &self.condensed
        }
        fn shared_rows(&self) -> (Arc<Constraints>, Arc<RowMajor>) {
            (Arc::new(self.a.clone()), Arc::new(self.a.rows()))
        }
        fn kkt(&mut self, _: &SqpSettings) -> &mut dyn NewtonSystem {
            &mut self.kkt
        }
    }

    #[test]
    fn reaches_the_hand_solution_with_and_without_the_condensed_row() {
        let settings = SqpSettings {
            kkt_tolerance: 1e-10,
            ..SqpSettings::default()
        };
        for condense in [false, true] {
            let mut p = HandProblem::new(condense);
            // An infeasible start: the equality and the bound are both violated.
            let r = solve_from(&mut p, &[3.0, 3.0], StartPoint::Warm, &settings);
            assert_eq!(r.status, SqpStatus::Converged, "condense {condense}");
            for (got, want) in r.w.iter().zip([0.5, 1.5]) {
                assert!(
                    (got - want).abs() < 1e-8,
                    "condense {condense}: x {:?}",
                    r.w
                );
            }
            assert!((r.y[0] - 3.0).abs() < 1e-7, "λ {:?}", r.y);
            assert!((r.y[1] - 2.0).abs() < 1e-7, "μ {:?}", r.y);
            assert!(r.y[2].abs() < 1e-8, "inactive row {:?}", r.y);
            assert!(r.info.iterations < 30, "iterations {}", r.info.iterations);
        }
    }

    /// A run stopped at any cap and resumed takes the iterates of one run without the cap: the
    /// same solution to the bit, the same iterations in all.
    #[test]
    fn a_resumed_run_is_the_run_without_its_cap() {
        let settings = SqpSettings {
            kkt_tolerance: 1e-10,
            ..SqpSettings::default()
        };
        for condense in [false, true] {
            let whole = solve_resumable(
                &mut HandProblem::new(condense),
                &[3.0, 3.0],
                StartPoint::Warm,
                &settings,
            );
            assert_eq!(whole.0.status, SqpStatus::Converged);
            assert!(
                whole.1.is_none(),
                "a converged run leaves nothing to resume"
            );
            let n = whole.0.info.iterations;
            assert!(n > 3, "iterations {n}");
            for cap in 1..n {
                let capped = SqpSettings {
                    interior_point_max_iterations: cap,
                    ..settings.clone()
                };
                let mut p = HandProblem::new(condense);
                let (first, unfinished) =
                    solve_resumable(&mut p, &[3.0, 3.0], StartPoint::Warm, &capped);
                assert_eq!(first.status, SqpStatus::MaxIterations, "cap {cap}");
                assert_eq!(first.info.iterations, cap);
                let unfinished = unfinished.expect("stopped at the cap");
                // Resumed in two parts: one iteration, then the rest.
                let (second, unfinished) = resume(&mut p, unfinished, 1, &capped);
                assert_eq!(second.info.iterations, 1, "cap {cap}");
                let mut done = cap + 1;
                let last = match unfinished {
                    Some(u) => {
                        let (r, rest) = resume(&mut p, u, n, &capped);
                        assert!(rest.is_none(), "cap {cap}");
                        done += r.info.iterations;
                        r
                    }
                    None => second,
                };
                assert_eq!(last.status, SqpStatus::Converged, "cap {cap}");
                assert_eq!(done, n, "cap {cap}: iterations in all");
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&last.w),
                    bits(&whole.0.w),
                    "cap {cap} condense {condense}"
                );
                assert_eq!(
                    bits(&last.y),
                    bits(&whole.0.y),
                    "cap {cap} condense {condense}"
                );
            }
        }
    }

    #[test]
    fn the_log_sum_is_the_sum_of_the_logarithms() {
        // Values over 40 decades, more than one chunk.
        let v: Vec<f64> = (0..300)
            .map(|i| 10f64.powf(-20.0 + (i as f64 * 0.37) % 40.0))
            .collect();
        let plain: f64 = v.iter().map(|x| x.ln()).sum();
        assert!(
            (log_sum(&v) - plain).abs() <= 1e-12 * plain.abs(),
            "{} vs {plain}",
            log_sum(&v)
        );
        // The same, to the bit, as the chunks one after the other, at every length around
        // the groups of four chunks.
        let one_chunk_after_another = |v: &[f64]| {
            let (mut logs, mut exponents) = (0.0, 0i64);
            for chunk in v.chunks(64) {
                let mut product = 1.0;
                for &x in chunk {
                    let bits = x.to_bits();
                    exponents += ((bits >> 52) & 0x7ff) as i64 - 1023;
                    product *= f64::from_bits((bits & !(0x7ff << 52)) | (1023 << 52));
                }
                logs += product.ln();
            }
            logs + exponents as f64 * std::f64::consts::LN_2
        };
        let long: Vec<f64> = (0..1300)
            .map(|i| 10f64.powf(-20.0 + (i as f64 * 0.731) % 40.0))
            .collect();
        for len in [
            0, 1, 63, 64, 65, 255, 256, 257, 511, 512, 700, 1023, 1024, 1300,
        ] {
            let v = &long[..len];
            assert_eq!(
                log_sum(v).to_bits(),
                one_chunk_after_another(v).to_bits(),
                "length {len}"
            );
        }
        assert_eq!(log_sum(&[]), 0.0);
        // A zero or a negative entry anywhere, also in a group of four chunks.
        let mut with_zero = long.clone();
        with_zero[300] = 0.0;
        assert_eq!(log_sum(&with_zero), f64::NEG_INFINITY);
        with_zero[300] = -1.0;
        assert!(log_sum(&with_zero).is_nan());
        // Not a positive normal number: the plain sum (−∞ at a zero, NaN below).
        assert_eq!(log_sum(&[1.0, 0.0]), f64::NEG_INFINITY);
        assert!(log_sum(&[1.0, -1.0]).is_nan());
        assert!((log_sum(&[1e-310, 2.0]) - (1e-310f64.ln() + 2f64.ln())).abs() < 1e-12);
    }

    /// Multipliers just inside and just outside their bounds (a few units in the last place
    /// away), well inside, far outside and not finite, for targets from the subnormal (where
    /// the skip's own bounds lose their relative precision) to the large: the clamp that skips
    /// rows well inside gives every multiplier the plain clamp gives, to the bit.
    #[test]
    fn the_multipliers_clamp_is_the_plain_one_to_the_bit() {
        let mut rng = crate::test_rng::Lcg(0x9e37_79b9_7f4a_7c15);
        // In [0, 1).
        let mut next = || 0.5 * (rng.next() + 1.0);
        let nudged = |v: f64, ulps: i64| f64::from_bits((v.to_bits() as i64 + ulps) as u64);
        for mu in [1e-318, 1e-300, 1e-12, 1e-6, 0.3, 7e3, 1e290] {
            let (mut s, mut y) = (Vec::new(), Vec::new());
            for _ in 0..400 {
                let slack = 10f64.powf(12.0 * next() - 6.0);
                let central = mu / slack;
                let (low, high) = (central / MULTIPLIER_SPREAD, central * MULTIPLIER_SPREAD);
                for ulps in -4..=4 {
                    for multiplier in [nudged(low, ulps), nudged(high, ulps)] {
                        s.push(slack);
                        y.push(multiplier);
                    }
                }
                for multiplier in [
                    central * 10f64.powf(16.0 * next() - 8.0),
                    central * 10f64.powf(40.0 * next() - 20.0),
                    f64::NAN,
                    f64::INFINITY,
                ] {
                    s.push(slack);
                    y.push(multiplier);
                }
            }
            let plain: Vec<f64> = s
                .iter()
                .zip(&y)
                .map(|(s, y)| {
                    let central = mu / s;
                    y.clamp(central / MULTIPLIER_SPREAD, central * MULTIPLIER_SPREAD)
                })
                .collect();
            keep_multipliers_near_central(&s, &mut y, mu);
            for (r, (got, want)) in y.iter().zip(&plain).enumerate() {
                assert_eq!(
                    got.to_bits(),
                    want.to_bits(),
                    "mu {mu:e}, row {r}: {got:e} against {want:e}"
                );
            }
        }
    }

    #[test]
    fn the_step_to_the_boundary_keeps_a_fraction_of_each_distance() {
        // v = (1, 2) moving by (−2, −1): zero at α = ½ and 2; 99.5 % of the way: α = 0.4975.
        assert!((to_boundary(&[1.0, 2.0], &[-2.0, -1.0], 0.995) - 0.4975).abs() < 1e-15);
        // Nothing decreasing: the full step.
        assert_eq!(to_boundary(&[1.0], &[3.0], 0.995), 1.0);
    }
}
