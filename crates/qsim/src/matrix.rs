//! Dense complex matrices (faer inside, never exposed).

use crate::state::StateVector;
use crate::{C64, QsimError, Result};
use faer::Mat;

/// A square complex matrix, stored column-major (faer inside; private).
#[derive(Clone, Debug)]
pub struct DenseMatrix {
    m: Mat<C64>,
}

impl PartialEq for DenseMatrix {
    fn eq(&self, other: &Self) -> bool {
        self.dim() == other.dim() && self.col_major() == other.col_major()
    }
}

impl DenseMatrix {
    /// The `dim x dim` zero matrix.
    ///
    /// Fails with [`QsimError::TooManyQubits`] if `dim > 2^MAX_DENSE_QUBITS`
    /// ([`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS)).
    pub fn zeros(dim: usize) -> Result<Self> {
        crate::check_dense_dim(dim)?;
        Ok(Self {
            m: Mat::zeros(dim, dim),
        })
    }

    /// The `dim x dim` identity.
    ///
    /// Fails with [`QsimError::TooManyQubits`] if `dim > 2^MAX_DENSE_QUBITS`
    /// ([`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS)).
    pub fn identity(dim: usize) -> Result<Self> {
        crate::check_dense_dim(dim)?;
        Ok(Self {
            m: Mat::identity(dim, dim),
        })
    }

    /// From `dim * dim` finite entries in row-major order (`data[i * dim + j] = A_ij`).
    pub fn from_row_major(dim: usize, data: &[C64]) -> Result<Self> {
        let expected = dim.checked_mul(dim).ok_or(QsimError::DimensionMismatch {
            expected: usize::MAX,
            found: data.len(),
        })?;
        if data.len() != expected {
            return Err(QsimError::DimensionMismatch {
                expected,
                found: data.len(),
            });
        }
        if data.iter().any(|z| !z.re.is_finite() || !z.im.is_finite()) {
            return Err(QsimError::NonFinite { what: "matrix" });
        }
        Ok(Self {
            m: Mat::from_fn(dim, dim, |i, j| data[i * dim + j]),
        })
    }

    /// The dimension `d` of the `d x d` matrix.
    pub fn dim(&self) -> usize {
        self.m.nrows()
    }

    /// The entry `A_ij`.
    ///
    /// # Panics
    /// If `i` or `j` is not below [`dim`](Self::dim), like slice indexing; see
    /// [`try_get`](Self::try_get) for the checked form.
    pub fn get(&self, i: usize, j: usize) -> C64 {
        self.m[(i, j)]
    }

    /// The entry `A_ij`, or `None` out of range.
    pub fn try_get(&self, i: usize, j: usize) -> Option<C64> {
        (i < self.dim() && j < self.dim()).then(|| self.m[(i, j)])
    }

    /// All entries in row-major order.
    pub fn to_row_major(&self) -> Vec<C64> {
        let d = self.dim();
        (0..d * d).map(|k| self.m[(k / d, k % d)]).collect()
    }

    /// The matrix-vector product `A psi` (the result need not be normalised).
    pub fn apply(&self, state: &StateVector) -> Result<Vec<C64>> {
        let mut out = vec![C64::new(0.0, 0.0); self.dim()];
        self.apply_slice(state.amplitudes(), &mut out)?;
        Ok(out)
    }

    /// `out = A x` on raw slices.
    pub(crate) fn apply_slice(&self, x: &[C64], out: &mut [C64]) -> Result<()> {
        let d = self.dim();
        if x.len() != d || out.len() != d {
            return Err(QsimError::DimensionMismatch {
                expected: d,
                found: if x.len() != d { x.len() } else { out.len() },
            });
        }
        out.iter_mut().for_each(|o| *o = C64::new(0.0, 0.0));
        // Column-major: accumulate x_j * column j, contiguous in memory.
        for (j, &xj) in x.iter().enumerate() {
            let col = self.col(j);
            for (o, &a) in out.iter_mut().zip(col) {
                *o += a * xj;
            }
        }
        Ok(())
    }

    /// True if `max |A_ij - conj(A_ji)| <= tol`.
    pub fn is_hermitian(&self, tol: f64) -> bool {
        self.hermitian_deviation() <= tol
    }

    /// `max |A_ij - conj(A_ji)|`.
    pub(crate) fn hermitian_deviation(&self) -> f64 {
        let d = self.dim();
        let mut dev = 0.0f64;
        for j in 0..d {
            for i in j..d {
                dev = dev.max((self.m[(i, j)] - self.m[(j, i)].conj()).norm());
            }
        }
        dev
    }

    pub(crate) fn max_abs(&self) -> f64 {
        self.col_major()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    }

    pub(crate) fn set(&mut self, i: usize, j: usize, v: C64) {
        self.m[(i, j)] = v;
    }

    pub(crate) fn add(&mut self, i: usize, j: usize, v: C64) {
        self.m[(i, j)] += v;
    }

    /// Column `j` as a contiguous slice (faer's `Mat` is column-major with unit row stride).
    pub(crate) fn col(&self, j: usize) -> &[C64] {
        self.m
            .col(j)
            .try_as_col_major()
            .map(|c| c.as_slice())
            .unwrap_or(&[])
    }

    /// Column `j` as a mutable contiguous slice.
    pub(crate) fn col_mut(&mut self, j: usize) -> &mut [C64] {
        match self.m.col_mut(j).try_as_col_major_mut() {
            Some(c) => c.as_slice_mut(),
            None => &mut [],
        }
    }

    /// From a column-major buffer of `dim * dim` entries (crate-internal, trusted length).
    pub(crate) fn from_col_major(dim: usize, data: &[C64]) -> Self {
        Self {
            m: Mat::from_fn(dim, dim, |i, j| data[j * dim + i]),
        }
    }

    /// All entries column-major (copy).
    pub(crate) fn col_major(&self) -> Vec<C64> {
        (0..self.dim())
            .flat_map(|j| self.col(j).iter().copied())
            .collect()
    }

    #[cfg(test)]
    pub(crate) fn faer(&self) -> &Mat<C64> {
        &self.m
    }
}

/// A dense Hermitian matrix (checked on construction).
#[derive(Clone, Debug, PartialEq)]
pub struct HermitianMatrix {
    m: DenseMatrix,
}

/// Relative tolerance of the Hermiticity check: `|A_ij - conj(A_ji)| <= tol * max(1, max|A|)`.
pub const HERMITIAN_TOLERANCE: f64 = 1e-10;

impl HermitianMatrix {
    /// Checks that `m` is finite and Hermitian within [`HERMITIAN_TOLERANCE`] (relative),
    /// then replaces it by `(m + m^dagger) / 2` so it is exactly Hermitian.
    pub fn new(m: DenseMatrix) -> Result<Self> {
        let all = m.col_major();
        if all.iter().any(|z| !z.re.is_finite() || !z.im.is_finite()) {
            return Err(QsimError::NonFinite { what: "matrix" });
        }
        let dev = m.hermitian_deviation();
        if dev > HERMITIAN_TOLERANCE * m.max_abs().max(1.0) {
            return Err(QsimError::NotHermitian { max_deviation: dev });
        }
        let d = m.dim();
        let mut h = m;
        for j in 0..d {
            for i in j..d {
                let v = (h.get(i, j) + h.get(j, i).conj()) * 0.5;
                h.set(i, j, v);
                h.set(j, i, v.conj());
            }
        }
        Ok(Self { m: h })
    }

    /// From row-major entries, checked as in [`HermitianMatrix::new`].
    pub fn from_row_major(dim: usize, data: &[C64]) -> Result<Self> {
        Self::new(DenseMatrix::from_row_major(dim, data)?)
    }

    /// The paper's random perturbation `H~` (Section IV.A): diagonal entries `U(0,1)`,
    /// upper-triangle real and imaginary parts `U(0,1)`, lower triangle the conjugate.
    ///
    /// Draw order (fixed, so a seed fixes the matrix): the `dim` diagonal entries, then the
    /// upper triangle row by row, real part before imaginary part.
    ///
    /// Fails with [`QsimError::TooManyQubits`] if `dim > 2^MAX_DENSE_QUBITS`
    /// ([`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS)), before drawing anything.
    pub fn random_perturbation<R: rand::Rng + ?Sized>(dim: usize, rng: &mut R) -> Result<Self> {
        crate::check_dense_dim(dim)?;
        // Column-major buffer; entry (i, j) lives at j * dim + i.
        let mut buf = vec![C64::new(0.0, 0.0); dim * dim];
        for i in 0..dim {
            buf[i * dim + i] = C64::new(rng.random::<f64>(), 0.0);
        }
        for i in 0..dim {
            for j in i + 1..dim {
                let re = rng.random::<f64>();
                let im = rng.random::<f64>();
                buf[j * dim + i] = C64::new(re, im);
                buf[i * dim + j] = C64::new(re, -im);
            }
        }
        Ok(Self {
            m: DenseMatrix::from_col_major(dim, &buf),
        })
    }

    /// The dimension.
    pub fn dim(&self) -> usize {
        self.m.dim()
    }

    /// The underlying matrix.
    pub fn as_matrix(&self) -> &DenseMatrix {
        &self.m
    }

    /// `self + delta * other` (both Hermitian, `delta` real): Hermitian by construction.
    pub(crate) fn add_scaled(&self, delta: f64, other: &HermitianMatrix) -> Result<Self> {
        if self.dim() != other.dim() {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: other.dim(),
            });
        }
        let mut m = self.m.clone();
        for j in 0..self.dim() {
            for (a, b) in m.col_mut(j).iter_mut().zip(other.m.col(j)) {
                *a += b * delta;
            }
        }
        Ok(Self { m })
    }

    /// `factor * self` (`factor` real): Hermitian by construction.
    pub(crate) fn scaled(&self, factor: f64) -> Self {
        let mut m = self.m.clone();
        for j in 0..self.dim() {
            for a in m.col_mut(j).iter_mut() {
                *a *= factor;
            }
        }
        Self { m }
    }

    pub(crate) fn from_trusted(m: DenseMatrix) -> Self {
        Self { m }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn c(re: f64, im: f64) -> C64 {
        C64::new(re, im)
    }

    #[test]
    fn construction_and_access() {
        let data = [c(1., 0.), c(2., 1.), c(3., -1.), c(4., 0.)];
        let m = DenseMatrix::from_row_major(2, &data).unwrap();
        assert_eq!(m.get(0, 1), c(2., 1.));
        assert_eq!(m.try_get(2, 0), None);
        assert_eq!(m.to_row_major(), data.to_vec());
        assert!(!m.is_hermitian(1e-12));
        assert_eq!(
            DenseMatrix::from_row_major(2, &data[..3]),
            Err(QsimError::DimensionMismatch {
                expected: 4,
                found: 3
            })
        );
        let mut bad = data;
        bad[2] = c(f64::INFINITY, 0.);
        assert!(matches!(
            DenseMatrix::from_row_major(2, &bad),
            Err(QsimError::NonFinite { .. })
        ));
        assert_eq!(DenseMatrix::identity(3).unwrap().get(2, 2), c(1., 0.));
        assert_eq!(DenseMatrix::zeros(3).unwrap().get(2, 2), c(0., 0.));
    }

    #[test]
    fn apply_matches_hand_product() {
        // [[1, 2+i], [3-i, 4]] (1, i)^T = (1 + 2i - 1, 3 - i + 4i) = (2i, 3 + 3i).
        let data = [c(1., 0.), c(2., 1.), c(3., -1.), c(4., 0.)];
        let m = DenseMatrix::from_row_major(2, &data).unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let s = StateVector::from_amplitudes(vec![c(h, 0.), c(0., h)]).unwrap();
        let out = m.apply(&s).unwrap();
        assert!((out[0] - c(0., 2. * h)).norm() < 1e-15);
        assert!((out[1] - c(3. * h, 3. * h)).norm() < 1e-15);
        let s2 = StateVector::zero(2).unwrap();
        assert!(matches!(
            m.apply(&s2),
            Err(QsimError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn hermitian_checks() {
        let ok = [c(1., 0.), c(2., 1.), c(2., -1.), c(4., 0.)];
        assert!(HermitianMatrix::from_row_major(2, &ok).is_ok());
        let bad = [c(1., 0.), c(2., 1.), c(2., 1.), c(4., 0.)];
        assert!(matches!(
            HermitianMatrix::from_row_major(2, &bad),
            Err(QsimError::NotHermitian { .. })
        ));
        let bad_diag = [c(1., 0.5), c(0., 0.), c(0., 0.), c(4., 0.)];
        assert!(matches!(
            HermitianMatrix::from_row_major(2, &bad_diag),
            Err(QsimError::NotHermitian { .. })
        ));
        let nan = [c(f64::NAN, 0.), c(0., 0.), c(0., 0.), c(4., 0.)];
        assert!(matches!(
            HermitianMatrix::from_row_major(2, &nan),
            Err(QsimError::NonFinite { .. })
        ));
    }

    #[test]
    fn random_perturbation_follows_the_recipe() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let h = HermitianMatrix::random_perturbation(16, &mut rng).unwrap();
        let m = h.as_matrix();
        assert!(m.is_hermitian(0.0));
        let mut mean_re = 0.0;
        for i in 0..16 {
            let d = m.get(i, i);
            assert!(d.im == 0.0 && (0.0..1.0).contains(&d.re));
            for j in i + 1..16 {
                let z = m.get(i, j);
                assert!((0.0..1.0).contains(&z.re) && (0.0..1.0).contains(&z.im));
                mean_re += z.re / 120.0;
            }
        }
        // Mean of 120 U(0,1) draws: 0.5 +- 0.026 (sd); 4 sd margin.
        assert!((mean_re - 0.5).abs() < 0.11);
        let mut r2 = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(
            HermitianMatrix::random_perturbation(16, &mut r2).unwrap(),
            h
        );
    }

    #[test]
    fn dense_builders_refuse_huge_dimensions() {
        let too_many =
            |r: Result<DenseMatrix>| matches!(r, Err(QsimError::TooManyQubits { max: 12, .. }));
        assert!(too_many(DenseMatrix::zeros(usize::MAX)));
        assert!(too_many(DenseMatrix::identity(usize::MAX)));
        // One past 2^12 needs 13 qubits.
        assert!(matches!(
            DenseMatrix::zeros((1 << 12) + 1),
            Err(QsimError::TooManyQubits {
                requested: 13,
                max: 12
            })
        ));
        assert!(matches!(
            DenseMatrix::identity(1 << 20),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
        assert_eq!(DenseMatrix::zeros(0).unwrap().dim(), 0);
    }

    #[test]
    fn random_perturbation_refuses_huge_dimensions() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert!(matches!(
            HermitianMatrix::random_perturbation(usize::MAX, &mut rng),
            Err(QsimError::TooManyQubits { max: 12, .. })
        ));
        assert!(matches!(
            HermitianMatrix::random_perturbation(1 << 20, &mut rng),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
        // Nothing was drawn from the stream.
        let mut fresh = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(
            HermitianMatrix::random_perturbation(4, &mut rng).unwrap(),
            HermitianMatrix::random_perturbation(4, &mut fresh).unwrap()
        );
    }
}
