//! Fill-reducing orderings for the sparse `LDLᵀ` ([`super::ldl`]): AMD on the whole pattern,
//! and, for a system over a horizon, AMD within windows of stages with the windows' separators
//! last.
//!
//! The Newton system of the stage-wise OCP without blocking is a grid: the network in one
//! direction, the horizon in the other. AMD finds a *network-major* ordering (it eliminates the
//! levels of one tank over the whole horizon, much as condensing does), whose fill grows faster
//! than the horizon: on the benchmark suite's Barcelona-size system the operations
//! (`Σ_j count_j²`) are 1.02e7 at Np = 24 and 9.2e8 at Np = 168 (on the network the generator
//! made before 2026-12-22 4.8e6 and 6.5e8, with `nnz(L)` 93 k and 1.62 M).
//! Eliminating *stage by stage* (as a Riccati recursion does) is linear in the horizon, but
//! each stage then carries every level and every actuator's last input, densely: 9.2e7
//! operations at Np = 24.
//!
//! [`windowed`] combines the two. The stages are cut into windows; a variable with a neighbour
//! in a later window is a *separator*, and once the separators are removed the windows are
//! disconnected. Each window's interior is ordered by AMD (network-major within the window),
//! one window after the other, and the separators come last, window by window. AMD sees the
//! window's interior together with the separators next to it, those joined into a clique, so
//! that it keeps the fill that reaches the separators small (a constrained ordering in the
//! manner of CAMD); the separators are then dropped from its order. At Np = 168 on the same
//! system six windows take 2.67e8 operations (1.75e8 on the earlier network, `nnz(L)` 1.10 M);
//! the closed loop's steps took a quarter to a third less time per iteration.
//!
//! Nested dissection in time (the stages halved recursively, each half's separator after both
//! halves) was tried and takes more: at Np = 168 3.9e8 operations with leaves of 12 or 16
//! stages and 6.8e8 with leaves of 8, against 2.67e8 for six flat windows. Every cut's
//! separator holds the levels and the inputs that cross it, and the more cuts, the more of them.
//!
//! Which ordering is used is decided by counting: [`super::ldl::cheapest_ordering`] counts
//! each candidate's operations and keeps AMD's ordering unless a windowed one saves more than
//! [`WINDOWS_MUST_SAVE`] of them; [`StagedOrdering`] makes that choice once per pattern.

use std::sync::{Arc, OnceLock};

use super::ldl;
use super::sparse_kkt::FactorisationFailed;

/// The stage of each variable of a system over a horizon, and the ordering chosen for its
/// pattern, shared by every system of that pattern: the first analysis chooses
/// ([`ldl::cheapest_ordering`]), the others take its permutation. The starts of an MPC step
/// solve the same Newton system side by side: on the Barcelona-size network at Np = 168 the
/// second start's analysis takes 0.09 s with the shared choice and 0.7 s choosing again, and
/// the closed loop peaked at 238 MiB against 254 (its candidates' transient memory).
///
/// Clones share the choice: every system given one must have the same pattern.
#[derive(Clone, Debug)]
pub struct StagedOrdering {
    variable_stages: Arc<[usize]>,
    chosen: Arc<OnceLock<Option<Chosen>>>,
}

/// An ordering and its permutation, `perm[new] = old`.
type Chosen = (Ordering, Vec<usize>);

impl StagedOrdering {
    pub fn new(variable_stages: Vec<usize>) -> Self {
        StagedOrdering {
            variable_stages: variable_stages.into(),
            chosen: Arc::default(),
        }
    }

    pub fn variable_stages(&self) -> &[usize] {
        &self.variable_stages
    }

    /// The ordering of the pattern `(colptr, rowval)`, its columns at `stages()` (called with
    /// the column stages where the choice is still to be made): chosen at the first call,
    /// the same (or the same failure) at every later one.
    pub fn of(
        &self,
        colptr: &[usize],
        rowval: &[usize],
        stages: impl FnOnce() -> Vec<usize>,
    ) -> Result<Chosen, FactorisationFailed> {
        self.chosen
            .get_or_init(|| ldl::cheapest_ordering(colptr, rowval, &stages()).ok())
            .clone()
            .ok_or(FactorisationFailed)
    }
}

/// The candidate numbers of windows, each tried where its windows are at least
/// [`MIN_WINDOW`] stages long (all but the last, which takes the stages left over).
pub const WINDOW_COUNTS: [usize; 5] = [2, 3, 4, 6, 8];

/// The shortest window tried, in stages: shorter ones leave more separators than interior.
pub const MIN_WINDOW: usize = 8;

/// The share of AMD's operations a windowed ordering must save (more than) to replace it:
/// where the two are close a change of ordering buys little time and still alters the rounding.
pub const WINDOWS_MUST_SAVE: f64 = 0.1;

/// Which ordering an analysis used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ordering {
    /// AMD on the whole pattern, with its default settings.
    Amd,
    /// [`windowed`] with this many windows.
    Windows(usize),
}

/// AMD (default settings) on the symmetric pattern whose upper triangle is `(colptr, rowval)`:
/// `perm[new] = old`.
pub fn amd(colptr: &[usize], rowval: &[usize]) -> Result<Vec<usize>, FactorisationFailed> {
    let n = colptr.len() - 1;
    if n == 0 {
        return Ok(Vec::new());
    }
    let (perm, _, _) =
        amd::order(n, colptr, rowval, &amd::Control::default()).map_err(|_| FactorisationFailed)?;
    Ok(perm)
}

/// The number of windows worth trying for stages `0..n_stages`.
pub fn window_counts(n_stages: usize) -> impl Iterator<Item = usize> {
    WINDOW_COUNTS
        .into_iter()
        .filter(move |&k| n_stages.div_ceil(k) >= MIN_WINDOW && k < n_stages)
}

/// The windowed ordering (see the module doc) of the symmetric pattern whose upper triangle is
/// `(colptr, rowval)`, each column `c` at stage `stages[c]`, the stages cut into `windows`
/// windows of `⌈n_stages / windows⌉` stages (the last takes what is left, and may be shorter or
/// empty): `perm[new] = old`.
pub fn windowed(
    colptr: &[usize],
    rowval: &[usize],
    stages: &[usize],
    windows: usize,
) -> Result<Vec<usize>, FactorisationFailed> {
    StagedPattern::new(colptr, rowval, stages)?.windowed(windows)
}

/// A pattern with the stage of each column, ready to be ordered in windows of any count (its
/// neighbour lists made once).
pub struct StagedPattern<'a> {
    stages: &'a [usize],
    n_stages: usize,
    neighbours: Neighbours,
}

impl<'a> StagedPattern<'a> {
    /// The symmetric pattern whose upper triangle is `(colptr, rowval)`, column `c` at stage
    /// `stages[c]`.
    pub fn new(
        colptr: &[usize],
        rowval: &[usize],
        stages: &'a [usize],
    ) -> Result<Self, FactorisationFailed> {
        if stages.len() != colptr.len() - 1 {
            return Err(FactorisationFailed);
        }
        Ok(StagedPattern {
            stages,
            n_stages: stages.iter().max().map_or(0, |s| s + 1),
            neighbours: Neighbours::of(colptr, rowval),
        })
    }

    /// [`windowed`] with `windows` windows.
    pub fn windowed(&self, windows: usize) -> Result<Vec<usize>, FactorisationFailed> {
        if windows == 0 {
            return Err(FactorisationFailed);
        }
        let (stages, neighbours) = (self.stages, &self.neighbours);
        let n = stages.len();
        let length = self.n_stages.div_ceil(windows).max(1);
        let window: Vec<usize> = stages.iter().map(|s| s / length).collect();
        let separator: Vec<bool> = (0..n)
            .map(|c| {
                neighbours
                    .of_column(c)
                    .iter()
                    .any(|&d| window[d] > window[c])
            })
            .collect();
        // Every column once, window by window: the interiors, then the separators.
        let mut by_window: Vec<Vec<usize>> = vec![Vec::new(); windows];
        for c in 0..n {
            by_window[window[c]].push(c);
        }
        let mut perm = Vec::with_capacity(n);
        let mut local = vec![NONE; n];
        for columns in &by_window {
            let interior: Vec<usize> = columns.iter().copied().filter(|&c| !separator[c]).collect();
            perm.extend(interior_order(
                &interior, &separator, neighbours, &mut local,
            )?);
        }
        for columns in &by_window {
            perm.extend(columns.iter().copied().filter(|&c| separator[c]));
        }
        Ok(perm)
    }
}

/// Whether `perm` holds each of `0..n` once.
pub fn is_permutation(perm: &[usize], n: usize) -> bool {
    let mut seen = vec![false; n];
    perm.len() == n
        && perm
            .iter()
            .all(|&p| p < n && !std::mem::replace(&mut seen[p], true))
}

/// No column.
const NONE: usize = usize::MAX;

/// AMD's order of `interior`, seen together with the separators next to it joined into a
/// clique (`local` is scratch: `NONE` everywhere on entry and on return).
fn interior_order(
    interior: &[usize],
    separator: &[bool],
    neighbours: &Neighbours,
    local: &mut [usize],
) -> Result<Vec<usize>, FactorisationFailed> {
    let mut columns = interior.to_vec();
    for (i, &c) in interior.iter().enumerate() {
        local[c] = i;
    }
    for &c in interior {
        for &d in neighbours.of_column(c) {
            if separator[d] && local[d] == NONE {
                local[d] = columns.len();
                columns.push(d);
            }
        }
    }
    // The upper triangle of the local pattern: each column's neighbours before it, the
    // separators all joined, and the diagonal.
    let mut lists: Vec<Vec<usize>> = vec![Vec::new(); columns.len()];
    for (i, &c) in columns.iter().enumerate() {
        lists[i].extend(
            neighbours
                .of_column(c)
                .iter()
                .map(|&d| local[d])
                .filter(|&j| j < i),
        );
        if i >= interior.len() {
            lists[i].extend(interior.len()..i);
        }
        lists[i].push(i);
        lists[i].sort_unstable();
        lists[i].dedup();
    }
    let mut colptr = Vec::with_capacity(columns.len() + 1);
    colptr.push(0);
    let mut rowval = Vec::new();
    for list in &lists {
        rowval.extend_from_slice(list);
        colptr.push(rowval.len());
    }
    drop(lists);
    // AMD's default settings may treat a large separator clique as dense rows and order them
    // apart: the interior's order is then less constrained, which costs only operations (and
    // the counting in `cheapest_ordering` judges it).
    let order = amd(&colptr, &rowval)?;
    for &c in &columns {
        local[c] = NONE;
    }
    Ok(order
        .into_iter()
        .filter(|&i| i < interior.len())
        .map(|i| columns[i])
        .collect())
}

/// Each column's neighbours in a symmetric pattern (both triangles, no diagonal).
struct Neighbours {
    start: Vec<usize>,
    list: Vec<usize>,
}

impl Neighbours {
    fn of(colptr: &[usize], rowval: &[usize]) -> Self {
        let n = colptr.len() - 1;
        let mut count = vec![0; n + 1];
        for c in 0..n {
            for &r in &rowval[colptr[c]..colptr[c + 1]] {
                if r != c {
                    count[r + 1] += 1;
                    count[c + 1] += 1;
                }
            }
        }
        for c in 0..n {
            count[c + 1] += count[c];
        }
        let mut fill = count.clone();
        let mut list = vec![0; count[n]];
        for c in 0..n {
            for &r in &rowval[colptr[c]..colptr[c + 1]] {
                if r != c {
                    list[fill[r]] = c;
                    fill[r] += 1;
                    list[fill[c]] = r;
                    fill[c] += 1;
                }
            }
        }
        Neighbours { start: count, list }
    }

    fn of_column(&self, c: usize) -> &[usize] {
        &self.list[self.start[c]..self.start[c + 1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The upper triangle of a grid of `width` columns over `stages` stages: each column
    /// coupled to its left and right neighbour and to itself one stage later.
    fn grid(width: usize, stages: usize) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
        let index = |s: usize, w: usize| s * width + w;
        let (mut colptr, mut rowval, mut stage) = (vec![0], Vec::new(), Vec::new());
        for s in 0..stages {
            for w in 0..width {
                // Ascending: the column one stage earlier, the left neighbour, the diagonal.
                if s > 0 {
                    rowval.push(index(s - 1, w));
                }
                if w > 0 {
                    rowval.push(index(s, w - 1));
                }
                rowval.push(index(s, w));
                colptr.push(rowval.len());
                stage.push(s);
            }
        }
        (colptr, rowval, stage)
    }

    #[test]
    fn windows_order_every_column_once_with_the_separators_last() {
        let (width, stages) = (5, 40);
        let (colptr, rowval, stage) = grid(width, stages);
        let n = width * stages;
        for windows in [1, 2, 4, 7] {
            let perm = windowed(&colptr, &rowval, &stage, windows).unwrap();
            assert!(is_permutation(&perm, n), "{windows} windows");
            // The separators are the last stage of each window but the last: they end the
            // order, window by window.
            let length = stages.div_ceil(windows);
            let separators: Vec<usize> = (0..n)
                .filter(|&c| (stage[c] + 1) % length == 0 && stage[c] + 1 < stages)
                .collect();
            assert_eq!(
                perm[n - separators.len()..],
                separators[..],
                "{windows} windows"
            );
            // The interiors come window by window.
            let interior_windows: Vec<usize> = perm[..n - separators.len()]
                .iter()
                .map(|&c| stage[c] / length)
                .collect();
            assert!(interior_windows.is_sorted(), "{windows} windows");
        }
    }

    #[test]
    fn window_counts_keep_windows_long_enough() {
        assert_eq!(window_counts(24).collect::<Vec<_>>(), vec![2, 3]);
        assert_eq!(window_counts(168).collect::<Vec<_>>(), vec![2, 3, 4, 6, 8]);
        assert_eq!(window_counts(8).count(), 0);
    }

    #[test]
    fn refuses_stages_of_the_wrong_length() {
        let (colptr, rowval, stage) = grid(3, 4);
        assert!(windowed(&colptr, &rowval, &stage[1..], 2).is_err());
        assert!(windowed(&colptr, &rowval, &stage, 0).is_err());
    }
}
