//! wdsmpc's own QP solver for the condensed subproblem: a primal–dual interior-point method
//! (Mehrotra predictor–corrector) that exploits the OCP's row structure.
//!
//! The QP is `min ½ xᵀHx + qᵀx s.t. A x ≤ b` with `x = [z; ξ]`, `H = blockdiag(H_z, diag(h_ξ))`
//! and the rows of `A` in [`RowGroups`]: each group is one vector `a` in `z` shared (up to sign)
//! by two to four rows, some with one slack `ξ_k`; each slack also has its bound `−ξ_k ≤ 0`.
//! Each Newton step solves `(H + AᵀWA) Δx = r` with `W = S⁻¹Λ` diagonal. The slacks are
//! eliminated first (their block is diagonal), which leaves
//!
//! ```text
//! K = H_z + Σ_groups ω_g a aᵀ,   ω_g = Σ_members w_r − Σ_members with ξ_k w_r² / d_k,
//! d_k = h_ξk + w_(band row of k) + w_(bound row of k)
//! ```
//!
//! one rank-one update per group instead of one per row, and a dense Cholesky factorisation of
//! `K` (`n_z × n_z`), reused by the predictor and the corrector. It pays off when blocking leaves
//! few variables in `z`; for long unblocked horizons the lifted Clarabel form is faster.

use super::qp::{ClarabelQp, Constraints, QpOutcome, QpSolver, QpStatus};
use super::settings::QpSettings;
use crate::linalg::{self, Mat};
use crate::ocp::RowGroups;

/// Where a slack appears: its member row (group, sign) and its bound row.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SlackRows {
    pub group: usize,
    pub member_row: usize,
    pub sign: f64,
    pub bound_row: usize,
}

/// The rows of each of the `n_xi` slacks. Fails when a slack is not in exactly one group row
/// and one bound row.
pub(crate) fn slack_rows(rows: &RowGroups, n_xi: usize) -> Result<Vec<SlackRows>, String> {
    let mut member: Vec<Option<(usize, usize, f64)>> = vec![None; n_xi];
    for (g, group) in rows.groups.iter().enumerate() {
        for m in &group.members {
            if let Some(k) = m.slack {
                if k >= n_xi || member[k].is_some() {
                    return Err(format!("slack {k} is in more than one group row"));
                }
                member[k] = Some((g, m.row, m.sign));
            }
        }
    }
    let mut bound: Vec<Option<usize>> = vec![None; n_xi];
    for &(row, k) in &rows.slack_bounds {
        if k >= n_xi || bound[k].is_some() {
            return Err(format!("slack {k} has more than one bound row"));
        }
        bound[k] = Some(row);
    }
    let mut slacks = Vec::with_capacity(n_xi);
    for k in 0..n_xi {
        match (member[k], bound[k]) {
            (Some((group, member_row, sign)), Some(bound_row)) => slacks.push(SlackRows {
                group,
                member_row,
                sign,
                bound_row,
            }),
            _ => return Err(format!("slack {k} needs one group row and one bound row")),
        }
    }
    Ok(slacks)
}

pub struct DenseIpm {
    n_z: usize,
    n_xi: usize,
    rows: RowGroups,
    slacks: Vec<SlackRows>,
    settings: QpSettings,
    /// `A` itself, for the rescue.
    constraints: Constraints,
    /// Clarabel on the same QP, created at the first QP the own method fails on.
    rescue: Option<ClarabelQp>,
    /// The reduced Newton matrix and its Cholesky factor (reused buffers).
    k: Mat,
    l: Mat,
}

/// Iterations of the own method before the QP is handed to Clarabel (it converges in 12 to 20).
const OWN_MAX_ITERATIONS: u32 = 60;

/// Least centring once the solves have lost accuracy (see `refining`): the gap then shrinks by
/// at most this factor's complement per iteration, so that it does not collapse while the dual
/// residual still has to fall.
const SIGMA_FLOOR: f64 = 0.1;

/// Fraction of the distance to the boundary taken by a step.
const STEP_TO_BOUNDARY: f64 = 0.99;

impl DenseIpm {
    /// A solver for QPs with `n_z` dense variables, `n_xi` slacks and rows `rows`. Fails when a
    /// slack is not in exactly one group row and one bound row.
    pub fn new(
        n_z: usize,
        n_xi: usize,
        rows: RowGroups,
        constraints: Constraints,
        settings: QpSettings,
    ) -> Result<Self, String> {
        let slacks = slack_rows(&rows, n_xi)?;
        Ok(DenseIpm {
            n_z,
            n_xi,
            rows,
            slacks,
            settings,
            constraints,
            rescue: None,
            k: Mat::zeros(n_z, n_z),
            l: Mat::zeros(n_z, n_z),
        })
    }

    /// `A x`.
    fn a_mul(&self, x: &[f64], out: &mut [f64]) {
        let (z, xi) = x.split_at(self.n_z);
        for group in &self.rows.groups {
            let t: f64 = group.a.iter().map(|&(c, v)| v * z[c]).sum();
            for m in &group.members {
                out[m.row] = m.sign * t - m.slack.map_or(0.0, |k| xi[k]);
            }
        }
        for &(row, k) in &self.rows.slack_bounds {
            out[row] = -xi[k];
        }
    }

    /// `out += Aᵀ y`.
    fn at_mul_add(&self, y: &[f64], out: &mut [f64]) {
        let (z, xi) = out.split_at_mut(self.n_z);
        for group in &self.rows.groups {
            let c: f64 = group.members.iter().map(|m| m.sign * y[m.row]).sum();
            if c != 0.0 {
                for &(col, v) in &group.a {
                    z[col] += c * v;
                }
            }
            for m in &group.members {
                if let Some(k) = m.slack {
                    xi[k] -= y[m.row];
                }
            }
        }
        for &(row, k) in &self.rows.slack_bounds {
            xi[k] -= y[row];
        }
    }

    /// `H x`.
    fn h_mul(&self, h_dense: &Mat, h_diag: &[f64], x: &[f64], out: &mut [f64]) {
        let (z, xi) = x.split_at(self.n_z);
        for (i, o) in out[..self.n_z].iter_mut().enumerate() {
            *o = linalg::dot(h_dense.row(i), z);
        }
        for k in 0..self.n_xi {
            out[self.n_z + k] = h_diag[k] * xi[k];
        }
    }

    /// Builds and factors `K` for the weights `w`; returns the slack pivots `d`, or `None` when
    /// `K` is not positive definite.
    fn factor(&mut self, h_dense: &Mat, h_diag: &[f64], w: &[f64]) -> Option<Vec<f64>> {
        let d: Vec<f64> = (0..self.n_xi)
            .map(|k| {
                let s = &self.slacks[k];
                h_diag[k] + w[s.member_row] + w[s.bound_row]
            })
            .collect();
        // ω_g: a member without slack adds w_r; one with slack ξ_k adds w_r − w_r²/d_k, written
        // as w_r (h_ξk + w_bound)/d_k, which does not cancel when w_r is large.
        let mut omega: Vec<f64> = self
            .rows
            .groups
            .iter()
            .map(|g| {
                g.members
                    .iter()
                    .filter(|m| m.slack.is_none())
                    .map(|m| w[m.row])
                    .sum()
            })
            .collect();
        for (k, s) in self.slacks.iter().enumerate() {
            omega[s.group] += w[s.member_row] * (h_diag[k] + w[s.bound_row]) / d[k];
        }
        self.k.clone_from(h_dense);
        for (group, &om) in self.rows.groups.iter().zip(&omega) {
            if om == 0.0 {
                continue;
            }
            for &(i, ai) in &group.a {
                let row = self.k.row_mut(i);
                for &(j, aj) in &group.a {
                    row[j] += om * ai * aj;
                }
            }
        }
        // K is positive definite in exact arithmetic; if rounding says otherwise, shift the
        // diagonal a little (a few times, growing) before giving up.
        let mut shift = 0.0;
        for _ in 0..4 {
            if let Some(l) = linalg::cholesky(&self.k) {
                self.l = l;
                return Some(d);
            }
            let scale = (0..self.n_z).fold(0.0f64, |m, i| m.max(self.k[(i, i)].abs()));
            let next = if shift == 0.0 {
                1e-12 * (1.0 + scale)
            } else {
                100.0 * shift
            };
            for i in 0..self.n_z {
                self.k[(i, i)] += next - shift;
            }
            shift = next;
        }
        None
    }

    /// Solves `(H + AᵀWA) Δx = r` with the factors of [`Self::factor`].
    fn newton_solve(&self, w: &[f64], d: &[f64], r: &[f64]) -> Vec<f64> {
        let mut rz = r[..self.n_z].to_vec();
        let rxi = &r[self.n_z..];
        // Eliminate the slacks: rz += Σ_k σ w a rξ_k / d_k.
        for (k, s) in self.slacks.iter().enumerate() {
            let c = s.sign * w[s.member_row] * rxi[k] / d[k];
            if c != 0.0 {
                for &(col, v) in &self.rows.groups[s.group].a {
                    rz[col] += c * v;
                }
            }
        }
        let dz = linalg::cholesky_solve(&self.l, &rz);
        let mut dx = dz;
        dx.reserve(self.n_xi);
        for (k, s) in self.slacks.iter().enumerate() {
            let a_dz: f64 = self.rows.groups[s.group]
                .a
                .iter()
                .map(|&(c, v)| v * dx[c])
                .sum();
            dx.push((rxi[k] + s.sign * w[s.member_row] * a_dz) / d[k]);
        }
        dx
    }

    /// One Newton direction for the complementarity target `rc` (`s∘λ` minus the centring
    /// and corrector terms): returns `(Δx, Δs, Δλ)`. With `refine = Some((H, h_diag))` the
    /// solve gets one step of iterative refinement.
    #[allow(clippy::too_many_arguments)]
    fn direction(
        &self,
        w: &[f64],
        d: &[f64],
        s: &[f64],
        rd: &[f64],
        rp: &[f64],
        rc: &[f64],
        refine: Option<(&Mat, &[f64])>,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let m = self.rows.n_rows;
        // r = −r_d − Aᵀ(W r_p − S⁻¹ r_c)
        let t: Vec<f64> = (0..m).map(|i| w[i] * rp[i] - rc[i] / s[i]).collect();
        let mut r: Vec<f64> = rd.iter().map(|v| -v).collect();
        let neg_t: Vec<f64> = t.iter().map(|v| -v).collect();
        self.at_mul_add(&neg_t, &mut r);
        let mut dx = self.newton_solve(w, d, &r);
        let mut adx = vec![0.0; m];
        self.a_mul(&dx, &mut adx);
        if let Some((h_dense, h_diag)) = refine {
            // One step of iterative refinement on (H + AᵀWA) Δx = r, whose Cholesky factor
            // loses accuracy once some weights λ/s are huge.
            let mut mdx = vec![0.0; dx.len()];
            self.h_mul(h_dense, h_diag, &dx, &mut mdx);
            let wadx: Vec<f64> = (0..m).map(|i| w[i] * adx[i]).collect();
            self.at_mul_add(&wadx, &mut mdx);
            let residual: Vec<f64> = r.iter().zip(&mdx).map(|(r, m)| r - m).collect();
            let correction = self.newton_solve(w, d, &residual);
            linalg::axpy(1.0, &correction, &mut dx);
            self.a_mul(&dx, &mut adx);
        }
        let ds: Vec<f64> = (0..m).map(|i| -rp[i] - adx[i]).collect();
        let dl: Vec<f64> = (0..m)
            .map(|i| w[i] * (rp[i] + adx[i]) - rc[i] / s[i])
            .collect();
        (dx, ds, dl)
    }
}

/// Largest `α ≤ 1` with `v + α Δv ≥ 0`.
fn max_step(v: &[f64], dv: &[f64]) -> f64 {
    v.iter()
        .zip(dv)
        .filter(|(_, d)| **d < 0.0)
        .fold(1.0, |a, (v, d)| a.min(-v / d))
}

impl QpSolver for DenseIpm {
    /// The interior point; if it does not converge (it was seen to stall on rare QPs, the
    /// complementarity gap reaching zero before the dual residual), the same QP goes to
    /// Clarabel and the outcome says it was rescued.
    fn solve(&mut self, h_dense: &Mat, h_diag: &[f64], q: &[f64], b: &[f64]) -> QpOutcome {
        let own = self.solve_ipm(h_dense, h_diag, q, b);
        if own.status.is_solved() {
            return own;
        }
        let rescue = self.rescue.get_or_insert_with(|| {
            ClarabelQp::new(
                self.n_z,
                self.n_z + self.n_xi,
                self.constraints.clone(),
                self.settings.clone(),
            )
        });
        let mut out = rescue.solve(h_dense, h_diag, q, b);
        out.iterations += own.iterations;
        out.rescued = true;
        out
    }
}

impl DenseIpm {
    fn solve_ipm(&mut self, h_dense: &Mat, h_diag: &[f64], q: &[f64], b: &[f64]) -> QpOutcome {
        let n = self.n_z + self.n_xi;
        let m = self.rows.n_rows;
        let tol = self.settings.tolerance;
        let failed = |msg: String, iterations: u32| QpOutcome {
            status: QpStatus::Failed(msg),
            x: vec![0.0; n],
            y: vec![0.0; m],
            iterations,
            rescued: false,
        };
        // Starting point: the least-squares point of the KKT system with W = I, then s and λ
        // shifted into the positive orthant.
        let ones = vec![1.0; m];
        let Some(d0) = self.factor(h_dense, h_diag, &ones) else {
            return failed("Hessian not positive definite".into(), 0);
        };
        let mut r0: Vec<f64> = q.iter().map(|v| -v).collect();
        self.at_mul_add(b, &mut r0);
        let mut x = self.newton_solve(&ones, &d0, &r0);
        let mut ax = vec![0.0; m];
        self.a_mul(&x, &mut ax);
        let residual: Vec<f64> = (0..m).map(|i| b[i] - ax[i]).collect();
        // Mehrotra's heuristic: shift both into the positive orthant, then centre them so that
        // no product s_i λ_i starts far below the others.
        let mut s = residual.clone();
        let mut lam: Vec<f64> = residual.iter().map(|v| -v).collect();
        let lowest = |v: &[f64]| v.iter().fold(f64::INFINITY, |a, b| a.min(*b));
        let (ds, dl) = ((-1.5 * lowest(&s)).max(0.0), (-1.5 * lowest(&lam)).max(0.0));
        s.iter_mut().for_each(|v| *v += ds);
        lam.iter_mut().for_each(|v| *v += dl);
        let sl = linalg::dot(&s, &lam);
        let (sum_s, sum_l) = (s.iter().sum::<f64>(), lam.iter().sum::<f64>());
        let (cs, cl) = (0.5 * sl / sum_l.max(1e-300), 0.5 * sl / sum_s.max(1e-300));
        s.iter_mut().for_each(|v| *v += cs.max(1e-8));
        lam.iter_mut().for_each(|v| *v += cl.max(1e-8));

        let b_scale = 1.0 + linalg::norm_inf(b);
        let mut hx = vec![0.0; n];
        let max_iterations = self.settings.max_iterations.min(OWN_MAX_ITERATIONS);
        // Iterative refinement of the Newton solves starts once the dual residual grows from one
        // iteration to the next (the factor has lost accuracy; seen on rare QPs, where the gap
        // then collapses while the dual residual stalls); until then the solves are plain.
        let mut refining = false;
        let mut last_rd = f64::INFINITY;
        for iteration in 0..max_iterations {
            // Residuals.
            self.h_mul(h_dense, h_diag, &x, &mut hx);
            let mut rd = vec![0.0; n];
            self.at_mul_add(&lam, &mut rd);
            // Dual residuals and the gap are judged against ‖Aᵀλ‖ (≈ ‖∇f‖ of the SQP at the
            // solution). Stricter scales (the QP objective, which is small in the step form)
            // ask for more than the normal equations can give once some weights λ/s are huge.
            let d_scale = 1.0 + linalg::norm_inf(&rd);
            for i in 0..n {
                rd[i] += hx[i] + q[i];
            }
            self.a_mul(&x, &mut ax);
            let rp: Vec<f64> = (0..m).map(|i| ax[i] + s[i] - b[i]).collect();
            let gap = linalg::dot(&s, &lam);
            let mu = gap / m.max(1) as f64;
            let rd_norm = linalg::norm_inf(&rd);
            refining |= rd_norm > 2.0 * last_rd;
            last_rd = rd_norm;
            if linalg::norm_inf(&rd) <= tol * d_scale
                && linalg::norm_inf(&rp) <= tol * b_scale
                && gap <= tol * d_scale
            {
                let finite = x.iter().chain(&lam).all(|v| v.is_finite());
                return QpOutcome {
                    status: if finite {
                        QpStatus::Solved
                    } else {
                        QpStatus::Failed("non-finite solution".into())
                    },
                    x,
                    y: lam,
                    iterations: iteration,
                    rescued: false,
                };
            }
            // Predictor.
            let w: Vec<f64> = lam.iter().zip(&s).map(|(l, s)| l / s).collect();
            let Some(d) = self.factor(h_dense, h_diag, &w) else {
                return failed("Newton matrix not positive definite".into(), iteration);
            };
            let rc_aff: Vec<f64> = s.iter().zip(&lam).map(|(s, l)| s * l).collect();
            let refine = refining.then_some((h_dense, h_diag));
            let (_, ds_a, dl_a) = self.direction(&w, &d, &s, &rd, &rp, &rc_aff, refine);
            let alpha_aff = max_step(&s, &ds_a).min(max_step(&lam, &dl_a));
            let mu_aff = (0..m)
                .map(|i| (s[i] + alpha_aff * ds_a[i]) * (lam[i] + alpha_aff * dl_a[i]))
                .sum::<f64>()
                / m.max(1) as f64;
            let sigma =
                (mu_aff / mu)
                    .clamp(0.0, 1.0)
                    .powi(3)
                    .max(if refining { SIGMA_FLOOR } else { 0.0 });
            // Corrector.
            let rc: Vec<f64> = (0..m)
                .map(|i| s[i] * lam[i] + ds_a[i] * dl_a[i] - sigma * mu)
                .collect();
            let (dx, ds, dl) = self.direction(&w, &d, &s, &rd, &rp, &rc, refine);
            let alpha = (STEP_TO_BOUNDARY * max_step(&s, &ds).min(max_step(&lam, &dl))).min(1.0);
            linalg::axpy(alpha, &dx, &mut x);
            linalg::axpy(alpha, &ds, &mut s);
            linalg::axpy(alpha, &dl, &mut lam);
            if !(alpha.is_finite() && x.iter().all(|v| v.is_finite())) {
                return failed("non-finite iterate".into(), iteration + 1);
            }
        }
        failed(
            format!("no convergence in {max_iterations} interior-point iterations"),
            max_iterations,
        )
    }
}
