//! A dual active-set method (Goldfarb and Idnani, 1983) for the condensed QP, for the QPs whose
//! current point violates many hard rows (a start's first QP: the hold start often drains a
//! tank, and a blocked warm start may leave level bounds violated over several steps).
//!
//! The QP and its rows are those of [`super::dense_ipm`]: `min ½ xᵀHx + qᵀx s.t. A x ≤ b`,
//! `x = [z; ξ]`, `H = blockdiag(H_z, diag(h_ξ))` positive definite. The method starts at the
//! unconstrained minimiser `−H⁻¹q` and adds one violated row at a time, keeping the
//! multipliers of its working set nonnegative (it drops a row whose multiplier would turn
//! negative). It needs no feasible point, and each row added costs `O(n²)`: the primal method
//! ([`super::active_set`]) would need a feasible start, and the interior point some 15
//! factorisations of `K`. It ends at the QP's solution, exact up to rounding, or reports that
//! the QP has no feasible point.
//!
//! It keeps `J = L⁻ᵀ Q` and the upper triangular `R` of `L⁻¹ N = Q [R; 0]`, where `H = L Lᵀ`
//! and `N` holds the working rows' normals: the first `q` columns of `J` span the working
//! rows' image, the others their null space in the `H` metric. Rows join with Givens rotations
//! of `J`'s free columns and leave with rotations that restore `R`'s triangle.
//!
//! Internally the variables are ordered `[ξ; z]`. At `−H⁻¹q` a slack with a positive penalty
//! slope lies below its bound; those bound rows join first, in slack order and in closed form
//! (each normal meets only its slack's column of `J`, so no rotation is needed).

use super::dense_ipm::slack_rows;
use super::qp::{QpOutcome, QpStatus};
use crate::linalg::{self, Mat};
use crate::ocp::RowGroups;

/// A row of `A`, as the method reads it.
#[derive(Clone, Copy, Debug)]
enum Row {
    /// `sign · a_groupᵀ z − ξ_slack ≤ b` (no `ξ` term without a slack).
    Group {
        group: usize,
        sign: f64,
        slack: Option<usize>,
    },
    /// `−ξ_slack ≤ b`.
    SlackBound { slack: usize },
}

/// Why the method gave up on a QP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DualFailure {
    /// `H` is not positive definite (`H_z` has no Cholesky factor, or some `h_ξ ≤ 0`).
    NotPositiveDefinite,
    /// A violated row cannot be met: its normal lies in the span of working rows that cannot
    /// leave. The QP has no feasible point (up to the method's tolerances).
    Infeasible,
    /// No solution within the iteration limit.
    IterationLimit,
}

/// Rows are violated when `a_rᵀx − b_r` exceeds this (the primal method's tolerance).
const FEASIBILITY_TOLERANCE: f64 = 1e-9;

/// A row joins with a full step only when its normal's part in the free columns of `J` exceeds
/// this fraction of the whole (otherwise it depends on the working rows).
const DEPENDENCE_TOLERANCE: f64 = 1e-10;

/// The method's point, working set and per-iteration vectors during one solve (kept by the
/// solver for the next: a solve allocates only its outcome once the sizes have been met).
#[derive(Default)]
struct State {
    /// The point, in the method's order `[ξ; z]`.
    x: Vec<f64>,
    /// The working rows in the order of `R`'s columns, and their multipliers.
    active: Vec<usize>,
    in_active: Vec<bool>,
    u: Vec<f64>,
    /// `Jᵀ n_p`, the primal direction and the dual one.
    d: Vec<f64>,
    step: Vec<f64>,
    dual_step: Vec<f64>,
    iterations: u32,
    limit: usize,
    /// `q` in the method's order, and `a_gᵀ z` per group.
    q_m: Vec<f64>,
    group_values: Vec<f64>,
}

pub struct DualActiveSet {
    n_z: usize,
    n_xi: usize,
    rows: Vec<Row>,
    /// The rows by group: each group's vector `a` in `z`.
    row_groups: RowGroups,
    /// `‖a_r‖₂` per row, to rank violations.
    norms: Vec<f64>,
    /// The bound row of each slack.
    slack_bound_rows: Vec<usize>,
    /// `J` (`n × n`, column-major) and `R` (column-major, upper triangle of `n × n`).
    j: Vec<f64>,
    r: Vec<f64>,
    /// The vectors of a solve, between solves.
    state: State,
    /// Per column of `J`, a range `lo..hi` of rows outside which it is zero. `J` starts
    /// block-diagonal (a slack's column has one entry, a `z` column none in the slack rows),
    /// and the rotations mostly mix `z` columns, so most columns stay short: the products and
    /// rotations pass over their ranges only. The entries skipped are exact zeros, so every
    /// sum and rotation gives the values it gives over the whole column. They are not stored:
    /// outside its range a column holds whatever an earlier solve left there, and a rotation
    /// that widens a range writes the zeros it takes in first.
    support: Vec<(usize, usize)>,
}

impl DualActiveSet {
    /// A solver for QPs with `n_z` dense variables, `n_xi` slacks and rows `rows`. Fails when a
    /// row is neither a group row nor a slack bound, or a slack is not in exactly one group row
    /// and one bound row.
    pub fn new(n_z: usize, n_xi: usize, rows: &RowGroups) -> Result<Self, String> {
        slack_rows(rows, n_xi)?;
        let mut kinds: Vec<Option<Row>> = vec![None; rows.n_rows];
        for (g, group) in rows.groups.iter().enumerate() {
            for m in &group.members {
                kinds[m.row] = Some(Row::Group {
                    group: g,
                    sign: m.sign,
                    slack: m.slack,
                });
            }
        }
        for &(row, slack) in &rows.slack_bounds {
            kinds[row] = Some(Row::SlackBound { slack });
        }
        let rows_read: Vec<Row> = kinds
            .into_iter()
            .enumerate()
            .map(|(r, k)| k.ok_or_else(|| format!("row {r} is in no group and bounds no slack")))
            .collect::<Result<_, _>>()?;
        let norms = rows_read
            .iter()
            .map(|row| match *row {
                Row::Group { group, slack, .. } => {
                    let a2: f64 = rows.groups[group].a.iter().map(|(_, v)| v * v).sum();
                    (a2 + if slack.is_some() { 1.0 } else { 0.0 }).sqrt()
                }
                Row::SlackBound { .. } => 1.0,
            })
            .collect();
        let mut slack_bound_rows = vec![0; n_xi];
        for &(row, slack) in &rows.slack_bounds {
            slack_bound_rows[slack] = row;
        }
        Ok(DualActiveSet {
            n_z,
            n_xi,
            rows: rows_read,
            row_groups: rows.clone(),
            norms,
            slack_bound_rows,
            j: Vec::new(),
            r: Vec::new(),
            state: State::default(),
            support: Vec::new(),
        })
    }

    /// The nonzeros of row `r`'s normal `a_r` at the indices `lo..hi` of the method's order
    /// `[ξ; z]`, passed to `f` (its `z` part first, then its slack).
    fn for_each_entry_within(
        &self,
        r: usize,
        (lo, hi): (usize, usize),
        mut f: impl FnMut(usize, f64),
    ) {
        let inside = |i: usize| (lo..hi).contains(&i);
        match self.rows[r] {
            Row::Group { group, sign, slack } => {
                if hi > self.n_xi {
                    for &(c, v) in &self.row_groups.groups[group].a {
                        if inside(self.n_xi + c) {
                            f(self.n_xi + c, sign * v);
                        }
                    }
                }
                if let Some(k) = slack.filter(|&k| inside(k)) {
                    f(k, -1.0);
                }
            }
            Row::SlackBound { slack } if inside(slack) => f(slack, -1.0),
            Row::SlackBound { .. } => {}
        }
    }

    /// `a_rᵀ x` (`x` in the method's order).
    fn row_value(&self, r: usize, x: &[f64]) -> f64 {
        let mut s = 0.0;
        self.for_each_entry_within(r, (0, x.len()), |i, v| s += v * x[i]);
        s
    }

    /// Solves the QP, given the Cholesky factor `l_z` of `H_z`. The outcome's multipliers are
    /// those of the working rows at the end (zero elsewhere).
    pub fn solve(
        &mut self,
        l_z: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
    ) -> Result<QpOutcome, DualFailure> {
        let mut st = std::mem::take(&mut self.state);
        let out = self.solve_with(&mut st, l_z, h_diag, q, b);
        self.state = st;
        out
    }

    /// [`Self::solve`] with the vectors `st`.
    fn solve_with(
        &mut self,
        st: &mut State,
        l_z: &Mat,
        h_diag: &[f64],
        q: &[f64],
        b: &[f64],
    ) -> Result<QpOutcome, DualFailure> {
        let (n_z, n_xi) = (self.n_z, self.n_xi);
        let n = n_z + n_xi;
        if h_diag.iter().any(|&h| h <= 0.0 || !h.is_finite()) {
            return Err(DualFailure::NotPositiveDefinite);
        }
        self.start_factors(l_z, h_diag)?;
        // `−H⁻¹ q = −J Jᵀ q`, with `q` in the method's order.
        st.q_m.clear();
        st.q_m.extend(q[n_z..].iter().chain(&q[..n_z]));
        for (list, len) in [(&mut st.x, n), (&mut st.d, n), (&mut st.step, n)] {
            list.clear();
            list.resize(len, 0.0);
        }
        st.in_active.clear();
        st.in_active.resize(self.rows.len(), false);
        st.active.clear();
        st.u.clear();
        st.dual_step.clear();
        st.iterations = 0;
        st.limit = 3 * (self.rows.len() + n) + 50;
        for col in 0..n {
            let (lo, hi) = self.support[col];
            let w = linalg::dot(self.col(col), &st.q_m[lo..hi]);
            linalg::axpy(-w, self.col(col), &mut st.x[lo..hi]);
        }
        // The slack bounds violated at the start join first, in slack order: each meets one
        // free column of `J` (its slack's), so it joins without rotation and moves its slack
        // alone.
        for (k, &h) in h_diag.iter().enumerate() {
            let r = self.slack_bound_rows[k];
            if -st.x[k] - b[r] > FEASIBILITY_TOLERANCE {
                self.join_slack_bound(k, h, b[r], st);
            }
        }
        let mut group_values = std::mem::take(&mut st.group_values);
        while let Some(p) = self.most_violated(st, b, &mut group_values) {
            if let Err(failure) = self.meet(p, b, st) {
                st.group_values = group_values;
                return Err(failure);
            }
        }
        st.group_values = group_values;
        let mut x = Vec::with_capacity(n);
        x.extend_from_slice(&st.x[n_xi..]);
        x.extend_from_slice(&st.x[..n_xi]);
        let mut y = vec![0.0; self.rows.len()];
        for (&r, &ur) in st.active.iter().zip(&st.u) {
            y[r] = ur.max(0.0);
        }
        Ok(QpOutcome {
            status: QpStatus::Solved,
            x,
            y,
            iterations: st.iterations,
            rescued: false,
        })
    }

    /// The bound row of slack `k` (Hessian `h`, right-hand side `b_k`) joins, before any other
    /// row: `ξ_k`'s column of `J` is `e_k / √h`, still at position `k` (the joins before it
    /// swapped only columns below `k`), and the working rows' normals do not meet it. So the
    /// general step (see [`Self::meet`]) reduces to: swap that column to the next working
    /// position, set `ξ_k = −b_k` (the row holds), with multiplier `h (−ξ_k − b_k)` at the old
    /// `ξ_k`, and `R`'s new diagonal entry `1 / √h`.
    fn join_slack_bound(&mut self, k: usize, h: f64, b_k: f64, st: &mut State) {
        let n = self.n_z + self.n_xi;
        let position = st.active.len();
        if position != k {
            self.swap_columns(k, position);
        }
        // `R`'s column: `1/√h` on the diagonal, zeros above it (the storage holds an earlier
        // solve's columns).
        let column = &mut self.r[position * n..position * n + position + 1];
        column[..position].fill(0.0);
        column[position] = 1.0 / h.sqrt();
        let multiplier = h * (-st.x[k] - b_k);
        st.x[k] = -b_k;
        let row = self.slack_bound_rows[k];
        st.active.push(row);
        st.in_active[row] = true;
        st.u.push(multiplier);
        st.iterations += 1;
    }

    /// The row most violated at the current point relative to its norm, if any.
    fn most_violated(&self, st: &State, b: &[f64], group_values: &mut Vec<f64>) -> Option<usize> {
        let (x_xi, x_z) = st.x.split_at(self.n_xi);
        self.row_groups.values_into(x_z, group_values);
        let mut chosen: Option<(usize, f64)> = None;
        for (r, row) in self.rows.iter().enumerate() {
            if st.in_active[r] {
                continue;
            }
            let value = match *row {
                Row::Group { group, sign, slack } => {
                    sign * group_values[group] - slack.map_or(0.0, |k| x_xi[k])
                }
                Row::SlackBound { slack } => -x_xi[slack],
            };
            let excess = value - b[r];
            if excess > FEASIBILITY_TOLERANCE {
                let scaled = excess / self.norms[r];
                if chosen.is_none_or(|(_, best)| scaled > best) {
                    chosen = Some((r, scaled));
                }
            }
        }
        chosen.map(|(r, _)| r)
    }

    /// Steps until the violated row `p` holds and joins the working set, dropping working rows
    /// whose multipliers reach zero on the way.
    fn meet(&mut self, p: usize, b: &[f64], st: &mut State) -> Result<(), DualFailure> {
        let mut u_p = 0.0;
        loop {
            st.iterations += 1;
            if st.iterations as usize > st.limit {
                return Err(DualFailure::IterationLimit);
            }
            let k = st.active.len();
            // d = Jᵀ n_p with the GI normal n_p = −a_p.
            self.normal_image(p, &mut st.d);
            // Primal direction J₂ d₂ (free columns) and dual direction R⁻¹ d₁.
            st.step.iter_mut().for_each(|v| *v = 0.0);
            let mut free_norm2 = 0.0;
            for (col, &dc) in st.d.iter().enumerate().skip(k) {
                if dc != 0.0 {
                    free_norm2 += dc * dc;
                    let (lo, hi) = self.support[col];
                    linalg::axpy(dc, self.col(col), &mut st.step[lo..hi]);
                }
            }
            self.r_solve(&st.d[..k], &mut st.dual_step);
            let d_norm2 = free_norm2 + linalg::dot(&st.d[..k], &st.d[..k]);
            let dependent = free_norm2 <= DEPENDENCE_TOLERANCE * DEPENDENCE_TOLERANCE * d_norm2;
            // Longest dual step keeping the multipliers nonnegative.
            let r_scale = linalg::norm_inf(&st.dual_step);
            let mut partial: Option<(usize, f64)> = None;
            for (i, (&ui, &ri)) in st.u.iter().zip(&st.dual_step).enumerate() {
                if ri > 1e-14 * r_scale {
                    let t = ui / ri;
                    if partial.is_none_or(|(_, best)| t < best) {
                        partial = Some((i, t));
                    }
                }
            }
            // Full step onto the row: n_pᵀ(x + t z) = −b_p, and n_pᵀz = ‖d₂‖².
            let full = (!dependent).then(|| (self.row_value(p, &st.x) - b[p]) / free_norm2);
            let (t, leaving) = match (partial, full) {
                (Some((i, t)), Some(f)) if t < f => (t, Some(i)),
                (Some((i, t)), None) => (t, Some(i)),
                (_, Some(f)) => (f, None),
                (None, None) => return Err(DualFailure::Infeasible),
            };
            if full.is_some() {
                linalg::axpy(t, &st.step, &mut st.x);
            }
            st.u.iter_mut()
                .zip(&st.dual_step)
                .for_each(|(ui, ri)| *ui -= t * ri);
            u_p += t;
            match leaving {
                Some(i) => {
                    self.drop_row(i, k);
                    let row = st.active.remove(i);
                    st.in_active[row] = false;
                    st.u.remove(i);
                }
                None => {
                    self.add_row(&mut st.d, k);
                    st.active.push(p);
                    st.in_active[p] = true;
                    st.u.push(u_p);
                    return Ok(());
                }
            }
        }
    }

    /// Column `col` of `J` over its range (`support[col]`).
    fn col(&self, col: usize) -> &[f64] {
        let n = self.n_z + self.n_xi;
        let (lo, hi) = self.support[col];
        &self.j[col * n + lo..col * n + hi]
    }

    /// `J = L⁻ᵀ` for `L = blockdiag(diag(√h_ξ), L_z)` (the method's order), and `R` empty.
    fn start_factors(&mut self, l_z: &Mat, h_diag: &[f64]) -> Result<(), DualFailure> {
        let (n_z, n_xi) = (self.n_z, self.n_xi);
        let n = n_z + n_xi;
        if (0..n_z).any(|i| l_z[(i, i)] <= 0.0 || !l_z[(i, i)].is_finite()) {
            return Err(DualFailure::NotPositiveDefinite);
        }
        // `J` is read only within its columns' ranges, each written below or by a rotation
        // before it is read, and each column of `R` when its row joins: neither is cleared.
        self.j.resize(n * n, 0.0);
        self.r.resize(n * n, 0.0);
        self.support.clear();
        for (k, &h) in h_diag.iter().enumerate() {
            self.j[k * n + k] = 1.0 / h.sqrt();
            self.support.push((k, k + 1));
        }
        self.support.extend((0..n_z).map(|c| (n_xi, n_xi + c + 1)));
        // Column c of L_z⁻ᵀ solves L_zᵀ v = e_c: v is zero below c.
        for c in 0..n_z {
            let col = &mut self.j[(n_xi + c) * n + n_xi..(n_xi + c + 1) * n];
            col[c] = 1.0 / l_z[(c, c)];
            for i in (0..c).rev() {
                let s: f64 = (i + 1..=c).map(|k| l_z[(k, i)] * col[k]).sum();
                col[i] = -s / l_z[(i, i)];
            }
        }
        Ok(())
    }

    /// `d = Jᵀ n_p` for the GI normal `n_p = −a_p`, each entry over its column's range (the
    /// terms outside it are zero).
    fn normal_image(&self, p: usize, d: &mut [f64]) {
        let n = self.n_z + self.n_xi;
        for (col, dc) in d.iter_mut().enumerate() {
            let c = &self.j[col * n..(col + 1) * n];
            let mut s = 0.0;
            self.for_each_entry_within(p, self.support[col], |i, v| s -= v * c[i]);
            *dc = s;
        }
    }

    /// `out = R⁻¹ rhs` for the leading `rhs.len()` columns of `R`, by columns from the last:
    /// a zero entry skips its column (the slack bounds' columns of `R` meet few rows).
    fn r_solve(&self, rhs: &[f64], out: &mut Vec<f64>) {
        let n = self.n_z + self.n_xi;
        out.clear();
        out.extend_from_slice(rhs);
        for c in (0..rhs.len()).rev() {
            if out[c] == 0.0 {
                continue;
            }
            let column = &self.r[c * n..c * n + c + 1];
            out[c] /= column[c];
            let oc = out[c];
            for (o, &rc) in out[..c].iter_mut().zip(&column[..c]) {
                *o -= rc * oc;
            }
        }
    }

    /// Row `p` joins as working row `k` (`d = Jᵀ n_p`): rotations of `J`'s free columns leave
    /// one nonzero in `d[k..]`, at `k`, and `d[..=k]` becomes `R`'s column `k`.
    fn add_row(&mut self, d: &mut [f64], k: usize) {
        let n = self.n_z + self.n_xi;
        let mut nonzeros = (k..n).filter(|&i| d[i] != 0.0);
        if let (Some(only), None) = (nonzeros.next(), nonzeros.next()) {
            // One nonzero: a swap of two columns suffices.
            if only != k {
                self.swap_columns(only, k);
                d.swap(only, k);
            }
        } else {
            for i in (k + 1..n).rev() {
                if d[i] == 0.0 {
                    continue;
                }
                let h = d[i - 1].hypot(d[i]);
                let (c, s) = (d[i - 1] / h, d[i] / h);
                self.rotate_columns(i - 1, i, c, s);
                d[i - 1] = h;
                d[i] = 0.0;
            }
        }
        self.r[k * n..k * n + k + 1].copy_from_slice(&d[..=k]);
    }

    /// Working row `i` of `k` leaves: its column of `R` goes, and rotations of `R`'s rows
    /// (and of `J`'s columns alike) restore the triangle.
    fn drop_row(&mut self, i: usize, k: usize) {
        let n = self.n_z + self.n_xi;
        for c in i..k - 1 {
            let (left, right) = self.r.split_at_mut((c + 1) * n);
            left[c * n..c * n + c + 2].copy_from_slice(&right[..c + 2]);
        }
        for c in i..k - 1 {
            // Column c now reaches row c + 1.
            let (a, b) = (self.r[c * n + c], self.r[c * n + c + 1]);
            let h = a.hypot(b);
            let (cs, sn) = (a / h, b / h);
            for col in c..k - 1 {
                let (x, y) = (self.r[col * n + c], self.r[col * n + c + 1]);
                self.r[col * n + c] = cs * x + sn * y;
                self.r[col * n + c + 1] = -sn * x + cs * y;
            }
            self.r[c * n + c + 1] = 0.0;
            self.rotate_columns(c, c + 1, cs, sn);
        }
    }

    /// Columns `a`, `b` of `J` become `c J_a + s J_b` and `−s J_a + c J_b`, over the union of
    /// their ranges (which both then take).
    fn rotate_columns(&mut self, a: usize, b: usize, c: f64, s: f64) {
        let n = self.n_z + self.n_xi;
        let ((lo_a, hi_a), (lo_b, hi_b)) = (self.support[a], self.support[b]);
        let (lo, hi) = (lo_a.min(lo_b), hi_a.max(hi_b));
        for (col, (lo_c, hi_c)) in [(a, (lo_a, hi_a)), (b, (lo_b, hi_b))] {
            let column = &mut self.j[col * n..(col + 1) * n];
            column[lo..lo_c].fill(0.0);
            column[hi_c..hi].fill(0.0);
            self.support[col] = (lo, hi);
        }
        let (left, right) = self.j.split_at_mut(b * n);
        let col_a = &mut left[a * n + lo..a * n + hi];
        let col_b = &mut right[lo..hi];
        for (x, y) in col_a.iter_mut().zip(col_b.iter_mut()) {
            let (xa, yb) = (*x, *y);
            *x = c * xa + s * yb;
            *y = -s * xa + c * yb;
        }
    }

    fn swap_columns(&mut self, a: usize, b: usize) {
        let n = self.n_z + self.n_xi;
        let (lo, hi) = (a.min(b), a.max(b));
        let (left, right) = self.j.split_at_mut(hi * n);
        left[lo * n..(lo + 1) * n].swap_with_slice(&mut right[..n]);
        self.support.swap(a, b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ocp::{GroupMember, RowGroup};

    use crate::test_rng::Lcg;

    /// Rows for `n_z` inputs and `n_xi` slacks: the bounds `±z_i ≤ b`, one band row
    /// `a_kᵀz − ξ_k ≤ b` per slack (dense `a_k`), two dense hard rows, and the slack bounds.
    /// Returns the groups and `A` by rows in the outcome's order `[z; ξ]`.
    fn random_rows(n_z: usize, n_xi: usize, rng: &mut Lcg) -> (RowGroups, Vec<Vec<f64>>) {
        let n = n_z + n_xi;
        let mut groups = Vec::new();
        let mut dense = Vec::new();
        let mut row = 0;
        let mut push = |a: Vec<(usize, f64)>, signs: &[f64], slack: Option<usize>| {
            let mut members = Vec::new();
            for &sign in signs {
                let mut r = vec![0.0; n];
                for &(c, v) in &a {
                    r[c] = sign * v;
                }
                if let Some(k) = slack {
                    r[n_z + k] = -1.0;
                }
                dense.push(r);
                members.push(GroupMember { row, sign, slack });
                row += 1;
            }
            groups.push(RowGroup { a, members });
        };
        for i in 0..n_z {
            push(vec![(i, 1.0)], &[1.0, -1.0], None);
        }
        for k in 0..n_xi {
            push((0..n_z).map(|c| (c, rng.next())).collect(), &[1.0], Some(k));
        }
        for _ in 0..2 {
            push((0..n_z).map(|c| (c, rng.next())).collect(), &[1.0], None);
        }
        let mut slack_bounds = Vec::new();
        for k in 0..n_xi {
            let mut r = vec![0.0; n];
            r[n_z + k] = -1.0;
            dense.push(r);
            slack_bounds.push((row, k));
            row += 1;
        }
        let rows = RowGroups {
            n_rows: row,
            groups,
            slack_bounds,
        };
        (rows, dense)
    }

    /// A random QP on `rows` (`n_z` inputs, `n_xi` slacks) whose unconstrained minimiser
    /// violates many rows, band rows among them: `(L_z, h_ξ, q, b)` and `H_z`. `x = 0` meets
    /// every row.
    fn random_qp(
        rows: &RowGroups,
        n_z: usize,
        n_xi: usize,
        rng: &mut Lcg,
    ) -> (Mat, Vec<f64>, Vec<f64>, Vec<f64>, Mat) {
        let mut h = Mat::zeros(n_z, n_z);
        for i in 0..n_z {
            for j in 0..n_z {
                let v = 0.3 * rng.next();
                h[(i, j)] += v;
                h[(j, i)] += v;
            }
            h[(i, i)] += 2.0;
        }
        let h_diag: Vec<f64> = (0..n_xi).map(|_| 1.5 + rng.next()).collect();
        let mut q: Vec<f64> = (0..n_z).map(|_| 4.0 * rng.next()).collect();
        q.extend((0..n_xi).map(|_| 0.5 + 0.5 * rng.next()));
        let b: Vec<f64> = (0..rows.n_rows)
            .map(|r| {
                if r < rows.n_rows - n_xi {
                    0.3 + 0.3 * rng.next()
                } else {
                    0.0
                }
            })
            .collect();
        let l = linalg::cholesky(&h).expect("diagonally dominant");
        (l, h_diag, q, b, h)
    }

    /// On random QPs: nothing outside a column's range of `J`, nor in `R` outside what the
    /// solve wrote, is read (with both filled with NaN before a second solve of the same QP,
    /// the solution is the first one, to the bit), and the solution meets the KKT conditions.
    #[test]
    fn nothing_outside_the_ranges_is_read_and_the_solution_is_optimal() {
        let (n_z, n_xi) = (5, 4);
        let n = n_z + n_xi;
        let mut rng = Lcg(7);
        let mut slacks_on = 0;
        for _ in 0..40 {
            let (rows, a) = random_rows(n_z, n_xi, &mut rng);
            let (l, h_diag, q, b, h) = random_qp(&rows, n_z, n_xi, &mut rng);
            let mut dual = DualActiveSet::new(n_z, n_xi, &rows).unwrap();
            let out = dual
                .solve(&l, &h_diag, &q, &b)
                .expect("feasible: x = 0 meets every row");
            dual.j.fill(f64::NAN);
            dual.r.fill(f64::NAN);
            let again = dual.solve(&l, &h_diag, &q, &b).expect("the same QP");
            assert_eq!(again.x, out.x);
            assert_eq!(again.y, out.y);
            slacks_on += out.x[n_z..].iter().filter(|&&xi| xi > 1e-9).count();
            // H x + q + Aᵀ y = 0, A x ≤ b, y ≥ 0, y (A x − b) = 0.
            for i in 0..n {
                let hx = if i < n_z {
                    (0..n_z).map(|j| h[(i, j)] * out.x[j]).sum::<f64>()
                } else {
                    h_diag[i - n_z] * out.x[i]
                };
                let aty: f64 = a.iter().zip(&out.y).map(|(r, y)| r[i] * y).sum();
                assert!((hx + q[i] + aty).abs() < 1e-9, "stationarity {i}");
            }
            for (r, (row, &y)) in a.iter().zip(&out.y).enumerate() {
                let slack = b[r] - linalg::dot(row, &out.x);
                assert!(slack > -1e-9 && y >= 0.0, "row {r}: slack {slack}, y {y}");
                assert!((slack * y).abs() < 1e-9, "row {r}: complementarity");
            }
        }
        assert!(
            slacks_on > 10,
            "too few slacks left their bounds: {slacks_on}"
        );
    }

    /// One solver taking a sequence of QPs on the same rows (as an SQP's first QPs come to
    /// it, step after step) gives each the solution a new solver gives, to the bit: nothing of
    /// an earlier solve is read.
    #[test]
    fn a_reused_solver_solves_as_a_new_one() {
        let (n_z, n_xi) = (5, 4);
        let mut rng = Lcg(11);
        let (rows, _) = random_rows(n_z, n_xi, &mut rng);
        let mut reused = DualActiveSet::new(n_z, n_xi, &rows).unwrap();
        for _ in 0..60 {
            let (l, h_diag, q, b, _) = random_qp(&rows, n_z, n_xi, &mut rng);
            let fresh = DualActiveSet::new(n_z, n_xi, &rows)
                .unwrap()
                .solve(&l, &h_diag, &q, &b)
                .expect("feasible");
            let out = reused.solve(&l, &h_diag, &q, &b).expect("feasible");
            assert_eq!(out.x, fresh.x);
            assert_eq!(out.y, fresh.y);
        }
    }
}
