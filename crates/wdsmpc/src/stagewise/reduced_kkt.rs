//! The interior point's Newton system on the stage-wise OCP, with the levels, the band slacks
//! and every inequality row eliminated: what is left to factor is a system in the blocked
//! quantities `b` and the junction balance alone.
//!
//! The full system ([`SparseKkt`]) has one column per variable and per row: on the
//! Barcelona-size network some 22 000 columns, most of them levels, slacks and their bounds,
//! though the blocked strategies leave only a few hundred degrees of freedom. Its structure
//! allows an exact elimination, in four steps:
//!
//! 1. **Inequality rows.** A coupled row `r` (diagonal `−D_r`, `D_r = s_r / y_r > 0`) gives
//!    `y_r = (a_r dx − rhs_r) / D_r`, so it adds `a_r a_rᵀ / D_r` to the Hessian and
//!    `a_r rhs_r / D_r` to the right-hand side. Every inequality row lies within one *group* of
//!    variables: the `b` entries of one actuator (input bounds), or the level and the two band
//!    slacks of one tank after one step (level bounds, bands, `ξ ≥ 0`). The objective's Hessian
//!    is block-diagonal over the same groups, so the eliminated Hessian `B̂` is too. A solve
//!    handles the six rows of each step and tank where it passes over the steps and tanks, and
//!    the input bounds in passes over the rows.
//! 2. **Band slacks.** Within a step–tank group, the slacks `ξ` are eliminated by the Schur
//!    complement of their 2 × 2 block: a scalar curvature `h̃` on the level's step and a
//!    right-hand side `r̃`.
//! 3. **Levels.** The dynamics rows `dy_j − dy_{j−1} + w_j·db = rd_j` give
//!    `dy_j = RD_j − W_j·db`, with `W_j = Σ_{j'≤j} w_{j'}` and `RD_j` the cumulative right-hand
//!    side. Per tank `t`, `W_{j,t} = −F_t ⊗ C_j` (the tank's row of `F = Ts A⁻¹ B_u` on the free
//!    actuators times the cumulative blocking row `C_j = Σ_{j'≤j} S_{j'}`). The levels'
//!    stationarity `h̃ dy_j + λ_j − λ_{j+1} = r̃_j` gives each dynamics multiplier by a backward
//!    sum, and what remains for `db` is
//!
//!    ```text
//!    (B̂_bb + Σ_t F_tF_tᵀ ⊗ M_t) db + Eᵀμ = r̂_b + Σ_t F_t ⊗ Σ_j C_j (r̃_{j,t} − h̃_{j,t} RD_{j,t})
//!    E db = r_E                         M_t = Σ_j h̃_{j,t} C_jᵀ C_j   (nb × nb)
//!    ```
//! 4. **The reduced system** above is factored by [`SparseKkt`] (the supernodal `LDLᵀ`, one
//!    symbolic analysis per structure): `nb · nu` columns and the balance rows. Its blocks couple two actuators
//!    only where they feed the same tank.
//!
//! The solution is then carried back through the four steps. It is the full system's solution,
//! so the interior point's iterates are the same, to rounding, with either system. The solves
//! are not refined: on eight Barcelona-size plans one refinement step against the full system
//! changed neither the objectives nor the iteration count (258 against 259 in all), at the cost
//! of a second solve and a product with the full system per solve; where rows reach their bounds
//! the residual left is smaller than the refined full system's (unit tests below).

use std::collections::HashMap;
use std::sync::Arc;

use super::{OuterTerms, Row, StagewiseStructure, LANES};
use crate::linalg;
use crate::solver::interior_point::NewtonSystem;
use crate::solver::qp::{Constraints, RowMajor};
use crate::solver::sparse_kkt::{FactorisationFailed, Refinement, RowTerm, SparseKkt};

/// Where a variable sits in the block-diagonal `B̂`: its group's first entry in the flat block
/// storage, the group's size and the variable's index in the group.
#[derive(Clone, Copy, Debug)]
struct Place {
    offset: usize,
    size: usize,
    local: usize,
}

impl Place {
    /// The slot of entry `(self, other)` of the group's block (both in the same group).
    fn slot(&self, other: &Place) -> usize {
        self.offset + self.local * self.size + other.local
    }
}

/// A term `coefficient · M_t[i][k]` of the reduced matrix at `slot`.
#[derive(Clone, Copy, Debug)]
struct TankTerm {
    slot: usize,
    coefficient: f64,
    /// `i · nb + k`.
    ik: usize,
}

/// The entries of the six inequality rows of step and tank `k`, which lie on its level `y` and
/// its band slacks `ξ_lo`, `ξ_hi` alone: the level's upper and lower bound (`[y]`, `[y]`), the
/// lower and upper band (`[y, ξ_lo]`, `[y, ξ_hi]`) and the slacks' bounds (`[ξ_lo]`, `[ξ_hi]`),
/// in that order. The rows are checked against the layout the structure builds: four level and
/// band rows per step and tank from row `first`, then one `ξ ≥ 0` row per slack column, the
/// lower slacks' first (`stages` steps and tanks in all); `cols` is `[y, ξ_lo, ξ_hi]`.
fn stage_entries(
    rows: &RowMajor,
    first: usize,
    stages: usize,
    k: usize,
    cols: [usize; 3],
) -> [f64; 8] {
    let [y, lo, hi] = cols;
    let (level, slack) = (first + 4 * k, first + 4 * stages);
    let indices = [
        level,
        level + 1,
        level + 2,
        level + 3,
        slack + k,
        slack + stages + k,
    ];
    let patterns: [&[usize]; 6] = [&[y], &[y], &[y, lo], &[y, hi], &[lo], &[hi]];
    let mut entries = [0.0; 8];
    let mut next = 0;
    for (r, pattern) in indices.into_iter().zip(patterns) {
        let (row_cols, row_vals) = rows.row(r);
        assert_eq!(row_cols, pattern, "stage-wise row layout: row {r}");
        entries[next..next + row_vals.len()].copy_from_slice(row_vals);
        next += row_vals.len();
    }
    entries
}

/// A coupled row's right-hand side over its diagonal, `rhs_r / D_r`, which step 1 carries into
/// the `x` block along `a_r`; `None` for a row left out of the system.
fn carried(t: &RowTerm, rhs_r: f64) -> Option<f64> {
    t.coupled.then(|| rhs_r / t.diagonal)
}

/// A row's multiplier from its product `a_r dx`: `(a_r dx − rhs_r) / D_r` for a coupled row,
/// `−rhs_r / D_r` for one left out.
fn multiplier_of(t: &RowTerm, product: f64, rhs_r: f64) -> f64 {
    if t.coupled {
        (product - rhs_r) / t.diagonal
    } else {
        -rhs_r / t.diagonal
    }
}

/// `a_r x` over a row's products `v_i x_i`, summed as [`RowMajor::entries_dot`] sums them.
fn row_sum<const N: usize>(products: [f64; N]) -> f64 {
    products.into_iter().sum()
}

/// The term `a_r a_rᵀ` of every inequality row in the flat block storage: the slots and the
/// coefficient products `v_i v_k` of each pair of the row's entries, in the row's order.
///
/// The slots are stored relative to the row's group, and rows with the same pairs there (the
/// input bounds of every actuator at one step, the same six rows of every step and tank) share
/// one *pattern*. On the Barcelona-size network under idib: 28 patterns of 649 pairs for the
/// 13 728 rows at Np = 24, against 142 110 pairs stored row by row; 172 patterns for 96 096
/// rows at Np = 168, against 1 035 510 pairs (16 MB streamed per factorisation). The pairs are
/// the same and met in the same order, so the sums are the same to the bit. At Np = 168 the
/// elimination took 172 ms of a 3-step idib loop against 214.
#[derive(Clone, Debug, Default)]
struct RowPairs {
    /// Per inequality row: its group's first slot and its pattern.
    rows: Vec<(usize, usize)>,
    /// Pattern `p`'s pairs are `pairs[start[p]..start[p + 1]]`: `(slot − group's first, v_i v_k)`.
    start: Vec<usize>,
    pairs: Vec<(usize, f64)>,
}

impl RowPairs {
    /// From each row's group's first slot and its pairs (slots relative to it), in row order.
    fn of(rows: impl Iterator<Item = (usize, Vec<(usize, f64)>)>) -> Self {
        let mut known: HashMap<Vec<(usize, u64)>, usize> = HashMap::new();
        let mut out = RowPairs {
            start: vec![0],
            ..RowPairs::default()
        };
        for (offset, pairs) in rows {
            let key = pairs.iter().map(|&(l, v)| (l, v.to_bits())).collect();
            let next = out.start.len() - 1;
            let pattern = *known.entry(key).or_insert(next);
            if pattern == next {
                out.pairs.extend(pairs);
                out.start.push(out.pairs.len());
            }
            out.rows.push((offset, pattern));
        }
        out
    }

    fn pattern(&self, p: usize) -> &[(usize, f64)] {
        &self.pairs[self.start[p]..self.start[p + 1]]
    }

    /// Every slot a row's pairs reach.
    fn slots(&self) -> impl Iterator<Item = usize> + '_ {
        self.rows.iter().flat_map(|&(offset, p)| {
            self.pattern(p)
                .iter()
                .map(move |&(local, _)| offset + local)
        })
    }
}

/// No slot: an entry below the diagonal of a block, kept once above it.
const NONE: usize = usize::MAX;

/// The reduced Newton system of a [`StagewiseStructure`] (see the module doc).
pub struct ReducedKkt {
    n: usize,
    n_b: usize,
    nu: usize,
    nb: usize,
    np: usize,
    nt: usize,
    n_balance: usize,
    n_eq: usize,
    /// The rows, the structure's own (how each entered the current factorisation is the
    /// caller's: the `terms` passed to the factorisation, passed again to each solve).
    rows: Arc<RowMajor>,
    /// `B̂`: one dense `nb × nb` block per actuator, then one 3 × 3 block (level, lower and
    /// upper band slack) per step and tank (step-major), all row-major.
    blocks: Vec<f64>,
    stage_offset: usize,
    /// The entries of the six inequality rows of every step and tank ([`stage_entries`]; the
    /// structure gives each step and tank the same, `new` checks it), which a solve handles in
    /// passes over the steps and tanks: one copy, where one per step and tank streamed
    /// 64 bytes more per step and tank through each pass. The rows before `first_stage_row`
    /// (the input bounds) go through the passes over the rows.
    stage_entries: [f64; 8],
    first_stage_row: usize,
    /// Per entry of the Hessian's pattern, its slot in `blocks` and its mirror's (or `NONE`).
    p_slots: Vec<[usize; 2]>,
    /// The terms `a_r a_rᵀ` of the inequality rows in `blocks`, as [`RowPairs`].
    pairs: RowPairs,
    /// Per step and tank (step-major): `h̃`, and `G_ξξ⁻¹` (2 × 2, row-major).
    curvature: Vec<f64>,
    slack_inverse: Vec<[f64; 4]>,
    /// `C_j` (np × nb, row-major).
    cumulative: Vec<f64>,
    /// The terms of `Σ_j h̃_j C_jᵀ C_j` entry by entry, over the nonzeros of each `C_j`.
    cumulative_outer: OuterTerms,
    /// Per tank, the free actuators feeding it and their `F` coefficient.
    feeds: Vec<Vec<(usize, f64)>>,
    /// Per tank, where `F_tF_tᵀ ⊗ M_t` goes in the reduced matrix.
    tank_terms: Vec<Vec<TankTerm>>,
    /// Per actuator, the reduced matrix's slot of each entry `(i, k)` of its block (`NONE`
    /// below the diagonal), row-major.
    actuator_slots: Vec<usize>,
    reduced_values: Vec<f64>,
    /// The tanks some free actuator feeds (those with `tank_terms`).
    fed_tanks: Vec<usize>,
    /// `M_t` of `LANES` tanks at a time, and those tanks' `h̃` step by step.
    m_t: Vec<[f64; LANES]>,
    tank_curvature: Vec<[f64; LANES]>,
    reduced: SparseKkt,
    /// Buffers of one solve.
    work: Work,
}

/// What one solve writes on its way, kept between solves.
#[derive(Default)]
struct Work {
    rx: Vec<f64>,
    r_tilde: Vec<f64>,
    rd: Vec<f64>,
    reduced_rhs: Vec<f64>,
    reduced_sol: Vec<f64>,
    /// Per tank, nb entries.
    per_block: Vec<f64>,
    /// Per tank, the dynamics multiplier of the step after.
    lambda_next: Vec<f64>,
    /// `a_r dx` per inequality row (`r − n_eq`).
    row_products: Vec<f64>,
}

impl ReducedKkt {
    pub fn new(s: &StagewiseStructure) -> Self {
        let (np, nt, nu, nb) = (s.horizon, s.n_tanks, s.n_inputs, s.n_blocks);
        let (n, n_b, n_eq) = (s.n_x, s.n_b(), s.n_equalities);
        let mut places = vec![
            Place {
                offset: 0,
                size: 0,
                local: 0
            };
            n
        ];
        for i in 0..nb {
            for a in 0..nu {
                places[s.b_col(i, a)] = Place {
                    offset: a * nb * nb,
                    size: nb,
                    local: i,
                };
            }
        }
        let stage_offset = nu * nb * nb;
        let mut stage_cols = Vec::with_capacity(np * nt);
        for j in 0..np {
            for t in 0..nt {
                let offset = stage_offset + 9 * (j * nt + t);
                let cols = [s.y_col(j, t), s.slack_col(0, j, t), s.slack_col(1, j, t)];
                stage_cols.push(cols);
                for (local, c) in cols.into_iter().enumerate() {
                    places[c] = Place {
                        offset,
                        size: 3,
                        local,
                    };
                }
            }
        }
        let rows = s.row_major.clone();
        let n_balance = s.rows.iter().filter(|r| **r == Row::Balance).count();
        // The elimination rests on the structure's layout: the balance rows, then the dynamics
        // rows step by step, and every inequality row and Hessian entry within one group.
        assert_eq!(n_eq, n_balance + np * nt, "stage-wise row layout");
        // The level, band and slack rows come last, after the input bounds, which lie on the
        // blocked quantities alone.
        let first_stage_row = s
            .rows
            .iter()
            .position(|r| matches!(r, Row::LevelUpper { .. }))
            .unwrap_or(rows.n_rows());
        assert_eq!(
            first_stage_row + 6 * np * nt,
            rows.n_rows(),
            "stage-wise row layout"
        );
        assert!(
            (n_eq..first_stage_row).all(|r| rows.row(r).0.iter().all(|&c| c < n_b)),
            "stage-wise row layout: an input bound off the blocked quantities"
        );
        // The levels, then the lower and then the upper band slacks, each step-major, last.
        let stages = np * nt;
        assert!(
            (0..stages).all(|k| stage_cols[k] == [n_b + k, n_b + stages + k, n_b + 2 * stages + k])
                && n == n_b + 3 * stages,
            "stage-wise column layout"
        );
        let entries_of = |k: usize| stage_entries(&rows, first_stage_row, stages, k, stage_cols[k]);
        let stage_entries = if stages > 0 { entries_of(0) } else { [0.0; 8] };
        assert!(
            (0..stages).all(|k| linalg::same_bits(&entries_of(k), &stage_entries)),
            "stage-wise row layout: the level, band and slack rows differ between stages"
        );
        let same_group = |c1: usize, c2: usize| places[c1].offset == places[c2].offset;
        let mut p_slots = Vec::with_capacity(s.p_rowval.len());
        for c in 0..n {
            for k in s.p_colptr[c]..s.p_colptr[c + 1] {
                let r = s.p_rowval[k];
                assert!(same_group(r, c), "Hessian entry across groups");
                let (pr, pc) = (places[r], places[c]);
                let mirror = if r == c { NONE } else { pc.slot(&pr) };
                p_slots.push([pr.slot(&pc), mirror]);
            }
        }
        let pairs = RowPairs::of((n_eq..rows.n_rows()).map(|r| {
            let (cols, vals) = rows.row(r);
            let offset = cols.first().map_or(0, |&c| places[c].offset);
            let mut row_pairs = Vec::with_capacity(cols.len() * cols.len());
            for (&c1, &v1) in cols.iter().zip(vals) {
                for (&c2, &v2) in cols.iter().zip(vals) {
                    assert!(same_group(c1, c2), "inequality row across groups");
                    row_pairs.push((places[c1].slot(&places[c2]) - offset, v1 * v2));
                }
            }
            (offset, row_pairs)
        }));
        let mut cumulative = vec![0.0; np * nb];
        for j in 0..np {
            if j > 0 {
                let (done, row) = cumulative.split_at_mut(j * nb);
                row[..nb].copy_from_slice(&done[(j - 1) * nb..]);
            }
            for &(i, v) in &s.s_terms[j] {
                cumulative[j * nb + i] += v;
            }
        }
        let cumulative_terms: Vec<Vec<(usize, f64)>> = cumulative
            .chunks(nb)
            .map(|c| {
                c.iter()
                    .copied()
                    .enumerate()
                    .filter(|(_, v)| *v != 0.0)
                    .collect()
            })
            .collect();
        let f = &s.dynamics.f_u;
        let feeds: Vec<Vec<(usize, f64)>> = (0..nt)
            .map(|t| {
                (0..nu)
                    .filter(|&a| s.is_free(a) && f[(t, a)] != 0.0)
                    .map(|a| (a, f[(t, a)]))
                    .collect()
            })
            .collect();
        // The reduced pattern: each actuator's own block where `B̂` has entries (all of it
        // where the actuator feeds a tank), and a dense block for every pair of actuators
        // feeding the same tank. `entries` numbers each upper entry in the order met.
        let col = |i: usize, a: usize| i * nu + a;
        let mut entries: HashMap<(usize, usize), usize> = HashMap::new();
        let mut entry = |r: usize, c: usize| {
            let key = (r.min(c), r.max(c));
            let next = entries.len();
            *entries.entry(key).or_insert(next)
        };
        let mut own = vec![false; nu * nb * nb];
        for slot in p_slots.iter().flatten().copied().chain(pairs.slots()) {
            if slot < stage_offset {
                own[slot] = true;
            }
        }
        for &(a, _) in feeds.iter().flatten() {
            own[a * nb * nb..(a + 1) * nb * nb].fill(true);
        }
        let mut actuator_slots = vec![NONE; nu * nb * nb];
        for a in 0..nu {
            for i in 0..nb {
                for k in i..nb {
                    let (ik, ki) = (a * nb * nb + i * nb + k, a * nb * nb + k * nb + i);
                    if i == k || own[ik] || own[ki] {
                        actuator_slots[ik] = entry(col(i, a), col(k, a));
                    }
                }
            }
        }
        let mut tank_terms: Vec<Vec<TankTerm>> = Vec::with_capacity(nt);
        for tank in &feeds {
            let mut terms = Vec::new();
            for (p, &(ap, fp)) in tank.iter().enumerate() {
                for &(aq, fq) in &tank[p..] {
                    for i in 0..nb {
                        let first_k = if ap == aq { i } else { 0 };
                        for k in first_k..nb {
                            terms.push(TankTerm {
                                slot: entry(col(i, ap), col(k, aq)),
                                coefficient: fp * fq,
                                ik: i * nb + k,
                            });
                        }
                    }
                }
            }
            tank_terms.push(terms);
        }
        // The upper CSC pattern of the reduced matrix; entries renumbered to their position.
        let mut keys: Vec<((usize, usize), usize)> = entries.into_iter().collect();
        keys.sort_unstable_by_key(|&((r, c), _)| (c, r));
        let mut position = vec![0; keys.len()];
        let mut colptr = vec![0; n_b + 1];
        let mut rowval = Vec::with_capacity(keys.len());
        for (k, &((r, c), numbered)) in keys.iter().enumerate() {
            position[numbered] = k;
            rowval.push(r);
            colptr[c + 1] = k + 1;
        }
        for c in 0..n_b {
            colptr[c + 1] = colptr[c + 1].max(colptr[c]);
        }
        for t in tank_terms.iter_mut().flatten() {
            t.slot = position[t.slot];
        }
        for slot in actuator_slots.iter_mut().filter(|s| **s != NONE) {
            *slot = position[*slot];
        }
        let balance_rows: Vec<Vec<(usize, f64)>> = (0..n_balance)
            .map(|r| {
                let (cols, vals) = rows.row(r);
                cols.iter().copied().zip(vals.iter().copied()).collect()
            })
            .collect();
        let balance = Constraints::from_rows(n_b, &balance_rows);
        let reduced_values = vec![0.0; rowval.len()];
        // The reduced system is refined as part of the full one, not on its own.
        let unrefined = Refinement {
            tolerance: 0.0,
            max_steps: 0,
        };
        let reduced = SparseKkt::new(colptr, rowval, &balance, unrefined);
        let fed_tanks = (0..nt).filter(|&t| !tank_terms[t].is_empty()).collect();
        ReducedKkt {
            n,
            n_b,
            nu,
            nb,
            np,
            nt,
            n_balance,
            n_eq,
            rows,
            blocks: vec![0.0; stage_offset + 9 * np * nt],
            stage_offset,
            stage_entries,
            first_stage_row,
            p_slots,
            pairs,
            curvature: vec![0.0; np * nt],
            slack_inverse: vec![[0.0; 4]; np * nt],
            cumulative,
            cumulative_outer: OuterTerms::of(&cumulative_terms, nb),
            feeds,
            tank_terms,
            actuator_slots,
            reduced_values,
            fed_tanks,
            m_t: Vec::with_capacity(nb * nb),
            tank_curvature: Vec::with_capacity(np),
            reduced,
            work: Work::default(),
        }
    }

    /// The size of the system [`SparseKkt`] factors here: `nb · nu` plus the balance rows.
    pub fn reduced_dimension(&self) -> usize {
        self.n_b + self.n_balance
    }

    /// First slot of the block of tank `t` after step `j`.
    fn stage_block(&self, j: usize, t: usize) -> usize {
        self.stage_offset + 9 * (j * self.nt + t)
    }

    /// The columns of step and tank `k`'s level and its lower and upper band slack: the
    /// levels, then the lower and then the upper slacks, each step-major, after `b` (the
    /// layout `new` checks against the structure's `y_col` and `slack_col`).
    fn stage_cols(&self, k: usize) -> [usize; 3] {
        let stages = self.np * self.nt;
        [
            self.n_b + k,
            self.n_b + stages + k,
            self.n_b + 2 * stages + k,
        ]
    }

    /// Step 1 for the level, band and slack rows, in a pass over the steps and tanks: each
    /// coupled row's `a_r rhs_r / D_r` added to `rx` on its level and slacks (for each column,
    /// its rows in row order, as a pass over the rows adds them).
    fn stage_rows_forward(&self, terms: &[RowTerm], rhs: &[f64], rx: &mut [f64]) {
        let (n, stages, e) = (self.n, self.np * self.nt, &self.stage_entries);
        let (level, slack) = (self.first_stage_row, self.first_stage_row + 4 * stages);
        let (ry, rest) = rx[n - 3 * stages..].split_at_mut(stages);
        let (rlo, rhi) = rest.split_at_mut(stages);
        let level_rows = terms[level..slack]
            .chunks_exact(4)
            .zip(rhs[n + level..n + slack].chunks_exact(4));
        let slack_rows = |side: usize| {
            let range = slack + side * stages..slack + (side + 1) * stages;
            terms[range.clone()]
                .iter()
                .zip(&rhs[n + range.start..n + range.end])
        };
        for ((((terms, rhs4), (tl, rl)), (th, rh)), (y, (lo, hi))) in level_rows
            .zip(slack_rows(0))
            .zip(slack_rows(1))
            .zip(ry.iter_mut().zip(rlo.iter_mut().zip(rhi.iter_mut())))
        {
            if let Some(s) = carried(&terms[0], rhs4[0]) {
                *y += e[0] * s;
            }
            if let Some(s) = carried(&terms[1], rhs4[1]) {
                *y += e[1] * s;
            }
            if let Some(s) = carried(&terms[2], rhs4[2]) {
                *y += e[2] * s;
                *lo += e[3] * s;
            }
            if let Some(s) = carried(&terms[3], rhs4[3]) {
                *y += e[4] * s;
                *hi += e[5] * s;
            }
            if let Some(s) = carried(tl, *rl) {
                *lo += e[6] * s;
            }
            if let Some(s) = carried(th, *rh) {
                *hi += e[7] * s;
            }
        }
    }

    /// Step 1 back for the level, band and slack rows, in a pass over the steps and tanks at the
    /// solved levels and slacks in `sol`: each row's product `a_r dx` into `products` (indexed
    /// `r − n_eq`) and its multiplier into `sol`.
    fn stage_rows_back(
        &self,
        terms: &[RowTerm],
        rhs: &[f64],
        sol: &mut [f64],
        products: &mut [f64],
    ) {
        let (n, stages, e) = (self.n, self.np * self.nt, &self.stage_entries);
        let (level, slack) = (self.first_stage_row, self.first_stage_row + 4 * stages);
        let (x, multipliers) = sol.split_at_mut(n);
        let (y, rest) = x[n - 3 * stages..].split_at(stages);
        let (lo, hi) = rest.split_at(stages);
        let (level_products, slack_products) =
            products[level - self.n_eq..].split_at_mut(4 * stages);
        let (level_multipliers, slack_multipliers) = multipliers[level..].split_at_mut(4 * stages);
        // The level and band rows, four per step and tank.
        for ((((&y, (&lo, &hi)), p4), m4), (terms, rhs4)) in y
            .iter()
            .zip(lo.iter().zip(hi))
            .zip(level_products.chunks_exact_mut(4))
            .zip(level_multipliers.chunks_exact_mut(4))
            .zip(
                terms[level..slack]
                    .chunks_exact(4)
                    .zip(rhs[n + level..n + slack].chunks_exact(4)),
            )
        {
            let row_products = [
                row_sum([e[0] * y]),
                row_sum([e[1] * y]),
                row_sum([e[2] * y, e[3] * lo]),
                row_sum([e[4] * y, e[5] * hi]),
            ];
            for q in 0..4 {
                p4[q] = row_products[q];
                m4[q] = multiplier_of(&terms[q], row_products[q], rhs4[q]);
            }
        }
        // The slacks' rows, the lower slacks' first.
        let slack_values = lo.iter().map(|v| (v, e[6]));
        let slack_values = slack_values.chain(hi.iter().map(|v| (v, e[7])));
        for ((((&v, entry), p), m), (t, &rhs_r)) in slack_values
            .zip(slack_products.iter_mut())
            .zip(slack_multipliers.iter_mut())
            .zip(terms[slack..].iter().zip(&rhs[n + slack..]))
        {
            let product = row_sum([entry * v]);
            *p = product;
            *m = multiplier_of(t, product, rhs_r);
        }
    }

    /// One solve through the elimination into `sol`.
    fn solve_once(&mut self, terms: &[RowTerm], rhs: &[f64], sol: &mut [f64]) {
        let (n, nb, nu, np, nt) = (self.n, self.nb, self.nu, self.np, self.nt);
        let mut w = std::mem::take(&mut self.work);
        let n_eq = self.n_eq;
        let RowMajor { start, col, val } = &*self.rows;
        // Per inequality row: how it entered the factorisation, its right-hand side and the
        // range of its entries.
        let inequalities = || {
            terms[n_eq..]
                .iter()
                .zip(&rhs[n + n_eq..])
                .zip(start[n_eq..].windows(2))
                .map(|((t, &rhs_r), range)| (t, rhs_r, range[0]..range[1]))
        };
        // Step 1: the inequality rows' right-hand sides move into the x block, the input bounds'
        // in a pass over the rows, the level, band and slack rows' in one over the steps and
        // tanks.
        w.rx.clear();
        w.rx.extend_from_slice(&rhs[..n]);
        let n_generic = self.first_stage_row - n_eq;
        for (t, rhs_r, range) in inequalities().take(n_generic) {
            if let Some(scale) = carried(t, rhs_r) {
                for (&c, v) in col[range.clone()].iter().zip(&val[range]) {
                    w.rx[c] += v * scale;
                }
            }
        }
        self.stage_rows_forward(terms, rhs, &mut w.rx);
        // Step 2: r̃ = r_y − G_yξ G_ξξ⁻¹ r_ξ per step and tank; step 3: RD_j, the dynamics
        // rows' right-hand sides summed up to step j.
        w.r_tilde.resize(np * nt, 0.0);
        w.rd.resize(np * nt, 0.0);
        // In the same pass, per tank, `Σ_j C_j (r̃_{j,t} − h̃_{j,t} RD_{j,t})` (nb entries
        // each), summed over the steps in order.
        w.per_block.clear();
        w.per_block.resize(nt * nb, 0.0);
        for j in 0..np {
            let c = &self.cumulative[j * nb..(j + 1) * nb];
            for t in 0..nt {
                let (g, k) = (self.stage_block(j, t), j * nt + t);
                let [y, lower, upper] = self.stage_cols(k);
                let inv = self.slack_inverse[k];
                let rs = [w.rx[lower], w.rx[upper]];
                let solved = [
                    inv[0] * rs[0] + inv[1] * rs[1],
                    inv[2] * rs[0] + inv[3] * rs[1],
                ];
                let (yl, yh) = (self.blocks[g + 1], self.blocks[g + 2]);
                w.r_tilde[k] = w.rx[y] - yl * solved[0] - yh * solved[1];
                let before = if j > 0 { w.rd[k - nt] } else { 0.0 };
                w.rd[k] = before + rhs[n + self.n_balance + k];
                let e0 = w.r_tilde[k] - self.curvature[k] * w.rd[k];
                linalg::axpy(e0, c, &mut w.per_block[t * nb..(t + 1) * nb]);
            }
        }
        // The reduced right-hand side: r̂_b + Σ_t F_t ⊗ Σ_j C_j (r̃_{j,t} − h̃_{j,t} RD_{j,t}).
        w.reduced_rhs.clear();
        w.reduced_rhs.extend_from_slice(&w.rx[..self.n_b]);
        w.reduced_rhs.extend_from_slice(&rhs[n..n + self.n_balance]);
        for (feeds, per_block) in self.feeds.iter().zip(w.per_block.chunks_exact(nb)) {
            for &(a, fa) in feeds {
                for (i, v) in per_block.iter().enumerate() {
                    w.reduced_rhs[i * nu + a] += fa * v;
                }
            }
        }
        // Step 4: the reduced system, its solution into db and the balance multipliers.
        if self.reduced.solve_into(&w.reduced_rhs, &mut w.reduced_sol) {
            let reduced = &w.reduced_sol;
            sol[..self.n_b].copy_from_slice(&reduced[..self.n_b]);
            sol[n..n + self.n_balance].copy_from_slice(&reduced[self.n_b..]);
        } else {
            sol.fill(f64::NAN);
        }
        // Back: each level from db, the slacks from the level, the dynamics multipliers by a
        // backward sum over the steps (each tank's `F_t db` first, then the steps backwards and
        // the tanks within each, so that a step's levels and multipliers are written in order).
        w.per_block.fill(0.0);
        for (feeds, per_block) in self.feeds.iter().zip(w.per_block.chunks_exact_mut(nb)) {
            for &(a, fa) in feeds {
                for (i, v) in per_block.iter_mut().enumerate() {
                    *v += fa * sol[i * nu + a];
                }
            }
        }
        w.lambda_next.clear();
        w.lambda_next.resize(nt, 0.0);
        for j in (0..np).rev() {
            let c = &self.cumulative[j * nb..(j + 1) * nb];
            for t in 0..nt {
                let k = j * nt + t;
                let dy = w.rd[k] + linalg::dot(c, &w.per_block[t * nb..(t + 1) * nb]);
                let g = self.stage_block(j, t);
                let [y, lower, upper] = self.stage_cols(k);
                let inv = self.slack_inverse[k];
                let rs = [
                    w.rx[lower] - self.blocks[g + 3] * dy,
                    w.rx[upper] - self.blocks[g + 6] * dy,
                ];
                sol[y] = dy;
                sol[lower] = inv[0] * rs[0] + inv[1] * rs[1];
                sol[upper] = inv[2] * rs[0] + inv[3] * rs[1];
                let lambda = w.r_tilde[k] - self.curvature[k] * dy + w.lambda_next[t];
                sol[n + self.n_balance + k] = lambda;
                w.lambda_next[t] = lambda;
            }
        }
        // Step 1 back: the inequality rows' products `a_r dx` and multipliers, the level, band and
        // slack rows' in a pass over the steps and tanks, then the input bounds'.
        w.row_products.resize(self.rows.n_rows() - n_eq, f64::NAN);
        self.stage_rows_back(terms, rhs, sol, &mut w.row_products);
        let (x, multipliers) = sol.split_at_mut(n);
        for (((t, rhs_r, range), product), multiplier) in inequalities()
            .take(n_generic)
            .zip(w.row_products.iter_mut())
            .zip(&mut multipliers[n_eq..])
        {
            *product = self.rows.entries_dot(range, x);
            *multiplier = multiplier_of(t, *product, rhs_r);
        }
        self.work = w;
    }

    /// Steps 1 and 2 of the factorisation: `B̂` block by block from the Hessian `p_values`,
    /// then `h̃` and `G_ξξ⁻¹`.
    fn eliminate_rows_and_slacks(
        &mut self,
        p_values: &[f64],
        terms: &[RowTerm],
    ) -> Result<(), FactorisationFailed> {
        self.blocks.fill(0.0);
        for (slots, &value) in self.p_slots.iter().zip(p_values) {
            self.blocks[slots[0]] += value;
            if slots[1] != NONE {
                self.blocks[slots[1]] += value;
            }
        }
        let inequalities = terms[self.n_eq..].iter();
        for (t, &(offset, pattern)) in inequalities.zip(&self.pairs.rows) {
            if !t.coupled {
                continue;
            }
            let weight = 1.0 / t.diagonal;
            let block = &mut self.blocks[offset..];
            for &(local, product) in self.pairs.pattern(pattern) {
                block[local] += weight * product;
            }
        }
        for k in 0..self.np * self.nt {
            let g = self.stage_offset + 9 * k;
            let b = &self.blocks[g..g + 9];
            let (ll, lh, hh) = (b[4], b[5], b[8]);
            let det = ll * hh - lh * lh;
            if !(ll > 0.0 && det > 0.0 && det.is_finite()) {
                return Err(FactorisationFailed);
            }
            let inv = [hh / det, -lh / det, -lh / det, ll / det];
            let (yl, yh) = (b[1], b[2]);
            self.curvature[k] =
                b[0] - (yl * (inv[0] * yl + inv[1] * yh) + yh * (inv[2] * yl + inv[3] * yh));
            self.slack_inverse[k] = inv;
        }
        Ok(())
    }

    /// Step 3 of the factorisation: the reduced matrix, `B̂_bb` plus each tank's
    /// `F_tF_tᵀ ⊗ M_t`.
    fn assemble_reduced(&mut self) {
        let nt = self.nt;
        self.reduced_values.fill(0.0);
        for (&slot, &value) in self.actuator_slots.iter().zip(&self.blocks) {
            if slot != NONE {
                self.reduced_values[slot] += value;
            }
        }
        // `LANES` tanks at a time: `M_t = Σ_j h̃_{j,t} C_jᵀ C_j` for each, over the nonzeros of
        // each `C_j` (the terms left out are exact zeros), side by side; then each tank's terms
        // in tank order.
        for tanks in self.fed_tanks.chunks(LANES) {
            self.tank_curvature.clear();
            self.tank_curvature.extend((0..self.np).map(|j| {
                let mut lanes = [0.0; LANES];
                for (lane, &t) in lanes.iter_mut().zip(tanks) {
                    *lane = self.curvature[j * nt + t];
                }
                lanes
            }));
            self.m_t.clear();
            self.m_t.resize(self.nb * self.nb, [0.0; LANES]);
            self.cumulative_outer
                .add_to_lanes(&mut self.m_t, &self.tank_curvature);
            for (l, &t) in tanks.iter().enumerate() {
                for term in &self.tank_terms[t] {
                    self.reduced_values[term.slot] += term.coefficient * self.m_t[term.ik][l];
                }
            }
        }
    }
}

impl NewtonSystem for ReducedKkt {
    fn factor(&mut self, p_values: &[f64], terms: &[RowTerm]) -> Result<(), FactorisationFailed> {
        assert_eq!(terms.len(), self.rows.n_rows(), "one term per row");
        let (equalities, inequalities) = terms.split_at(self.n_eq);
        let valid = equalities.iter().all(|t| t.coupled && t.diagonal == 0.0)
            && inequalities.iter().all(|t| !t.coupled || t.diagonal > 0.0);
        if !valid {
            return Err(FactorisationFailed);
        }
        self.eliminate_rows_and_slacks(p_values, terms)?;
        self.assemble_reduced();
        self.reduced.factor(&self.reduced_values, |_| RowTerm {
            coupled: true,
            diagonal: 0.0,
        })
    }

    fn solve_into(&mut self, terms: &[RowTerm], rhs: &[f64], sol: &mut Vec<f64>) -> bool {
        assert_eq!(terms.len(), self.rows.n_rows(), "one term per row");
        // The solve writes every entry: a vector of the right length is not cleared first.
        if sol.len() != rhs.len() {
            sol.clear();
            sol.resize(rhs.len(), 0.0);
        }
        self.solve_once(terms, rhs, sol);
        linalg::all_finite(sol)
    }
    /// Each solve passes over every row to eliminate and recover them, so a corrector costs a
    /// good part of a factorisation: on four Barcelona idib plans they saved 7 % of the
    /// iterations and none of the instructions (3.90e9 against 3.88e9).
    fn solves_are_cheap(&self) -> bool {
        false
    }
    /// What is eliminated has its right inertia by construction (the inequality rows, the
    /// levels against the dynamics rows) or by a check (the slacks' 2 × 2 blocks), so the
    /// reduced system's inertia decides.
    fn inertia_is_right(&self) -> bool {
        self.reduced.inertia_is_right()
    }
    /// Barcelona idib, 16 plans: 514 → 451 iterations with the same objectives; 4 plans:
    /// 3.82e9 → 3.32e9 instructions.
    fn exact_curvature_pays(&self) -> bool {
        true
    }
    /// Every inequality row's product from the last solve's step 1 back.
    fn inequality_row_products(&self) -> Option<&[f64]> {
        Some(&self.work.row_products)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocking::{BlockingMap, Strategy};
    use crate::config::Problem;
    use crate::generate::{generate, GenerateSettings};
    use crate::solver::ordering::Ordering;
    use crate::solver::sparse_kkt::kkt_residual;

    /// A deterministic stream of numbers in [0, 1) (xorshift).
    struct Stream(u64);

    impl Stream {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn structure(tanks: usize, strategy: Strategy) -> StagewiseStructure {
        structure_over(tanks, strategy, None)
    }

    /// [`structure`] over `horizon` steps instead of the configuration's (without its block
    /// lengths, so for strategies that need none).
    fn structure_over(
        tanks: usize,
        strategy: Strategy,
        horizon: Option<usize>,
    ) -> StagewiseStructure {
        structure_over_seed(tanks, 3, strategy, horizon)
    }

    /// [`structure_over`] on the network generated from `seed`.
    fn structure_over_seed(
        tanks: usize,
        seed: u64,
        strategy: Strategy,
        horizon: Option<usize>,
    ) -> StagewiseStructure {
        let spec = generate(&GenerateSettings::scaled(tanks, seed)).expect("generates");
        let problem = Problem::from_toml(&spec.to_toml()).expect("valid");
        let c = &problem.controller;
        let map = match horizon {
            Some(horizon) => BlockingMap::new(strategy, horizon, None),
            None => BlockingMap::new(strategy, c.horizon, c.block_lengths.as_deref()),
        }
        .expect("map");
        StagewiseStructure::new(
            &problem.network,
            problem.scenario.sample_time_h,
            &c.weights,
            &c.slack_penalty,
            map,
        )
    }

    /// Both Newton systems of `s` for random Hessian values, barrier diagonals `10^[lo, hi)`
    /// and a random right-hand side; the pump bounds left out as the interior point leaves them.
    /// Returns the full solution, the reduced one and each one's residual in the exact system.
    fn both_solutions(s: &StagewiseStructure, seed: u64, lo: f64, hi: f64) -> [(Vec<f64>, f64); 2] {
        let (p_values, terms, rhs) = random_system(s, seed, lo, hi);
        solutions_of(s, &p_values, &terms, &rhs)
    }

    /// [`both_solutions`] of the system `p_values`, `terms`, `rhs`.
    fn solutions_of(
        s: &StagewiseStructure,
        p_values: &[f64],
        terms: &[RowTerm],
        rhs: &[f64],
    ) -> [(Vec<f64>, f64); 2] {
        let mut full = SparseKkt::new(
            s.p_colptr.clone(),
            s.p_rowval.clone(),
            &s.constraints,
            EXACT,
        );
        full.factor(p_values, |r| terms[r]).expect("full factors");
        let mut reduced = ReducedKkt::new(s);
        assert!(reduced.reduced_dimension() < s.n_x / 2);
        NewtonSystem::factor(&mut reduced, p_values, terms).expect("reduced factors");
        let residual = |sol: &[f64]| newton_residual(s, p_values, terms, rhs, sol);
        let want = full.solve(rhs).expect("full solves");
        let got = NewtonSystem::solve(&mut reduced, terms, rhs).expect("reduced solves");
        let (rw, rg) = (residual(&want), residual(&got));
        [(want, rw), (got, rg)]
    }

    /// The largest entry of the residual of `sol` in the full Newton system of `s`.
    fn newton_residual(
        s: &StagewiseStructure,
        p_values: &[f64],
        terms: &[RowTerm],
        rhs: &[f64],
        sol: &[f64],
    ) -> f64 {
        let pattern = (&s.p_colptr[..], &s.p_rowval[..], p_values);
        crate::linalg::norm_inf(&kkt_residual(pattern, &s.row_major, terms, rhs, sol))
    }

    /// The full system's solves refined to the last digits: the reference solution.
    const EXACT: Refinement = Refinement {
        tolerance: 1e-15,
        max_steps: 10,
    };

    /// Random Hessian values, row terms and right-hand side for the Newton systems of `s`.
    fn random_system(
        s: &StagewiseStructure,
        seed: u64,
        lo: f64,
        hi: f64,
    ) -> (Vec<f64>, Vec<RowTerm>, Vec<f64>) {
        let mut random = Stream(0x9e37_79b9_7f4a_7c15 ^ seed);
        let p_values: Vec<f64> = (0..s.n_x)
            .flat_map(|c| (s.p_colptr[c]..s.p_colptr[c + 1]).map(move |k| (c, k)))
            .map(|(c, k)| {
                if s.p_rowval[k] == c {
                    1.0 + random.next()
                } else {
                    0.1 * (random.next() - 0.5)
                }
            })
            .collect();
        let m = s.constraints.n_rows();
        let terms: Vec<RowTerm> = (0..m)
            .map(|r| {
                let diagonal = 10f64.powf(lo + (hi - lo) * random.next());
                match (r < s.n_equalities, s.pump_bound[r]) {
                    (true, _) => RowTerm {
                        coupled: true,
                        diagonal: 0.0,
                    },
                    (false, true) => RowTerm {
                        coupled: false,
                        diagonal: 1.0,
                    },
                    (false, false) => RowTerm {
                        coupled: true,
                        diagonal,
                    },
                }
            })
            .collect();
        let rhs: Vec<f64> = (0..s.n_x + m).map(|_| random.next() - 0.5).collect();
        (p_values, terms, rhs)
    }

    const CASES: [(usize, Strategy); 5] = [
        (4, Strategy::Idib),
        (8, Strategy::Idib),
        (8, Strategy::None),
        (8, Strategy::Dib),
        (8, Strategy::Ib),
    ];

    /// That `got` is `want` to 1e-9 of its size.
    fn assert_agrees(got: &[f64], want: &[f64], case: &str) {
        let worst = got
            .iter()
            .zip(want)
            .map(|(g, w)| (g - w).abs())
            .fold(0.0, f64::max);
        let scale = crate::linalg::norm_inf(want);
        assert!(
            worst <= 1e-9 * scale,
            "{case}: largest difference {worst:.3e} (scale {scale:.3e})"
        );
    }

    /// Level, band and slack rows left out of the system (as a condensed row is) go through
    /// the solve's passes over the steps and tanks apart from the others: with every fifth
    /// inequality row left out of both systems, the solutions still agree.
    #[test]
    fn solves_the_full_system_with_rows_left_out() {
        for (k, (tanks, strategy)) in CASES.into_iter().enumerate() {
            let s = structure(tanks, strategy);
            let (p_values, mut terms, rhs) = random_system(&s, 40 + k as u64, -6.0, 2.0);
            for r in (s.n_equalities..terms.len()).step_by(5) {
                terms[r] = RowTerm {
                    coupled: false,
                    diagonal: 1.0,
                };
            }
            let [(want, _), (got, _)] = solutions_of(&s, &p_values, &terms, &rhs);
            assert_agrees(&got, &want, &format!("{tanks} tanks {strategy:?}"));
        }
    }

    /// With barrier diagonals over eight decades, the reduced system's solution (unrefined, as
    /// the interior point uses it) is the full system's ([`SparseKkt`], refined to 1e-15) to
    /// 1e-9 of its size.
    #[test]
    fn solves_the_full_system() {
        for (k, (tanks, strategy)) in CASES.into_iter().enumerate() {
            let s = structure(tanks, strategy);
            let [(want, _), (got, _)] = both_solutions(&s, k as u64, -6.0, 2.0);
            assert_agrees(&got, &want, &format!("{tanks} tanks {strategy:?}"));
        }
    }

    /// The products `a_r dx` the solve hands to the interior point are those of its solution on
    /// every inequality row, coupled or left out of the system (the pump bounds): the same sums,
    /// so equal to the last bit. A solve into a used vector (not cleared first) gives the same
    /// solution.
    #[test]
    fn hands_over_the_row_products_of_its_solution() {
        let s = structure(4, Strategy::Idib);
        let p_values: Vec<f64> = (0..s.n_x)
            .flat_map(|c| (s.p_colptr[c]..s.p_colptr[c + 1]).map(move |k| (c, k)))
            .map(|(c, k)| if s.p_rowval[k] == c { 2.0 } else { 0.01 })
            .collect();
        let m = s.constraints.n_rows();
        let terms: Vec<RowTerm> = (0..m)
            .map(|r| RowTerm {
                coupled: r < s.n_equalities || !s.pump_bound[r],
                diagonal: if r < s.n_equalities { 0.0 } else { 0.5 },
            })
            .collect();
        let mut reduced = ReducedKkt::new(&s);
        NewtonSystem::factor(&mut reduced, &p_values, &terms).expect("factors");
        let mut random = Stream(7);
        let rhs: Vec<f64> = (0..s.n_x + m).map(|_| random.next() - 0.5).collect();
        let sol = NewtonSystem::solve(&mut reduced, &terms, &rhs).expect("solves");
        // A vector of the right length is not cleared first: the solve writes every entry.
        let mut reused = vec![f64::NAN; rhs.len()];
        assert!(NewtonSystem::solve_into(
            &mut reduced,
            &terms,
            &rhs,
            &mut reused
        ));
        assert!(reused
            .iter()
            .zip(&sol)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let products = reduced
            .inequality_row_products()
            .expect("the reduced system has them");
        let rows = &s.row_major;
        assert_eq!(products.len(), m - s.n_equalities);
        assert!(s.pump_bound.iter().any(|&p| p), "some rows are left out");
        for r in s.n_equalities..m {
            let got = products[r - s.n_equalities];
            assert_eq!(
                got.to_bits(),
                rows.row_dot(r, &sol[..s.n_x]).to_bits(),
                "row {r} (left out: {})",
                s.pump_bound[r]
            );
        }
    }

    /// The full Newton system of `s` (random values, `seed`) factored and solved in AMD's
    /// ordering and in the one its stages' analysis chooses: each system with its solution and
    /// that solution's residual in the exact system.
    fn amd_and_chosen(s: &StagewiseStructure, seed: u64) -> [(SparseKkt, Vec<f64>, f64); 2] {
        let (p_values, terms, rhs) = random_system(s, seed, -6.0, 2.0);
        let new = || {
            SparseKkt::new(
                s.p_colptr.clone(),
                s.p_rowval.clone(),
                &s.constraints,
                EXACT,
            )
        };
        [new(), new().over_stages(s.kkt_ordering.clone())].map(|mut kkt| {
            kkt.factor(&p_values, |r| terms[r]).expect("factors");
            let sol = kkt.solve(&rhs).expect("solves");
            let residual = newton_residual(s, &p_values, &terms, &rhs, &sol);
            (kkt, sol, residual)
        })
    }

    /// Over a week without blocking the full Newton system is ordered in windows of stages, and
    /// its solution is AMD's to 1e-9 of its size, both as accurate. On six generated 32-tank
    /// networks the windows take fewer than half of AMD's operations in all. AMD's count varies
    /// much more with the network than the windows' do. Measured, windows against AMD
    /// (seeds 1–6): 4.87e7/1.27e8, 2.58e7/9.45e7, 4.79e7/8.72e7, 2.53e7/9.19e7, 3.21e7/2.90e8,
    /// 3.46e7/8.32e7: 0.28 of AMD's 7.76e8 in all, each between 0.11 and 0.55 of AMD's.
    /// At 16 tanks they save 0–56 %, and at 8 tanks AMD is kept for four seeds of six.
    #[test]
    fn orders_a_week_in_windows_of_stages() {
        let (mut amd_total, mut windowed_total) = (0.0, 0.0);
        for seed in 1..=6 {
            let s = structure_over_seed(32, seed, Strategy::None, Some(168));
            let [(amd, want, want_residual), (windowed, got, got_residual)] = amd_and_chosen(&s, 5);
            assert_eq!(amd.ordering(), Some(Ordering::Amd));
            assert!(
                matches!(windowed.ordering(), Some(Ordering::Windows(_))),
                "seed {seed}: {:?}",
                windowed.ordering()
            );
            let (amd_operations, windowed_operations) = (amd.operations(), windowed.operations());
            assert!(
                windowed_operations < amd_operations,
                "seed {seed}: {windowed_operations:e} against AMD's {amd_operations:e}"
            );
            amd_total += amd_operations;
            windowed_total += windowed_operations;
            let scale = crate::linalg::norm_inf(&want);
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (g - w).abs())
                .fold(0.0, f64::max);
            assert!(
                worst <= 1e-9 * scale,
                "seed {seed}: largest difference {worst:e} (scale {scale:e})"
            );
            let allowed = 1e-12 * scale.max(1.0);
            assert!(
                got_residual <= allowed && want_residual <= allowed,
                "seed {seed}: residuals {got_residual:e} (windows) and {want_residual:e} (AMD)"
            );
        }
        assert!(
            windowed_total < 0.5 * amd_total,
            "{windowed_total:e} against AMD's {amd_total:e}"
        );
    }

    /// With diagonals down to 1e-10 (rows at their bound at the end of a solve) the system is
    /// ill-conditioned: the reduced solution (unrefined) still leaves a residual no larger than
    /// 1e-12 of the solution's size, and no larger than the refined full system's.
    #[test]
    fn stays_accurate_when_rows_reach_their_bounds() {
        for (k, (tanks, strategy)) in CASES.into_iter().enumerate() {
            let s = structure(tanks, strategy);
            let [(_, full), (got, reduced)] = both_solutions(&s, 100 + k as u64, -10.0, 2.0);
            let scale = crate::linalg::norm_inf(&got);
            assert!(
                reduced <= 1e-12 * scale.max(1.0) && reduced <= full.max(1e-12),
                "{tanks} tanks {strategy:?}: residual {reduced:.3e} (full {full:.3e}, solution {scale:.3e})"
            );
        }
    }
}
