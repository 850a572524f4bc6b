//! A supernodal `LDLᵀ` factorisation of sparse symmetric quasidefinite matrices: the
//! factorisation behind [`super::sparse_kkt::SparseKkt`].
//!
//! QDLDL factors row by row, with one scattered update per multiply–add; on the Barcelona-size
//! Newton system that is some 12 instructions per multiply–add, and most of the arithmetic
//! (93 %) sits in the few hundred trailing columns that fill in. Here the columns are grouped
//! into *supernodes*: runs of consecutive columns whose patterns below the diagonal nest
//! (`pattern(j) = {j+1} ∪ pattern(j+1)`), each stored as one dense column-major panel over
//! its rows. The factorisation is left-looking:
//!
//! 1. a supernode's panel starts as its columns of the (permuted) matrix;
//! 2. each earlier supernode that has rows among its columns subtracts its contribution
//!    `L_K D_K L_Kᵀ`, formed column by column in a dense buffer and scattered once per entry,
//!    in an order that the analysis fixes once for the pattern;
//! 3. the panel is factored densely: its diagonal block into `L D Lᵀ`, its rows below scaled.
//!
//! The ordering is QDLDL's (AMD with its default settings, on the same pattern), or for a
//! system over a horizon a windowed one where it saves enough ([`cheapest_ordering`],
//! [`super::ordering`]). The handling of pivots is QDLDL's: each pivot is given a sign, and
//! one whose signed value falls below `eps` is replaced by `delta` of that sign and counted
//! ([`SupernodalLdl::regularised`]).
//! The symbolic analysis is done once per pattern; each [`SupernodalLdl::factor`] is numeric.
//!
//! On the Barcelona-size Newton systems (one refactorisation timed beside QDLDL's on the same
//! matrix): `none` at Np = 24 1.93–1.99 ms against 2.52–2.57, at Np = 168 about 100 ms against
//! 356–381; the reduced system of idib 0.086–0.088 ms against 0.166–0.199. The solves walk the
//! panels and take as long as QDLDL's (0.221–0.231 ms against 0.220–0.228 at Np = 24).

use super::ordering::{self, Ordering};
use super::sparse_kkt::FactorisationFailed;

/// No entry: the end of a linked list.
const NONE: usize = usize::MAX;

/// How a pivot whose signed value is below `eps` is replaced: by `delta` with its sign.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PivotRegularisation {
    pub eps: f64,
    pub delta: f64,
}

/// The symbolic analysis and the numeric factor of one pattern.
#[derive(Debug)]
pub struct SupernodalLdl {
    n: usize,
    /// `perm[new] = old`.
    perm: Vec<usize>,
    /// Each pivot's sign, in the new order.
    signs: Vec<f64>,
    regularisation: PivotRegularisation,
    /// First column of each supernode, and `n` at the end.
    first: Vec<usize>,
    /// Where each supernode's rows start in `rows`, and their end at the end.
    rows_start: Vec<usize>,
    /// Each supernode's rows (new order): its own columns, then the rows below them, ascending.
    rows: Vec<usize>,
    /// Where each supernode's panel starts in `panels`.
    panel_start: Vec<usize>,
    /// The panels, column-major over each supernode's rows; the part above the diagonal unused.
    panels: Vec<f64>,
    /// Each column's entries below the diagonal, for the solves (derivable from the supernodes,
    /// but the solves walking the supernodes instead were 25 % slower at Np = 24).
    below: Vec<Below>,
    /// The slot in `panels` of each entry of the input pattern.
    input_slot: Vec<usize>,
    /// The updates each supernode receives, in the order they are subtracted: supernode `s`'s
    /// are `updates[updates_start[s]..updates_start[s + 1]]`. The order depends on the pattern
    /// only, so the analysis fixes it once ([`update_schedule`]).
    updates_start: Vec<u32>,
    updates: Vec<Update>,
    d: Vec<f64>,
    d_inv: Vec<f64>,
    regularised: usize,
    positive: usize,
    factored: bool,
    /// The ordering the analysis chose, and its operation count ([`Self::operations`]).
    ordering: Ordering,
    operations: f64,
    work: Workspace,
}

/// One supernode's update of a later one: supernode `source` (`K`) subtracts `L_K D_K L_Kᵀ` over
/// its rows at positions `start..end` (those among the target's columns) and the rows after
/// them.
#[derive(Clone, Copy, Debug)]
struct Update {
    source: u32,
    start: u32,
    end: u32,
}

/// The factorisation's and the solve's scratch space, kept from call to call.
#[derive(Debug, Default)]
struct Workspace {
    /// Row → its position in the rows of the supernode being factored.
    position: Vec<usize>,
    /// The update's rows as positions in the target's rows.
    relative: Vec<usize>,
    /// One column of an update.
    column: Vec<f64>,
    /// The multipliers `d_q L[a, q]` of one update column.
    coefficients: Vec<f64>,
    /// The permuted right-hand side.
    x: Vec<f64>,
}

impl SupernodalLdl {
    /// The symbolic analysis of the symmetric matrix whose upper triangle has the CSC pattern
    /// `(colptr, rowval)` (a diagonal entry in every column), the pivot of column `j` to
    /// have the sign of `signs[j]`, in AMD's ordering.
    pub fn new(
        colptr: &[usize],
        rowval: &[usize],
        signs: &[i8],
        regularisation: PivotRegularisation,
    ) -> Result<Self, FactorisationFailed> {
        check_pattern(colptr, rowval, signs.len())?;
        let perm = ordering::amd(colptr, rowval)?;
        let symbolic = Symbolic::of(colptr, rowval, perm);
        Self::from_symbolic(symbolic, signs, regularisation, Ordering::Amd)
    }

    /// [`Self::new`] in a given ordering, `perm[new] = old` (as [`cheapest_ordering`] or
    /// [`ordering::amd`] return it, for this pattern).
    pub fn with_ordering(
        colptr: &[usize],
        rowval: &[usize],
        signs: &[i8],
        regularisation: PivotRegularisation,
        ordering: Ordering,
        perm: Vec<usize>,
    ) -> Result<Self, FactorisationFailed> {
        check_pattern(colptr, rowval, signs.len())?;
        if !ordering::is_permutation(&perm, signs.len()) {
            return Err(FactorisationFailed);
        }
        let symbolic = Symbolic::of(colptr, rowval, perm);
        Self::from_symbolic(symbolic, signs, regularisation, ordering)
    }

    /// The factor's storage and the update schedule of an analysed pattern; `Err` where the
    /// schedule cannot be stored ([`update_schedule`]).
    fn from_symbolic(
        symbolic: Symbolic,
        signs: &[i8],
        regularisation: PivotRegularisation,
        ordering: Ordering,
    ) -> Result<Self, FactorisationFailed> {
        let Symbolic {
            perm,
            entries,
            first,
            column_rows,
            operations,
        } = symbolic;
        let n = perm.len();
        let n_supernodes = first.len() - 1;
        let mut supernode_of = vec![0; n];
        let (mut rows_start, mut rows) = (vec![0], Vec::new());
        let mut panel_start = vec![0];
        for s in 0..n_supernodes {
            let (f, l) = (first[s], first[s + 1]);
            supernode_of[f..l].iter_mut().for_each(|v| *v = s);
            rows.extend(f..l);
            rows.extend_from_slice(&column_rows[l - 1]);
            rows_start.push(rows.len());
            let height = rows.len() - rows_start[s];
            panel_start.push(panel_start[s] + height * (l - f));
        }
        drop(column_rows);
        rows.shrink_to_fit();
        let input_slot = entries
            .iter()
            .map(|&(col, row)| {
                let s = supernode_of[col];
                let own = &rows[rows_start[s]..rows_start[s + 1]];
                let position = own.binary_search(&row).expect("a row of its supernode");
                panel_start[s] + (col - first[s]) * own.len() + position
            })
            .collect();
        let panels = vec![0.0; panel_start[n_supernodes]];
        let mut below = Vec::with_capacity(n);
        for s in 0..n_supernodes {
            let height = rows_start[s + 1] - rows_start[s];
            for q in 0..first[s + 1] - first[s] {
                below.push(Below {
                    rows: rows_start[s] + q + 1,
                    values: panel_start[s] + q * height + q + 1,
                    len: height - q - 1,
                });
            }
        }
        let (updates_start, updates) = update_schedule(&first, &rows_start, &rows, &supernode_of)?;
        let work = Workspace {
            position: vec![0; n],
            ..Workspace::default()
        };
        Ok(SupernodalLdl {
            n,
            signs: perm.iter().map(|&old| f64::from(signs[old])).collect(),
            perm,
            regularisation,
            first,
            rows_start,
            rows,
            panel_start,
            panels,
            below,
            input_slot,
            updates_start,
            updates,
            d: vec![0.0; n],
            d_inv: vec![0.0; n],
            regularised: 0,
            positive: 0,
            factored: false,
            ordering,
            operations,
            work,
        })
    }

    /// The ordering the analysis used.
    pub fn ordering(&self) -> Ordering {
        self.ordering
    }

    /// The operation count of one factorisation, as the analysis counted it: the usual flop
    /// measure `Σ count_j²` over the columns' counts of rows below the diagonal (about twice
    /// the multiply–adds of the lower triangle's updates), for comparing orderings.
    pub fn operations(&self) -> f64 {
        self.operations
    }

    /// The number of nonzeros of `L` below the diagonal (as stored: every supernode's
    /// panel below its diagonal).
    pub fn factor_nonzeros(&self) -> usize {
        (0..self.n_supernodes())
            .map(|s| {
                let (w, h) = (self.width(s), self.height(s));
                w * h - w * (w + 1) / 2
            })
            .sum()
    }

    /// Whether the last factorisation succeeded (so that [`Self::solve`] may be called).
    pub fn is_factored(&self) -> bool {
        self.factored
    }

    /// How many pivots the last factorisation replaced by the regularisation.
    pub fn regularised(&self) -> usize {
        self.regularised
    }

    /// How many pivots of the last factorisation were positive.
    pub fn positive_pivots(&self) -> usize {
        self.positive
    }

    fn n_supernodes(&self) -> usize {
        self.first.len() - 1
    }

    fn width(&self, s: usize) -> usize {
        self.first[s + 1] - self.first[s]
    }

    fn height(&self, s: usize) -> usize {
        self.rows_start[s + 1] - self.rows_start[s]
    }

    /// Factors the matrix of the analysed pattern with `values` (one per entry of the
    /// pattern, in its order); `Err` on a zero pivot.
    pub fn factor(&mut self, values: &[f64]) -> Result<(), FactorisationFailed> {
        self.factored = false;
        if values.len() != self.input_slot.len() {
            return Err(FactorisationFailed);
        }
        self.panels.iter_mut().for_each(|v| *v = 0.0);
        for (&slot, &v) in self.input_slot.iter().zip(values) {
            self.panels[slot] += v;
        }
        self.regularised = 0;
        self.positive = 0;
        for s in 0..self.n_supernodes() {
            self.gather_updates(s);
            self.factor_panel(s)?;
        }
        self.factored = true;
        Ok(())
    }

    /// Subtracts from supernode `s`'s panel the contributions `L_K D_K L_Kᵀ` of every earlier
    /// supernode `K` with rows among its columns, in the schedule's order.
    fn gather_updates(&mut self, s: usize) {
        let schedule = self.updates_start[s] as usize..self.updates_start[s + 1] as usize;
        if schedule.is_empty() {
            // A leaf of the elimination tree (most of the inequality rows' columns).
            return;
        }
        let f = self.first[s];
        let own_rows = &self.rows[self.rows_start[s]..self.rows_start[s + 1]];
        let height = own_rows.len();
        for (i, &r) in own_rows.iter().enumerate() {
            self.work.position[r] = i;
        }
        let (before, own) = self.panels.split_at_mut(self.panel_start[s]);
        for update in &self.updates[schedule] {
            let (k, start, end) = (
                update.source as usize,
                update.start as usize,
                update.end as usize,
            );
            let k_rows = &self.rows[self.rows_start[k]..self.rows_start[k + 1]];
            let (k_first, k_width, k_height) = (
                self.first[k],
                self.first[k + 1] - self.first[k],
                k_rows.len(),
            );
            let k_panel = &before[self.panel_start[k]..self.panel_start[k] + k_width * k_height];
            if k_width == 1 {
                // One column (most supernodes of the Newton systems): each entry scattered
                // straight into place, without the dense buffer's extra pass.
                let l_k = k_panel;
                let d_k = self.d[k_first];
                for a in start..end {
                    let coefficient = l_k[a] * d_k;
                    let target = &mut own[(k_rows[a] - f) * height..(k_rows[a] - f + 1) * height];
                    for (&r, l) in k_rows[a..].iter().zip(&l_k[a..]) {
                        target[self.work.position[r]] -= l * coefficient;
                    }
                }
            } else {
                self.work.relative.clear();
                self.work
                    .relative
                    .extend(k_rows[start..].iter().map(|&r| self.work.position[r]));
                for a in start..end {
                    // Column `a` of the update: Σ_q L_K[b, q] d_q L_K[a, q] over rows b ≥ a,
                    // subtracted from a zeroed column and added back in place.
                    let coefficients = &mut self.work.coefficients;
                    coefficients.clear();
                    coefficients.extend(
                        (0..k_width).map(|q| k_panel[q * k_height + a] * self.d[k_first + q]),
                    );
                    let column = &mut self.work.column;
                    column.clear();
                    column.resize(k_height - a, 0.0);
                    subtract_columns(column, k_panel, k_height, a, coefficients);
                    let target = &mut own[(k_rows[a] - f) * height..(k_rows[a] - f + 1) * height];
                    for (&p, c) in self.work.relative[a - start..].iter().zip(column.iter()) {
                        target[p] += c;
                    }
                }
            }
        }
    }

    /// The dense `LDLᵀ` of supernode `s`'s panel, its updates in: column by column
    /// (left-looking), each column first losing `Σ_k L[·, k] d_k L[q, k]` of the columns
    /// before it, then its pivot regularised by its sign and the rows below scaled.
    fn factor_panel(&mut self, s: usize) -> Result<(), FactorisationFailed> {
        let f = self.first[s];
        let (width, height) = (self.width(s), self.height(s));
        let panel = &mut self.panels[self.panel_start[s]..self.panel_start[s] + width * height];
        for q in 0..width {
            let (done, rest) = panel.split_at_mut(q * height);
            let column = &mut rest[q..height];
            // The first column has no columns before it (and most supernodes have one column).
            if q > 0 {
                let coefficients = &mut self.work.coefficients;
                coefficients.clear();
                coefficients.extend((0..q).map(|k| done[k * height + q] * self.d[f + k]));
                subtract_columns(column, done, height, q, coefficients);
            }
            let sign = self.signs[f + q];
            let mut pivot = column[0];
            if pivot * sign < self.regularisation.eps {
                pivot = self.regularisation.delta * sign;
                self.regularised += 1;
            }
            if pivot == 0.0 {
                return Err(FactorisationFailed);
            }
            if pivot > 0.0 {
                self.positive += 1;
            }
            let inverse = 1.0 / pivot;
            self.d[f + q] = pivot;
            self.d_inv[f + q] = inverse;
            column[1..].iter_mut().for_each(|u| *u *= inverse);
        }
        Ok(())
    }

    /// Solves the factored system for `b` in place.
    pub fn solve(&mut self, b: &mut [f64]) {
        assert!(self.factored, "solve before a successful factorisation");
        assert_eq!(b.len(), self.n, "right-hand side of the wrong size");
        let x = &mut self.work.x;
        x.clear();
        x.extend(self.perm.iter().map(|&old| b[old]));
        // SAFETY: every index read below is in bounds by construction of the analysis: column
        // j's entries below the diagonal are `rows[c.rows..c.rows + c.len]` (all below
        // n = x.len()) and `panels[c.values..c.values + c.len]`, c = below[j]. The scattered
        // accesses to `x` are where bounds checks would cost most.
        let (below, rows, panels, d_inv) = (&self.below, &self.rows, &self.panels, &self.d_inv);
        unsafe {
            // L y = b.
            for (j, c) in below.iter().enumerate() {
                let v = *x.get_unchecked(j);
                let column_rows = rows.get_unchecked(c.rows..c.rows + c.len);
                let values = panels.get_unchecked(c.values..c.values + c.len);
                for (&r, &value) in column_rows.iter().zip(values) {
                    debug_assert!(r < x.len());
                    *x.get_unchecked_mut(r) -= value * v;
                }
            }
            // D z = y and Lᵀ x = z, in one pass.
            for (j, c) in below.iter().enumerate().rev() {
                let mut sum = 0.0;
                let column_rows = rows.get_unchecked(c.rows..c.rows + c.len);
                let values = panels.get_unchecked(c.values..c.values + c.len);
                for (&r, &value) in column_rows.iter().zip(values) {
                    debug_assert!(r < x.len());
                    sum += value * x.get_unchecked(r);
                }
                let xj = x.get_unchecked_mut(j);
                *xj = *xj * d_inv.get_unchecked(j) - sum;
            }
        }
        for (&old, v) in self.perm.iter().zip(x.iter()) {
            b[old] = *v;
        }
    }
}

/// Where a column's entries below the diagonal are: its rows from `rows[rows]`, its values
/// from `panels[values]`, `len` of each.
#[derive(Clone, Copy, Debug)]
struct Below {
    rows: usize,
    values: usize,
    len: usize,
}

/// `target[i] −= Σ_k c_k · panel[k · stride + offset + i]` over the columns `k` of
/// `coefficients`: four columns at a time, so that each entry of the target is loaded and
/// stored once per four multiply–adds.
///
/// Where the CPU has AVX2 the same code runs compiled for it, four entries to a vector
/// instruction instead of two: each entry's operations and their order are the same (no
/// operation is fused or reordered), so the result is the same to the bit. On the
/// Barcelona-size `none` loop it took the step 4 % shorter (alternated runs).
fn subtract_columns(
    target: &mut [f64],
    panel: &[f64],
    stride: usize,
    offset: usize,
    coefficients: &[f64],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above).
        unsafe { subtract_columns_avx2(target, panel, stride, offset, coefficients) };
        return;
    }
    subtract_columns_plain(target, panel, stride, offset, coefficients);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn subtract_columns_avx2(
    target: &mut [f64],
    panel: &[f64],
    stride: usize,
    offset: usize,
    coefficients: &[f64],
) {
    subtract_columns_plain(target, panel, stride, offset, coefficients);
}

#[inline(always)]
fn subtract_columns_plain(
    target: &mut [f64],
    panel: &[f64],
    stride: usize,
    offset: usize,
    coefficients: &[f64],
) {
    let len = target.len();
    let column = |k: usize| &panel[k * stride + offset..k * stride + offset + len];
    let mut quads = coefficients.chunks_exact(4);
    let mut k = 0;
    for c in quads.by_ref() {
        let (p0, p1, p2, p3) = (column(k), column(k + 1), column(k + 2), column(k + 3));
        for ((((t, a), b), e), g) in target.iter_mut().zip(p0).zip(p1).zip(p2).zip(p3) {
            *t -= a * c[0] + b * c[1] + e * c[2] + g * c[3];
        }
        k += 4;
    }
    for &c in quads.remainder() {
        target
            .iter_mut()
            .zip(column(k))
            .for_each(|(t, p)| *t -= p * c);
        k += 1;
    }
}

/// The order in which the left-looking factorisation subtracts the supernodes' updates: per
/// target supernode (`updates_start`, `n_supernodes + 1` entries), the updates it receives.
///
/// A factored supernode with rows below its columns waits in the list of the supernode of its
/// first such row; when that supernode is factored, each supernode in its list (the latest to
/// arrive first) subtracts its contribution over the rows among the target's columns, then
/// waits for the supernode of its next row. Only the pattern decides this, so it is walked
/// here once and each factorisation follows the schedule; the order of the subtractions, and
/// so the rounding, is that of the walk.
///
/// `Err` where the counts do not fit the schedule's 32-bit entries.
fn update_schedule(
    first: &[usize],
    rows_start: &[usize],
    rows: &[usize],
    supernode_of: &[usize],
) -> Result<(Vec<u32>, Vec<Update>), FactorisationFailed> {
    let n_supernodes = first.len() - 1;
    let index = |v: usize| u32::try_from(v).map_err(|_| FactorisationFailed);
    let mut lists = WaitLists {
        head: vec![NONE; n_supernodes],
        link: vec![NONE; n_supernodes],
        next_row: vec![0; n_supernodes],
    };
    let (mut updates_start, mut updates) = (vec![0], Vec::new());
    for s in 0..n_supernodes {
        let l = first[s + 1];
        let mut k = std::mem::replace(&mut lists.head[s], NONE);
        while k != NONE {
            let next = lists.link[k];
            let k_rows = &rows[rows_start[k]..rows_start[k + 1]];
            let start = lists.next_row[k];
            let end = start + k_rows[start..].iter().take_while(|&&r| r < l).count();
            updates.push(Update {
                source: index(k)?,
                start: index(start)?,
                end: index(end)?,
            });
            if end < k_rows.len() {
                lists.wait(k, end, supernode_of[k_rows[end]]);
            }
            k = next;
        }
        updates_start.push(index(updates.len())?);
        // Wait for the supernode of the first row below the panel.
        let (width, own_rows) = (l - first[s], &rows[rows_start[s]..rows_start[s + 1]]);
        if own_rows.len() > width {
            lists.wait(s, width, supernode_of[own_rows[width]]);
        }
    }
    Ok((updates_start, updates))
}

/// The lists of [`update_schedule`]'s walk. Per supernode: the first supernode waiting to
/// update it; the next one in the list it waits in; and its first row not yet used.
struct WaitLists {
    head: Vec<usize>,
    link: Vec<usize>,
    next_row: Vec<usize>,
}

impl WaitLists {
    /// Supernode `k`, its rows from position `row` on not yet used, waits to update `target`.
    fn wait(&mut self, k: usize, row: usize, target: usize) {
        self.next_row[k] = row;
        self.link[k] = self.head[target];
        self.head[target] = k;
    }
}

/// The pattern `(colptr, rowval)` as the analysis takes it: column pointers that start at 0,
/// end at the pattern's length and never decrease, the upper triangle only, `columns`
/// columns.
fn check_pattern(
    colptr: &[usize],
    rowval: &[usize],
    columns: usize,
) -> Result<(), FactorisationFailed> {
    let n = colptr.len().checked_sub(1).ok_or(FactorisationFailed)?;
    let pointers = colptr[0] == 0 && colptr[n] == rowval.len() && colptr.is_sorted();
    if columns != n || !pointers {
        return Err(FactorisationFailed);
    }
    let upper = (0..n).all(|c| rowval[colptr[c]..colptr[c + 1]].iter().all(|&r| r <= c));
    if upper {
        Ok(())
    } else {
        Err(FactorisationFailed)
    }
}

/// The ordering with the fewest operations for the pattern `(colptr, rowval)` of a system over
/// a horizon, column `c` at stage `stages[c]`: AMD's, or the windowed ordering of
/// [`ordering::windowed`] with the fewest where that saves more than
/// [`ordering::WINDOWS_MUST_SAVE`] of AMD's (where it saves less, the ordering and so the
/// rounding stay AMD's). Each candidate is counted without building its factor's pattern
/// ([`Symbolic::operations_of`]), and only the best so far is kept.
pub fn cheapest_ordering(
    colptr: &[usize],
    rowval: &[usize],
    stages: &[usize],
) -> Result<(Ordering, Vec<usize>), FactorisationFailed> {
    check_pattern(colptr, rowval, stages.len())?;
    let amd = ordering::amd(colptr, rowval)?;
    let to_beat =
        (1.0 - ordering::WINDOWS_MUST_SAVE) * Symbolic::operations_of(colptr, rowval, &amd);
    let mut best = (Ordering::Amd, to_beat, amd);
    let n_stages = stages.iter().max().map_or(0, |s| s + 1);
    let staged = ordering::StagedPattern::new(colptr, rowval, stages)?;
    for windows in ordering::window_counts(n_stages) {
        // A candidate that cannot be ordered is passed over: AMD's ordering stands.
        let Ok(perm) = staged.windowed(windows) else {
            continue;
        };
        let operations = Symbolic::operations_of(colptr, rowval, &perm);
        if operations < best.1 {
            best = (Ordering::Windows(windows), operations, perm);
        }
    }
    Ok((best.0, best.2))
}

/// The symbolic analysis of one ordering: the permuted entries, the supernodes and the rows of
/// each one's last column, and the operation count of a factorisation.
struct Symbolic {
    /// `perm[new] = old`.
    perm: Vec<usize>,
    /// Each input entry as `(column, row)` of the permuted lower triangle.
    entries: Vec<(usize, usize)>,
    first: Vec<usize>,
    column_rows: Vec<Vec<usize>>,
    operations: f64,
}

impl Symbolic {
    /// The operation count of a factorisation in the ordering `perm`, `Σ count_j²` over the
    /// columns' counts of rows below the diagonal, counted without building `L`'s pattern: the
    /// rows of `L`'s row `i` are the columns on the elimination tree's paths from the matrix's
    /// own entries of that row up to `i` (the row subtrees), so one walk per row counts them in
    /// `O(nnz(L))` time and `O(nnz(A))` memory. It equals [`Self::of`]'s count.
    fn operations_of(colptr: &[usize], rowval: &[usize], perm: &[usize]) -> f64 {
        let n = perm.len();
        let iperm = inverse(perm);
        let upper = Pattern::of(
            n,
            (0..n).flat_map(|c| {
                let iperm = &iperm;
                rowval[colptr[c]..colptr[c + 1]].iter().map(move |&r| {
                    let (a, b) = (iperm[r], iperm[c]);
                    (a.max(b), a.min(b))
                })
            }),
        );
        drop(iperm);
        let parent = elimination_tree(&upper);
        let mut count = vec![0_usize; n];
        let mut marker = vec![NONE; n];
        for i in 0..n {
            marker[i] = i;
            for &k in upper.column(i) {
                let mut j = k;
                while marker[j] != i {
                    marker[j] = i;
                    count[j] += 1;
                    j = parent[j];
                }
            }
        }
        count.iter().map(|&c| (c as f64).powi(2)).sum()
    }

    fn of(colptr: &[usize], rowval: &[usize], perm: Vec<usize>) -> Self {
        let n = perm.len();
        let iperm = inverse(&perm);
        let mut entries = Vec::with_capacity(rowval.len());
        for c in 0..n {
            for &r in &rowval[colptr[c]..colptr[c + 1]] {
                let (a, b) = (iperm[r], iperm[c]);
                entries.push((a.min(b), a.max(b)));
            }
        }
        let lower = Pattern::of(n, entries.iter().copied());
        let upper = Pattern::of(n, entries.iter().map(|&(col, row)| (row, col)));
        let parent = elimination_tree(&upper);
        drop(upper);
        let (first, column_rows) = supernodes(&lower, &parent);
        let operations = first
            .windows(2)
            .map(|s| {
                let (width, below_last) = (s[1] - s[0], column_rows[s[1] - 1].len());
                // Column q of the supernode has width − q − 1 + below_last rows below it.
                (0..width)
                    .map(|q| ((width - q - 1 + below_last) as f64).powi(2))
                    .sum::<f64>()
            })
            .sum();
        Symbolic {
            perm,
            entries,
            first,
            column_rows,
            operations,
        }
    }
}

/// The inverse of the permutation `perm`: `inverse(perm)[perm[i]] = i`.
fn inverse(perm: &[usize]) -> Vec<usize> {
    let mut iperm = vec![0; perm.len()];
    for (new, &old) in perm.iter().enumerate() {
        iperm[old] = new;
    }
    iperm
}

/// A CSC pattern built from `(column, row)` pairs, each column's rows ascending.
struct Pattern {
    start: Vec<usize>,
    rows: Vec<usize>,
}

impl Pattern {
    fn of(n: usize, entries: impl Iterator<Item = (usize, usize)> + Clone) -> Self {
        let mut start = vec![0; n + 1];
        for (c, _) in entries.clone() {
            start[c + 1] += 1;
        }
        for c in 0..n {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut rows = vec![0; start[n]];
        for (c, r) in entries {
            rows[fill[c]] = r;
            fill[c] += 1;
        }
        for c in 0..n {
            rows[start[c]..start[c + 1]].sort_unstable();
        }
        Pattern { start, rows }
    }

    fn column(&self, c: usize) -> &[usize] {
        &self.rows[self.start[c]..self.start[c + 1]]
    }
}

/// The elimination tree from the upper triangle's columns (Liu's algorithm, with path
/// compression): `parent[j]`, or [`NONE`] at a root.
fn elimination_tree(upper: &Pattern) -> Vec<usize> {
    let n = upper.start.len() - 1;
    let mut parent = vec![NONE; n];
    let mut ancestor = vec![NONE; n];
    for j in 0..n {
        for &i in upper.column(j) {
            let mut r = i;
            while r < j {
                let next = ancestor[r];
                ancestor[r] = j;
                if next == NONE {
                    parent[r] = j;
                    break;
                }
                r = next;
            }
        }
    }
    parent
}

/// The fundamental supernodes' first columns (and `n` at the end), and the rows of `L` below
/// the diagonal of each supernode's last column, ascending.
///
/// Column `j`'s rows are the matrix's own rows below the diagonal and its children's rows past
/// it; column `j + 1` joins `j`'s supernode when `pattern(j) = {j+1} ∪ pattern(j+1)` (its
/// parent, with one row fewer). A column's rows are dropped once its parent has them and it is
/// not its supernode's last: at Np = 168 they would be 14 MB. Merging further at the cost of
/// explicit zeros (CHOLMOD's relaxed rule) was measured and left out: on the Barcelona-size
/// systems it made the factorisation no faster at Np = 24 and 45 % slower at Np = 168.
fn supernodes(lower: &Pattern, parent: &[usize]) -> (Vec<usize>, Vec<Vec<usize>>) {
    let n = parent.len();
    // Each column's children as a linked list: the first, and each child's next sibling.
    let (mut first_child, mut next_sibling) = (vec![NONE; n], vec![NONE; n]);
    for j in (0..n).rev() {
        if parent[j] != NONE {
            next_sibling[j] = first_child[parent[j]];
            first_child[parent[j]] = j;
        }
    }
    let mut marker = vec![NONE; n];
    let mut patterns: Vec<Vec<usize>> = Vec::with_capacity(n);
    let mut first = Vec::new();
    let mut rows = Vec::new();
    for j in 0..n {
        marker[j] = j;
        rows.clear();
        for &r in lower.column(j) {
            if marker[r] != j {
                marker[r] = j;
                rows.push(r);
            }
        }
        let mut c = first_child[j];
        while c != NONE {
            for &r in &patterns[c] {
                if marker[r] != j {
                    marker[r] = j;
                    rows.push(r);
                }
            }
            c = next_sibling[c];
        }
        rows.sort_unstable();
        let joins = j > 0 && parent[j - 1] == j && patterns[j - 1].len() == rows.len() + 1;
        if joins {
            patterns[j - 1] = Vec::new();
        } else {
            first.push(j);
        }
        patterns.push(rows.clone());
    }
    first.push(n);
    (first, patterns)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Lcg;

    #[test]
    fn subtract_columns_is_the_same_to_the_bit_on_every_path() {
        let mut rng = Lcg(7);
        for len in [0, 1, 3, 4, 5, 8, 17, 33] {
            for n_cols in 0..10 {
                let (stride, offset) = (len + 3, 2);
                let panel: Vec<f64> = (0..stride * n_cols.max(1)).map(|_| rng.next()).collect();
                let coefficients: Vec<f64> = (0..n_cols).map(|_| rng.next()).collect();
                let start: Vec<f64> = (0..len).map(|_| rng.next()).collect();
                let (mut dispatched, mut plain) = (start.clone(), start.clone());
                subtract_columns(&mut dispatched, &panel, stride, offset, &coefficients);
                subtract_columns_plain(&mut plain, &panel, stride, offset, &coefficients);
                assert!(
                    crate::linalg::same_bits(&dispatched, &plain),
                    "{len} × {n_cols}"
                );
                // And the value, against the sum column by column.
                for (i, (&got, &s0)) in dispatched.iter().zip(&start).enumerate() {
                    let want = s0
                        - (0..n_cols)
                            .map(|k| coefficients[k] * panel[k * stride + offset + i])
                            .sum::<f64>();
                    assert!(
                        (got - want).abs() <= 1e-14 * (1.0 + want.abs()),
                        "{len} × {n_cols}"
                    );
                }
            }
        }
    }

    /// A random quasidefinite matrix `[H Aᵀ; A −D]` (H positive definite, D > 0) as a dense
    /// array and as the upper triangle's CSC pattern and values, with the pivot signs.
    fn quasidefinite(n: usize, m: usize, density: f64, seed: u64) -> QuasiDefinite {
        let mut rng = Lcg(seed);
        let size = n + m;
        let mut dense = vec![vec![0.0; size]; size];
        for i in 0..n {
            for j in 0..i {
                if rng.unit() < density {
                    set_symmetric(&mut dense, i, j, rng.unit() - 0.5);
                }
            }
        }
        // Diagonally dominant, so H is positive definite.
        for (i, row) in dense.iter_mut().enumerate().take(n) {
            let off: f64 = row[..n].iter().map(|v| v.abs()).sum();
            row[i] = off + 0.1 + rng.unit();
        }
        for r in n..n + m {
            for j in 0..n {
                if rng.unit() < density {
                    set_symmetric(&mut dense, r, j, rng.unit() - 0.5);
                }
            }
            set_symmetric(&mut dense, r, r, -(1e-3 + rng.unit()));
        }
        QuasiDefinite::from_dense(dense, n, m)
    }

    fn set_symmetric(dense: &mut [Vec<f64>], i: usize, j: usize, v: f64) {
        dense[i][j] = v;
        dense[j][i] = v;
    }

    struct QuasiDefinite {
        dense: Vec<Vec<f64>>,
        colptr: Vec<usize>,
        rowval: Vec<usize>,
        values: Vec<f64>,
        signs: Vec<i8>,
    }

    impl QuasiDefinite {
        /// The upper triangle of `dense` (`n` variables, then `m` rows) as a CSC pattern and
        /// values, the variables' pivots positive and the rows' negative.
        fn from_dense(dense: Vec<Vec<f64>>, n: usize, m: usize) -> Self {
            let (mut colptr, mut rowval, mut values) = (vec![0], Vec::new(), Vec::new());
            for c in 0..n + m {
                for (r, row) in dense.iter().enumerate().take(c + 1) {
                    if row[c] != 0.0 {
                        rowval.push(r);
                        values.push(row[c]);
                    }
                }
                colptr.push(rowval.len());
            }
            let mut signs = vec![1_i8; n];
            signs.extend(std::iter::repeat_n(-1_i8, m));
            QuasiDefinite {
                dense,
                colptr,
                rowval,
                values,
                signs,
            }
        }
    }

    const PLAIN: PivotRegularisation = PivotRegularisation {
        eps: 0.0,
        delta: 0.0,
    };

    fn residual(dense: &[Vec<f64>], x: &[f64], b: &[f64]) -> f64 {
        dense
            .iter()
            .zip(b)
            .map(|(row, bi)| (row.iter().zip(x).map(|(a, x)| a * x).sum::<f64>() - bi).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn solves_random_quasidefinite_systems() {
        for (seed, (n, m, density)) in [
            (10, 5, 0.3),
            (40, 25, 0.08),
            (60, 60, 0.03),
            (3, 0, 1.0),
            (1, 1, 1.0),
            (80, 10, 0.5),
        ]
        .into_iter()
        .enumerate()
        {
            let q = quasidefinite(n, m, density, seed as u64 + 1);
            let mut ldl = SupernodalLdl::new(&q.colptr, &q.rowval, &q.signs, PLAIN).unwrap();
            for round in 0..2 {
                // A second factorisation with scaled values reuses the analysis.
                let scale = 1.0 + round as f64;
                let values: Vec<f64> = q.values.iter().map(|v| v * scale).collect();
                let dense: Vec<Vec<f64>> = q
                    .dense
                    .iter()
                    .map(|row| row.iter().map(|v| v * scale).collect())
                    .collect();
                ldl.factor(&values).unwrap();
                assert_eq!(ldl.regularised(), 0);
                assert_eq!(ldl.positive_pivots(), n, "the inertia of [H Aᵀ; A −D]");
                let mut rng = Lcg(99 + seed as u64);
                let b: Vec<f64> = (0..n + m).map(|_| rng.unit() - 0.5).collect();
                let mut x = b.clone();
                ldl.solve(&mut x);
                let r = residual(&dense, &x, &b);
                assert!(r < 1e-10, "seed {seed}: residual {r:e}");
            }
        }
    }

    /// A stage-wise KKT system like the OCP's: `stages` blocks of `nx` states and `nu` inputs,
    /// each state row coupled to the previous stage's states and this stage's inputs, with a
    /// diagonal Hessian, bound rows and the dynamics as equality rows (diagonal `−δ`).
    fn stagewise(stages: usize, nx: usize, nu: usize, seed: u64) -> QuasiDefinite {
        let mut rng = Lcg(seed);
        let n = stages * (nx + nu);
        let m = stages * nx + n / 3;
        let size = n + m;
        let mut dense = vec![vec![0.0; size]; size];
        for (i, row) in dense.iter_mut().enumerate().take(n) {
            row[i] = 0.5 + rng.unit();
        }
        let var = |stage: usize, k: usize| stage * (nx + nu) + k;
        for stage in 0..stages {
            for t in 0..nx {
                let r = n + stage * nx + t;
                let mut entries = vec![(var(stage, t), 1.0)];
                if stage > 0 {
                    entries.push((var(stage - 1, t), -1.0));
                    entries.push((var(stage - 1, (t + 1) % nx), 0.1 * rng.unit()));
                }
                for u in 0..nu {
                    if rng.unit() < 0.4 {
                        entries.push((var(stage, nx + u), rng.unit() - 0.5));
                    }
                }
                for (c, v) in entries {
                    dense[r][c] = v;
                    dense[c][r] = v;
                }
                dense[r][r] = -1e-8;
            }
        }
        for b in 0..n / 3 {
            let (r, c) = (n + stages * nx + b, (b * 7) % n);
            dense[r][c] = 1.0;
            dense[c][r] = 1.0;
            dense[r][r] = -(0.01 + rng.unit());
        }
        QuasiDefinite::from_dense(dense, n, m)
    }

    #[test]
    fn agrees_with_qdldl_on_stagewise_systems() {
        use clarabel::algebra::CscMatrix;
        use clarabel::qdldl::{QDLDLFactorisation, QDLDLSettingsBuilder};
        for (seed, (stages, nx, nu)) in [(12, 4, 6), (30, 3, 5), (8, 10, 14)]
            .into_iter()
            .enumerate()
        {
            let q = stagewise(stages, nx, nu, seed as u64 + 11);
            let size = q.signs.len();
            let regularisation = PivotRegularisation {
                eps: 1e-14,
                delta: 1e-9,
            };
            let mut ldl =
                SupernodalLdl::new(&q.colptr, &q.rowval, &q.signs, regularisation).unwrap();
            ldl.factor(&q.values).unwrap();
            let matrix = CscMatrix::new(
                size,
                size,
                q.colptr.clone(),
                q.rowval.clone(),
                q.values.clone(),
            );
            let settings = QDLDLSettingsBuilder::default()
                .Dsigns(q.signs.clone())
                .regularize_eps(1e-14)
                .regularize_delta(1e-9)
                .build()
                .unwrap();
            let mut reference = QDLDLFactorisation::new(&matrix, Some(settings)).unwrap();
            assert_eq!(ldl.positive_pivots(), reference.positive_inertia());
            assert_eq!(ldl.regularised(), reference.regularize_count());
            assert_eq!(
                ldl.factor_nonzeros(),
                reference.nnzL(),
                "the same ordering and fill"
            );
            assert!(
                ldl.n_supernodes() < size,
                "seed {seed}: some columns share a supernode"
            );
            let mut rng = Lcg(5 + seed as u64);
            let b: Vec<f64> = (0..size).map(|_| rng.unit() - 0.5).collect();
            let (mut x, mut y) = (b.clone(), b.clone());
            ldl.solve(&mut x);
            reference.solve(&mut y);
            let scale = y.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let gap = x
                .iter()
                .zip(&y)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            // The equality rows' −1e-8 make the system ill-conditioned (about 1e8): the two
            // factorisations round differently.
            assert!(
                gap <= 1e-7 * scale,
                "seed {seed}: {gap:e} against {scale:e}"
            );
            assert!(residual(&q.dense, &x, &b) < 1e-8 * scale);
        }
    }

    /// `Σ count_j²` of `L`'s columns in the ordering `perm`, by eliminating a dense boolean
    /// copy of the pattern: the count against which the analysis is checked.
    fn dense_operations(q: &QuasiDefinite, perm: &[usize]) -> f64 {
        let size = perm.len();
        let mut filled: Vec<Vec<bool>> = (0..size)
            .map(|i| {
                (0..size)
                    .map(|j| q.dense[perm[i]][perm[j]] != 0.0)
                    .collect()
            })
            .collect();
        let mut operations = 0.0;
        for j in 0..size {
            let below: Vec<usize> = (j + 1..size).filter(|&i| filled[i][j]).collect();
            operations += (below.len() as f64).powi(2);
            for &a in &below {
                for &b in &below {
                    filled[a][b] = true;
                }
            }
        }
        operations
    }

    /// The operations the analysis counts, by the supernodes and by the row subtrees, are the
    /// dense elimination's, in AMD's ordering, in windowed ones and in a scrambled one.
    #[test]
    fn counts_the_operations_of_any_ordering() {
        let systems = [
            (quasidefinite(30, 12, 0.1, 3), false),
            (stagewise(24, 3, 4, 5), true),
        ];
        for (k, (q, over_stages)) in systems.into_iter().enumerate() {
            let size = q.signs.len();
            let mut perms = vec![ordering::amd(&q.colptr, &q.rowval).unwrap()];
            let mut scrambled: Vec<usize> = (0..size).collect();
            let mut rng = Lcg(17);
            for i in (1..size).rev() {
                scrambled.swap(i, (rng.unit() * (i + 1) as f64) as usize % (i + 1));
            }
            perms.push(scrambled);
            if over_stages {
                let stages = stagewise_stages(24, 3, 4);
                for windows in [2, 3] {
                    perms.push(ordering::windowed(&q.colptr, &q.rowval, &stages, windows).unwrap());
                }
            }
            for perm in perms {
                let want = dense_operations(&q, &perm);
                let by_supernodes = Symbolic::of(&q.colptr, &q.rowval, perm.clone()).operations;
                let by_rows = Symbolic::operations_of(&q.colptr, &q.rowval, &perm);
                assert_eq!(by_supernodes, want, "system {k}");
                assert_eq!(by_rows, want, "system {k}");
            }
        }
    }

    /// The stage of each column of [`stagewise`]`(stages, nx, nu)`: a stage's variables, then
    /// its dynamics rows, then the bound rows at the stage of their variable.
    fn stagewise_stages(stages: usize, nx: usize, nu: usize) -> Vec<usize> {
        let n = stages * (nx + nu);
        let mut stage: Vec<usize> = (0..n).map(|c| c / (nx + nu)).collect();
        stage.extend((0..stages * nx).map(|r| r / nx));
        stage.extend((0..n / 3).map(|b| ((b * 7) % n) / (nx + nu)));
        stage
    }

    /// Over a horizon the analysis keeps the cheapest of AMD's ordering and the windowed ones
    /// (AMD's unless one saves enough), and the factorisation solves the system in every one.
    #[test]
    fn keeps_the_cheapest_ordering_and_solves_in_each() {
        let regularisation = PivotRegularisation {
            eps: 1e-14,
            delta: 1e-9,
        };
        for (seed, (stages, nx, nu)) in [(96, 6, 3), (40, 12, 2), (20, 3, 3)]
            .into_iter()
            .enumerate()
        {
            let q = stagewise(stages, nx, nu, 23 + seed as u64);
            let stage = stagewise_stages(stages, nx, nu);
            let mut rng = Lcg(29);
            let b: Vec<f64> = (0..q.signs.len()).map(|_| rng.unit() - 0.5).collect();
            let solves = |ldl: &mut SupernodalLdl| {
                ldl.factor(&q.values).unwrap();
                assert_eq!(ldl.regularised(), 0);
                let mut x = b.clone();
                ldl.solve(&mut x);
                let scale = x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                let r = residual(&q.dense, &x, &b);
                assert!(
                    r < 1e-8 * scale,
                    "{stages} stages {:?}: {r:e}",
                    ldl.ordering()
                );
            };
            let mut amd =
                SupernodalLdl::new(&q.colptr, &q.rowval, &q.signs, regularisation).unwrap();
            assert_eq!(amd.ordering(), Ordering::Amd);
            solves(&mut amd);
            let mut cheapest = (
                Ordering::Amd,
                (1.0 - ordering::WINDOWS_MUST_SAVE) * amd.operations(),
            );
            for windows in ordering::window_counts(stages) {
                let perm = ordering::windowed(&q.colptr, &q.rowval, &stage, windows).unwrap();
                let used = Ordering::Windows(windows);
                let mut ldl = SupernodalLdl::with_ordering(
                    &q.colptr,
                    &q.rowval,
                    &q.signs,
                    regularisation,
                    used,
                    perm,
                )
                .unwrap();
                solves(&mut ldl);
                if ldl.operations() < cheapest.1 {
                    cheapest = (used, ldl.operations());
                }
            }
            let (chosen, perm) = cheapest_ordering(&q.colptr, &q.rowval, &stage).unwrap();
            let mut staged = SupernodalLdl::with_ordering(
                &q.colptr,
                &q.rowval,
                &q.signs,
                regularisation,
                chosen,
                perm,
            )
            .unwrap();
            assert_eq!(staged.ordering(), cheapest.0);
            if cheapest.0 != Ordering::Amd {
                assert_eq!(staged.operations(), cheapest.1);
            }
            solves(&mut staged);
        }
    }

    /// Patterns for the update schedule's tests: random sparse and dense ones, and stage-wise
    /// ones, with supernodes of one column and of several.
    fn schedule_test_systems() -> [QuasiDefinite; 5] {
        [
            quasidefinite(40, 25, 0.08, 3),
            quasidefinite(80, 10, 0.5, 4),
            quasidefinite(30, 30, 0.2, 8),
            stagewise(24, 3, 4, 5),
            stagewise(8, 6, 3, 10),
        ]
    }

    /// The analysis's update schedule, against what the factorisation needs: every supernode's
    /// rows below its columns pass to their supernodes in runs, each run once, in ascending
    /// order, and each run is listed with the supernode its rows are columns of.
    #[test]
    fn the_update_schedule_passes_every_row_below_a_panel_once() {
        let mut wider = 0;
        for (i, q) in schedule_test_systems().iter().enumerate() {
            let ldl = SupernodalLdl::new(&q.colptr, &q.rowval, &q.signs, PLAIN).unwrap();
            let n_supernodes = ldl.n_supernodes();
            // Each source's runs, in the schedule's order: (target, start, end).
            let mut runs = vec![Vec::new(); n_supernodes];
            for target in 0..n_supernodes {
                let range =
                    ldl.updates_start[target] as usize..ldl.updates_start[target + 1] as usize;
                for u in &ldl.updates[range] {
                    runs[u.source as usize].push((target, u.start as usize, u.end as usize));
                }
            }
            for (k, runs) in runs.iter().enumerate() {
                let k_rows = &ldl.rows[ldl.rows_start[k]..ldl.rows_start[k + 1]];
                let mut next = ldl.width(k);
                for &(target, start, end) in runs {
                    assert!(target > k, "system {i}: {k} updates an earlier {target}");
                    assert_eq!(start, next, "system {i}: supernode {k}'s runs leave a gap");
                    assert!(end > start, "system {i}: an empty run");
                    let (f, l) = (ldl.first[target], ldl.first[target + 1]);
                    assert!(k_rows[start..end].iter().all(|r| (f..l).contains(r)));
                    assert!(
                        !matches!(k_rows.get(end), Some(&r) if r < l),
                        "system {i}: a run stops short"
                    );
                    next = end;
                    wider += usize::from(ldl.width(k) > 1);
                }
                assert_eq!(
                    next,
                    k_rows.len(),
                    "system {i}: supernode {k}'s rows not all passed"
                );
            }
        }
        // Updates from supernodes of several columns are among them, not only one-column ones.
        assert!(wider > 0, "no update from a wider supernode");
    }

    /// The order of the schedule is the rounding's, so it is checked against the order found
    /// the plain way: each supernode keeps a stack of the supernodes waiting to update it (the
    /// latest on top), emptied when it is factored; a supernode waits for the supernode of its
    /// first row below its panel once it is factored, and for that of its next row after each
    /// update it makes.
    #[test]
    fn the_update_schedule_is_the_order_of_the_waiting_stacks() {
        for (i, q) in schedule_test_systems().iter().enumerate() {
            let ldl = SupernodalLdl::new(&q.colptr, &q.rowval, &q.signs, PLAIN).unwrap();
            let n_supernodes = ldl.n_supernodes();
            let mut supernode_of = vec![0; ldl.n];
            for s in 0..n_supernodes {
                supernode_of[ldl.first[s]..ldl.first[s + 1]].fill(s);
            }
            let rows_of = |s: usize| &ldl.rows[ldl.rows_start[s]..ldl.rows_start[s + 1]];
            // Per supernode, the stack of (source, its next row) waiting to update it.
            let mut waiting: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_supernodes];
            let mut expected = Vec::new();
            for s in 0..n_supernodes {
                let last = ldl.first[s + 1];
                while let Some((k, start)) = waiting[s].pop() {
                    let k_rows = rows_of(k);
                    let end = (start..k_rows.len())
                        .find(|&a| k_rows[a] >= last)
                        .unwrap_or(k_rows.len());
                    expected.push((s, k, start, end));
                    if end < k_rows.len() {
                        waiting[supernode_of[k_rows[end]]].push((k, end));
                    }
                }
                if let Some(&below) = rows_of(s).get(ldl.width(s)) {
                    waiting[supernode_of[below]].push((s, ldl.width(s)));
                }
            }
            let scheduled: Vec<_> = (0..n_supernodes)
                .flat_map(|s| {
                    let range = ldl.updates_start[s] as usize..ldl.updates_start[s + 1] as usize;
                    ldl.updates[range]
                        .iter()
                        .map(move |u| (s, u.source as usize, u.start as usize, u.end as usize))
                })
                .collect();
            assert!(!expected.is_empty());
            assert_eq!(scheduled, expected, "system {i}");
        }
    }

    #[test]
    fn finds_supernodes_in_a_dense_matrix() {
        let q = quasidefinite(12, 0, 1.0, 7);
        let ldl = SupernodalLdl::new(&q.colptr, &q.rowval, &q.signs, PLAIN).unwrap();
        assert_eq!(ldl.n_supernodes(), 1);
        assert_eq!(ldl.factor_nonzeros(), 12 * 11 / 2);
    }

    #[test]
    fn regularises_a_pivot_of_the_wrong_sign_and_counts_it() {
        // [1 2; 2 1] has a negative second pivot (1 − 4 = −3): with both signs positive it is
        // replaced by +delta.
        let (colptr, rowval, values) = (vec![0, 1, 3], vec![0, 0, 1], vec![1.0, 2.0, 1.0]);
        let regularisation = PivotRegularisation {
            eps: 1e-12,
            delta: 1e-7,
        };
        let mut ldl = SupernodalLdl::new(&colptr, &rowval, &[1, 1], regularisation).unwrap();
        ldl.factor(&values).unwrap();
        assert_eq!(ldl.regularised(), 1);
        assert_eq!(ldl.positive_pivots(), 2);
        // With the true signs nothing is replaced, and the solve is exact.
        let mut ldl = SupernodalLdl::new(&colptr, &rowval, &[1, -1], regularisation).unwrap();
        ldl.factor(&values).unwrap();
        assert_eq!(ldl.regularised(), 0);
        let mut x = vec![3.0, 3.0];
        ldl.solve(&mut x);
        assert!((x[0] - 1.0).abs() < 1e-15 && (x[1] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn refuses_a_zero_pivot_and_a_pattern_below_the_diagonal() {
        let mut ldl = SupernodalLdl::new(&[0, 1], &[0], &[1], PLAIN).unwrap();
        assert_eq!(ldl.factor(&[0.0]), Err(FactorisationFailed));
        assert!(SupernodalLdl::new(&[0, 2, 3], &[0, 1, 1], &[1, 1], PLAIN).is_err());
        assert!(
            SupernodalLdl::new(&[0, 2, 1], &[0, 0], &[1, 1], PLAIN).is_err(),
            "pointers"
        );
        assert!(
            SupernodalLdl::new(&[0, 1, 2], &[0, 1], &[1], PLAIN).is_err(),
            "signs"
        );
        assert!(
            ldl.factor(&[1.0, 2.0]).is_err(),
            "values of the wrong length"
        );
        let (colptr, rowval) = ([0, 1, 3], [0, 0, 1]);
        for perm in [vec![0, 0], vec![0], vec![2, 0]] {
            let ordering = Ordering::Windows(2);
            let got =
                SupernodalLdl::with_ordering(&colptr, &rowval, &[1, -1], PLAIN, ordering, perm);
            assert!(got.is_err(), "not a permutation");
        }
        assert!(cheapest_ordering(&colptr, &rowval, &[0]).is_err(), "stages");
    }
}
