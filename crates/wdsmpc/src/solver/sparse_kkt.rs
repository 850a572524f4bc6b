//! A sparse symmetric KKT system over every row of a QP structure, factored by the supernodal
//! `LDLᵀ` of [`super::ldl`].
//!
//! ```text
//! [ P    Aᵀ_C ] [ x ]   [ r_x ]
//! [ A_C  −D   ] [ y ] = [ r_y ]      (one column per row of A, coupled or not)
//! ```
//!
//! A row in the coupled set `C` has its coefficients and `−D_r` on its diagonal; a row outside
//! it has zero coefficients and its own diagonal only (`−1` makes its multiplier equal to
//! `−r_y`). The pattern holds every row either way, so the AMD ordering and the symbolic
//! analysis are done once per structure and each new `C` or `D` is a numeric refactorisation.
//!
//! The factorisation adds a static regularisation (`+δ` on `P`'s diagonal, `−δ` on the coupled
//! rows) so that it never meets a zero pivot; iterative refinement against the exact system
//! removes it. The working-set QP ([`super::working_set`]) couples its working set with
//! `D = 0`; the interior-point method ([`super::interior_point`]) couples every row, with
//! `D = 0` on the equalities and `D = s/z` on the inequalities.

use std::sync::Arc;

use super::ldl::{PivotRegularisation, SupernodalLdl};
use super::ordering::{Ordering, StagedOrdering};
use super::qp::{Constraints, RowMajor};
use super::working_set::upper_symmetric_mul_into;
use crate::linalg;

/// The static regularisation of the factorisation, removed by iterative refinement.
const REGULARISATION: f64 = 1e-9;

/// The dynamic regularisation: a pivot whose signed value falls below `eps` is replaced by
/// `delta` with its sign (and the factorisation counts it: [`SparseKkt::inertia_is_right`]).
const PIVOTS: PivotRegularisation = PivotRegularisation {
    eps: 1e-14,
    delta: 1e-9,
};

/// The system could not be factored (a zero pivot, or a pattern the analysis refuses).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FactorisationFailed;

impl std::fmt::Display for FactorisationFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the sparse KKT factorisation failed")
    }
}

/// Iterative refinement of each solve against the unregularised system: at most `max_steps`
/// steps, until the residual is below `tolerance` times the right-hand side's norm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refinement {
    pub tolerance: f64,
    pub max_steps: usize,
}

/// How one row enters the system.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowTerm {
    /// Whether the row's coefficients are in the system.
    pub coupled: bool,
    /// The entry on its diagonal is `−diagonal`.
    pub diagonal: f64,
}

/// The KKT system of `P` (upper triangle on a fixed CSC pattern) and the rows of `A`.
pub struct SparseKkt {
    n: usize,
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    /// The rows of `A` (shared with the problem where it keeps them row by row).
    a_rows: Arc<RowMajor>,
    /// `P`'s values of the current factorisation (the refinement's target).
    p_values: Vec<f64>,
    /// How each row entered the current factorisation.
    terms: Vec<RowTerm>,
    /// KKT values (upper triangle CSC over `n + m`), rewritten at every factorisation.
    values: Vec<f64>,
    /// Slot in `values` of each entry of `P`'s pattern.
    p_slots: Vec<usize>,
    /// Slot of each variable's diagonal entry (added to the pattern where `P` has none).
    p_diagonal_slots: Vec<usize>,
    /// First slot of row `r`'s column (its coefficients, then its diagonal).
    row_start: Vec<usize>,
    /// The KKT pattern (upper triangle, CSC), analysed at the first factorisation.
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    factor: Option<SupernodalLdl>,
    refinement: Refinement,
    /// The stages of the variables and the shared choice of ordering, where the system is over
    /// a horizon ([`Self::over_stages`]).
    staged: Option<StagedOrdering>,
    /// The refinement's residual and `P x`, kept from solve to solve.
    residual: Vec<f64>,
    px: Vec<f64>,
}

impl SparseKkt {
    /// The system for `P` on the upper-triangle pattern `(p_colptr, p_rowval)` and the rows `a`,
    /// each solve refined as `refinement` says.
    pub fn new(
        p_colptr: Vec<usize>,
        p_rowval: Vec<usize>,
        a: &Constraints,
        refinement: Refinement,
    ) -> Self {
        Self::with_rows(p_colptr, p_rowval, Arc::new(a.rows()), a.a.n, refinement)
    }

    /// [`Self::new`] with the rows of `A` given row by row (over `n` variables), shared rather
    /// than copied.
    pub fn with_rows(
        p_colptr: Vec<usize>,
        p_rowval: Vec<usize>,
        a_rows: Arc<RowMajor>,
        n: usize,
        refinement: Refinement,
    ) -> Self {
        let m = a_rows.n_rows();
        // The pattern: P's columns (with a diagonal entry each), then one column per row.
        let (mut colptr, mut rowval) = (vec![0], Vec::new());
        let mut p_slots = vec![0; p_rowval.len()];
        let mut p_diagonal_slots = vec![0; n];
        for c in 0..n {
            let mut has_diagonal = false;
            for k in p_colptr[c]..p_colptr[c + 1] {
                p_slots[k] = rowval.len();
                if p_rowval[k] == c {
                    has_diagonal = true;
                    p_diagonal_slots[c] = rowval.len();
                }
                rowval.push(p_rowval[k]);
            }
            if !has_diagonal {
                p_diagonal_slots[c] = rowval.len();
                rowval.push(c);
            }
            colptr.push(rowval.len());
        }
        let mut row_start = Vec::with_capacity(m);
        for r in 0..m {
            row_start.push(rowval.len());
            rowval.extend_from_slice(a_rows.row(r).0);
            rowval.push(n + r);
            colptr.push(rowval.len());
        }
        let nnz = rowval.len();
        let n_p = p_rowval.len();
        SparseKkt {
            n,
            p_colptr,
            p_rowval,
            a_rows,
            p_values: vec![0.0; n_p],
            terms: vec![
                RowTerm {
                    coupled: false,
                    diagonal: 1.0
                };
                m
            ],
            values: vec![0.0; nnz],
            p_slots,
            p_diagonal_slots,
            row_start,
            colptr,
            rowval,
            factor: None,
            refinement,
            staged: None,
            residual: Vec::new(),
            px: Vec::new(),
        }
    }

    /// The same system over a horizon, its variables at the stages of `staged`, each row at
    /// the latest stage of its variables: the analysis then also tries the windowed orderings
    /// of [`super::ordering`] and keeps the cheapest, or takes the ordering another system
    /// sharing `staged` (of the same pattern) chose.
    pub fn over_stages(mut self, staged: StagedOrdering) -> Self {
        assert_eq!(
            staged.variable_stages().len(),
            self.n,
            "one stage per variable"
        );
        self.staged = Some(staged);
        self.factor = None;
        self
    }

    /// The stage of each column of the KKT matrix: the variables', then each row at the latest
    /// of its variables'.
    fn column_stages(&self, variable_stages: &[usize]) -> Vec<usize> {
        let mut stages = variable_stages.to_vec();
        stages.extend((0..self.a_rows.n_rows()).map(|r| {
            let columns = self.a_rows.row(r).0;
            columns
                .iter()
                .map(|&c| variable_stages[c])
                .max()
                .unwrap_or(0)
        }));
        stages
    }

    /// The ordering the analysis chose (`None` before the first factorisation).
    pub fn ordering(&self) -> Option<Ordering> {
        self.factor.as_ref().map(SupernodalLdl::ordering)
    }

    /// The operation count of one factorisation in that ordering (`Σ count_j²`, 0 before the
    /// first).
    pub fn operations(&self) -> f64 {
        self.factor.as_ref().map_or(0.0, SupernodalLdl::operations)
    }

    pub fn n_rows(&self) -> usize {
        self.a_rows.n_rows()
    }

    /// Factors the system of `p_values` with row `r` entering as `term(r)`; `Err` when the
    /// factorisation fails.
    pub fn factor(
        &mut self,
        p_values: &[f64],
        term: impl Fn(usize) -> RowTerm,
    ) -> Result<(), FactorisationFailed> {
        self.p_values.copy_from_slice(p_values);
        self.values.iter_mut().for_each(|v| *v = 0.0);
        for (k, &slot) in self.p_slots.iter().enumerate() {
            self.values[slot] = p_values[k];
        }
        for &slot in &self.p_diagonal_slots {
            self.values[slot] += REGULARISATION;
        }
        for r in 0..self.a_rows.n_rows() {
            let t = term(r);
            self.terms[r] = t;
            let start = self.row_start[r];
            let coefficients = self.a_rows.row(r).1;
            let diagonal = start + coefficients.len();
            if t.coupled {
                self.values[start..diagonal].copy_from_slice(coefficients);
                self.values[diagonal] = -t.diagonal - REGULARISATION;
            } else {
                self.values[diagonal] = -t.diagonal;
            }
        }
        self.factor_current()
    }

    /// Solves the last factored system for `rhs` (`n + m`), refined against the exact system;
    /// `None` when the solution is not finite.
    pub fn solve(&mut self, rhs: &[f64]) -> Option<Vec<f64>> {
        let mut sol = Vec::new();
        self.solve_into(rhs, &mut sol).then_some(sol)
    }

    /// [`Self::solve`] into `sol` (its storage kept); `false` when there is no factorisation
    /// or the solution is not finite.
    pub fn solve_into(&mut self, rhs: &[f64], sol: &mut Vec<f64>) -> bool {
        let Some(factor) = self.factor.as_mut().filter(|f| f.is_factored()) else {
            return false;
        };
        sol.clear();
        sol.extend_from_slice(rhs);
        factor.solve(sol);
        let rhs_norm = linalg::norm_inf(rhs).max(1.0);
        let (mut residual, mut px) = (
            std::mem::take(&mut self.residual),
            std::mem::take(&mut self.px),
        );
        for _ in 0..self.refinement.max_steps {
            let p = (&self.p_colptr[..], &self.p_rowval[..], &self.p_values[..]);
            kkt_residual_into(
                p,
                &self.a_rows,
                &self.terms,
                rhs,
                sol,
                &mut residual,
                &mut px,
            );
            if linalg::norm_inf(&residual) <= self.refinement.tolerance * rhs_norm {
                break;
            }
            let factor = self.factor.as_mut().expect("factored above");
            factor.solve(&mut residual);
            sol.iter_mut().zip(&residual).for_each(|(s, d)| *s += d);
        }
        (self.residual, self.px) = (residual, px);
        linalg::all_finite(sol)
    }

    /// Whether the last factorisation met every pivot with the sign it was given (no pivot
    /// replaced by the regularisation): then the system has the inertia of those signs.
    pub fn inertia_is_right(&self) -> bool {
        self.factor
            .as_ref()
            .is_some_and(|f| f.is_factored() && f.regularised() == 0)
    }

    /// Numeric factorisation of the current values; the symbolic one at the first call.
    fn factor_current(&mut self) -> Result<(), FactorisationFailed> {
        if self.factor.is_none() {
            let mut signs = vec![1_i8; self.n];
            signs.extend(std::iter::repeat_n(-1_i8, self.a_rows.n_rows()));
            let analysis = match &self.staged {
                Some(staged) => {
                    let stages = || self.column_stages(staged.variable_stages());
                    let (ordering, perm) = staged.of(&self.colptr, &self.rowval, stages)?;
                    let (colptr, rowval) = (&self.colptr, &self.rowval);
                    SupernodalLdl::with_ordering(colptr, rowval, &signs, PIVOTS, ordering, perm)?
                }
                None => SupernodalLdl::new(&self.colptr, &self.rowval, &signs, PIVOTS)?,
            };
            self.factor = Some(analysis);
        }
        self.factor
            .as_mut()
            .expect("analysed above")
            .factor(&self.values)
    }
}

/// `rhs − K [x; y]` for the system `K = [P Aᵀ_C; A_C −D]` of `p = (colptr, rowval, values)`
/// (upper triangle), the rows `a_rows` and how each row enters (`terms`), without any
/// regularisation: the target of iterative refinement.
pub fn kkt_residual(
    p: (&[usize], &[usize], &[f64]),
    a_rows: &RowMajor,
    terms: &[RowTerm],
    rhs: &[f64],
    sol: &[f64],
) -> Vec<f64> {
    let (mut out, mut px) = (Vec::new(), Vec::new());
    kkt_residual_into(p, a_rows, terms, rhs, sol, &mut out, &mut px);
    out
}

/// [`kkt_residual`] into `out`, with `P x` in `px` (the storage of both kept).
fn kkt_residual_into(
    p: (&[usize], &[usize], &[f64]),
    a_rows: &RowMajor,
    terms: &[RowTerm],
    rhs: &[f64],
    sol: &[f64],
    out: &mut Vec<f64>,
    px: &mut Vec<f64>,
) {
    let n = p.0.len() - 1;
    let (x, y) = sol.split_at(n);
    out.clear();
    out.extend_from_slice(rhs);
    upper_symmetric_mul_into(p.0, p.1, p.2, x, px);
    out[..n]
        .iter_mut()
        .zip(px.iter())
        .for_each(|(o, v)| *o -= v);
    let rows = terms.iter().zip(y).zip(a_rows.start.windows(2));
    for (r, ((t, &y_r), range)) in rows.enumerate() {
        if t.coupled {
            let range = range[0]..range[1];
            let mut ax = 0.0;
            for (&c, v) in a_rows.col[range.clone()].iter().zip(&a_rows.val[range]) {
                out[c] -= v * y_r;
                ax += v * x[c];
            }
            out[n + r] -= ax;
        }
        out[n + r] += t.diagonal * y_r;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `P = [[2, 1], [1, 3]]`, rows `x₀ + x₁` (coupled, `D = 0.5`) and `x₀` (not coupled).
    /// The system `[P Aᵀ; A −D]` with `A = [1 1]` and the second row `−1 · y₂ = r₂`, against a
    /// direct solve by hand.
    #[test]
    fn solves_a_small_system_exactly() {
        let rows = vec![vec![(0, 1.0), (1, 1.0)], vec![(0, 1.0)]];
        let a = Constraints::from_rows(2, &rows);
        // Upper triangle of P: column 0 (row 0), column 1 (rows 0, 1).
        let refinement = Refinement {
            tolerance: 1e-15,
            max_steps: 4,
        };
        let mut kkt = SparseKkt::new(vec![0, 1, 3], vec![0, 0, 1], &a, refinement);
        let term = |r: usize| RowTerm {
            coupled: r == 0,
            diagonal: if r == 0 { 0.5 } else { 1.0 },
        };
        kkt.factor(&[2.0, 1.0, 3.0], term).expect("factors");
        let rhs = [1.0, 2.0, 3.0, 4.0];
        let sol = kkt.solve(&rhs).expect("solves");
        // By hand: 2x₀ + x₁ + y = 1, x₀ + 3x₁ + y = 2, x₀ + x₁ − 0.5y = 3, −y₂ = 4.
        // Subtracting the first two: x₀ − 2x₁ = −1 → x₀ = 2x₁ − 1; then y = 3 − 5x₁ from the
        // first and 3x₁ − 1 − 0.5(3 − 5x₁) = 3 gives 5.5x₁ = 5.5, x₁ = 1, x₀ = 1, y = −2.
        let want = [1.0, 1.0, -2.0, -4.0];
        for (got, want) in sol.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{sol:?}");
        }
        // A refactorisation with other values reuses the pattern.
        kkt.factor(&[2.0, 1.0, 3.0], |_| RowTerm {
            coupled: false,
            diagonal: 1.0,
        })
        .expect("refactors");
        let sol = kkt.solve(&rhs).expect("solves");
        // Uncoupled rows: P x = [1, 2] → x = (0.2, 0.6), y = −[3, 4].
        let want = [0.2, 0.6, -3.0, -4.0];
        for (got, want) in sol.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{sol:?}");
        }
    }
}
