"""Independent NumPy/SciPy references for qcontrol's open-system tests
(tests/open_systems.rs). Run: python3 open_reference.py (numpy 2.4, scipy 1.17).

Model (qsim's, stated in qcontrol's crate docs): per qubit j, amplitude damping
L = sqrt(1/T1) |0><1|_j and dephasing L = sqrt(gamma_phi/2) Z_j with
gamma_phi = 1/T2 - 1/(2 T1) (T2 absent: 2 T1); a step of duration a evolves
d rho/dt = -i[sign(a) H, rho] + sum_L (L rho L^+ - {L^+ L, rho}/2) for |a|.
Qubit 1 is the leftmost kron factor. The superoperator acts on row-major vec(rho):
vec(A rho B) = (A kron B^T) vec(rho). Each step is expm of that superoperator.
Nothing here shares code with qsim or qcontrol.
"""
import numpy as np
from scipy.linalg import expm, eigh
from scipy.optimize import minimize, minimize_scalar

I2 = np.eye(2)
X = np.array([[0, 1], [1, 0]], complex)
Y = np.array([[0, -1j], [1j, 0]])
Z = np.diag([1.0, -1.0]).astype(complex)
SM = np.array([[0, 1], [0, 0]], complex)  # |0><1|


def op(n, q, m):
    out = np.eye(1)
    for j in range(n):
        out = np.kron(out, m if j == q else I2)
    return out


def jumps(n, times):
    ls = []
    for q, (t1, t2) in enumerate(times):
        g1 = 0.0 if t1 is None else 1.0 / t1
        if t2 is None:
            gphi = 0.0
        elif t1 is None:
            gphi = 1.0 / t2
        else:
            gphi = 1.0 / t2 - 0.5 / t1
        if g1 > 0:
            ls.append(np.sqrt(g1) * op(n, q, SM))
        if gphi > 0:
            ls.append(np.sqrt(gphi / 2) * op(n, q, Z))
    return ls


def liouvillian(h, ls):
    d = h.shape[0]
    e = np.eye(d)
    sup = -1j * (np.kron(h, e) - np.kron(e, h.T))
    for l in ls:
        ll = l.conj().T @ l
        sup += np.kron(l, l.conj()) - 0.5 * np.kron(ll, e) - 0.5 * np.kron(e, ll.T)
    return sup


def evolve(hs, ls, rho, durations):
    for k, a in enumerate(durations):
        h = hs[k % len(hs)] * np.sign(a)
        rho = (expm(abs(a) * liouvillian(h, ls)) @ rho.reshape(-1)).reshape(rho.shape)
    return rho


def fidelity(rho, psi):
    return (psi.conj() @ rho @ psi).real


def pure(psi):
    return np.outer(psi, psi.conj())


# A. One-qubit preset (eq. 8-9), T1 = 20, T2 = 10, 20 steps.
dur_a = [0.37 * ((7 * k) % 11) - 1.8 for k in range(20)]
h0 = -0.5 * Z + 2 * X
h1 = -0.5 * Z - 2 * X
s = np.sqrt(1 / 3)
tgt = np.array([s, np.sqrt(2) * s], complex)
rho = evolve([h0, h1], jumps(1, [(20.0, 10.0)]), pure(np.array([1, 0], complex)), dur_a)
print("A one-qubit T1=20 T2=10:", repr(fidelity(rho, tgt)), "purity", repr(np.trace(rho @ rho).real))

# B. Two-qubit preset (eq. 15-17), qubit 1: T1 = 15, T2 = 12; qubit 2: T1 = 30, T2 absent.
n = 2
hz = -0.5 * op(2, 0, Z) @ op(2, 1, Z)
hx = -op(2, 0, X) - op(2, 1, X)
w, v = eigh(hz + hx)
gs = v[:, 0]
plus = np.ones(4, complex) / 2
dur_b = [0.29 * ((5 * k) % 13) - 1.6 for k in range(20)]
rho = evolve([hz, hx], jumps(2, [(15.0, 12.0), (30.0, None)]), pure(plus), dur_b)
print("B two-qubit:", repr(fidelity(rho, gs)))

# C. QAOA, 3 qubits, weights (0.2, 0.5, 0.9) on pairs (1,2), (1,3), (2,3), p = 2,
#    T1 = 10, T2 = 8 on every qubit: R = 1 - (Tr(H0 rho) - E_min)/(E_max - E_min).
n = 3
pairs = [(0, 1), (0, 2), (1, 2)]
wts = [0.2, 0.5, 0.9]
hc = sum(wt * op(3, a, Z) @ op(3, b, Z) for wt, (a, b) in zip(wts, pairs))
hm = -sum(op(3, q, X) for q in range(3))
ev = np.linalg.eigvalsh(hc)
plus3 = np.ones(8, complex) / np.sqrt(8)
dur_c = [0.4, 0.7, -0.3, 0.5]
rho = evolve([hc, hm], jumps(3, [(10.0, 8.0)] * 3), pure(plus3), dur_c)
e = np.trace(hc @ rho).real
print("C qaoa3 ratio:", repr(1 - (e - ev[0]) / (ev[-1] - ev[0])), "energy", repr(e))


# D. The decoherence ceiling: |0> -> |1> with the single control H = -X, T1 only
#    (T2 = 2 T1). One pulse of length tau: maximise over tau; then check that no
#    3-step sequence in [-5, 5]^3 does better (multistart L-BFGS-B).
def ceiling(t1):
    ls = jumps(1, [(t1, None)])
    h = -X
    one = np.array([0, 1], complex)
    rho0 = pure(np.array([1, 0], complex))
    f = lambda tau: fidelity(evolve([h], ls, rho0, [tau]), one)
    r = minimize_scalar(lambda t: -f(t), bounds=(0.5, 2.5), method="bounded",
                        options={"xatol": 1e-12})
    rng = np.random.default_rng(1)
    best3 = 0.0
    for _ in range(20):
        res = minimize(lambda a: -fidelity(evolve([h], ls, rho0, a), one),
                       rng.uniform(-5, 5, 3), method="L-BFGS-B", bounds=[(-5, 5)] * 3)
        best3 = max(best3, -res.fun)
    return r.x, -r.fun, best3


for t1 in [10.0, 100.0, 1000.0]:
    tau, fmax, best3 = ceiling(t1)
    print(f"D T1={t1}: tau*={tau!r} F*={fmax!r} best 3-step={best3!r}")
