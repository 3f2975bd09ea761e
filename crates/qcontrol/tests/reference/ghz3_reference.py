"""Independent NumPy/SciPy reference for the 3-control GHZ problem of qcontrol's tests
(problem.rs `three_controls_match_an_independent_propagation`, grape.rs
`grape_prepares_ghz_with_three_controls`). Run: python3 ghz3_reference.py.

Controls H_0 = -Z1 Z2 - Z2 Z3, H_1 = -X1 - X2 - X3, H_2 = 0.5 Y1 Y2 + 0.25 Z3 (qubit 1
the leftmost kron factor); step k (0-based) applies expm(-1j a_k H[k % 3]);
|000> -> (|000> + |111>)/sqrt2, 9 steps, durations in [-2, 2].
"""
import numpy as np
from scipy.linalg import expm
from scipy.optimize import minimize

I = np.eye(2)
X = np.array([[0, 1], [1, 0]], complex)
Y = np.array([[0, -1j], [1j, 0]])
Z = np.diag([1.0, -1.0]).astype(complex)


def op(*fs):
    m = np.eye(1)
    for f in fs:
        m = np.kron(m, f)
    return m


H = [-op(Z, Z, I) - op(I, Z, Z), -op(X, I, I) - op(I, X, I) - op(I, I, X),
     0.5 * op(Y, Y, I) + 0.25 * op(I, I, Z)]
psi0 = np.zeros(8, complex)
psi0[0] = 1
tgt = np.zeros(8, complex)
tgt[0] = tgt[7] = 2 ** -0.5


def F(a):
    s = psi0.copy()
    for k, t in enumerate(a):
        s = expm(-1j * t * H[k % 3]) @ s
    return abs(tgt.conj() @ s) ** 2


print("F(a_k = 0.1 (k+1) - 0.45):", repr(F([0.1 * (k + 1) - 0.45 for k in range(9)])))
rng = np.random.default_rng(0)
vals = []
for _ in range(60):
    r = minimize(lambda a: -F(a), rng.uniform(-2, 2, 9), method="L-BFGS-B",
                 bounds=[(-2, 2)] * 9)
    vals.append(-r.fun)
vals = np.array(vals)
print("L-BFGS-B from 60 uniform starts: max", vals.max(), "starts with F > 0.999:",
      (vals > 0.999).sum())
