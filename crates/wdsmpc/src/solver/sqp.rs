//! Sequential quadratic programming for the OCP.
//!
//! The constraints are linear, so each QP subproblem has the true feasible set; only the pump
//! power is nonlinear. Each iteration: linearise (gradient, convexified Hessian) → build and
//! solve the QP ([`SqpProblem::qp_step`]) → line search on the ℓ1 merit `f + μ Σ viol` → update
//! → test the scaled KKT residual at the new point with the QP's multipliers. From several
//! starting points, the best converged result is kept.
//!
//! The iteration is written once against [`SqpProblem`]; the condensed OCP
//! ([`CondensedSqp`], in the blocked inputs) and the stage-wise one
//! ([`crate::stagewise::StagewiseSqp`], in the actuator flows) implement it.

use std::time::Instant;

use super::info::{SqpInfo, StartReport};
use super::qp::{Constraints, QpOutcome};
use super::result::{SqpResult, SqpStatus};
use super::settings::{SqpSettings, StartPoint};
use super::workspace::SqpWorkspace;
use crate::linalg;
use crate::ocp::{KktResiduals, ObjectiveParts, OcpInstance, OcpStructure};
use crate::solver::qp::QpStatus;

/// What the SQP iteration needs of a problem `min f(x)` over linear rows `A x = b` (the first
/// rows) and `A x ≤ b` (the rest), with one multiplier per row. Violations, KKT residuals and the
/// feasible step follow from the rows alone.
pub trait SqpProblem {
    /// `(A, b, number of leading equality rows)`.
    fn rows(&self) -> (&Constraints, &[f64], usize);
    fn objective_parts(&self, x: &[f64]) -> ObjectiveParts;
    fn objective(&self, x: &[f64]) -> f64 {
        self.objective_parts(x).total()
    }
    /// [`Self::objective`], with the storage the problem keeps for it (the interior point
    /// evaluates it at every trial point).
    fn evaluate_objective(&mut self, x: &[f64]) -> f64 {
        self.objective(x)
    }
    fn gradient(&self, x: &[f64]) -> Vec<f64>;
    /// [`Self::gradient`] into `out` (a problem may keep what it needs for it).
    fn gradient_into(&mut self, x: &[f64], out: &mut Vec<f64>) {
        *out = self.gradient(x);
    }
    fn n_rows(&self) -> usize {
        self.rows().0.n_rows()
    }
    /// The largest constraint violation.
    fn violation(&self, x: &[f64]) -> f64 {
        let (a, b, n_eq) = self.rows();
        a.violation(x, b, n_eq)
    }
    /// The ℓ1 constraint violation of the merit function.
    fn violation_l1(&self, x: &[f64]) -> f64 {
        self.violation_l1_of(&self.row_values(x))
    }
    /// `A x`: the iteration computes it once per point and passes it on (the `_of` methods).
    fn row_values(&self, x: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.row_values_into(x, &mut out);
        out
    }
    /// [`Self::row_values`] into `out`.
    fn row_values_into(&self, x: &[f64], out: &mut Vec<f64>) {
        *out = self.rows().0.mul(x);
    }
    /// [`Self::violation_l1`] from the row values `ax = A x`.
    fn violation_l1_of(&self, ax: &[f64]) -> f64 {
        let (_, b, n_eq) = self.rows();
        super::qp::l1_violation_of(ax, b, n_eq)
    }
    fn kkt_residuals(&self, x: &[f64], y: &[f64]) -> KktResiduals {
        self.kkt_residuals_at(x, &self.gradient(x), y)
    }
    /// [`Self::kkt_residuals`] with the gradient `g` at `x` already at hand.
    fn kkt_residuals_at(&self, x: &[f64], g: &[f64], y: &[f64]) -> KktResiduals {
        self.kkt_residuals_of(&self.row_values(x), g, y)
    }
    /// [`Self::kkt_residuals_at`] from the row values `ax = A x`.
    fn kkt_residuals_of(&self, ax: &[f64], g: &[f64], y: &[f64]) -> KktResiduals {
        let (_, b, n_eq) = self.rows();
        let aty = self.rows_transposed_times(y);
        let residuals = ax.iter().zip(b).map(|(ax, b)| ax - b);
        KktResiduals::of_rows(g, &aty, residuals, y, n_eq, b)
    }
    /// `Aᵀ y`.
    fn rows_transposed_times(&self, y: &[f64]) -> Vec<f64> {
        self.rows().0.tmul(y)
    }
    /// The largest step `α ≥ 1` along `d` from `x` that stays feasible (see [`max_step_of`]).
    fn max_step(&self, x: &[f64], d: &[f64]) -> f64 {
        let (a, b, n_eq) = self.rows();
        let (r, ad) = (a.residuals(x, b), a.mul(d));
        let rows = r[n_eq..].iter().copied().zip(ad[n_eq..].iter().copied());
        max_step_of(rows, linalg::norm_inf(b))
    }
    /// Whether the line search may go beyond the full step (`extrapolate`, below) and the stop test
    /// may use the QP's multipliers after a short step (with `SqpSettings::extrapolation`).
    /// Yes for the stage-wise form, meant for large networks where the SQP otherwise converges
    /// linearly; no for the condensed form, whose results on the reference network stay as
    /// they were.
    fn extrapolates(&self) -> bool {
        false
    }
    /// Builds the QP at `x` (row values `ax = A x`, gradient `g`) and solves it; the outcome's
    /// `x` is the step `d` and its `y` the QP's multipliers (one per row).
    fn qp_step(&mut self, x: &[f64], ax: &[f64], g: &[f64], settings: &SqpSettings) -> QpOutcome;
    /// Called before the first QP of a solve (see [`super::qp::QpSolver::begin`]).
    fn begin(&mut self) {}
}

/// The condensed OCP ([`OcpStructure`], decision vector `w`) with its QP backend.
pub struct CondensedSqp<'a> {
    pub s: &'a OcpStructure,
    pub inst: &'a OcpInstance,
    pub ws: &'a mut SqpWorkspace,
}

impl SqpProblem for CondensedSqp<'_> {
    fn begin(&mut self) {
        self.ws.qp.begin();
    }
    /// `A w` by the structure's row groups (the same values as `Constraints::mul`).
    fn row_values_into(&self, w: &[f64], out: &mut Vec<f64>) {
        self.s.row_values_into(w, out);
    }
    /// Over the rows with a multiplier (the same values as `Constraints::tmul`).
    fn rows_transposed_times(&self, y: &[f64]) -> Vec<f64> {
        self.s.transposed_rows_times(y)
    }
    fn rows(&self) -> (&Constraints, &[f64], usize) {
        (&self.s.constraints, &self.inst.b, 0)
    }
    fn objective_parts(&self, x: &[f64]) -> ObjectiveParts {
        let mut pumps = self.ws.pumps.borrow_mut();
        let pumps = pumps.at(self.s, self.inst, x);
        self.inst.objective_parts_with(self.s, x, pumps)
    }
    fn gradient(&self, x: &[f64]) -> Vec<f64> {
        self.inst.gradient(self.s, x)
    }
    fn gradient_into(&mut self, x: &[f64], out: &mut Vec<f64>) {
        let ws = &mut *self.ws;
        let pumps = ws.pumps.get_mut().at(self.s, self.inst, x);
        self.inst
            .gradient_into_with(self.s, x, out, &mut ws.gradient_scratch, pumps);
    }
    fn qp_step(&mut self, w: &[f64], aw: &[f64], g: &[f64], settings: &SqpSettings) -> QpOutcome {
        let (s, inst) = (self.s, self.inst);
        let ws = &mut *self.ws;
        let h_diag = inst.convexified_hessian_with(
            s,
            (settings.hessian_regularization, !ws.lifted),
            ws.pumps.get_mut().at(s, inst, w),
            &mut ws.h_dense,
            &mut ws.convexification,
        );
        qp_data(s, inst, w, aw, g, &h_diag, self.ws);
        let hint = self.ws.feasible_hint.take().filter(|_| self.ws.step_form);
        let x0: Option<Vec<f64>> = hint.map(|h| h.iter().zip(w).map(|(h, w)| h - w).collect());
        let ws = &mut *self.ws;
        if let Some(factor) = ws.convexification.factor() {
            ws.qp.hessian_factor(factor);
        }
        let mut qp = ws
            .qp
            .solve_near(&ws.h_dense, &h_diag, &ws.q, &ws.b, x0.as_deref());
        if !self.ws.step_form {
            qp.x.iter_mut().zip(w).for_each(|(x, w)| *x -= w);
        }
        qp
    }
}

/// Runs the SQP from one starting point `w0`.
pub fn solve_from(
    p: &mut impl SqpProblem,
    w0: &[f64],
    start: StartPoint,
    settings: &SqpSettings,
) -> SqpResult {
    p.begin();
    let mut w = w0.to_vec();
    let mut y = vec![0.0; p.n_rows()];
    let mut mu: f64 = 1.0;
    let mut info = SqpInfo::default();
    let mut status = SqpStatus::MaxIterations;
    // The gradient at `w`, and its objective and ℓ1 violation when the line search that
    // accepted it computed them: each is needed again by the next iteration.
    let mut g = p.gradient(&w);
    let mut aw = p.row_values(&w);
    let mut at_w: Option<(f64, f64)> = None;
    let mut kkt = p.kkt_residuals_of(&aw, &g, &y);
    // The line search's trial point and its row values, kept from one iteration to the next.
    let (mut trial, mut a_trial) = (Vec::new(), Vec::new());
    for _ in 0..settings.max_iterations {
        info.iterations += 1;
        // Linearise, build and solve the QP.
        let qp = p.qp_step(&w, &aw, &g, settings);
        info.qp_iterations += qp.iterations as usize;
        info.qp_rescues += usize::from(qp.rescued);
        match &qp.status {
            QpStatus::Solved | QpStatus::AlmostSolved => {}
            QpStatus::Infeasible => {
                status = SqpStatus::Infeasible;
                info.message = Some("QP subproblem infeasible".into());
                break;
            }
            QpStatus::Failed(msg) => {
                status = SqpStatus::QpFailed;
                info.message = Some(msg.clone());
                break;
            }
        }
        let d = qp.x;
        // Line search on the ℓ1 merit function.
        mu = mu.max(1.1 * linalg::norm_inf(&qp.y));
        let (f0, viol) = at_w.unwrap_or_else(|| (p.objective(&w), p.violation_l1_of(&aw)));
        let phi0 = f0 + mu * viol;
        let slope = linalg::dot(&g, &d) - mu * viol;
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..=settings.max_backtracks {
            trial.clear();
            trial.extend(w.iter().zip(&d).map(|(w, d)| w + alpha * d));
            p.row_values_into(&trial, &mut a_trial);
            let (f, v) = (p.objective(&trial), p.violation_l1_of(&a_trial));
            let phi = f + mu * v;
            if phi.is_finite() && phi <= phi0 + settings.armijo * alpha * slope.min(0.0) {
                accepted = Some((true, phi, Some((f, v))));
                break;
            }
            alpha *= 0.5;
        }
        let extrapolating = settings.extrapolation && p.extrapolates();
        if let Some((_, phi_full, _)) = accepted.filter(|_| alpha == 1.0 && extrapolating) {
            // A full step that passes the stop test is taken as it is: the QP step is accurate
            // on the directions the model gets right, and going further would spoil them.
            let done = p.kkt_residuals(&trial, &qp.y).max() <= settings.kkt_tolerance;
            if let Some((a, further)) =
                extrapolate(p, &w, &d, &g, &trial, phi_full, mu).filter(|_| !done)
            {
                alpha = a;
                trial = further;
                accepted = Some((false, 0.0, None));
            }
        }
        // The accepted point is in `trial`, and its row values in `a_trial` when they are its.
        let Some((rows_known, _, known)) = accepted else {
            // A step too short for the merit to tell apart from rounding: the current point is
            // a KKT point of the QP, and the QP's multipliers may already certify it.
            let kkt_qp = p.kkt_residuals_of(&aw, &g, &qp.y);
            if kkt_qp.max() <= settings.kkt_tolerance {
                kkt = kkt_qp;
                y.clone_from(&qp.y);
                status = SqpStatus::Converged;
                break;
            }
            status = SqpStatus::LineSearchFailed;
            info.message = Some(format!(
                "no sufficient decrease after {} halvings (directional derivative {slope:.3e})",
                settings.max_backtracks
            ));
            break;
        };
        // Update.
        if rows_known {
            std::mem::swap(&mut aw, &mut a_trial);
        } else {
            p.row_values_into(&trial, &mut aw);
        }
        std::mem::swap(&mut w, &mut trial);
        at_w = known;
        p.gradient_into(&w, &mut g);
        for (yi, qi) in y.iter_mut().zip(&qp.y) {
            *yi += alpha.min(1.0) * (qi - *yi);
        }
        // Test convergence at the new point, with the better of the damped multipliers and
        // the QP's own (after a short step the damped ones lag behind; either is a valid
        // certificate, and `y` serves only this test).
        kkt = p.kkt_residuals_of(&aw, &g, &y);
        if alpha < 1.0 && extrapolating {
            let kkt_qp = p.kkt_residuals_of(&aw, &g, &qp.y);
            if kkt_qp.max() < kkt.max() {
                kkt = kkt_qp;
                y.clone_from(&qp.y);
            }
        }
        if kkt.max() <= settings.kkt_tolerance {
            status = SqpStatus::Converged;
            break;
        }
    }
    if !w.iter().all(|v| v.is_finite()) {
        status = SqpStatus::QpFailed;
        info.message = Some("non-finite iterate".into());
    }
    let end = SolveEnd {
        status,
        kkt,
        start,
        method: "sqp",
    };
    finish(p, w, y, end, info)
}

/// How a solve from one start ended, for [`finish`].
pub(crate) struct SolveEnd {
    pub status: SqpStatus,
    pub kkt: KktResiduals,
    pub start: StartPoint,
    /// `"sqp"` or `"interior-point"`.
    pub method: &'static str,
}

/// The result of a solve from one start ending at `(w, y)`: its objective and violation, and
/// its report added to `info`.
pub(crate) fn finish(
    p: &impl SqpProblem,
    w: Vec<f64>,
    y: Vec<f64>,
    end: SolveEnd,
    mut info: SqpInfo,
) -> SqpResult {
    let parts = p.objective_parts(&w);
    let violation = p.violation(&w);
    info.starts.push(StartReport {
        start: end.start,
        method: end.method,
        status: end.status,
        objective: parts.total(),
        iterations: info.iterations,
        kkt_residual: end.kkt.max(),
    });
    SqpResult {
        status: end.status,
        objective: parts.total(),
        parts,
        kkt: end.kkt,
        violation,
        start: end.start,
        w,
        y,
        info,
    }
}

/// Longest step along `d` that [`extrapolate`] takes.
const MAX_EXTRAPOLATION: f64 = 10.0;

/// A step longer than the QP's along `d`, when the full step was accepted and the objective's
/// curvature along `d` is smaller than the QP model's (it is, where the convexified Hessian has
/// dropped negative pump curvature; there the SQP otherwise converges linearly, each step a fixed
/// fraction of the last). The curvature along `d` comes from the objective itself, `c = 2 (f(w +
/// d) − f(w) − gᵀd)`; the step is the minimiser `−gᵀd / c` of that parabola, cut to the
/// constraints ([`SqpProblem::max_step`]) and to [`MAX_EXTRAPOLATION`], and kept only if the
/// merit is lower there than at the full step. Returns `(α, w + α d)`.
fn extrapolate(
    p: &impl SqpProblem,
    w: &[f64],
    d: &[f64],
    g: &[f64],
    full: &[f64],
    phi_full: f64,
    mu: f64,
) -> Option<(f64, Vec<f64>)> {
    let slope = linalg::dot(g, d);
    let curvature = 2.0 * (p.objective(full) - p.objective(w) - slope);
    if slope >= 0.0 || curvature <= 0.0 {
        return None;
    }
    let alpha = (-slope / curvature)
        .min(p.max_step(w, d))
        .min(MAX_EXTRAPOLATION);
    if alpha < 1.25 {
        return None;
    }
    let trial: Vec<f64> = w.iter().zip(d).map(|(w, d)| w + alpha * d).collect();
    let phi = p.objective(&trial) + mu * p.violation_l1(&trial);
    (phi.is_finite() && phi < phi_full).then_some((alpha, trial))
}

/// The largest `α ≥ 1` such that `w + α d` keeps every inequality row that is inactive at `w`
/// (rows active at `w` that `d` moves along, `|a·d|` tiny, do not limit it); `rows` gives
/// `(a·w − b, a·d)` per inequality row.
pub fn max_step_of(rows: impl Iterator<Item = (f64, f64)>, scale: f64) -> f64 {
    let tol = 1e-9 * (1.0 + scale);
    rows.filter(|&(_, ad)| ad > tol)
        .map(|(r, ad)| (-r).max(0.0) / ad)
        .fold(f64::INFINITY, f64::min)
        .max(1.0)
}

/// The linear term and right-hand side of the QP at `w`, in the form the backend takes
/// ([`SqpWorkspace::step_form`]). In the step `d`: `min ½ dᵀBd + gᵀd s.t. A d ≤ b − A w`, whose
/// tolerances act on the step, so that even a small last step is accurate. In `w` itself:
/// `min ½ wᵀBw + (g − B w_k)ᵀw s.t. A w ≤ b` (in the lifted form the level term of `B` sits on
/// the level variables, so `B w_k` adds it back). Into `ws.q` and `ws.b`.
fn qp_data(
    s: &OcpStructure,
    inst: &OcpInstance,
    w: &[f64],
    aw: &[f64],
    g: &[f64],
    h_diag: &[f64],
    ws: &mut SqpWorkspace,
) {
    let (q, b) = (&mut ws.q, &mut ws.b);
    q.clear();
    b.clear();
    if ws.step_form {
        b.extend(inst.b.iter().zip(aw).map(|(b, aw)| b - aw));
        q.extend_from_slice(g);
        return;
    }
    let mut bw = ws.h_dense.mul_vec(&w[..s.n_z]);
    if ws.lifted {
        let y = s.gh.mul_vec(&w[..s.n_z]);
        linalg::axpy(2.0 * s.weights.safety, &s.gh.tmul_vec(&y), &mut bw);
    }
    bw.extend(h_diag.iter().zip(&w[s.n_z..]).map(|(h, w)| h * w));
    q.extend(g.iter().zip(&bw).map(|(g, b)| g - b));
    b.extend_from_slice(&inst.b);
}

/// Runs the SQP from every starting point and keeps the best: converged results first, then the
/// lowest objective. The returned info sums the counters of all starts.
pub fn solve(
    p: &mut impl SqpProblem,
    starts: &[(StartPoint, Vec<f64>)],
    settings: &SqpSettings,
) -> SqpResult {
    assert!(!starts.is_empty(), "at least one start");
    let clock = Instant::now();
    let results = starts
        .iter()
        .map(|(start, w0)| solve_from(p, w0, *start, settings))
        .collect();
    best_of(results, clock.elapsed().as_secs_f64())
}

/// The best of the results of several starts (converged first, then the lowest objective), with
/// the counters of all of them summed and `solve_time_s` the wall time of them all.
pub fn best_of(results: Vec<SqpResult>, solve_time_s: f64) -> SqpResult {
    let mut best: Option<SqpResult> = None;
    let mut total = SqpInfo::default();
    for r in results {
        total.iterations += r.info.iterations;
        total.qp_iterations += r.info.qp_iterations;
        total.qp_rescues += r.info.qp_rescues;
        total.sqp_fallbacks += r.info.sqp_fallbacks;
        total.interior_point_continuations += r.info.interior_point_continuations;
        total.starts.extend(r.info.starts.iter().cloned());
        if total.message.is_none() {
            total.message.clone_from(&r.info.message);
        }
        let better = match &best {
            None => true,
            Some(b) => rank(&r) < rank(b),
        };
        if better {
            best = Some(r);
        }
    }
    let mut best = best.expect("one start at least");
    total.solve_time_s = solve_time_s;
    if best.status == SqpStatus::Converged {
        total.message = None;
    }
    best.info = total;
    best
}

/// Ordering key: converged before not, then lower objective.
fn rank(r: &SqpResult) -> (u8, f64) {
    let class = match r.status {
        SqpStatus::Converged => 0,
        SqpStatus::MaxIterations | SqpStatus::LineSearchFailed => 1,
        SqpStatus::Infeasible | SqpStatus::QpFailed => 2,
    };
    (
        class,
        if r.objective.is_finite() {
            r.objective
        } else {
            f64::INFINITY
        },
    )
}

#[cfg(test)]
mod tests {
    use super::max_step_of;

    #[test]
    fn the_longest_step_stops_at_the_first_inactive_row_reached() {
        // Rows (a·w − b, a·d): slack 3 closing at 1 per unit, slack 1 closing at 0.25 per
        // unit, one opening, one active row moved along (a·d = 0): α = min(3, 4) = 3.
        let rows = [(-3.0, 1.0), (-1.0, 0.25), (-2.0, -1.0), (0.0, 0.0)];
        assert_eq!(max_step_of(rows.into_iter(), 1.0), 3.0);
        // Nothing closes: unbounded; a row reached before α = 1 still allows the full step.
        assert_eq!(max_step_of([(-1.0, -1.0)].into_iter(), 1.0), f64::INFINITY);
        assert_eq!(max_step_of([(-0.5, 1.0)].into_iter(), 1.0), 1.0);
        // An active row that d leaves through (a·d > 0) pins α to 1.
        assert_eq!(
            max_step_of([(0.0, 1e-3), (-5.0, 1.0)].into_iter(), 1.0),
            1.0
        );
    }
}
