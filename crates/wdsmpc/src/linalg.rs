//! Small dense linear algebra: a row-major matrix and the few factorisations the model needs
//! (orthonormal bases of a row space and of a null space, a minimum-norm solve).
//!
//! The matrices here are network-sized (junctions × actuators) or horizon-sized; most are built
//! once per problem structure, so clarity wins over blocking for cache. The exception is the
//! dense Cholesky factorisation, which the condensed QP solvers run at every iteration: it
//! computes four entries of a row at a time.

/// A dense row-major matrix of `f64` (`Default`: the empty `0 × 0` one).
#[derive(Debug, Default, PartialEq)]
pub struct Mat {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Clone for Mat {
    fn clone(&self) -> Self {
        Mat {
            rows: self.rows,
            cols: self.cols,
            data: self.data.clone(),
        }
    }

    /// Into this matrix's storage (the derived `clone_from` would allocate anew).
    fn clone_from(&mut self, source: &Self) {
        self.rows = source.rows;
        self.cols = source.cols;
        self.data.clone_from(&source.data);
    }
}

impl Mat {
    /// A `rows × cols` matrix of zeros.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Mat {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// Makes this the `rows × cols` matrix of zeros, in the storage it has (grown if needed):
    /// for buffers kept from one use to the next.
    pub fn reset(&mut self, rows: usize, cols: usize) {
        self.rows = rows;
        self.cols = cols;
        self.data.clear();
        self.data.resize(rows * cols, 0.0);
    }

    /// Gives this matrix the shape `rows × cols`, its entries left as they were where it had
    /// that shape already, else zeros: for buffers whose every entry read is written first.
    pub fn fit(&mut self, rows: usize, cols: usize) {
        if (self.rows, self.cols) != (rows, cols) {
            self.reset(rows, cols);
        }
    }

    /// The `n × n` identity.
    pub fn identity(n: usize) -> Self {
        let mut m = Mat::zeros(n, n);
        for i in 0..n {
            m[(i, i)] = 1.0;
        }
        m
    }

    /// Builds a matrix from its rows; every row must have the same length.
    pub fn from_rows(rows: &[Vec<f64>]) -> Self {
        let cols = rows.first().map_or(0, |r| r.len());
        let mut m = Mat::zeros(rows.len(), cols);
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r.len(), cols, "Mat::from_rows: ragged rows");
            m.row_mut(i).copy_from_slice(r);
        }
        m
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// All entries, row by row.
    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    /// All entries, row by row, to write.
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.data
    }

    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn row_mut(&mut self, i: usize) -> &mut [f64] {
        &mut self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn col(&self, j: usize) -> Vec<f64> {
        (0..self.rows).map(|i| self[(i, j)]).collect()
    }

    pub fn transpose(&self) -> Mat {
        let mut t = Mat::zeros(self.cols, self.rows);
        for i in 0..self.rows {
            for j in 0..self.cols {
                t[(j, i)] = self[(i, j)];
            }
        }
        t
    }

    /// `self · x`.
    pub fn mul_vec(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.cols);
        (0..self.rows).map(|i| dot(self.row(i), x)).collect()
    }

    /// `selfᵀ · x`.
    pub fn tmul_vec(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.rows);
        let mut y = vec![0.0; self.cols];
        for (i, &xi) in x.iter().enumerate() {
            if xi != 0.0 {
                axpy(xi, self.row(i), &mut y);
            }
        }
        y
    }

    /// `self · other`.
    pub fn mul(&self, other: &Mat) -> Mat {
        assert_eq!(self.cols, other.rows);
        let mut out = Mat::zeros(self.rows, other.cols);
        for i in 0..self.rows {
            for k in 0..self.cols {
                let a = self[(i, k)];
                if a != 0.0 {
                    let (src, dst) = (other.row(k), &mut out.data[i * other.cols..]);
                    axpy(a, src, &mut dst[..other.cols]);
                }
            }
        }
        out
    }

    /// `selfᵀ · self`.
    pub fn gram(&self) -> Mat {
        let mut g = Mat::zeros(self.cols, self.cols);
        for r in 0..self.rows {
            let row = self.row(r);
            for (i, &ri) in row.iter().enumerate() {
                if ri != 0.0 {
                    axpy(ri, row, g.row_mut(i));
                }
            }
        }
        g
    }

    /// Largest absolute entry.
    pub fn max_abs(&self) -> f64 {
        self.data.iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }
}

impl std::ops::Index<(usize, usize)> for Mat {
    type Output = f64;
    fn index(&self, (i, j): (usize, usize)) -> &f64 {
        &self.data[i * self.cols + j]
    }
}

impl std::ops::IndexMut<(usize, usize)> for Mat {
    fn index_mut(&mut self, (i, j): (usize, usize)) -> &mut f64 {
        &mut self.data[i * self.cols + j]
    }
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `aᵀ b` summed in four interleaved partial sums, which lets the compiler vectorise it; the
/// rounding differs from [`dot`]'s, so it is kept to the factorisations.
fn dot_wide(a: &[f64], b: &[f64]) -> f64 {
    let (a4, a_rest) = a.split_at(a.len() - a.len() % 4);
    let (b4, b_rest) = b.split_at(a4.len());
    let mut acc = [0.0; 4];
    for (x, y) in a4.chunks_exact(4).zip(b4.chunks_exact(4)) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = a_rest.iter().zip(b_rest).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `y += a · x`.
pub fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// `max_i |x_i|`, 0 for an empty `x`, NaN entries ignored (as `f64::max` ignores them). The
/// maximum does not depend on the order, so it is taken in four lanes the compiler vectorises:
/// the same value as the plain fold, several times faster over the interior point's rows.
pub fn norm_inf(x: &[f64]) -> f64 {
    let mut lanes = [0.0f64; 4];
    let mut chunks = x.chunks_exact(4);
    for chunk in &mut chunks {
        for (m, v) in lanes.iter_mut().zip(chunk) {
            let a = v.abs();
            *m = if a > *m { a } else { *m };
        }
    }
    let tail = chunks
        .remainder()
        .iter()
        .fold(0.0, |m: f64, v| m.max(v.abs()));
    lanes.iter().fold(tail, |m, lane| m.max(*lane))
}

/// Whether `a` and `b` hold the same numbers to the bit (so `0.0` and `-0.0` differ, and a NaN
/// equals itself): for a value kept from a computation at `a`, whether it serves at `b`.
pub fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Whether every entry of `x` is finite. The same answer as `x.iter().all(is_finite)`, in
/// chunks whose test has no branch per entry (the compiler vectorises it): a Newton solve checks
/// its whole solution this way.
pub fn all_finite(x: &[f64]) -> bool {
    x.chunks(16)
        .all(|chunk| chunk.iter().fold(true, |ok, v| ok & v.is_finite()))
}

/// Orthonormalises `v` against the orthonormal vectors `basis` (two passes of modified
/// Gram–Schmidt). Returns the normalised remainder, or `None` when `v` lies in their span
/// (relative remainder below `tol`).
fn orthonormalise(v: &[f64], basis: &[Vec<f64>], tol: f64) -> Option<Vec<f64>> {
    let scale = norm2(v);
    if scale == 0.0 {
        return None;
    }
    let mut r = v.to_vec();
    for _ in 0..2 {
        for b in basis {
            let c = dot(&r, b);
            axpy(-c, b, &mut r);
        }
    }
    let n = norm2(&r);
    if n <= tol * scale {
        return None;
    }
    r.iter_mut().for_each(|x| *x /= n);
    Some(r)
}

pub fn norm2(x: &[f64]) -> f64 {
    dot(x, x).sqrt()
}

/// The row space and null space of a matrix `E` (m × n), as orthonormal bases.
#[derive(Clone, Debug)]
pub struct RowNullSpace {
    /// Orthonormal basis of the row space of `E`, one vector (length n) per rank.
    pub row_basis: Vec<Vec<f64>>,
    /// Orthonormal basis of the null space of `E`, as an `n × (n − rank)` matrix.
    pub null_basis: Mat,
}

/// Orthonormal bases of the row space and the null space of `e`.
///
/// The null-space basis is obtained by orthonormalising the unit vectors against the row space
/// in index order, so a coordinate that `e` does not touch appears in it as its own unit vector.
pub fn row_and_null_space(e: &Mat) -> RowNullSpace {
    const TOL: f64 = 1e-10;
    let n = e.cols();
    let mut row_basis: Vec<Vec<f64>> = Vec::new();
    for i in 0..e.rows() {
        if let Some(b) = orthonormalise(e.row(i), &row_basis, TOL) {
            row_basis.push(b);
        }
    }
    let mut all = row_basis.clone();
    let mut null_vecs = Vec::new();
    for j in 0..n {
        let mut unit = vec![0.0; n];
        unit[j] = 1.0;
        if let Some(b) = orthonormalise(&unit, &all, 1e-8) {
            all.push(b.clone());
            null_vecs.push(b);
        }
        if all.len() == n {
            break;
        }
    }
    let mut null_basis = Mat::zeros(n, null_vecs.len());
    for (k, v) in null_vecs.iter().enumerate() {
        for (i, &vi) in v.iter().enumerate() {
            null_basis[(i, k)] = vi;
        }
    }
    RowNullSpace {
        row_basis,
        null_basis,
    }
}

/// Indices of a maximal set of linearly independent rows of `e`, chosen greedily in row order
/// (the rows that [`row_and_null_space`] turns into its row basis).
pub fn independent_rows(e: &Mat) -> Vec<usize> {
    let mut basis: Vec<Vec<f64>> = Vec::new();
    let mut kept = Vec::new();
    for i in 0..e.rows() {
        if let Some(b) = orthonormalise(e.row(i), &basis, 1e-10) {
            basis.push(b);
            kept.push(i);
        }
    }
    kept
}

/// The Moore–Penrose pseudo-inverse `E⁺` (n × m) of `e` (m × n), from its row space:
/// with `R` the orthonormal row basis and `C = E Rᵀ`, `E⁺ = Rᵀ (CᵀC)⁻¹ Cᵀ`.
pub fn pseudo_inverse(e: &Mat, spaces: &RowNullSpace) -> Mat {
    let (m, n) = (e.rows(), e.cols());
    let r = spaces.row_basis.len();
    if r == 0 {
        return Mat::zeros(n, m);
    }
    let rt = {
        let mut rt = Mat::zeros(n, r);
        for (k, v) in spaces.row_basis.iter().enumerate() {
            for (i, &vi) in v.iter().enumerate() {
                rt[(i, k)] = vi;
            }
        }
        rt
    };
    let c = e.mul(&rt); // m × r, full column rank
    let ctc = c.gram(); // r × r, positive definite
    let ctc_inv = cholesky_inverse(&ctc).expect("CᵀC is positive definite by construction");
    rt.mul(&ctc_inv).mul(&c.transpose())
}

/// Inverse of a symmetric positive definite matrix by Cholesky; `None` if it is not.
pub fn cholesky_inverse(a: &Mat) -> Option<Mat> {
    let n = a.rows();
    let l = cholesky(a)?;
    let mut inv = Mat::zeros(n, n);
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        let x = cholesky_solve(&l, &e);
        for i in 0..n {
            inv[(i, j)] = x[i];
        }
    }
    Some(inv)
}

/// Whether the symmetric `A` is positive definite, by a Cholesky factorisation restricted to
/// the envelope of `A` (in each row, from its first nonzero entry to the diagonal). The envelope
/// holds all fill of `L`, so this is exact; a banded matrix costs `n · bandwidth²`, not `n³/3`.
/// Where the envelope is most of the triangle, the dense factorisation runs instead.
pub fn is_positive_definite(a: &Mat) -> bool {
    is_positive_definite_with(a, &mut EnvelopeScratch::default())
}

/// The storage of [`is_positive_definite_with`], kept between calls.
#[derive(Clone, Debug, Default)]
pub struct EnvelopeScratch {
    /// Per row: the column of its first nonzero (left of the diagonal), and where its entries
    /// `first..=i` of `L` start in `values`.
    first: Vec<usize>,
    start: Vec<usize>,
    values: Vec<f64>,
    /// The dense factor, where the envelope was most of the triangle ([`Self::dense_factor`]).
    dense: Mat,
    dense_done: bool,
}

impl EnvelopeScratch {
    /// The Cholesky factor (lower triangle) the last test computed, when it passed and took
    /// the dense factorisation: the factor [`cholesky`] gives for the same matrix, to the bit.
    pub fn dense_factor(&mut self) -> Option<&mut Mat> {
        self.dense_done.then_some(&mut self.dense)
    }
}

/// [`is_positive_definite`] in `scratch`, which keeps its storage for the next call.
pub fn is_positive_definite_with(a: &Mat, scratch: &mut EnvelopeScratch) -> bool {
    has_pivots_above(a, &[], scratch)
}

/// Whether `A`'s Cholesky factorisation has every pivot `d_i` (before its square root) above
/// `floor[i]` (above 0 where `floor` is shorter): positive definite with that margin.
pub fn has_pivots_above(a: &Mat, floor: &[f64], scratch: &mut EnvelopeScratch) -> bool {
    let n = a.rows();
    let floor = |i: usize| floor.get(i).copied().unwrap_or(0.0);
    let EnvelopeScratch {
        first,
        start,
        values,
        dense,
        dense_done,
    } = scratch;
    *dense_done = false;
    first.clear();
    first.extend((0..n).map(|i| a.row(i)[..i].iter().position(|v| *v != 0.0).unwrap_or(i)));
    // Where the envelope is most of the triangle, the dense factorisation is the faster.
    let envelope: usize = first.iter().enumerate().map(|(i, f)| i + 1 - f).sum();
    if 4 * envelope >= 3 * (n * (n + 1) / 2) {
        dense.fit(n, n);
        *dense_done = factor_rows(&a.data, n, &mut dense.data, floor);
        return *dense_done;
    }
    start.clear();
    values.clear();
    // Row i of L, entries first[i]..=i, stored contiguously after the rows before it.
    for i in 0..n {
        let fi = first[i];
        let si = values.len();
        start.push(si);
        values.extend_from_slice(&a.row(i)[fi..=i]);
        let (done, li) = values.split_at_mut(si);
        for j in fi..i {
            let (fj, sj) = (first[j], start[j]);
            let lj = &done[sj..sj + (j - fj + 1)];
            let k0 = fi.max(fj);
            let s = li[j - fi] - dot_wide(&li[k0 - fi..j - fi], &lj[k0 - fj..j - fj]);
            li[j - fi] = s / lj[j - fj];
        }
        let d = li[i - fi] - li[..i - fi].iter().map(|v| v * v).sum::<f64>();
        if d <= floor(i) || !d.is_finite() {
            return false;
        }
        li[i - fi] = d.sqrt();
    }
    true
}

/// Whether the symmetric `A` (`n × n`, row-major in `a`) is positive definite, by a dense
/// Cholesky factorisation in `work` (grown to `n²` once, then reused): for the small blocks of
/// the stage-wise Hessian, tested many times per iteration, without allocating.
pub fn is_positive_definite_in(a: &[f64], n: usize, work: &mut Vec<f64>) -> bool {
    work.resize(n * n, 0.0);
    cholesky_into(a, n, &mut work[..n * n])
}

/// The Kronecker product `A ⊗ B`: entry `(i·p + k, j·q + l) = A[i][j] B[k][l]`.
pub fn kron(a: &Mat, b: &Mat) -> Mat {
    let (p, q) = (b.rows(), b.cols());
    let mut out = Mat::zeros(a.rows() * p, a.cols() * q);
    for i in 0..a.rows() {
        for j in 0..a.cols() {
            let aij = a[(i, j)];
            if aij == 0.0 {
                continue;
            }
            for k in 0..p {
                for l in 0..q {
                    out[(i * p + k, j * q + l)] = aij * b[(k, l)];
                }
            }
        }
    }
    out
}

/// Lower Cholesky factor `L` with `A = L Lᵀ`; `None` when `A` is not positive definite.
pub fn cholesky(a: &Mat) -> Option<Mat> {
    let n = a.rows();
    let mut l = Mat::zeros(n, n);
    cholesky_into(&a.data, n, &mut l.data).then_some(l)
}

/// [`cholesky`] into `l` (fitted to `a`'s shape, its storage reused; the upper triangle is
/// neither read nor written); `false` when `A` is not positive definite, `l` then holding part
/// of the factor.
pub fn cholesky_to(a: &Mat, l: &mut Mat) -> bool {
    let n = a.rows();
    l.fit(n, n);
    cholesky_into(&a.data, n, &mut l.data)
}

/// The Cholesky factor of the symmetric `n × n` matrix `a` into the lower triangle of `l` (both
/// row-major; `l`'s upper triangle is neither read nor written); `false` at the first pivot
/// that is not positive.
///
/// Row by row, `L_ij = (a_ij − L_i,<j · L_j,<j) / L_jj`. Four entries `j..j+4` of a row are
/// computed together: their dot products share the prefix `L_i,<j`, read once for all four
/// ([`dot4`]), and the three terms left of each (within the four) are subtracted after.
fn cholesky_into(a: &[f64], n: usize, l: &mut [f64]) -> bool {
    factor_rows(a, n, l, |_| 0.0)
}

/// [`cholesky_into`], failing at the first pivot `d_i` not above `floor(i)`.
fn factor_rows(a: &[f64], n: usize, l: &mut [f64], floor: impl Fn(usize) -> f64) -> bool {
    for i in 0..n {
        let (done, rest) = l.split_at_mut(i * n);
        let li = &mut rest[..n];
        let ai = &a[i * n..i * n + n];
        let mut j = 0;
        while j + 4 <= i {
            let row = |t: usize| &done[(j + t) * n..(j + t) * n + j + 4];
            let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
            let s = dot4(&li[..j], [&r0[..j], &r1[..j], &r2[..j], &r3[..j]]);
            let x0 = (ai[j] - s[0]) / r0[j];
            let x1 = (ai[j + 1] - s[1] - x0 * r1[j]) / r1[j + 1];
            let x2 = (ai[j + 2] - s[2] - x0 * r2[j] - x1 * r2[j + 1]) / r2[j + 2];
            let x3 = (ai[j + 3] - s[3] - x0 * r3[j] - x1 * r3[j + 1] - x2 * r3[j + 2]) / r3[j + 3];
            li[j..j + 4].copy_from_slice(&[x0, x1, x2, x3]);
            j += 4;
        }
        for j in j..i {
            let lj = &done[j * n..j * n + j + 1];
            li[j] = (ai[j] - dot_wide(&li[..j], &lj[..j])) / lj[j];
        }
        let d = ai[i] - dot_wide(&li[..i], &li[..i]);
        if d <= floor(i) || !d.is_finite() {
            return false;
        }
        li[i] = d.sqrt();
    }
    true
}

/// The four dot products `xᵀ r_t` (over `x`'s length), each in two interleaved partial sums.
fn dot4(x: &[f64], r: [&[f64]; 4]) -> [f64; 4] {
    let m = x.len() - x.len() % 2;
    fn pairs(v: &[f64], m: usize) -> impl Iterator<Item = [f64; 2]> + '_ {
        v[..m].chunks_exact(2).map(|c| [c[0], c[1]])
    }
    let mut acc = [[0.0f64; 2]; 4];
    let rows = pairs(r[0], m)
        .zip(pairs(r[1], m))
        .zip(pairs(r[2], m).zip(pairs(r[3], m)));
    for (xk, ((r0, r1), (r2, r3))) in pairs(x, m).zip(rows) {
        for (acc, rt) in acc.iter_mut().zip([r0, r1, r2, r3]) {
            acc[0] += xk[0] * rt[0];
            acc[1] += xk[1] * rt[1];
        }
    }
    let mut out = [0.0; 4];
    for t in 0..4 {
        out[t] = acc[t][0] + acc[t][1];
        if m < x.len() {
            out[t] += x[m] * r[t][m];
        }
    }
    out
}

/// Solves `L Lᵀ x = b` given the Cholesky factor `L`.
pub fn cholesky_solve(l: &Mat, b: &[f64]) -> Vec<f64> {
    let n = l.rows();
    let mut y = b.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= l[(i, k)] * y[k];
        }
        y[i] /= l[(i, i)];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= l[(k, i)] * y[k];
        }
        y[i] /= l[(i, i)];
    }
    y
}

/// Overwrites `x` with `L⁻¹ x` for the lower triangular `L` (its leading `x.len()` rows).
pub fn forward_substitute(l: &Mat, x: &mut [f64]) {
    forward_substitute_from(l, x, 0);
}

/// [`forward_substitute`] for an `x` whose entries before `first` are zero (they stay zero,
/// and the work before them is skipped).
pub fn forward_substitute_from(l: &Mat, x: &mut [f64], first: usize) {
    for i in first..x.len() {
        let s = dot_wide(&l.row(i)[first..i], &x[first..i]);
        x[i] = (x[i] - s) / l[(i, i)];
    }
}

/// Overwrites `x` with `L⁻ᵀ x` for the lower triangular `L` (its leading `x.len()` rows).
pub fn back_substitute_transposed(l: &Mat, x: &mut [f64]) {
    for i in (0..x.len()).rev() {
        x[i] /= l[(i, i)];
        let xi = x[i];
        for (k, xk) in x[..i].iter_mut().enumerate() {
            *xk -= l[(i, k)] * xi;
        }
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn same_bits_tells_signed_zeros_and_lengths_apart_and_a_nan_from_nothing() {
        assert!(same_bits(&[], &[]));
        assert!(same_bits(&[1.5, f64::NAN], &[1.5, f64::NAN]));
        assert!(!same_bits(&[0.0], &[-0.0]));
        assert!(!same_bits(&[1.0], &[1.0, 2.0]));
        assert!(!same_bits(&[1.0], &[1.0 + f64::EPSILON]));
    }

    #[test]
    fn norm_inf_is_the_plain_maximum_of_the_magnitudes() {
        let plain = |x: &[f64]| x.iter().fold(0.0, |m: f64, v| m.max(v.abs()));
        assert_eq!(norm_inf(&[]).to_bits(), 0.0f64.to_bits());
        assert_eq!(norm_inf(&[-0.0, -0.0]).to_bits(), 0.0f64.to_bits());
        let specials = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0];
        for len in 1..23 {
            let v: Vec<f64> = (0..len).map(|i| ((i * 7919) % 13) as f64 - 6.5).collect();
            assert_eq!(norm_inf(&v).to_bits(), plain(&v).to_bits(), "len {len}");
            for special in specials {
                for at in [0, len / 2, len - 1] {
                    let mut w = v.clone();
                    w[at] = special;
                    assert_eq!(
                        norm_inf(&w).to_bits(),
                        plain(&w).to_bits(),
                        "len {len}, {special} at {at}"
                    );
                }
            }
        }
        assert!(norm_inf(&[f64::NAN; 9]) == 0.0);
    }

    #[test]
    fn all_finite_finds_a_non_finite_entry_anywhere() {
        assert!(all_finite(&[]));
        for len in [1, 15, 16, 17, 40] {
            let v: Vec<f64> = (0..len).map(|i| i as f64 - 3.5).collect();
            assert!(all_finite(&v), "len {len}");
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                for at in [0, len / 2, len - 1] {
                    let mut w = v.clone();
                    w[at] = bad;
                    assert!(!all_finite(&w), "len {len}, {bad} at {at}");
                }
            }
        }
    }

    fn spd_banded(n: usize, band: usize, shift: f64) -> Mat {
        let mut m = Mat::zeros(n, n);
        for i in 0..n {
            for j in i.saturating_sub(band)..=i {
                let v = ((i * 7 + j * 3) as f64).sin();
                m[(i, j)] = v;
                m[(j, i)] = v;
            }
            m[(i, i)] = shift + (i as f64 * 0.3).cos();
        }
        m
    }

    /// `B Bᵀ + n I` for a fixed full `B`: dense and well conditioned.
    fn spd_dense(n: usize) -> Mat {
        let b = |i: usize, k: usize| ((i * 13 + k * 5) as f64 * 0.17).sin();
        let mut m = Mat::identity(n);
        for i in 0..n {
            m[(i, i)] = n as f64;
            for j in 0..n {
                m[(i, j)] += (0..n).map(|k| b(i, k) * b(j, k)).sum::<f64>();
            }
        }
        m
    }

    #[test]
    fn blocked_cholesky_reproduces_its_matrix_and_refuses_an_indefinite_one() {
        // Sizes around the block of four, and the dense size of the reference network's QP.
        for n in [1, 2, 3, 4, 5, 7, 8, 9, 13, 33, 96] {
            let a = spd_dense(n);
            let l = cholesky(&a).expect("positive definite");
            let scale = a.as_slice().iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for i in 0..n {
                for j in 0..=i {
                    let llt: f64 = (0..=j).map(|k| l[(i, k)] * l[(j, k)]).sum();
                    assert!(
                        (llt - a[(i, j)]).abs() <= 1e-13 * scale,
                        "n {n} ({i}, {j}): L Lᵀ {llt} against {}",
                        a[(i, j)]
                    );
                }
            }
            // A negative pivot anywhere, in a block of four or after the last one.
            for bad in [0, n / 2, n - 1] {
                let mut indefinite = a.clone();
                indefinite[(bad, bad)] = -1.0;
                assert!(cholesky(&indefinite).is_none(), "n {n}, pivot {bad}");
                assert!(!is_positive_definite(&indefinite), "n {n}, pivot {bad}");
            }
            assert!(is_positive_definite(&a), "n {n}");
        }
    }

    #[test]
    fn envelope_positive_definiteness_agrees_with_dense_cholesky() {
        // Banded matrices around the definiteness threshold, and a dense one; one scratch
        // kept across sizes and answers, as the convexification keeps it.
        let mut scratch = EnvelopeScratch::default();
        for (n, band) in [(12, 2), (30, 5), (9, 8)] {
            for shift in [0.2, 0.8, 1.5, 2.5, 4.0, 8.0] {
                let m = spd_banded(n, band, shift);
                assert_eq!(
                    is_positive_definite(&m),
                    cholesky(&m).is_some(),
                    "n {n} band {band} shift {shift}"
                );
                assert_eq!(
                    is_positive_definite_with(&m, &mut scratch),
                    cholesky(&m).is_some(),
                    "kept scratch, n {n} band {band} shift {shift}"
                );
                let flat: Vec<f64> = (0..n).flat_map(|i| m.row(i).to_vec()).collect();
                assert_eq!(
                    is_positive_definite_in(&flat, n, &mut Vec::new()),
                    cholesky(&m).is_some(),
                    "dense, n {n} band {band} shift {shift}"
                );
            }
        }
        // Zero rows inside the band (envelope starts late on some rows).
        let mut m = spd_banded(10, 3, 4.0);
        for j in 0..5 {
            m[(6, j)] = 0.0;
            m[(j, 6)] = 0.0;
        }
        assert!(is_positive_definite(&m));
        assert!(cholesky(&m).is_some());
        m[(6, 6)] = -1.0;
        assert!(!is_positive_definite(&m));
    }

    #[test]
    fn kron_places_blocks() {
        let a = Mat::from_rows(&[vec![1.0, 2.0]]);
        let b = Mat::from_rows(&[vec![3.0], vec![4.0]]);
        let k = kron(&a, &b);
        assert_eq!((k.rows(), k.cols()), (2, 2));
        assert_eq!(k[(0, 0)], 3.0);
        assert_eq!(k[(1, 0)], 4.0);
        assert_eq!(k[(0, 1)], 6.0);
        assert_eq!(k[(1, 1)], 8.0);
    }

    use super::*;

    #[test]
    fn null_space_of_single_junction_row_is_the_untouched_unit_vectors() {
        let e = Mat::from_rows(&[vec![0.0, 1.0, 0.0, 0.0]]);
        let s = row_and_null_space(&e);
        assert_eq!(s.row_basis.len(), 1);
        let n = &s.null_basis;
        assert_eq!((n.rows(), n.cols()), (4, 3));
        let expected = Mat::from_rows(&[
            vec![1.0, 0.0, 0.0],
            vec![0.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ]);
        assert!(
            (0..4).all(|i| (0..3).all(|j| (n[(i, j)] - expected[(i, j)]).abs() < 1e-15)),
            "{n:?}"
        );
    }

    #[test]
    fn null_basis_is_orthonormal_and_annihilated() {
        // Two junctions sharing actuators, plus a redundant (dependent) third row.
        let e = Mat::from_rows(&[
            vec![1.0, -1.0, 0.0, 1.0, 0.0],
            vec![0.0, 1.0, -1.0, 0.0, 1.0],
            vec![1.0, 0.0, -1.0, 1.0, 1.0],
        ]);
        let s = row_and_null_space(&e);
        assert_eq!(s.row_basis.len(), 2);
        let n = &s.null_basis;
        assert_eq!(n.cols(), 3);
        let en = e.mul(n);
        assert!(en.max_abs() < 1e-12);
        let ntn = n.gram();
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((ntn[(i, j)] - want).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn pseudo_inverse_satisfies_penrose_conditions() {
        let e = Mat::from_rows(&[
            vec![1.0, -1.0, 0.0, 1.0, 0.0],
            vec![0.0, 1.0, -1.0, 0.0, 1.0],
            vec![1.0, 0.0, -1.0, 1.0, 1.0],
        ]);
        let s = row_and_null_space(&e);
        let p = pseudo_inverse(&e, &s);
        let epe = e.mul(&p).mul(&e);
        let pep = p.mul(&e).mul(&p);
        for i in 0..e.rows() {
            for j in 0..e.cols() {
                assert!((epe[(i, j)] - e[(i, j)]).abs() < 1e-12);
            }
        }
        for i in 0..p.rows() {
            for j in 0..p.cols() {
                assert!((pep[(i, j)] - p[(i, j)]).abs() < 1e-12);
            }
        }
        // E E⁺ and E⁺ E symmetric.
        let ep = e.mul(&p);
        let pe = p.mul(&e);
        assert!((0..3).all(|i| (0..3).all(|j| (ep[(i, j)] - ep[(j, i)]).abs() < 1e-12)));
        assert!((0..5).all(|i| (0..5).all(|j| (pe[(i, j)] - pe[(j, i)]).abs() < 1e-12)));
    }

    #[test]
    fn cholesky_solves_a_hand_checked_system() {
        let a = Mat::from_rows(&[vec![4.0, 2.0], vec![2.0, 3.0]]);
        let l = cholesky(&a).unwrap();
        let x = cholesky_solve(&l, &[2.0, 5.0]);
        // 4x + 2y = 2, 2x + 3y = 5 → x = -0.5, y = 2
        assert!((x[0] + 0.5).abs() < 1e-14 && (x[1] - 2.0).abs() < 1e-14);
        assert!(cholesky(&Mat::from_rows(&[vec![1.0, 2.0], vec![2.0, 1.0]])).is_none());
    }
}
