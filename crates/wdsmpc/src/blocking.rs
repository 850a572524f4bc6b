//! Move blocking: parametrisations of the free-input sequence `v_0 … v_{Np−1}` by a reduced
//! decision vector `z`.
//!
//! Every strategy is a linear map `v_j = Σ_i S[j][i] z_i + c_j v_{−1}` applied coordinate-wise
//! (Kronecker with the identity of the free directions), with `v_{−1} = Nᵀ u(k−1)`:
//!
//! | strategy | `z_i` | `S` | `c_j` |
//! | --- | --- | --- | --- |
//! | `none` | `v_i` | identity (Np × Np) | 0 |
//! | `ib` | `v` of block i | block indicator `M̄` | 0 |
//! | `dib` | `Δv` of block i | `L M̄` (L: lower-triangular ones) | 1 |
//! | `idib` | `Δv` at knot `s_i` | `L M_λ` (linear interpolation between knots) | 1 |
//!
//! Blocking removes variables: `z` has `Nc · n_v` entries instead of `Np · n_v`.

use crate::linalg::{self, Mat};
use serde::{Deserialize, Serialize};

/// Which parametrisation of the input sequence the controller optimises over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Strategy {
    /// Full degrees of freedom: one free input per step.
    None,
    /// Input blocking: the input is constant within a block.
    Ib,
    /// Delta-input blocking: the input's rate of change is constant within a block.
    Dib,
    /// Interpolated delta-input blocking: the rate of change is interpolated linearly between
    /// knots at the block starts; the last block holds its knot's value.
    Idib,
}

impl Strategy {
    pub const ALL: [Strategy; 4] = [Strategy::None, Strategy::Ib, Strategy::Dib, Strategy::Idib];

    pub fn name(self) -> &'static str {
        match self {
            Strategy::None => "none",
            Strategy::Ib => "ib",
            Strategy::Dib => "dib",
            Strategy::Idib => "idib",
        }
    }

    pub fn parse(s: &str) -> Result<Strategy, BlockingError> {
        Strategy::ALL
            .into_iter()
            .find(|x| x.name() == s.trim())
            .ok_or_else(|| BlockingError::UnknownStrategy(s.to_string()))
    }
}

impl std::fmt::Display for Strategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BlockingError {
    #[error("unknown blocking strategy \"{0}\": expected one of none, ib, dib, idib")]
    UnknownStrategy(String),
    #[error("block lengths are empty: give at least one block")]
    Empty,
    #[error(
        "block lengths {lengths:?}: block {index} has length 0, every block needs length >= 1"
    )]
    ZeroLength { lengths: Vec<usize>, index: usize },
    #[error("block lengths {lengths:?} sum to {sum}, but they must sum to the horizon {horizon}")]
    WrongSum {
        lengths: Vec<usize>,
        sum: usize,
        horizon: usize,
    },
    #[error("uniform blocking with {blocks} blocks: must be between 1 and the horizon {horizon}")]
    BadUniform { blocks: usize, horizon: usize },
    #[error("strategy {0} needs block lengths (controller.blocking.lengths or uniform)")]
    MissingLengths(Strategy),
}

/// Checks that `lengths` are a partition of `horizon` into non-empty blocks.
pub fn validate_lengths(lengths: &[usize], horizon: usize) -> Result<(), BlockingError> {
    if lengths.is_empty() {
        return Err(BlockingError::Empty);
    }
    if let Some(index) = lengths.iter().position(|&l| l == 0) {
        return Err(BlockingError::ZeroLength {
            lengths: lengths.to_vec(),
            index,
        });
    }
    let sum: usize = lengths.iter().sum();
    if sum != horizon {
        return Err(BlockingError::WrongSum {
            lengths: lengths.to_vec(),
            sum,
            horizon,
        });
    }
    Ok(())
}

/// `blocks` nearly equal lengths summing to `horizon`; the longer ones come last.
pub fn uniform_lengths(horizon: usize, blocks: usize) -> Result<Vec<usize>, BlockingError> {
    if blocks == 0 || blocks > horizon {
        return Err(BlockingError::BadUniform { blocks, horizon });
    }
    let (base, extra) = (horizon / blocks, horizon % blocks);
    Ok((0..blocks)
        .map(|i| base + usize::from(i >= blocks - extra))
        .collect())
}

/// 0-based block starts from the lengths: `s_0 = 0`, `s_{i+1} = s_i + l_i`.
pub fn block_starts(lengths: &[usize]) -> Vec<usize> {
    lengths
        .iter()
        .scan(0, |start, &l| {
            let s = *start;
            *start += l;
            Some(s)
        })
        .collect()
}

/// The linear map from the reduced decision vector to the full free-input sequence.
#[derive(Clone, Debug)]
pub struct BlockingMap {
    pub strategy: Strategy,
    pub horizon: usize,
    /// Block lengths (for `none`: `Np` blocks of length 1).
    pub lengths: Vec<usize>,
    /// `S` (Np × columns): `v_j = Σ_i S[j][i] z_i + c_j v_{−1}`.
    pub s: Mat,
    /// Whether `v_{−1}` is added (`c_j = 1`, the delta strategies) or not (`c_j = 0`).
    pub cumulative: bool,
    /// The map of the rate of change, `Δv_j = Σ_i D[j][i] z_i`, for the delta strategies.
    pub delta: Option<Mat>,
    /// Cholesky factor of `SᵀS`, for least-squares projection of a full sequence onto the map.
    sts_chol: Mat,
}

impl BlockingMap {
    /// The map of `strategy` over `horizon` steps; `lengths` are needed by every strategy but
    /// `none` and must partition the horizon.
    pub fn new(
        strategy: Strategy,
        horizon: usize,
        lengths: Option<&[usize]>,
    ) -> Result<Self, BlockingError> {
        let lengths: Vec<usize> = match (strategy, lengths) {
            (Strategy::None, _) => vec![1; horizon],
            (_, Some(l)) => l.to_vec(),
            (s, None) => return Err(BlockingError::MissingLengths(s)),
        };
        validate_lengths(&lengths, horizon)?;
        let starts = block_starts(&lengths);
        let nc = lengths.len();
        let indicator = {
            let mut m = Mat::zeros(horizon, nc);
            for (i, (&s, &l)) in starts.iter().zip(&lengths).enumerate() {
                for j in s..s + l {
                    m[(j, i)] = 1.0;
                }
            }
            m
        };
        let (s, delta) = match strategy {
            Strategy::None | Strategy::Ib => (indicator, None),
            Strategy::Dib => (cumulative_sum(&indicator), Some(indicator)),
            Strategy::Idib => {
                let d = interpolation_matrix(&starts, horizon);
                (cumulative_sum(&d), Some(d))
            }
        };
        let sts_chol = linalg::cholesky(&s.gram()).expect("blocking maps have full column rank");
        Ok(BlockingMap {
            strategy,
            horizon,
            lengths,
            s,
            cumulative: matches!(strategy, Strategy::Dib | Strategy::Idib),
            delta,
            sts_chol,
        })
    }

    /// Number of blocks (columns of `S`).
    pub fn n_blocks(&self) -> usize {
        self.s.cols()
    }

    /// 0-based block starts.
    pub fn starts(&self) -> Vec<usize> {
        block_starts(&self.lengths)
    }

    /// The full sequence `v` (Np · n_v, step-major) from `z` (n_blocks · n_v) and `v_{−1}`.
    pub fn expand(&self, z: &[f64], v_prev: &[f64]) -> Vec<f64> {
        let nv = v_prev.len();
        let mut v = vec![0.0; self.horizon * nv];
        for j in 0..self.horizon {
            let vj = &mut v[j * nv..(j + 1) * nv];
            if self.cumulative {
                vj.copy_from_slice(v_prev);
            }
            for i in 0..self.n_blocks() {
                let c = self.s[(j, i)];
                if c != 0.0 {
                    linalg::axpy(c, &z[i * nv..(i + 1) * nv], vj);
                }
            }
        }
        v
    }

    /// The `z` whose expansion is closest (least squares) to the full sequence `v_full`.
    pub fn reduce(&self, v_full: &[f64], v_prev: &[f64]) -> Vec<f64> {
        let nv = v_prev.len();
        let nc = self.n_blocks();
        let mut z = vec![0.0; nc * nv];
        for r in 0..nv {
            let target: Vec<f64> = (0..self.horizon)
                .map(|j| v_full[j * nv + r] - if self.cumulative { v_prev[r] } else { 0.0 })
                .collect();
            let zr = linalg::cholesky_solve(&self.sts_chol, &self.s.tmul_vec(&target));
            for i in 0..nc {
                z[i * nv + r] = zr[i];
            }
        }
        z
    }
}

/// `L M` with `L` the lower-triangular matrix of ones (running sums down the columns).
pub(crate) fn cumulative_sum(m: &Mat) -> Mat {
    let mut out = m.clone();
    for j in 1..m.rows() {
        for i in 0..m.cols() {
            out[(j, i)] += out[(j - 1, i)];
        }
    }
    out
}

/// IDIB's map from knot values to the rate of change at every step: inside block i (not the
/// last), `Δv_b = λ Δv(s_i) + (1 − λ) Δv(s_{i+1})` with `λ = 1 − (b − s_i)/(s_{i+1} − s_i)`;
/// in the last block `Δv_b = Δv(s_last)`.
fn interpolation_matrix(starts: &[usize], horizon: usize) -> Mat {
    let nc = starts.len();
    let mut d = Mat::zeros(horizon, nc);
    for i in 0..nc {
        let start = starts[i];
        let end = starts.get(i + 1).copied().unwrap_or(horizon);
        for b in start..end {
            if i + 1 < nc {
                let lambda = 1.0 - (b - start) as f64 / (end - start) as f64;
                d[(b, i)] = lambda;
                d[(b, i + 1)] = 1.0 - lambda;
            } else {
                d[(b, i)] = 1.0;
            }
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_follow_the_lengths() {
        assert_eq!(block_starts(&[1, 2, 3, 4, 5, 9]), vec![0, 1, 3, 6, 10, 15]);
    }

    #[test]
    fn uniform_lengths_partition_the_horizon() {
        assert_eq!(uniform_lengths(24, 6).unwrap(), vec![4; 6]);
        assert_eq!(uniform_lengths(24, 5).unwrap(), vec![4, 5, 5, 5, 5]);
        assert_eq!(uniform_lengths(3, 3).unwrap(), vec![1, 1, 1]);
        assert!(uniform_lengths(3, 4).is_err());
        assert!(uniform_lengths(3, 0).is_err());
    }

    #[test]
    fn length_errors_name_the_problem() {
        assert_eq!(validate_lengths(&[], 24), Err(BlockingError::Empty));
        assert!(matches!(
            validate_lengths(&[1, 0, 23], 24),
            Err(BlockingError::ZeroLength { index: 1, .. })
        ));
        assert!(matches!(
            validate_lengths(&[1, 2], 24),
            Err(BlockingError::WrongSum { sum: 3, .. })
        ));
    }

    #[test]
    fn reduce_inverts_expand() {
        for strategy in Strategy::ALL {
            let map = BlockingMap::new(strategy, 24, Some(&[1, 2, 3, 4, 5, 9])).unwrap();
            let nv = 3;
            let z: Vec<f64> = (0..map.n_blocks() * nv)
                .map(|i| (i as f64 * 0.7).sin())
                .collect();
            let v_prev = [1.0, -2.0, 0.5];
            let v = map.expand(&z, &v_prev);
            let back = map.reduce(&v, &v_prev);
            for (a, b) in z.iter().zip(&back) {
                assert!((a - b).abs() < 1e-10, "{strategy}");
            }
        }
    }
}
