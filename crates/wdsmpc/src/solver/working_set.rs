//! A sparse QP solved on a guessed working set, for the stage-wise OCP.
//!
//! Once an SQP solve settles, its consecutive QPs share their active rows and only the values
//! move. [`WorkingSetQp`] takes the rows that were active in the last QP as a guess `W` and
//! solves the equality-constrained QP on them,
//!
//! ```text
//! [ P   A_Wᵀ ] [ x   ]   [ −q  ]
//! [ A_W  0   ] [ y_W ] = [ b_W ]      (equality rows always in W; y = 0 off W),
//! ```
//!
//! with one sparse LDLᵀ factorisation (Clarabel's QDLDL). The KKT matrix holds every row of the
//! structure, so its ordering and symbolic analysis are done once: a row outside `W` keeps its
//! place with zero coefficients and `−1` on the diagonal, which makes its multiplier zero. The
//! guess is then corrected by the primal–dual active-set rule (rows the solution violates join
//! `W`, rows with a negative multiplier leave) for a few rounds. A solution is returned only
//! when it meets the QP's KKT conditions to the tolerance, so for a convex QP it is the optimum;
//! otherwise the caller solves the QP with its interior-point backend and hands that solution
//! back as the next guess ([`WorkingSetQp::remember`]).

use clarabel::algebra::CscMatrix;
use clarabel::qdldl::{QDLDLFactorisation, QDLDLSettingsBuilder};

use super::qp::{Constraints, QpOutcome, QpStatus};
use crate::linalg;

/// Rounds of the active-set rule tried before the QP goes to the interior-point backend; each
/// costs one factorisation, about one interior-point iteration.
const MAX_ROUNDS: usize = 12;

/// Rounds before this one change every offending row; from it on, only the worst one changes.
const FULL_ROUNDS: usize = 3;

/// Rows that may join or leave `W` in one round; more, and the guess is given up at once: the
/// rule then tends to make the system singular (rows that cannot all hold together) or to wander.
const MAX_CHANGES: usize = 40;

/// The static regularisation of the factorisation (`+δ` on `P`, `−δ` on the rows), removed by
/// iterative refinement against the unregularised system.
const REGULARISATION: f64 = 1e-9;

/// Refinement steps at most, per round.
const REFINEMENT_STEPS: usize = 4;

/// What the working-set solves did, summed since construction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkingSetStats {
    /// QPs attempted on a guess.
    pub attempted: usize,
    /// Of those, solved here.
    pub solved: usize,
    /// Factorisations, over all attempts.
    pub rounds: usize,
}

impl std::ops::Add for WorkingSetStats {
    type Output = WorkingSetStats;
    fn add(self, o: WorkingSetStats) -> WorkingSetStats {
        WorkingSetStats {
            attempted: self.attempted + o.attempted,
            solved: self.solved + o.solved,
            rounds: self.rounds + o.rounds,
        }
    }
}

impl std::iter::Sum for WorkingSetStats {
    fn sum<I: Iterator<Item = WorkingSetStats>>(iter: I) -> WorkingSetStats {
        iter.fold(WorkingSetStats::default(), |a, b| a + b)
    }
}

/// The working-set solver of one QP structure: `min ½ xᵀPx + qᵀx` s.t. the first `n_eq` rows
/// of `A x = b`, the rest `A x ≤ b`, with `P` given by its upper triangle on a fixed pattern.
pub struct WorkingSetQp {
    n: usize,
    n_eq: usize,
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    a: Constraints,
    /// The rows of `A` as `(column, value)` lists, in the order of the KKT column of each row.
    a_rows: Vec<Vec<(usize, f64)>>,
    /// KKT values (upper triangle CSC over `n + m`), rebuilt at every round.
    kkt_values: Vec<f64>,
    /// Slot in `kkt_values` of each entry of `P`'s pattern.
    p_slots: Vec<usize>,
    /// Slot of each variable's diagonal entry (added to the pattern where `P` has none).
    p_diagonal_slots: Vec<usize>,
    /// First slot of row `r`'s column (its coefficients, then its diagonal).
    row_start: Vec<usize>,
    /// The KKT pattern, until the first factorisation takes it.
    kkt: Option<CscMatrix<f64>>,
    /// `0, 1, …` over the KKT values: every value is rewritten at each refactorisation.
    all_slots: Vec<usize>,
    factor: Option<QDLDLFactorisation<f64>>,
    /// The guess: which inequality rows are in `W` (equality rows always are).
    working: Vec<bool>,
    has_guess: bool,
    tolerance: f64,
    stats: WorkingSetStats,
}

impl WorkingSetQp {
    /// The solver for `P` on the upper-triangle pattern `(p_colptr, p_rowval)` and the rows
    /// `a` (`n_eq` equalities first); `tolerance` is the KKT tolerance a solution must meet.
    pub fn new(
        p_colptr: Vec<usize>,
        p_rowval: Vec<usize>,
        a: Constraints,
        n_eq: usize,
        tolerance: f64,
    ) -> Self {
        let (n, m) = (a.a.n, a.a.m);
        let mut a_rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); m];
        for c in 0..n {
            for k in a.a.colptr[c]..a.a.colptr[c + 1] {
                a_rows[a.a.rowval[k]].push((c, a.a.nzval[k]));
            }
        }
        // The KKT pattern: P's columns (with a diagonal entry each), then one column per row.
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
        for (r, row) in a_rows.iter().enumerate() {
            row_start.push(rowval.len());
            rowval.extend(row.iter().map(|&(c, _)| c));
            rowval.push(n + r);
            colptr.push(rowval.len());
        }
        let nnz = rowval.len();
        let kkt = CscMatrix::new(n + m, n + m, colptr, rowval, vec![0.0; nnz]);
        WorkingSetQp {
            n,
            n_eq,
            p_colptr,
            p_rowval,
            a,
            a_rows,
            kkt_values: vec![0.0; nnz],
            p_slots,
            p_diagonal_slots,
            row_start,
            kkt: Some(kkt),
            all_slots: (0..nnz).collect(),
            factor: None,
            working: vec![false; m],
            has_guess: false,
            tolerance,
            stats: WorkingSetStats::default(),
        }
    }

    pub fn stats(&self) -> WorkingSetStats {
        self.stats
    }

    /// Takes the active rows of a solution `out` of the QP with right-hand side `b`, found
    /// elsewhere, as the next guess.
    pub fn remember(&mut self, out: &QpOutcome, b: &[f64]) {
        if !out.status.is_solved() || out.y.len() != self.working.len() {
            self.has_guess = false;
            return;
        }
        // An interior-point solution has y_r (b − A x)_r ≈ μ small on every row: a row is
        // taken as active where its multiplier exceeds its slack.
        let r = self.a.residuals(&out.x, b);
        for (i, w) in self.working.iter_mut().enumerate().skip(self.n_eq) {
            *w = out.y[i] > -r[i];
        }
        self.has_guess = true;
    }

    /// Drops the guess: the next QP goes to the interior-point backend.
    pub fn forget(&mut self) {
        self.has_guess = false;
    }

    /// Solves the QP from the current guess; `None` when there is no guess or the rounds did
    /// not reach a KKT point (the guess is then dropped). The outcome holds all of `x` and one
    /// multiplier per row, as [`super::qp::ClarabelQp::solve_sparse`] returns them.
    pub fn solve(&mut self, p_values: &[f64], q: &[f64], b: &[f64]) -> Option<QpOutcome> {
        if !self.has_guess {
            return None;
        }
        self.stats.attempted += 1;
        let scale_q = 1.0 + linalg::norm_inf(q);
        let scale_b = 1.0 + linalg::norm_inf(b);
        for round in 1..=MAX_ROUNDS {
            self.stats.rounds += 1;
            let Some((x, y)) = self.solve_equality_qp(p_values, q, b) else {
                break; // the factorisation failed
            };
            // The active-set rule: violated rows join, rows pulling the wrong way leave; from
            // round FULL_ROUNDS on only the worst of them, as the full rule can cycle.
            let r = self.a.residuals(&x, b);
            let worst_eq = r[..self.n_eq].iter().fold(0.0, |m: f64, v| m.max(v.abs()));
            let wrong = |i: usize| -> f64 {
                if self.working[i] {
                    -y[i] / scale_q
                } else {
                    r[i] / scale_b
                }
            };
            let offending: Vec<usize> = (self.n_eq..r.len())
                .filter(|&i| wrong(i) > self.tolerance)
                .collect();
            let changed = offending.len();
            if round < FULL_ROUNDS {
                offending
                    .iter()
                    .for_each(|&i| self.working[i] = !self.working[i]);
            } else if let Some(&i) = offending
                .iter()
                .max_by(|&&i, &&j| wrong(i).total_cmp(&wrong(j)))
            {
                self.working[i] = !self.working[i];
            }
            if worst_eq > self.tolerance * scale_b || changed > MAX_CHANGES {
                // The equality rows are not met (the guess made the system singular), or the
                // guess is too far off for the rule to settle in a few rounds.
                break;
            }
            if changed == 0 {
                let stationarity = self.stationarity(p_values, q, &x, &y);
                if stationarity > self.tolerance * scale_q {
                    break;
                }
                self.stats.solved += 1;
                return Some(QpOutcome {
                    status: QpStatus::Solved,
                    x,
                    y,
                    iterations: round as u32,
                    rescued: false,
                });
            }
        }
        self.has_guess = false;
        None
    }

    /// `‖P x + q + Aᵀ y‖∞`.
    fn stationarity(&self, p_values: &[f64], q: &[f64], x: &[f64], y: &[f64]) -> f64 {
        let mut g = upper_symmetric_mul(&self.p_colptr, &self.p_rowval, p_values, x);
        let aty = self.a.tmul(y);
        g.iter_mut()
            .zip(q.iter().zip(&aty))
            .map(|(g, (q, a))| (*g + q + a).abs())
            .fold(0.0, f64::max)
    }

    /// Factors the KKT matrix of the current `W` and solves it with iterative refinement;
    /// `None` when the factorisation fails.
    fn solve_equality_qp(
        &mut self,
        p_values: &[f64],
        q: &[f64],
        b: &[f64],
    ) -> Option<(Vec<f64>, Vec<f64>)> {
        let (n, m) = (self.n, self.a_rows.len());
        // Values: P + δI, then per row its coefficients and −δ (in W) or zeros and −1 (not).
        self.kkt_values.iter_mut().for_each(|v| *v = 0.0);
        for (k, &slot) in self.p_slots.iter().enumerate() {
            self.kkt_values[slot] = p_values[k];
        }
        for &slot in &self.p_diagonal_slots {
            self.kkt_values[slot] += REGULARISATION;
        }
        for r in 0..m {
            let start = self.row_start[r];
            let row = &self.a_rows[r];
            if self.in_working_set(r) {
                for (k, &(_, v)) in row.iter().enumerate() {
                    self.kkt_values[start + k] = v;
                }
                self.kkt_values[start + row.len()] = -REGULARISATION;
            } else {
                self.kkt_values[start + row.len()] = -1.0;
            }
        }
        self.factor_current().ok()?;
        // Right-hand side [−q; b_W; 0].
        let mut rhs: Vec<f64> = q.iter().map(|v| -v).collect();
        rhs.extend((0..m).map(|r| if self.in_working_set(r) { b[r] } else { 0.0 }));
        let mut sol = rhs.clone();
        self.factor
            .as_mut()
            .expect("factored above")
            .solve(&mut sol);
        let rhs_norm = linalg::norm_inf(&rhs).max(1.0);
        for _ in 0..REFINEMENT_STEPS {
            let mut residual = self.unregularised_residual(p_values, &rhs, &sol);
            if linalg::norm_inf(&residual) <= 1e-15 * rhs_norm {
                break;
            }
            let factor = self.factor.as_mut().expect("factored above");
            factor.solve(&mut residual);
            sol.iter_mut().zip(&residual).for_each(|(s, d)| *s += d);
        }
        if !sol.iter().all(|v| v.is_finite()) {
            return None;
        }
        let y = sol.split_off(n);
        Some((sol, y))
    }

    fn in_working_set(&self, r: usize) -> bool {
        r < self.n_eq || self.working[r]
    }

    /// `rhs − K₀ [x; y]` with `K₀` the KKT matrix of `W` without the regularisation.
    fn unregularised_residual(&self, p_values: &[f64], rhs: &[f64], sol: &[f64]) -> Vec<f64> {
        let n = self.n;
        let (x, y) = sol.split_at(n);
        let mut out = rhs.to_vec();
        let px = upper_symmetric_mul(&self.p_colptr, &self.p_rowval, p_values, x);
        out[..n].iter_mut().zip(&px).for_each(|(o, v)| *o -= v);
        for (r, row) in self.a_rows.iter().enumerate() {
            if self.in_working_set(r) {
                let mut ax = 0.0;
                for &(c, v) in row {
                    out[c] -= v * y[r];
                    ax += v * x[c];
                }
                out[n + r] -= ax;
            } else {
                out[n + r] += y[r];
            }
        }
        out
    }

    /// Numeric factorisation of the current values; the symbolic one at the first call.
    fn factor_current(&mut self) -> Result<(), ()> {
        if let Some(factor) = self.factor.as_mut() {
            factor.update_values(&self.all_slots, &self.kkt_values);
            return factor.refactor().map_err(|_| ());
        }
        let mut kkt = self.kkt.take().ok_or(())?;
        kkt.nzval.copy_from_slice(&self.kkt_values);
        let m = self.a_rows.len();
        let mut signs = vec![1_i8; self.n];
        signs.extend(std::iter::repeat_n(-1_i8, m));
        let settings = QDLDLSettingsBuilder::default()
            .Dsigns(signs)
            .regularize_eps(1e-14)
            .regularize_delta(1e-9)
            .build()
            .map_err(|_| ())?;
        match QDLDLFactorisation::new(&kkt, Some(settings)) {
            Ok(factor) => {
                self.factor = Some(factor);
                Ok(())
            }
            Err(_) => {
                self.kkt = Some(kkt);
                Err(())
            }
        }
    }
}

/// `P x` for a symmetric `P` given by its upper triangle in CSC form.
pub fn upper_symmetric_mul(
    colptr: &[usize],
    rowval: &[usize],
    values: &[f64],
    x: &[f64],
) -> Vec<f64> {
    let mut out = vec![0.0; x.len()];
    for c in 0..colptr.len() - 1 {
        for k in colptr[c]..colptr[c + 1] {
            let (r, v) = (rowval[k], values[k]);
            out[r] += v * x[c];
            if r != c {
                out[c] += v * x[r];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `min ½(x₁² + x₂²) − x₁ − x₂` s.t. `x₁ + x₂ = 1`, `x₁ ≤ 0.2`, `−x₂ ≤ 0`. By hand:
    /// `x = (0.2, 0.8)`; stationarity `x₁ − 1 + λ + μ = 0`, `x₂ − 1 + λ = 0` gives the equality's
    /// `λ = 0.2` and the bound's `μ = 0.6`; `x₂ ≥ 0` is inactive.
    fn hand_qp() -> (WorkingSetQp, Vec<f64>, Vec<f64>, Vec<f64>) {
        let rows = vec![vec![(0, 1.0), (1, 1.0)], vec![(0, 1.0)], vec![(1, -1.0)]];
        let a = Constraints::from_rows(2, &rows);
        // Upper triangle of P = I: columns 0 and 1, one diagonal entry each.
        let qp = WorkingSetQp::new(vec![0, 1, 2], vec![0, 1], a, 1, 1e-9);
        (qp, vec![1.0, 1.0], vec![-1.0, -1.0], vec![1.0, 0.2, 0.0])
    }

    fn outcome(x: Vec<f64>, y: Vec<f64>) -> QpOutcome {
        QpOutcome {
            status: QpStatus::Solved,
            x,
            y,
            iterations: 0,
            rescued: false,
        }
    }

    #[test]
    fn no_guess_means_no_attempt() {
        let (mut qp, p, q, b) = hand_qp();
        assert!(qp.solve(&p, &q, &b).is_none());
        assert_eq!(qp.stats().attempted, 0);
    }

    #[test]
    fn an_empty_guess_is_corrected_to_the_hand_solution() {
        let (mut qp, p, q, b) = hand_qp();
        // Last time the bound was x₁ ≤ 0.7 and inactive at x = (0.5, 0.5): the first round
        // finds that point again, which violates x₁ ≤ 0.2; the second round has the row in W
        // and meets every condition.
        qp.remember(
            &outcome(vec![0.5, 0.5], vec![0.5, 0.0, 0.0]),
            &[1.0, 0.7, 0.0],
        );
        let out = qp.solve(&p, &q, &b).expect("solved on the corrected guess");
        assert_eq!(out.iterations, 2);
        for (got, want) in out.x.iter().zip([0.2, 0.8]) {
            assert!((got - want).abs() < 1e-12, "x {:?}", out.x);
        }
        for (got, want) in out.y.iter().zip([0.2, 0.6, 0.0]) {
            assert!((got - want).abs() < 1e-12, "y {:?}", out.y);
        }
        assert_eq!(
            qp.stats(),
            WorkingSetStats {
                attempted: 1,
                solved: 1,
                rounds: 2
            }
        );
        // The final working set is kept: the same QP again takes one round.
        assert_eq!(qp.solve(&p, &q, &b).map(|o| o.iterations), Some(1));
    }

    #[test]
    fn a_row_with_a_negative_multiplier_leaves_the_working_set() {
        let (mut qp, p, q, mut b) = hand_qp();
        qp.remember(&outcome(vec![0.2, 0.8], vec![0.2, 0.6, 0.0]), &b);
        // With x₁ ≤ 0.7 the bound holds x₁ above its optimum 0.5: its multiplier comes out
        // negative (−0.4), it leaves, and the solution is the unconstrained (0.5, 0.5).
        b[1] = 0.7;
        let out = qp.solve(&p, &q, &b).expect("solved");
        assert_eq!(out.iterations, 2);
        assert!((out.x[0] - 0.5).abs() < 1e-12 && (out.x[1] - 0.5).abs() < 1e-12);
        assert!(out.y[1] == 0.0 && (out.y[0] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn an_infeasible_qp_is_not_claimed_solved() {
        let (mut qp, p, q, mut b) = hand_qp();
        qp.remember(&outcome(vec![0.2, 0.8], vec![0.2, 0.6, 0.0]), &b);
        // x₁ ≤ −1 and x₂ ≥ 3 with x₁ + x₂ = 1 cannot all hold.
        b[1] = -1.0;
        b[2] = -3.0;
        assert!(qp.solve(&p, &q, &b).is_none());
        // The guess is dropped after a failure.
        assert!(qp.solve(&p, &q, &b).is_none());
        assert_eq!(qp.stats().attempted, 1);
    }
}
