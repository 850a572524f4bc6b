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
//! with one sparse LDLᵀ factorisation ([`super::ldl`]). The KKT matrix holds every row of the
//! structure, so its ordering and symbolic analysis are done once: a row outside `W` keeps its
//! place with zero coefficients and `−1` on the diagonal, which makes its multiplier zero. The
//! guess is then corrected by the primal–dual active-set rule (rows the solution violates join
//! `W`, rows with a negative multiplier leave) for a few rounds. A solution is returned only
//! when it meets the QP's KKT conditions to the tolerance, so for a convex QP it is the optimum;
//! otherwise the caller solves the QP with its interior-point backend and hands that solution
//! back as the next guess ([`WorkingSetQp::remember`]).

use super::ordering::StagedOrdering;
use super::qp::{Constraints, QpOutcome, QpStatus};
use super::sparse_kkt::{Refinement, RowTerm, SparseKkt};
use crate::linalg;

/// Rounds of the active-set rule tried before the QP goes to the interior-point backend; each
/// costs one factorisation, about one interior-point iteration.
const MAX_ROUNDS: usize = 12;

/// Rounds before this one change every offending row; from it on, only the worst one changes.
const FULL_ROUNDS: usize = 3;

/// Rows that may join or leave `W` in one round; more, and the guess is given up at once: the
/// rule then tends to make the system singular (rows that cannot all hold together) or to wander.
const MAX_CHANGES: usize = 40;

/// The working set's solution is final: each solve is refined to rounding.
const REFINEMENT: Refinement = Refinement {
    tolerance: 1e-15,
    max_steps: 4,
};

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
    /// The KKT system over every row; the working set is its coupled set.
    kkt: SparseKkt,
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
        let kkt = SparseKkt::new(p_colptr.clone(), p_rowval.clone(), &a, REFINEMENT);
        WorkingSetQp {
            n,
            n_eq,
            p_colptr,
            p_rowval,
            a,
            kkt,
            working: vec![false; m],
            has_guess: false,
            tolerance,
            stats: WorkingSetStats::default(),
        }
    }

    /// The same solver for a QP over a horizon: its KKT system is ordered with the stage of
    /// each variable in view ([`SparseKkt::over_stages`]).
    pub fn over_stages(mut self, staged: StagedOrdering) -> Self {
        self.kkt = self.kkt.over_stages(staged);
        self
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

    /// Factors the KKT matrix of the current `W` and solves it (refined against the
    /// unregularised system); `None` when the factorisation fails.
    fn solve_equality_qp(
        &mut self,
        p_values: &[f64],
        q: &[f64],
        b: &[f64],
    ) -> Option<(Vec<f64>, Vec<f64>)> {
        let (n, m) = (self.n, self.kkt.n_rows());
        let (n_eq, working) = (self.n_eq, &self.working);
        let in_working_set = |r: usize| r < n_eq || working[r];
        // A row in W with its coefficients and a zero diagonal; one outside with −1 alone.
        let term = |r: usize| RowTerm {
            coupled: in_working_set(r),
            diagonal: if in_working_set(r) { 0.0 } else { 1.0 },
        };
        self.kkt.factor(p_values, term).ok()?;
        // Right-hand side [−q; b_W; 0].
        let mut rhs: Vec<f64> = q.iter().map(|v| -v).collect();
        rhs.extend((0..m).map(|r| if in_working_set(r) { b[r] } else { 0.0 }));
        let mut sol = self.kkt.solve(&rhs)?;
        let y = sol.split_off(n);
        Some((sol, y))
    }
}

/// `P x` for a symmetric `P` given by its upper triangle in CSC form.
pub fn upper_symmetric_mul(
    colptr: &[usize],
    rowval: &[usize],
    values: &[f64],
    x: &[f64],
) -> Vec<f64> {
    let mut out = Vec::new();
    upper_symmetric_mul_into(colptr, rowval, values, x, &mut out);
    out
}

/// [`upper_symmetric_mul`] into `out` (its storage kept).
pub fn upper_symmetric_mul_into(
    colptr: &[usize],
    rowval: &[usize],
    values: &[f64],
    x: &[f64],
    out: &mut Vec<f64>,
) {
    out.clear();
    out.resize(x.len(), 0.0);
    for c in 0..colptr.len() - 1 {
        for k in colptr[c]..colptr[c + 1] {
            let (r, v) = (rowval[k], values[k]);
            out[r] += v * x[c];
            if r != c {
                out[c] += v * x[r];
            }
        }
    }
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
