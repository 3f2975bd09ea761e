//! Pauli strings, weighted Pauli sums and their expectations.

use crate::matrix::DenseMatrix;
use crate::state::{StateVector, checked_dim};
use crate::{C64, MAX_QUBITS, QsimError, Result};

/// Largest `N` accepted by [`all_pauli_strings`] and [`bloch_coordinates`]
/// (`4^8 - 1 = 65535` strings).
pub const MAX_BLOCH_QUBITS: usize = 8;

/// A single-qubit Pauli operator (`sigma_0 = I`, `sigma_x`, `sigma_y`, `sigma_z`, eq. 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Pauli {
    /// Identity.
    I,
    /// `sigma_x = [[0, 1], [1, 0]]`.
    X,
    /// `sigma_y = [[0, -i], [i, 0]]`.
    Y,
    /// `sigma_z = [[1, 0], [0, -1]]`.
    Z,
}

impl Pauli {
    /// The label character `I`, `X`, `Y` or `Z`.
    pub fn as_char(self) -> char {
        match self {
            Pauli::I => 'I',
            Pauli::X => 'X',
            Pauli::Y => 'Y',
            Pauli::Z => 'Z',
        }
    }

    /// Parses `I`, `X`, `Y` or `Z` (upper case only).
    pub fn from_char(c: char) -> Option<Self> {
        match c {
            'I' => Some(Pauli::I),
            'X' => Some(Pauli::X),
            'Y' => Some(Pauli::Y),
            'Z' => Some(Pauli::Z),
            _ => None,
        }
    }

    /// `(x, z)` bits of the symplectic representation: `X = (1,0)`, `Z = (0,1)`, `Y = (1,1)`.
    fn bits(self) -> (bool, bool) {
        match self {
            Pauli::I => (false, false),
            Pauli::X => (true, false),
            Pauli::Y => (true, true),
            Pauli::Z => (false, true),
        }
    }
}

/// A tensor product `sigma_{k_1} (x) ... (x) sigma_{k_N}` of single-qubit Paulis (eq. 6).
///
/// Stored as two bit masks over the basis index (bit `N - 1 - q` is qubit `q`, see
/// [`StateVector`]): `P = i^{|x & z|} X^x Z^z`, so `P|b> = i^{|x&z|} (-1)^{|b&z|} |b ^ x>`
/// and expectations cost one pass over the amplitudes.
///
/// With the `serde` feature it (de)serialises as its dense label, e.g. `"XIZY"`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(into = "String", try_from = "String")
)]
pub struct PauliString {
    n_qubits: usize,
    x_mask: u64,
    z_mask: u64,
}

fn check_qubits(n_qubits: usize) -> Result<()> {
    checked_dim(n_qubits).map(|_| ())
}

fn bad_label(label: &str, reason: impl Into<String>) -> QsimError {
    QsimError::InvalidPauliLabel {
        label: label.to_string(),
        reason: reason.into(),
    }
}

impl PauliString {
    /// The identity on `n_qubits` qubits.
    pub fn identity(n_qubits: usize) -> Result<Self> {
        check_qubits(n_qubits)?;
        Ok(Self {
            n_qubits,
            x_mask: 0,
            z_mask: 0,
        })
    }

    /// From one Pauli per qubit; `paulis[0]` acts on qubit 1 of the paper (qubit 0 here).
    pub fn from_paulis(paulis: &[Pauli]) -> Result<Self> {
        let mut s = Self::identity(paulis.len())?;
        for (q, &p) in paulis.iter().enumerate() {
            s.set(q, p);
        }
        Ok(s)
    }

    /// `pauli` on the 0-based `qubit`, identity elsewhere.
    pub fn single(n_qubits: usize, qubit: usize, pauli: Pauli) -> Result<Self> {
        let mut s = Self::identity(n_qubits)?;
        s.check_qubit(qubit)?;
        s.set(qubit, pauli);
        Ok(s)
    }

    /// `Z_j Z_k` on 0-based qubits `j != k`.
    pub fn zz(n_qubits: usize, j: usize, k: usize) -> Result<Self> {
        let mut s = Self::identity(n_qubits)?;
        s.check_qubit(j)?;
        s.check_qubit(k)?;
        if j == k {
            return Err(bad_label(
                &format!("Z{} Z{}", j + 1, k + 1),
                "repeated qubit",
            ));
        }
        s.set(j, Pauli::Z);
        s.set(k, Pauli::Z);
        Ok(s)
    }

    /// Parses a dense label such as `"XIZY"`: one of `I X Y Z` per qubit, qubit 1 first.
    pub fn parse_dense(label: &str) -> Result<Self> {
        let paulis = label
            .chars()
            .map(|c| {
                Pauli::from_char(c)
                    .ok_or_else(|| bad_label(label, format!("unexpected character {c:?}")))
            })
            .collect::<Result<Vec<_>>>()?;
        if paulis.is_empty() {
            return Err(bad_label(label, "empty label"));
        }
        if paulis.len() > MAX_QUBITS {
            return Err(QsimError::TooManyQubits {
                requested: paulis.len(),
                max: MAX_QUBITS,
            });
        }
        Self::from_paulis(&paulis)
    }

    /// Parses a sparse label with 1-based qubits as in the paper: `"Z1 Z3"`, `"X1Z2"`,
    /// `"Y2"`; `"I"` alone is the identity. Repeated qubits are rejected.
    pub fn parse_sparse(label: &str, n_qubits: usize) -> Result<Self> {
        let mut s = Self::identity(n_qubits)?;
        if label.trim() == "I" {
            return Ok(s);
        }
        let chars: Vec<char> = label.chars().collect();
        let mut i = 0;
        let mut seen = 0u64;
        let mut any = false;
        while i < chars.len() {
            let c = chars[i];
            if c.is_whitespace() {
                i += 1;
                continue;
            }
            let p = Pauli::from_char(c)
                .ok_or_else(|| bad_label(label, format!("expected I, X, Y or Z, found {c:?}")))?;
            i += 1;
            let start = i;
            while i < chars.len() && chars[i].is_ascii_digit() {
                i += 1;
            }
            if start == i {
                return Err(bad_label(
                    label,
                    format!("{c} must be followed by a 1-based qubit number"),
                ));
            }
            let digits: String = chars[start..i].iter().collect();
            let qubit: usize = digits
                .parse()
                .map_err(|_| bad_label(label, format!("qubit number {digits} too large")))?;
            if qubit == 0 || qubit > n_qubits {
                return Err(QsimError::QubitOutOfRange { qubit, n_qubits });
            }
            let q = qubit - 1;
            if seen & (1 << q) != 0 {
                return Err(bad_label(label, format!("qubit {qubit} appears twice")));
            }
            seen |= 1 << q;
            s.set(q, p);
            any = true;
        }
        if !any {
            return Err(bad_label(label, "empty label"));
        }
        Ok(s)
    }

    /// Dense if `label` has exactly `n_qubits` characters, all in `IXYZ`; sparse otherwise.
    pub fn parse(label: &str, n_qubits: usize) -> Result<Self> {
        let is_dense = label.chars().count() == n_qubits
            && label.chars().all(|c| Pauli::from_char(c).is_some());
        if is_dense {
            Self::parse_dense(label)
        } else {
            Self::parse_sparse(label, n_qubits)
        }
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// Number of non-identity factors.
    pub fn weight(&self) -> usize {
        (self.x_mask | self.z_mask).count_ones() as usize
    }

    /// The factor on the 0-based `qubit` (`I` for an out-of-range qubit).
    pub fn pauli(&self, qubit: usize) -> Pauli {
        if qubit >= self.n_qubits {
            return Pauli::I;
        }
        let bit = self.bit(qubit);
        match (self.x_mask & bit != 0, self.z_mask & bit != 0) {
            (false, false) => Pauli::I,
            (true, false) => Pauli::X,
            (true, true) => Pauli::Y,
            (false, true) => Pauli::Z,
        }
    }

    /// The bit mask of X (and Y) factors over the basis index.
    pub fn x_mask(&self) -> u64 {
        self.x_mask
    }

    /// The bit mask of Z (and Y) factors over the basis index.
    pub fn z_mask(&self) -> u64 {
        self.z_mask
    }

    /// True if the string is a product of `I` and `Z` only (diagonal in the computational basis).
    pub fn is_diagonal(&self) -> bool {
        self.x_mask == 0
    }

    /// Dense label, qubit 1 first, e.g. `"XIZY"`.
    pub fn dense_label(&self) -> String {
        (0..self.n_qubits)
            .map(|q| self.pauli(q).as_char())
            .collect()
    }

    /// Sparse 1-based label, e.g. `"Z1 Z3"`; `"I"` for the identity.
    pub fn sparse_label(&self) -> String {
        let parts: Vec<String> = (0..self.n_qubits)
            .filter(|&q| self.pauli(q) != Pauli::I)
            .map(|q| format!("{}{}", self.pauli(q).as_char(), q + 1))
            .collect();
        if parts.is_empty() {
            "I".to_string()
        } else {
            parts.join(" ")
        }
    }

    /// `<psi|P|psi>` in one pass over the amplitudes, without building a matrix.
    pub fn expectation(&self, state: &StateVector) -> Result<f64> {
        self.check_state(state)?;
        Ok(self.expectation_unchecked(state.amplitudes()))
    }

    /// The dense `2^N x 2^N` matrix (for tests and interop; memory `16 * 4^N` bytes).
    ///
    /// Fails with [`QsimError::TooManyQubits`] if `N > MAX_DENSE_QUBITS`
    /// ([`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS)).
    pub fn to_matrix(&self) -> Result<DenseMatrix> {
        crate::check_dense_qubits(self.n_qubits)?;
        let dim = 1usize << self.n_qubits;
        let mut m = DenseMatrix::zeros(dim)?;
        for b in 0..dim {
            let (target, phase) = self.act(b);
            m.set(target, b, phase);
        }
        Ok(m)
    }

    /// `out += coeff * P psi` (crate-internal, dimensions already checked).
    pub(crate) fn apply_add(&self, coeff: f64, psi: &[C64], out: &mut [C64]) {
        for (b, &a) in psi.iter().enumerate() {
            let (target, phase) = self.act(b);
            out[target] += phase * a * coeff;
        }
    }

    /// `P|b> = phase |target>`.
    fn act(&self, b: usize) -> (usize, C64) {
        let b64 = b as u64;
        let sign = if (b64 & self.z_mask).count_ones() & 1 == 1 {
            -1.0
        } else {
            1.0
        };
        let phase = i_pow((self.x_mask & self.z_mask).count_ones()) * sign;
        ((b64 ^ self.x_mask) as usize, phase)
    }

    pub(crate) fn expectation_unchecked(&self, psi: &[C64]) -> f64 {
        if self.x_mask == 0 {
            let z = self.z_mask;
            return psi
                .iter()
                .enumerate()
                .map(|(b, a)| {
                    let p = a.norm_sqr();
                    if (b as u64 & z).count_ones() & 1 == 1 {
                        -p
                    } else {
                        p
                    }
                })
                .sum();
        }
        // sum_b conj(psi[b^x]) i^ny (-1)^{|b&z|} psi[b]; the total is real for Hermitian P.
        let x = self.x_mask as usize;
        let z = self.z_mask;
        let mut acc = C64::new(0.0, 0.0);
        for (b, &a) in psi.iter().enumerate() {
            let t = psi[b ^ x].conj() * a;
            if (b as u64 & z).count_ones() & 1 == 1 {
                acc -= t;
            } else {
                acc += t;
            }
        }
        (acc * i_pow((self.x_mask & self.z_mask).count_ones())).re
    }

    pub(crate) fn check_state(&self, state: &StateVector) -> Result<()> {
        if state.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: 1 << self.n_qubits,
                found: state.dim(),
            });
        }
        Ok(())
    }

    fn check_qubit(&self, qubit: usize) -> Result<()> {
        if qubit >= self.n_qubits {
            return Err(QsimError::QubitOutOfRange {
                qubit,
                n_qubits: self.n_qubits,
            });
        }
        Ok(())
    }

    fn bit(&self, qubit: usize) -> u64 {
        1u64 << (self.n_qubits - 1 - qubit)
    }

    fn set(&mut self, qubit: usize, p: Pauli) {
        let bit = self.bit(qubit);
        let (x, z) = p.bits();
        self.x_mask = (self.x_mask & !bit) | if x { bit } else { 0 };
        self.z_mask = (self.z_mask & !bit) | if z { bit } else { 0 };
    }
}

fn i_pow(k: u32) -> C64 {
    match k % 4 {
        0 => C64::new(1.0, 0.0),
        1 => C64::new(0.0, 1.0),
        2 => C64::new(-1.0, 0.0),
        _ => C64::new(0.0, -1.0),
    }
}

impl std::fmt::Display for PauliString {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.dense_label())
    }
}

impl std::str::FromStr for PauliString {
    type Err = QsimError;
    /// Parses a dense label (see [`PauliString::parse_dense`]).
    fn from_str(s: &str) -> Result<Self> {
        Self::parse_dense(s)
    }
}

impl From<PauliString> for String {
    fn from(p: PauliString) -> String {
        p.dense_label()
    }
}

impl TryFrom<String> for PauliString {
    type Error = QsimError;
    fn try_from(s: String) -> Result<Self> {
        Self::parse_dense(&s)
    }
}

/// Writes `out[k] = <psi|strings[k]|psi>` for many strings at once.
///
/// Diagonal strings (`I`/`Z` only, e.g. the 15 `Z_j Z_k` of the QAOA task) share one
/// pass over `|psi_b|^2`; the others cost one pass each. No allocation.
pub fn expectations(strings: &[PauliString], state: &StateVector, out: &mut [f64]) -> Result<()> {
    if out.len() != strings.len() {
        return Err(QsimError::DimensionMismatch {
            expected: strings.len(),
            found: out.len(),
        });
    }
    for s in strings {
        s.check_state(state)?;
    }
    let psi = state.amplitudes();
    let mut any_diagonal = false;
    for (o, s) in out.iter_mut().zip(strings) {
        if s.is_diagonal() {
            *o = 0.0;
            any_diagonal = true;
        } else {
            *o = s.expectation_unchecked(psi);
        }
    }
    if any_diagonal {
        for (b, a) in psi.iter().enumerate() {
            let p = a.norm_sqr();
            for (o, s) in out.iter_mut().zip(strings) {
                if s.is_diagonal() {
                    if (b as u64 & s.z_mask).count_ones() & 1 == 1 {
                        *o -= p;
                    } else {
                        *o += p;
                    }
                }
            }
        }
    }
    Ok(())
}

/// All `4^N - 1` non-identity strings of eq. 6, for `1 <= N <= 8`.
///
/// Order: lexicographic in `(k_1, ..., k_N)` with `I < X < Y < Z` and qubit 1 most
/// significant, skipping the identity; for `N = 1` this is `X, Y, Z` (eq. 5), for `N = 2`
/// `IX, IY, IZ, XI, XX, ...`.
pub fn all_pauli_strings(n_qubits: usize) -> Result<Vec<PauliString>> {
    if n_qubits == 0 || n_qubits > MAX_BLOCH_QUBITS {
        return Err(QsimError::TooManyQubits {
            requested: n_qubits,
            max: MAX_BLOCH_QUBITS,
        });
    }
    const ORDER: [Pauli; 4] = [Pauli::I, Pauli::X, Pauli::Y, Pauli::Z];
    let count = 1usize << (2 * n_qubits);
    let mut out = Vec::with_capacity(count - 1);
    let mut paulis = vec![Pauli::I; n_qubits];
    for idx in 1..count {
        for (q, p) in paulis.iter_mut().enumerate() {
            *p = ORDER[(idx >> (2 * (n_qubits - 1 - q))) & 3];
        }
        out.push(PauliString::from_paulis(&paulis)?);
    }
    Ok(out)
}

/// The generalised Bloch coordinates (eq. 6): `<psi|P|psi>` for every string of
/// [`all_pauli_strings`], in that order (`N <= 8`).
pub fn bloch_coordinates(state: &StateVector) -> Result<Vec<f64>> {
    let strings = all_pauli_strings(state.n_qubits())?;
    let mut out = vec![0.0; strings.len()];
    expectations(&strings, state, &mut out)?;
    Ok(out)
}

/// One weighted term `coeff * string` of a [`PauliSum`].
#[derive(Clone, Debug, PartialEq)]
pub struct PauliTerm {
    /// Real weight (Hermitian sums only).
    pub coeff: f64,
    /// The Pauli string.
    pub string: PauliString,
}

/// A Hermitian operator `sum_k c_k P_k` with real coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct PauliSum {
    n_qubits: usize,
    terms: Vec<PauliTerm>,
}

/// One token of a Pauli-sum text.
#[derive(Debug, PartialEq)]
enum SumToken<'a> {
    Sign(f64),
    Number(f64),
    Label(&'a str),
}

/// Splits a Pauli-sum text into signs, numbers and label words (`"-X1"` is a sign and a
/// label, `"-0.5"` and `"1e-3"` are numbers).
fn sum_tokens(text: &str) -> std::result::Result<Vec<SumToken<'_>>, String> {
    let mut out = Vec::new();
    for word in text.split_whitespace() {
        let mut rest = word;
        while let Some(sign) = rest.strip_prefix(['+', '-']) {
            let value = if rest.starts_with('-') { -1.0 } else { 1.0 };
            if sign.starts_with(|c: char| c.is_ascii_digit() || c == '.') {
                break;
            }
            out.push(SumToken::Sign(value));
            rest = sign;
        }
        let rest = rest.strip_suffix('*').unwrap_or(rest);
        if rest.is_empty() {
            continue;
        }
        if rest.starts_with(|c: char| c.is_ascii_digit() || "+-.".contains(c)) {
            let x: f64 = rest
                .parse()
                .map_err(|_| format!("`{rest}` is not a number"))?;
            if !x.is_finite() {
                return Err(format!("`{rest}` is not finite"));
            }
            out.push(SumToken::Number(x));
        } else {
            out.push(SumToken::Label(rest));
        }
    }
    Ok(out)
}

impl PauliSum {
    /// Parses a sum of Pauli strings: terms `[coefficient] label` joined by `+` or `-`,
    /// where a label is sparse and 1-based (`"X1 Z2"`, written as one or more words) or
    /// dense (`"XIZ"`), and a missing coefficient is 1. Examples, on three qubits:
    /// `"-1 Z1 Z2 - 1 Z2 Z3"`, `"-X1 - X2 - X3"`, `"0.5 Y1 Y2 + 0.25 Z3"`, `"2 XXI + ZZZ"`,
    /// `"1.5e-2 * Z1"`. An `I` term adds a multiple of the identity.
    ///
    /// # Errors
    /// [`QsimError::InvalidPauliSum`] naming the offending term (a missing sign between
    /// terms, a coefficient without a label, an empty text, ...), or the label's own error
    /// ([`QsimError::QubitOutOfRange`] for a qubit above `n_qubits`,
    /// [`QsimError::InvalidPauliLabel`]).
    pub fn parse(text: &str, n_qubits: usize) -> Result<Self> {
        let bad = |reason: String| QsimError::InvalidPauliSum {
            text: text.to_owned(),
            reason,
        };
        let tokens = sum_tokens(text).map_err(bad)?;
        let mut sum = Self::new(n_qubits)?;
        let mut i = 0;
        let mut first = true;
        while i < tokens.len() {
            let mut sign = 1.0;
            let mut signed = false;
            while let Some(SumToken::Sign(s)) = tokens.get(i) {
                sign *= s;
                signed = true;
                i += 1;
            }
            if !first && !signed && matches!(tokens.get(i), Some(SumToken::Number(_))) {
                return Err(bad(format!(
                    "term {} needs a `+` or `-` before it",
                    sum.terms.len() + 1
                )));
            }
            let mut coeff = sign;
            if let Some(SumToken::Number(x)) = tokens.get(i) {
                coeff *= x;
                i += 1;
            }
            let start = i;
            while let Some(SumToken::Label(_)) = tokens.get(i) {
                i += 1;
            }
            if start == i {
                return Err(bad(match tokens.get(i) {
                    None => format!("term {} has no Pauli label", sum.terms.len() + 1),
                    Some(_) => format!(
                        "term {} has two coefficients or signs in a row",
                        sum.terms.len() + 1
                    ),
                }));
            }
            let label: Vec<&str> = tokens[start..i]
                .iter()
                .map(|t| match t {
                    SumToken::Label(l) => *l,
                    _ => "",
                })
                .collect();
            let label = label.join(" ");
            sum.push(coeff, PauliString::parse(&label, n_qubits)?)?;
            first = false;
        }
        if sum.terms.is_empty() {
            return Err(bad("no terms".to_owned()));
        }
        Ok(sum)
    }

    /// The empty (zero) sum on `n_qubits` qubits.
    ///
    /// # Errors
    /// [`QsimError::TooManyQubits`] unless `1 <= n_qubits <= MAX_QUBITS` (an operator on
    /// more qubits could not be turned into a matrix or propagator).
    pub fn new(n_qubits: usize) -> Result<Self> {
        crate::state::checked_dim(n_qubits)?;
        Ok(Self {
            n_qubits,
            terms: Vec::new(),
        })
    }

    /// Appends `coeff * string`; the coefficient must be finite and the qubit counts equal.
    pub fn push(&mut self, coeff: f64, string: PauliString) -> Result<()> {
        if !coeff.is_finite() {
            return Err(QsimError::NonFinite {
                what: "Pauli coefficient",
            });
        }
        if string.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.n_qubits,
                found: string.n_qubits(),
            });
        }
        self.terms.push(PauliTerm { coeff, string });
        Ok(())
    }

    /// A sum from terms, each checked as in [`PauliSum::push`].
    pub fn from_terms(n_qubits: usize, terms: Vec<PauliTerm>) -> Result<Self> {
        let mut s = Self::new(n_qubits)?;
        for t in terms {
            s.push(t.coeff, t.string)?;
        }
        Ok(s)
    }

    /// The terms in insertion order.
    pub fn terms(&self) -> &[PauliTerm] {
        &self.terms
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// `<psi|H|psi> = sum_k c_k <psi|P_k|psi>`.
    pub fn expectation(&self, state: &StateVector) -> Result<f64> {
        if state.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: 1 << self.n_qubits,
                found: state.dim(),
            });
        }
        let psi = state.amplitudes();
        Ok(self
            .terms
            .iter()
            .map(|t| t.coeff * t.string.expectation_unchecked(psi))
            .sum())
    }

    /// The dense `2^N x 2^N` matrix (for tests and interop; memory `16 * 4^N` bytes).
    ///
    /// Fails with [`QsimError::TooManyQubits`] if `N > MAX_DENSE_QUBITS`
    /// ([`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS)).
    pub fn to_matrix(&self) -> Result<DenseMatrix> {
        crate::check_dense_qubits(self.n_qubits)?;
        let dim = 1usize << self.n_qubits;
        let mut m = DenseMatrix::zeros(dim)?;
        for t in &self.terms {
            for b in 0..dim {
                let (target, phase) = t.string.act(b);
                m.add(target, b, phase * t.coeff);
            }
        }
        Ok(m)
    }

    /// True if every term is diagonal in the computational basis.
    pub fn is_diagonal(&self) -> bool {
        self.terms.iter().all(|t| t.string.is_diagonal())
    }

    /// The diagonal `sum_k c_k (-1)^{|b & z_k|}` if every term is diagonal.
    pub fn diagonal_entries(&self) -> Option<Vec<f64>> {
        if !self.is_diagonal() {
            return None;
        }
        let dim = 1usize << self.n_qubits;
        let mut d = vec![0.0; dim];
        for t in &self.terms {
            for (b, v) in d.iter_mut().enumerate() {
                let odd = (b as u64 & t.string.z_mask).count_ones() & 1 == 1;
                *v += if odd { -t.coeff } else { t.coeff };
            }
        }
        Some(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn c(re: f64, im: f64) -> C64 {
        C64::new(re, im)
    }

    /// Kronecker product of explicit 2x2 matrices, qubit 1 leftmost (the paper's convention).
    fn kron_reference(paulis: &[Pauli]) -> Vec<C64> {
        let one = |p: Pauli| -> [C64; 4] {
            match p {
                Pauli::I => [c(1., 0.), c(0., 0.), c(0., 0.), c(1., 0.)],
                Pauli::X => [c(0., 0.), c(1., 0.), c(1., 0.), c(0., 0.)],
                Pauli::Y => [c(0., 0.), c(0., -1.), c(0., 1.), c(0., 0.)],
                Pauli::Z => [c(1., 0.), c(0., 0.), c(0., 0.), c(-1., 0.)],
            }
        };
        let mut m = vec![c(1., 0.)];
        let mut d = 1;
        for &p in paulis {
            let s = one(p);
            let nd = 2 * d;
            let mut out = vec![c(0., 0.); nd * nd];
            for i in 0..d {
                for j in 0..d {
                    for a in 0..2 {
                        for b in 0..2 {
                            out[(2 * i + a) * nd + 2 * j + b] = m[i * d + j] * s[2 * a + b];
                        }
                    }
                }
            }
            m = out;
            d = nd;
        }
        m
    }

    #[test]
    fn to_matrix_matches_kronecker_products() {
        for label in ["X", "Y", "Z", "XY", "YZ", "ZIX", "YYX", "IZYX"] {
            let p = PauliString::parse_dense(label).unwrap();
            let paulis: Vec<Pauli> = label
                .chars()
                .map(|ch| Pauli::from_char(ch).unwrap())
                .collect();
            assert_eq!(
                p.to_matrix().unwrap().to_row_major(),
                kron_reference(&paulis),
                "{label}"
            );
        }
    }

    #[test]
    fn expectations_of_known_states() {
        let zero = StateVector::zero(1).unwrap();
        let plus = StateVector::plus(1).unwrap();
        let x = PauliString::parse_dense("X").unwrap();
        let y = PauliString::parse_dense("Y").unwrap();
        let z = PauliString::parse_dense("Z").unwrap();
        assert_eq!(z.expectation(&zero).unwrap(), 1.0);
        assert_eq!(x.expectation(&zero).unwrap(), 0.0);
        assert!((x.expectation(&plus).unwrap() - 1.0).abs() < 1e-15);
        // |+i> = (|0> + i|1>)/sqrt 2 has <Y> = 1.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let plus_i = StateVector::from_amplitudes(vec![c(h, 0.), c(0., h)]).unwrap();
        assert!((y.expectation(&plus_i).unwrap() - 1.0).abs() < 1e-15);
        // |01>: qubit 1 in |0>, qubit 2 in |1> -> <Z1> = 1, <Z2> = -1, <Z1 Z2> = -1.
        let s = StateVector::basis(2, 1).unwrap();
        assert_eq!(
            PauliString::parse_sparse("Z1", 2)
                .unwrap()
                .expectation(&s)
                .unwrap(),
            1.0
        );
        assert_eq!(
            PauliString::parse_sparse("Z2", 2)
                .unwrap()
                .expectation(&s)
                .unwrap(),
            -1.0
        );
        assert_eq!(
            PauliString::zz(2, 0, 1).unwrap().expectation(&s).unwrap(),
            -1.0
        );
        assert!(z.expectation(&s).is_err());
    }

    #[test]
    fn expectation_equals_dense_matrix_element() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let psi = StateVector::haar_random(4, &mut rng).unwrap();
        for p in all_pauli_strings(4).unwrap() {
            let mp = p.to_matrix().unwrap().apply(&psi).unwrap();
            let dense: C64 = psi
                .amplitudes()
                .iter()
                .zip(&mp)
                .map(|(a, b)| a.conj() * b)
                .sum();
            let fast = p.expectation(&psi).unwrap();
            assert!(
                (dense.re - fast).abs() < 1e-13 && dense.im.abs() < 1e-13,
                "{p}"
            );
        }
    }

    #[test]
    fn many_expectations_agree_with_single_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let psi = StateVector::haar_random(3, &mut rng).unwrap();
        let strings: Vec<PauliString> = ["ZZI", "XIY", "IIZ", "YYY", "ZIZ"]
            .iter()
            .map(|l| PauliString::parse_dense(l).unwrap())
            .collect();
        let mut out = vec![0.0; strings.len()];
        expectations(&strings, &psi, &mut out).unwrap();
        for (s, o) in strings.iter().zip(&out) {
            assert!((s.expectation(&psi).unwrap() - o).abs() < 1e-14);
        }
        let mut short = vec![0.0; 2];
        assert!(matches!(
            expectations(&strings, &psi, &mut short),
            Err(QsimError::DimensionMismatch {
                expected: 5,
                found: 2
            })
        ));
    }

    #[test]
    fn bloch_coordinates_of_pure_states() {
        // Single qubit: (x1, x2, x3) of |0> is (0, 0, 1) (eq. 5).
        let b = bloch_coordinates(&StateVector::zero(1).unwrap()).unwrap();
        assert_eq!(b, vec![0.0, 0.0, 1.0]);
        // For any pure state sum_P <P>^2 = 2^N - 1 (purity Tr rho^2 = 1).
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for n in 1..=4 {
            let psi = StateVector::haar_random(n, &mut rng).unwrap();
            let b = bloch_coordinates(&psi).unwrap();
            assert_eq!(b.len(), (1 << (2 * n)) - 1);
            let s: f64 = b.iter().map(|x| x * x).sum();
            assert!((s - ((1 << n) as f64 - 1.0)).abs() < 1e-11);
        }
        let order: Vec<String> = all_pauli_strings(2)
            .unwrap()
            .iter()
            .map(|p| p.dense_label())
            .collect();
        assert_eq!(&order[..5], &["IX", "IY", "IZ", "XI", "XX"]);
        assert_eq!(order.last().unwrap(), "ZZ");
        assert!(matches!(
            all_pauli_strings(9),
            Err(QsimError::TooManyQubits { .. })
        ));
        assert!(matches!(
            all_pauli_strings(0),
            Err(QsimError::TooManyQubits { .. })
        ));
    }

    #[test]
    fn parsing() {
        let p = PauliString::parse_sparse("Z1 Z3", 4).unwrap();
        assert_eq!(p.dense_label(), "ZIZI");
        assert_eq!(p.sparse_label(), "Z1 Z3");
        assert_eq!(p.weight(), 2);
        assert!(p.is_diagonal());
        assert_eq!(
            PauliString::parse_sparse("X1Y2", 2).unwrap().dense_label(),
            "XY"
        );
        assert_eq!(
            PauliString::parse_sparse("I", 3).unwrap(),
            PauliString::identity(3).unwrap()
        );
        assert_eq!(PauliString::identity(3).unwrap().sparse_label(), "I");
        assert_eq!(PauliString::parse("XZ", 2).unwrap().dense_label(), "XZ");
        assert_eq!(PauliString::parse("Z2", 2).unwrap().dense_label(), "IZ");
        assert_eq!(PauliString::parse("Z12", 12).unwrap().pauli(11), Pauli::Z);
        assert_eq!(
            format!("{}", PauliString::single(3, 1, Pauli::Y).unwrap()),
            "IYI"
        );
        let q: PauliString = "YX".parse().unwrap();
        assert_eq!(q.pauli(0), Pauli::Y);
        assert_eq!(q.pauli(5), Pauli::I);
        // Qubit 1 is the most significant bit of the index.
        assert_eq!(PauliString::parse_dense("XI").unwrap().x_mask(), 0b10);
    }

    #[test]
    fn parse_errors() {
        let bad = |r: Result<PauliString>| matches!(r, Err(QsimError::InvalidPauliLabel { .. }));
        assert!(bad(PauliString::parse_dense("XAZ")));
        assert!(bad(PauliString::parse_dense("")));
        assert!(bad(PauliString::parse_dense("xz")));
        assert!(bad(PauliString::parse_sparse("Z1 Z1", 3)));
        assert!(bad(PauliString::parse_sparse("Z", 3)));
        assert!(bad(PauliString::parse_sparse("", 3)));
        assert!(bad(PauliString::parse_sparse("Q1", 3)));
        assert!(bad(PauliString::parse_sparse(
            "Z99999999999999999999999",
            3
        )));
        assert!(bad(PauliString::zz(3, 1, 1)));
        assert_eq!(
            PauliString::parse_sparse("Z4", 3),
            Err(QsimError::QubitOutOfRange {
                qubit: 4,
                n_qubits: 3
            })
        );
        assert_eq!(
            PauliString::parse_sparse("Z0", 3),
            Err(QsimError::QubitOutOfRange {
                qubit: 0,
                n_qubits: 3
            })
        );
        assert_eq!(
            PauliString::single(2, 2, Pauli::X),
            Err(QsimError::QubitOutOfRange {
                qubit: 2,
                n_qubits: 2
            })
        );
        assert!(matches!(
            PauliString::parse_dense(&"I".repeat(MAX_QUBITS + 1)),
            Err(QsimError::TooManyQubits { .. })
        ));
        assert!(matches!(
            PauliString::identity(0),
            Err(QsimError::TooManyQubits { .. })
        ));
    }

    #[test]
    fn pauli_sum_qubit_counts_are_checked_before_any_matrix_exists() {
        for n in [0, MAX_QUBITS + 1, 64, usize::MAX] {
            assert!(
                matches!(PauliSum::new(n), Err(QsimError::TooManyQubits { .. })),
                "{n}"
            );
        }
        assert_eq!(PauliSum::new(MAX_QUBITS).unwrap().n_qubits(), MAX_QUBITS);
    }

    #[test]
    fn pauli_sum_basics() {
        let mut s = PauliSum::new(2).unwrap();
        s.push(0.5, PauliString::parse_dense("ZZ").unwrap())
            .unwrap();
        s.push(-1.0, PauliString::parse_dense("XI").unwrap())
            .unwrap();
        assert!(!s.is_diagonal());
        assert!(s.diagonal_entries().is_none());
        assert_eq!(
            s.push(1.0, PauliString::parse_dense("Z").unwrap()),
            Err(QsimError::DimensionMismatch {
                expected: 2,
                found: 1
            })
        );
        assert!(matches!(
            s.push(f64::NAN, PauliString::parse_dense("ZI").unwrap()),
            Err(QsimError::NonFinite { .. })
        ));
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let psi = StateVector::haar_random(2, &mut rng).unwrap();
        let m = s.to_matrix().unwrap();
        let hp = m.apply(&psi).unwrap();
        let dense: C64 = psi
            .amplitudes()
            .iter()
            .zip(&hp)
            .map(|(a, b)| a.conj() * b)
            .sum();
        assert!((dense.re - s.expectation(&psi).unwrap()).abs() < 1e-14);
        assert!(m.is_hermitian(1e-15));
        let d = PauliSum::from_terms(
            2,
            vec![PauliTerm {
                coeff: 2.0,
                string: PauliString::parse_dense("ZI").unwrap(),
            }],
        )
        .unwrap();
        // 2 Z1 on |00>,|01>,|10>,|11> = 2, 2, -2, -2.
        assert_eq!(d.diagonal_entries().unwrap(), vec![2.0, 2.0, -2.0, -2.0]);
        assert_eq!(d.terms().len(), 1);
    }

    #[cfg(feature = "serde")]
    #[test]
    fn serde_uses_dense_labels() {
        let p = PauliString::parse_dense("XIZY").unwrap();
        let json = serde_json::to_string(&p).unwrap();
        assert_eq!(json, "\"XIZY\"");
        assert_eq!(serde_json::from_str::<PauliString>(&json).unwrap(), p);
        assert!(serde_json::from_str::<PauliString>("\"XQ\"").is_err());
        assert_eq!(serde_json::to_string(&Pauli::Y).unwrap(), "\"Y\"");
    }

    fn arb_pauli_string(n: usize) -> impl Strategy<Value = PauliString> {
        proptest::collection::vec(0..4usize, n).prop_map(|v| {
            let p: Vec<Pauli> = v
                .iter()
                .map(|&k| [Pauli::I, Pauli::X, Pauli::Y, Pauli::Z][k])
                .collect();
            PauliString::from_paulis(&p).unwrap()
        })
    }

    proptest! {
        #[test]
        fn expectation_is_bounded(p in arb_pauli_string(5), seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let psi = StateVector::haar_random(5, &mut rng).unwrap();
            let e = p.expectation(&psi).unwrap();
            prop_assert!(e.abs() <= 1.0 + 1e-12);
        }

        #[test]
        fn labels_round_trip(p in arb_pauli_string(7)) {
            prop_assert_eq!(&PauliString::parse_dense(&p.dense_label()).unwrap(), &p);
            prop_assert_eq!(&PauliString::parse_sparse(&p.sparse_label(), 7).unwrap(), &p);
            prop_assert_eq!(&PauliString::parse(&p.sparse_label(), 7).unwrap(), &p);
            prop_assert_eq!(&PauliString::parse(&p.dense_label(), 7).unwrap(), &p);
        }

        /// Any string, for any qubit count, parses or is a typed error; it never panics,
        /// and what parses has the asked-for qubit count.
        #[test]
        fn arbitrary_labels_never_panic(label in "[ IXYZxyz0-9+-]{0,24}|\\PC{0,12}", n in 0usize..70) {
            if let Ok(p) = PauliString::parse(&label, n) {
                prop_assert_eq!(p.n_qubits(), n);
            }
            let _ = PauliString::parse_dense(&label);
        }
    }

    #[test]
    fn pauli_sums_parse_from_text() {
        let h = PauliSum::parse("-1 Z1 Z2 - 1 Z2 Z3", 3).unwrap();
        let t: Vec<(f64, String)> = h
            .terms()
            .iter()
            .map(|t| (t.coeff, t.string.sparse_label()))
            .collect();
        assert_eq!(t, [(-1.0, "Z1 Z2".to_owned()), (-1.0, "Z2 Z3".to_owned())]);
        let h = PauliSum::parse("-X1 - X2 -X3", 3).unwrap();
        assert!(h.terms().iter().all(|t| t.coeff == -1.0));
        assert_eq!(h.terms().len(), 3);
        let h = PauliSum::parse("0.5 Y1 Y2 + 0.25 Z3", 3).unwrap();
        assert_eq!(h.terms()[1].coeff, 0.25);
        assert_eq!(h.terms()[1].string.dense_label(), "IIZ");
        let h = PauliSum::parse("2 XXI + ZZZ - 1.5e-2 * Z1 + 3 I", 3).unwrap();
        let t: Vec<(f64, String)> = h
            .terms()
            .iter()
            .map(|t| (t.coeff, t.string.dense_label()))
            .collect();
        assert_eq!(
            t,
            [
                (2.0, "XXI".to_owned()),
                (1.0, "ZZZ".to_owned()),
                (-0.015, "ZII".to_owned()),
                (3.0, "III".to_owned())
            ]
        );
        for (bad, needle) in [
            ("", "no terms"),
            ("0.5", "no Pauli label"),
            ("X1 0.5 Z2", "needs a `+` or `-`"),
            ("X1 + + 2 2 Z1", "two coefficients"),
            ("1e400 X1", "not finite"),
            ("0.5 X4", "qubit"),
            ("0.5 Q1", "Q"),
            ("abc", "label"),
        ] {
            let e = PauliSum::parse(bad, 3).unwrap_err().to_string();
            assert!(e.contains(needle), "{bad:?}: {e}");
        }
    }

    proptest! {
        /// Any text parses or is a typed error, never a panic.
        #[test]
        fn arbitrary_sums_never_panic(text in "[ IXYZ0-9.e+*-]{0,40}|\\PC{0,20}") {
            let _ = PauliSum::parse(&text, 3);
        }
    }

    #[test]
    fn to_matrix_refuses_huge_matrices() {
        let p = PauliString::parse_sparse("X1 Z20", 20).unwrap();
        assert!(matches!(
            p.to_matrix(),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
        let mut s = PauliSum::new(20).unwrap();
        s.push(0.5, p).unwrap();
        assert!(matches!(
            s.to_matrix(),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
    }
}
