//! QP subproblems and their backend.
//!
//! The SQP subproblem is `min ½ wᵀ H w + qᵀ w  s.t.  A w ≤ b` where `H` is dense on the first
//! `n_dense` variables (the blocked inputs) and diagonal on the rest (the slacks), and `A` is fixed
//! for a problem structure. [`ClarabelQp`] keeps one Clarabel solver for the structure and only
//! overwrites `H`, `q` and `b` between solves, so the KKT pattern and its symbolic factorisation
//! are reused across SQP iterations and MPC steps.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

use super::settings::QpSettings;
use crate::linalg::{self, Mat};
use crate::model::JunctionBalance;
use crate::ocp::LiftedConstraints;

#[derive(Clone, Debug, PartialEq)]
pub enum QpStatus {
    Solved,
    /// Solved to Clarabel's reduced accuracy.
    AlmostSolved,
    Infeasible,
    Failed(String),
}

impl QpStatus {
    pub fn is_solved(&self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }
}

/// The solution of one QP: primal `x`, multipliers `y ≥ 0` of `A x ≤ b` (so that
/// `H x + q + Aᵀ y = 0` at optimality), and the backend's iteration count.
#[derive(Clone, Debug)]
pub struct QpOutcome {
    pub status: QpStatus,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub iterations: u32,
    /// Whether a second backend had to solve it (see [`super::dense_ipm::DenseIpm`]).
    pub rescued: bool,
}

/// A QP backend for problems of one fixed structure (sizes and constraint matrix).
pub trait QpSolver {
    /// Solves `min ½ xᵀ H x + qᵀ x s.t. A x ≤ b` with `H = blockdiag(h_dense, diag(h_diag))`.
    fn solve(&mut self, h_dense: &Mat, h_diag: &[f64], q: &[f64], b: &[f64]) -> QpOutcome;
    /// Called when an SQP solve starts, before its first QP: a backend that carries something
    /// from one QP to the next (a working set) drops it here.
    fn begin(&mut self) {}
    /// The Cholesky factor (lower triangle) of the `h_dense` of the next solve, where the
    /// caller has it, for a backend that factors `h_dense` (it holds for that solve only); by
    /// default not used.
    fn hessian_factor(&mut self, factor: &Mat) {
        let _ = factor;
    }
    /// The same QP, with `x0` a point that meets `A x0 ≤ b` (when given) for a backend that
    /// can start there; by default `x0` is not used.
    fn solve_near(
        &mut self,
        h_dense: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
        x0: Option<&[f64]>,
    ) -> QpOutcome {
        let _ = x0;
        self.solve(h_dense, h_diag, q, b)
    }
}

/// The constraint matrix of a structure, in compressed sparse column form.
#[derive(Clone, Debug)]
pub struct Constraints {
    pub a: CscMatrix<f64>,
}

/// A sparse matrix stored row by row (CSR), each row's entries in column order.
#[derive(Clone, Debug, PartialEq)]
pub struct RowMajor {
    /// Row `r`'s entries are `start[r]..start[r + 1]`.
    pub start: Vec<usize>,
    pub col: Vec<usize>,
    pub val: Vec<f64>,
}

impl RowMajor {
    pub fn n_rows(&self) -> usize {
        self.start.len() - 1
    }

    /// The columns and values of row `r`.
    pub fn row(&self, r: usize) -> (&[usize], &[f64]) {
        let range = self.start[r]..self.start[r + 1];
        (&self.col[range.clone()], &self.val[range])
    }

    /// `a_r · x`.
    #[inline]
    pub fn row_dot(&self, r: usize, x: &[f64]) -> f64 {
        self.entries_dot(self.start[r]..self.start[r + 1], x)
    }

    /// `Σ_k val[k] · x[col[k]]` over the entries `range` (a row's range in `start`), in order.
    #[inline]
    pub fn entries_dot(&self, range: std::ops::Range<usize>, x: &[f64]) -> f64 {
        let (cols, vals) = (&self.col[range.clone()], &self.val[range]);
        cols.iter().zip(vals).map(|(&c, v)| v * x[c]).sum()
    }

    /// `A x`, row by row.
    pub fn mul(&self, x: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.mul_into(x, &mut out);
        out
    }

    /// [`Self::mul`] into `out` (its storage kept).
    pub fn mul_into(&self, x: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.extend(
            self.start
                .windows(2)
                .map(|range| self.entries_dot(range[0]..range[1], x)),
        );
    }

    /// `A x − b` into `out` (its storage kept), each row's product as [`Self::entries_dot`]
    /// sums it.
    pub fn residuals_into(&self, x: &[f64], b: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.extend(
            self.start
                .windows(2)
                .zip(b)
                .map(|(range, b)| self.entries_dot(range[0]..range[1], x) - b),
        );
    }

    /// The nonzeros of the dense `m`. The products sum the same terms in the same order as
    /// [`Mat::mul_vec`] and [`Mat::tmul_vec`] without the zero ones, so they give the same
    /// values (up to the sign of a zero): the condensed OCP's maps from inputs to flows, levels
    /// and input changes are mostly zeros.
    pub fn of_dense(m: &Mat) -> Self {
        let (mut start, mut col, mut val) = (vec![0], Vec::new(), Vec::new());
        for i in 0..m.rows() {
            for (c, &v) in m.row(i).iter().enumerate().filter(|(_, v)| **v != 0.0) {
                col.push(c);
                val.push(v);
            }
            start.push(col.len());
        }
        RowMajor { start, col, val }
    }

    /// `y += Aᵀ x`, row by row.
    pub fn tmul_add(&self, x: &[f64], y: &mut [f64]) {
        for (r, &xr) in x.iter().enumerate() {
            if xr != 0.0 {
                let (cols, vals) = self.row(r);
                for (&c, v) in cols.iter().zip(vals) {
                    y[c] += xr * v;
                }
            }
        }
    }
}

impl Constraints {
    /// Builds `A` (m × n) from dense rows, dropping exact zeros.
    pub fn from_rows(n: usize, rows: &[Vec<(usize, f64)>]) -> Self {
        let mut cols: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        for (r, row) in rows.iter().enumerate() {
            for &(c, v) in row {
                if v != 0.0 {
                    cols[c].push((r, v));
                }
            }
        }
        let mut colptr = Vec::with_capacity(n + 1);
        let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
        colptr.push(0);
        for col in &cols {
            for &(r, v) in col {
                rowval.push(r);
                nzval.push(v);
            }
            colptr.push(rowval.len());
        }
        Constraints {
            a: CscMatrix::new(rows.len(), n, colptr, rowval, nzval),
        }
    }

    pub fn n_rows(&self) -> usize {
        self.a.m
    }

    /// `A` stored row by row.
    pub fn rows(&self) -> RowMajor {
        let m = self.a.m;
        let mut start = vec![0; m + 1];
        for &r in &self.a.rowval {
            start[r + 1] += 1;
        }
        for r in 0..m {
            start[r + 1] += start[r];
        }
        let mut next = start.clone();
        let nnz = self.a.rowval.len();
        let (mut col, mut val) = (vec![0; nnz], vec![0.0; nnz]);
        for c in 0..self.a.n {
            for k in self.a.colptr[c]..self.a.colptr[c + 1] {
                let r = self.a.rowval[k];
                col[next[r]] = c;
                val[next[r]] = self.a.nzval[k];
                next[r] += 1;
            }
        }
        RowMajor { start, col, val }
    }

    /// `A x`.
    pub fn mul(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.a.m];
        for (c, &xc) in x.iter().enumerate().take(self.a.n) {
            let range = self.a.colptr[c]..self.a.colptr[c + 1];
            for (&r, v) in self.a.rowval[range.clone()]
                .iter()
                .zip(&self.a.nzval[range])
            {
                out[r] += v * xc;
            }
        }
        out
    }

    /// `A x − b`, row by row.
    pub fn residuals(&self, x: &[f64], b: &[f64]) -> Vec<f64> {
        let mut r = self.mul(x);
        r.iter_mut().zip(b).for_each(|(r, b)| *r -= b);
        r
    }

    /// The largest violation of `A x = b` (the first `n_eq` rows) and `A x ≤ b` (the rest).
    pub fn violation(&self, x: &[f64], b: &[f64], n_eq: usize) -> f64 {
        let r = self.residuals(x, b);
        let eq = linalg::norm_inf(&r[..n_eq]);
        r[n_eq..].iter().fold(eq, |m, v| m.max(*v))
    }

    /// The ℓ1 violation of the same rows: `Σ |r|` over the equalities, `Σ r₊` over the rest.
    pub fn violation_l1(&self, x: &[f64], b: &[f64], n_eq: usize) -> f64 {
        l1_violation(&self.residuals(x, b), n_eq)
    }

    /// `Aᵀ y`.
    pub fn tmul(&self, y: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.tmul_into(y, &mut out);
        out
    }

    /// [`Self::tmul`] into `out` (its storage kept).
    pub fn tmul_into(&self, y: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.extend(self.a.colptr.windows(2).map(|range| {
            let range = range[0]..range[1];
            self.a.rowval[range.clone()]
                .iter()
                .zip(&self.a.nzval[range])
                .map(|(&r, v)| v * y[r])
                .sum::<f64>()
        }));
    }
}

/// `Σ |r|` over the first `n_eq` residuals `r = A x − b` (equalities), `Σ r₊` over the rest.
pub fn l1_violation(r: &[f64], n_eq: usize) -> f64 {
    l1_sum(r[..n_eq].iter().copied(), r[n_eq..].iter().copied())
}

/// [`l1_violation`] of the residuals `ax − b`, without a vector of them (the same sums).
pub fn l1_violation_of(ax: &[f64], b: &[f64], n_eq: usize) -> f64 {
    let residual = |(a, b): (&f64, &f64)| a - b;
    let (eq, ineq) = (ax.iter().zip(b).take(n_eq), ax.iter().zip(b).skip(n_eq));
    l1_sum(eq.map(residual), ineq.map(residual))
}

/// `Σ |r| over the equality rows + Σ max(r, 0) over the inequality rows`.
fn l1_sum(eq: impl Iterator<Item = f64>, ineq: impl Iterator<Item = f64>) -> f64 {
    let eq: f64 = eq.map(f64::abs).sum();
    eq + ineq.map(|v| v.max(0.0)).sum::<f64>()
}

fn clarabel_settings(qp: &QpSettings) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(qp.max_iterations)
        .tol_gap_abs(qp.tolerance)
        .tol_gap_rel(qp.tolerance)
        .tol_feas(qp.tolerance)
        .iterative_refinement_enable(qp.iterative_refinement)
        .build()
        .expect("valid Clarabel settings")
}

/// Clarabel behind [`QpSolver`], created at the first solve and updated in place afterwards.
///
/// It solves either the QP as the SQP states it (condensed: `A` as given) or its lifted form
/// (see [`crate::ocp::OcpStructure::lifted_constraints`]): extra variables appended after `x`
/// with a zero Hessian, and equality rows placed before the inequality rows. The caller sees
/// the same `x` and inequality multipliers either way.
pub struct ClarabelQp {
    /// For each column of the dense block, the rows `r ≤ c` handed to Clarabel.
    dense_pattern: Vec<Vec<usize>>,
    /// The upper-triangle pattern `(colptr, rowval)` of a Hessian given as sparse values
    /// ([`ClarabelQp::sparse`]); `None` for the dense-block layouts.
    sparse_pattern: Option<(Vec<usize>, Vec<usize>)>,
    /// Variables of the QP as the SQP states it.
    n: usize,
    /// Hessian diagonal of the variables appended by the lifting (empty when condensed).
    lifted_diag: Vec<f64>,
    /// Equality rows at the top of `constraints` (0 when condensed).
    n_equalities: usize,
    constraints: Constraints,
    settings: QpSettings,
    solver: Option<DefaultSolver<f64>>,
    p_values: Vec<f64>,
    q_full: Vec<f64>,
    b_full: Vec<f64>,
}

impl ClarabelQp {
    /// The condensed QP: `A x ≤ b` with `A = constraints`, the first `n_dense` variables with a
    /// dense Hessian block.
    pub fn new(n_dense: usize, n: usize, constraints: Constraints, settings: QpSettings) -> Self {
        let dense_pattern = (0..n_dense).map(|c| (0..=c).collect()).collect();
        Self::with_layout(dense_pattern, n, constraints, Vec::new(), 0, settings)
    }

    /// The lifted QP over `[x; lifted variables]`: `dense_pattern` says which entries of the
    /// dense block can be nonzero.
    pub fn lifted(
        dense_pattern: Vec<Vec<usize>>,
        n: usize,
        lifted: LiftedConstraints,
        settings: QpSettings,
    ) -> Self {
        Self::with_layout(
            dense_pattern,
            n,
            lifted.constraints,
            lifted.lifted_hessian,
            lifted.n_equalities,
            settings,
        )
    }

    fn with_layout(
        dense_pattern: Vec<Vec<usize>>,
        n: usize,
        constraints: Constraints,
        lifted_diag: Vec<f64>,
        n_equalities: usize,
        settings: QpSettings,
    ) -> Self {
        ClarabelQp {
            dense_pattern,
            sparse_pattern: None,
            n,
            q_full: vec![0.0; n + lifted_diag.len()],
            lifted_diag,
            n_equalities,
            constraints,
            settings,
            solver: None,
            p_values: Vec::new(),
            b_full: Vec::new(),
        }
    }

    /// Upper triangle of `H` in CSC order: the dense block on its pattern, then the diagonal of
    /// the rest (slacks, then lifted variables).
    fn fill_p_values(&mut self, h_dense: &Mat, h_diag: &[f64]) {
        self.p_values.clear();
        for (c, rows) in self.dense_pattern.iter().enumerate() {
            self.p_values.extend(rows.iter().map(|&r| h_dense[(r, c)]));
        }
        self.p_values.extend_from_slice(h_diag);
        self.p_values.extend_from_slice(&self.lifted_diag);
    }

    /// A QP whose Hessian comes as values on a fixed upper-triangle CSC pattern
    /// (`colptr`, `rowval`) over all `constraints.a.n` variables, with `n_equalities` equality
    /// rows first; solved by [`ClarabelQp::solve_sparse`].
    pub fn sparse(
        colptr: Vec<usize>,
        rowval: Vec<usize>,
        constraints: Constraints,
        n_equalities: usize,
        settings: QpSettings,
    ) -> Self {
        let n = constraints.a.n;
        let mut qp = Self::with_layout(
            Vec::new(),
            n,
            constraints,
            Vec::new(),
            n_equalities,
            settings,
        );
        qp.sparse_pattern = Some((colptr, rowval));
        qp
    }

    /// Solves `min ½ xᵀ P x + qᵀ x s.t. A x = b` (the first rows) and `A x ≤ b` (the rest),
    /// with `P`'s upper triangle given by `p_values` on the pattern of [`ClarabelQp::sparse`].
    /// Returns all of `x` and every row's multiplier (equalities included).
    pub fn solve_sparse(&mut self, p_values: &[f64], q: &[f64], b: &[f64]) -> QpOutcome {
        self.p_values.clear();
        self.p_values.extend_from_slice(p_values);
        self.q_full.copy_from_slice(q);
        self.b_full.clear();
        self.b_full.extend_from_slice(b);
        self.solve_current()
    }

    fn p_matrix(&self) -> CscMatrix<f64> {
        if let Some((colptr, rowval)) = &self.sparse_pattern {
            return CscMatrix::new(
                self.n,
                self.n,
                colptr.clone(),
                rowval.clone(),
                self.p_values.clone(),
            );
        }
        let n_total = self.n + self.lifted_diag.len();
        let mut colptr = vec![0];
        let mut rowval = Vec::with_capacity(self.p_values.len());
        for c in 0..n_total {
            match self.dense_pattern.get(c) {
                Some(rows) => rowval.extend_from_slice(rows),
                None => rowval.push(c),
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(n_total, n_total, colptr, rowval, self.p_values.clone())
    }

    fn cones(&self) -> Vec<SupportedConeT<f64>> {
        let n_ineq = self.constraints.n_rows() - self.n_equalities;
        let mut cones = Vec::with_capacity(2);
        if self.n_equalities > 0 {
            cones.push(SupportedConeT::ZeroConeT(self.n_equalities));
        }
        cones.push(SupportedConeT::NonnegativeConeT(n_ineq));
        cones
    }
}

impl QpSolver for ClarabelQp {
    fn solve(&mut self, h_dense: &Mat, h_diag: &[f64], q: &[f64], b: &[f64]) -> QpOutcome {
        self.fill_p_values(h_dense, h_diag);
        self.q_full[..self.n].copy_from_slice(q);
        self.b_full.clear();
        self.b_full.resize(self.n_equalities, 0.0);
        self.b_full.extend_from_slice(b);
        let mut out = self.solve_current();
        out.x.truncate(self.n);
        out.y.drain(..self.n_equalities.min(out.y.len()));
        out
    }
}

impl ClarabelQp {
    /// Hands the current `p_values`, `q_full` and `b_full` to Clarabel (set up at the first
    /// call, updated in place afterwards) and solves.
    fn solve_current(&mut self) -> QpOutcome {
        if let Some(solver) = self.solver.as_mut() {
            if let Err(e) = solver
                .update_P(&self.p_values)
                .and_then(|_| solver.update_q(&self.q_full))
                .and_then(|_| solver.update_b(&self.b_full))
            {
                return failed(format!("Clarabel data update failed: {e}"), self.n);
            }
        } else {
            match DefaultSolver::new(
                &self.p_matrix(),
                &self.q_full,
                &self.constraints.a,
                &self.b_full,
                &self.cones(),
                clarabel_settings(&self.settings),
            ) {
                Ok(s) => self.solver = Some(s),
                Err(e) => return failed(format!("Clarabel setup failed: {e}"), self.n),
            }
        }
        let solver = self.solver.as_mut().expect("set above");
        solver.solve();
        outcome(solver)
    }
}

fn failed(msg: String, n: usize) -> QpOutcome {
    QpOutcome {
        status: QpStatus::Failed(msg),
        x: vec![0.0; n],
        y: Vec::new(),
        iterations: 0,
        rescued: false,
    }
}

fn outcome(solver: &DefaultSolver<f64>) -> QpOutcome {
    let sol = &solver.solution;
    let status = match sol.status {
        SolverStatus::Solved => QpStatus::Solved,
        SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            QpStatus::Infeasible
        }
        other => QpStatus::Failed(format!("Clarabel: {other:?}")),
    };
    let finite = sol.x.iter().chain(&sol.z).all(|v| v.is_finite());
    QpOutcome {
        status: if status.is_solved() && !finite {
            QpStatus::Failed("Clarabel returned non-finite values".into())
        } else {
            status
        },
        x: sol.x.clone(),
        y: sol.z.clone(),
        iterations: sol.iterations,
        rescued: false,
    }
}

/// Solves a small one-off QP `min ½ xᵀ diag(p_diag) x + qᵀ x s.t. A x ≤ b` (P may be zero).
fn solve_small(p_diag: &[f64], q: &[f64], rows: &[Vec<(usize, f64)>], b: &[f64]) -> QpOutcome {
    let n = q.len();
    let a = Constraints::from_rows(n, rows);
    let p = {
        let (mut colptr, mut rowval, mut nz) = (vec![0], Vec::new(), Vec::new());
        for (c, &v) in p_diag.iter().enumerate() {
            if v != 0.0 {
                rowval.push(c);
                nz.push(v);
            }
            colptr.push(rowval.len());
        }
        if p_diag.is_empty() {
            colptr = vec![0; n + 1];
        }
        CscMatrix::new(n, n, colptr, rowval, nz)
    };
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .expect("valid Clarabel settings");
    let cones = [SupportedConeT::NonnegativeConeT(rows.len())];
    match DefaultSolver::new(&p, q, &a.a, b, &cones, settings) {
        Ok(mut s) => {
            s.solve();
            outcome(&s)
        }
        Err(e) => failed(format!("Clarabel setup failed: {e}"), n),
    }
}

/// Box rows `lo ≤ P d + N v ≤ hi` in the free coordinates `v`, as `A v ≤ b`.
fn balance_box_rows(
    balance: &JunctionBalance,
    d: &[f64],
    lo: &[f64],
    hi: &[f64],
) -> (Vec<Vec<(usize, f64)>>, Vec<f64>) {
    let pd = balance.p.mul_vec(d);
    let nv = balance.n_free();
    let (mut rows, mut b) = (Vec::new(), Vec::new());
    for i in 0..pd.len() {
        let coeffs: Vec<(usize, f64)> = (0..nv).map(|c| (c, balance.n[(i, c)])).collect();
        rows.push(coeffs.clone());
        b.push(hi[i] - pd[i]);
        rows.push(coeffs.iter().map(|&(c, v)| (c, -v)).collect());
        b.push(pd[i] - lo[i]);
    }
    (rows, b)
}

/// Whether some `u` in `[lo, hi]` satisfies `E u + Λ d = 0` (a small LP on the free coordinates).
pub fn balance_is_feasible(balance: &JunctionBalance, d: &[f64], lo: &[f64], hi: &[f64]) -> bool {
    let pd = balance.p.mul_vec(d);
    let scale = 1.0 + linalg::norm_inf(d);
    if balance.residual(&pd, d) > 1e-9 * scale {
        return false; // dependent junction rows that contradict each other
    }
    let nv = balance.n_free();
    if nv == 0 {
        return (0..pd.len())
            .all(|i| pd[i] >= lo[i] - 1e-9 * scale && pd[i] <= hi[i] + 1e-9 * scale);
    }
    let (rows, b) = balance_box_rows(balance, d, lo, hi);
    solve_small(&[], &vec![0.0; nv], &rows, &b)
        .status
        .is_solved()
}

/// The input closest to `target` (Euclidean) that meets the junction balance for `d` and the
/// bounds; `None` when there is none.
pub fn project_input(
    balance: &JunctionBalance,
    d: &[f64],
    target: &[f64],
    lo: &[f64],
    hi: &[f64],
) -> Option<Vec<f64>> {
    let pd = balance.p.mul_vec(d);
    let nv = balance.n_free();
    if nv == 0 {
        return balance_is_feasible(balance, d, lo, hi).then_some(pd);
    }
    // ‖P d + N v − t‖² = ‖v − Nᵀ(t − P d)‖² + const, as N is orthonormal.
    let diff: Vec<f64> = target.iter().zip(&pd).map(|(t, p)| t - p).collect();
    let centre = balance.n.tmul_vec(&diff);
    let q: Vec<f64> = centre.iter().map(|c| -c).collect();
    let (rows, b) = balance_box_rows(balance, d, lo, hi);
    let out = solve_small(&vec![1.0; nv], &q, &rows, &b);
    if !out.status.is_solved() {
        return None;
    }
    // Not clipped: clipping would break the balance; the interior point meets the bounds to
    // its tolerance.
    Some(balance.input(d, &out.x))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_of_a_dense_matrix_give_its_products_to_the_bit() {
        // A lower-triangular pattern with holes, as the condensed OCP's `Gh` and `Gu` have.
        let (rows, cols) = (9, 7);
        let mut m = Mat::zeros(rows, cols);
        for i in 0..rows {
            for j in 0..cols.min(i + 1) {
                if (i + 2 * j) % 3 != 0 {
                    m[(i, j)] = ((i * 5 + j * 11) as f64 * 0.61).sin();
                }
            }
        }
        let sparse = RowMajor::of_dense(&m);
        assert_eq!(sparse.n_rows(), rows);
        let x: Vec<f64> = (0..cols).map(|k| (k as f64 * 1.3).cos()).collect();
        let y: Vec<f64> = (0..rows).map(|k| (k as f64 * 0.7).sin() - 0.2).collect();
        assert_eq!(sparse.mul(&x), m.mul_vec(&x));
        let mut t = vec![0.0; cols];
        sparse.tmul_add(&y, &mut t);
        assert_eq!(t, m.tmul_vec(&y));
        for i in 0..rows {
            let (c, v) = sparse.row(i);
            assert!(c.iter().zip(v).all(|(&c, &v)| v != 0.0 && m[(i, c)] == v));
            assert_eq!(c.len(), m.row(i).iter().filter(|v| **v != 0.0).count());
        }
    }
}
