//! The blocking maps for lengths [1, 2, 3, 4, 5, 9] against matrices written out by hand, and
//! their invariants on random lengths (proptest).

mod common;

use proptest::prelude::*;
use wdsmpc::blocking::{block_starts, uniform_lengths, BlockingMap, Strategy};

const LENGTHS: [usize; 6] = [1, 2, 3, 4, 5, 9];

fn matrix_of(map: &BlockingMap) -> Vec<Vec<f64>> {
    (0..map.s.rows()).map(|j| map.s.row(j).to_vec()).collect()
}

fn assert_matrix_eq(got: &[Vec<f64>], want: &[Vec<f64>], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: rows");
    for (j, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(g.len(), w.len(), "{what}: columns of row {j}");
        for (i, (a, b)) in g.iter().zip(w).enumerate() {
            assert!((a - b).abs() < 1e-14, "{what}[{j}][{i}] = {a}, want {b}");
        }
    }
}

/// The block indicator M̄ for [1,2,3,4,5,9]: row j has a one in the column of its block.
fn indicator_by_hand() -> Vec<Vec<f64>> {
    let block_of_step = [
        0, // step 0
        1, 1, // steps 1–2
        2, 2, 2, // 3–5
        3, 3, 3, 3, // 6–9
        4, 4, 4, 4, 4, // 10–14
        5, 5, 5, 5, 5, 5, 5, 5, 5, // 15–23
    ];
    block_of_step
        .iter()
        .map(|&b| (0..6).map(|i| if i == b { 1.0 } else { 0.0 }).collect())
        .collect()
}

/// IDIB's rate-of-change map written out: inside block i, Δv_b = λ z_i + (1−λ) z_{i+1} with
/// λ = 1 − (b − s_i)/l_i; the last block holds z_5.
fn idib_delta_by_hand() -> Vec<Vec<f64>> {
    let r = |c: [f64; 6]| c.to_vec();
    let mut rows = vec![
        r([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), // b=0, block 0 (length 1)
        r([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]), // b=1, λ=1
        r([0.0, 0.5, 0.5, 0.0, 0.0, 0.0]), // b=2, λ=1/2
        r([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), // b=3
        r([0.0, 0.0, 2.0 / 3.0, 1.0 / 3.0, 0.0, 0.0]), // b=4, λ=2/3
        r([0.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 0.0, 0.0]), // b=5, λ=1/3
        r([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), // b=6
        r([0.0, 0.0, 0.0, 0.75, 0.25, 0.0]), // b=7
        r([0.0, 0.0, 0.0, 0.5, 0.5, 0.0]), // b=8
        r([0.0, 0.0, 0.0, 0.25, 0.75, 0.0]), // b=9
        r([0.0, 0.0, 0.0, 0.0, 1.0, 0.0]), // b=10
        r([0.0, 0.0, 0.0, 0.0, 0.8, 0.2]), // b=11
        r([0.0, 0.0, 0.0, 0.0, 0.6, 0.4]), // b=12
        r([0.0, 0.0, 0.0, 0.0, 0.4, 0.6]), // b=13
        r([0.0, 0.0, 0.0, 0.0, 0.2, 0.8]), // b=14
    ];
    for _ in 15..24 {
        rows.push(r([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])); // last block holds its knot
    }
    rows
}

/// Running sums down the rows (v_j = v_{−1} + Σ_{t≤j} Δv_t).
fn running_sum(m: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut acc = vec![0.0; m[0].len()];
    m.iter()
        .map(|row| {
            for (a, x) in acc.iter_mut().zip(row) {
                *a += x;
            }
            acc.clone()
        })
        .collect()
}

#[test]
fn block_starts_are_zero_one_three_six_ten_fifteen() {
    assert_eq!(block_starts(&LENGTHS), vec![0, 1, 3, 6, 10, 15]);
}

#[test]
fn none_is_the_identity() {
    let map = BlockingMap::new(Strategy::None, 24, Some(&LENGTHS)).unwrap();
    let want: Vec<Vec<f64>> = (0..24)
        .map(|j| (0..24).map(|i| if i == j { 1.0 } else { 0.0 }).collect())
        .collect();
    assert_matrix_eq(&matrix_of(&map), &want, "none");
    assert!(!map.cumulative);
}

#[test]
fn ib_is_the_block_indicator() {
    let map = BlockingMap::new(Strategy::Ib, 24, Some(&LENGTHS)).unwrap();
    assert_matrix_eq(&matrix_of(&map), &indicator_by_hand(), "ib");
    assert!(!map.cumulative);
}

#[test]
fn dib_is_the_running_sum_of_the_indicator() {
    let map = BlockingMap::new(Strategy::Dib, 24, Some(&LENGTHS)).unwrap();
    assert_matrix_eq(
        &(0..24)
            .map(|j| map.delta.as_ref().unwrap().row(j).to_vec())
            .collect::<Vec<_>>(),
        &indicator_by_hand(),
        "dib Δ",
    );
    // Written out for a few rows: v_2 = v_{−1} + z_0 + 2 z_1, v_23 = v_{−1} + z0 + 2z1 + 3z2 + 4z3 + 5z4 + 9z5.
    let s = matrix_of(&map);
    assert_matrix_eq(&s[2..3], &[vec![1.0, 2.0, 0.0, 0.0, 0.0, 0.0]], "dib row 2");
    assert_matrix_eq(
        &s[23..24],
        &[vec![1.0, 2.0, 3.0, 4.0, 5.0, 9.0]],
        "dib row 23",
    );
    assert_matrix_eq(&s, &running_sum(&indicator_by_hand()), "dib");
    assert!(map.cumulative);
}

#[test]
fn idib_interpolates_between_knots() {
    let map = BlockingMap::new(Strategy::Idib, 24, Some(&LENGTHS)).unwrap();
    let delta: Vec<Vec<f64>> = (0..24)
        .map(|j| map.delta.as_ref().unwrap().row(j).to_vec())
        .collect();
    assert_matrix_eq(&delta, &idib_delta_by_hand(), "idib Δ");
    // Row 5 of v by hand: z0 + (1 + 0.5) z1 + (0.5 + 1 + 2/3 + 1/3) z2 + (1/3 + 2/3) z3.
    let s = matrix_of(&map);
    assert_matrix_eq(
        &s[5..6],
        &[vec![1.0, 1.5, 2.5, 1.0, 0.0, 0.0]],
        "idib row 5",
    );
    assert_matrix_eq(&s, &running_sum(&idib_delta_by_hand()), "idib");
    assert!(map.cumulative);
}

#[test]
fn blocked_strategies_really_shrink_the_decision_vector() {
    for s in [Strategy::Ib, Strategy::Dib, Strategy::Idib] {
        let map = BlockingMap::new(s, 24, Some(&LENGTHS)).unwrap();
        assert_eq!(map.n_blocks(), 6, "{s}");
    }
    assert_eq!(
        BlockingMap::new(Strategy::None, 24, None)
            .unwrap()
            .n_blocks(),
        24
    );
}

#[test]
fn expand_applies_the_map_per_free_direction() {
    let map = BlockingMap::new(Strategy::Idib, 24, Some(&LENGTHS)).unwrap();
    let nv = 2;
    let z: Vec<f64> = (0..12).map(|i| i as f64 - 4.0).collect();
    let v_prev = [10.0, -1.0];
    let v = map.expand(&z, &v_prev);
    let by_hand = running_sum(&idib_delta_by_hand());
    for j in 0..24 {
        for r in 0..nv {
            let want = v_prev[r] + (0..6).map(|i| by_hand[j][i] * z[i * nv + r]).sum::<f64>();
            assert!((v[j * nv + r] - want).abs() < 1e-12);
        }
    }
}

fn lengths_strategy() -> impl proptest::strategy::Strategy<Value = Vec<usize>> {
    proptest::collection::vec(1usize..8, 1..10)
}

proptest! {
    #![proptest_config(common::proptest_config(256))]

    #[test]
    fn ib_is_constant_within_blocks(lengths in lengths_strategy(), z in proptest::collection::vec(-100.0f64..100.0, 10)) {
        let horizon: usize = lengths.iter().sum();
        let map = BlockingMap::new(Strategy::Ib, horizon, Some(&lengths)).unwrap();
        let v = map.expand(&z[..lengths.len()], &[0.0]);
        for (i, (&s, &l)) in block_starts(&lengths).iter().zip(&lengths).enumerate() {
            for &vj in &v[s..s + l] {
                prop_assert_eq!(vj, z[i]);
            }
        }
    }

    #[test]
    fn idib_increments_interpolate_and_stay_between_knots(lengths in lengths_strategy(), z in proptest::collection::vec(-100.0f64..100.0, 10), v_prev in -50.0f64..50.0) {
        let horizon: usize = lengths.iter().sum();
        let map = BlockingMap::new(Strategy::Idib, horizon, Some(&lengths)).unwrap();
        let nc = lengths.len();
        let v = map.expand(&z[..nc], &[v_prev]);
        let starts = block_starts(&lengths);
        for j in 0..horizon {
            let dv = v[j] - if j == 0 { v_prev } else { v[j - 1] };
            let i = starts.iter().rposition(|&s| s <= j).unwrap();
            if j == starts[i] {
                prop_assert!((dv - z[i]).abs() < 1e-9, "at a knot the increment is the knot value");
            }
            let (lo, hi) = if i + 1 < nc { (z[i].min(z[i + 1]), z[i].max(z[i + 1])) } else { (z[i], z[i]) };
            prop_assert!(dv >= lo - 1e-9 && dv <= hi + 1e-9, "λ in [0, 1]: step {} Δv {} not in [{}, {}]", j, dv, lo, hi);
        }
    }

    #[test]
    fn dib_increments_are_constant_within_blocks(lengths in lengths_strategy(), z in proptest::collection::vec(-100.0f64..100.0, 10)) {
        let horizon: usize = lengths.iter().sum();
        let map = BlockingMap::new(Strategy::Dib, horizon, Some(&lengths)).unwrap();
        let v = map.expand(&z[..lengths.len()], &[3.0]);
        for (i, (&s, &l)) in block_starts(&lengths).iter().zip(&lengths).enumerate() {
            for j in s..s + l {
                let dv = v[j] - if j == 0 { 3.0 } else { v[j - 1] };
                prop_assert!((dv - z[i]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn uniform_lengths_sum_to_the_horizon(horizon in 1usize..200, blocks in 1usize..50) {
        prop_assume!(blocks <= horizon);
        let l = uniform_lengths(horizon, blocks).unwrap();
        prop_assert_eq!(l.iter().sum::<usize>(), horizon);
        prop_assert_eq!(l.len(), blocks);
        prop_assert!(l.iter().max().unwrap() - l.iter().min().unwrap() <= 1);
    }
}
