#!/usr/bin/env python3
"""Reference values for crates/qsim/tests/lindblad_qutip.rs, computed with QuTiP 5 mesolve.

Run from the repository root (QuTiP 5, NumPy, SciPy: `pip install qutip`):

    python3 crates/qsim/tests/reference/lindblad_mesolve.py \
        > crates/qsim/tests/reference/lindblad_mesolve.json

Model (the crate docs of qsim): per qubit j, amplitude damping sqrt(1/T1) |0><1|_j and
pure dephasing sqrt(gamma_phi/2) Z_j with gamma_phi = 1/T2 - 1/(2 T1) (T1 absent: no
damping and gamma_phi = 1/T2; T2 absent: T2 = 2 T1). A step of duration a evolves under
sign(a) H_k for the time |a|; steps alternate H0, H1 (step k uses H_{k mod 2}), as in
qenv. QuTiP's basis(2, 0) is the +1 eigenstate of sigmaz() and destroy(2) = |0><1|;
tensor(A, B) puts A on the most significant bit, as qsim does.

Every step is one mesolve call from the previous state (atol = rtol = 1e-12), and is
cross-checked against the exponential of QuTiP's Liouvillian (scipy expm); the largest
difference between the two is recorded as "mesolve_vs_expm" and must stay below 1e-9.
"""

import itertools
import json
import sys

import numpy as np
import qutip as qt
import scipy.linalg

OPTIONS = {"atol": 1e-12, "rtol": 1e-12, "nsteps": 1_000_000}

# Fixed perturbations H~ (Hermitian; entries also written in the Rust test).
HT_1Q_0 = np.array([[0.3, 0.2 + 0.7j], [0.2 - 0.7j, 0.9]])
HT_1Q_1 = np.array([[0.8, 0.45 - 0.1j], [0.45 + 0.1j, 0.15]])
HT_2Q_0 = np.array(
    [
        [0.61, 0.12 + 0.53j, 0.77 + 0.05j, 0.34 + 0.91j],
        [0.12 - 0.53j, 0.28, 0.46 + 0.69j, 0.83 + 0.27j],
        [0.77 - 0.05j, 0.46 - 0.69j, 0.95, 0.19 + 0.64j],
        [0.34 - 0.91j, 0.83 - 0.27j, 0.19 - 0.64j, 0.07],
    ]
)
HT_2Q_1 = np.array(
    [
        [0.42, 0.88 + 0.31j, 0.15 + 0.72j, 0.59 + 0.04j],
        [0.88 - 0.31j, 0.73, 0.26 + 0.47j, 0.91 + 0.66j],
        [0.15 - 0.72j, 0.26 - 0.47j, 0.11, 0.38 + 0.85j],
        [0.59 - 0.04j, 0.91 - 0.66j, 0.38 - 0.85j, 0.54],
    ]
)

I2, X, Y, Z = qt.qeye(2), qt.sigmax(), qt.sigmay(), qt.sigmaz()
PAULI = {"I": I2, "X": X, "Y": Y, "Z": Z}


def op_on(n, j, op):
    """op on 0-based qubit j of n (qubit 0 leftmost / most significant)."""
    return qt.tensor([op if k == j else I2 for k in range(n)])


def collapse_ops(n, times):
    c_ops = []
    for j, (t1, t2) in enumerate(times):
        g1 = 0.0 if t1 is None else 1.0 / t1
        if t2 is None:
            gphi = 0.0
        else:
            gphi = 1.0 / t2 - (0.0 if t1 is None else 0.5 / t1)
        if g1 > 0:
            c_ops.append(np.sqrt(g1) * op_on(n, j, qt.destroy(2)))
        if gphi > 0:
            c_ops.append(np.sqrt(gphi / 2) * op_on(n, j, Z))
    return c_ops


def labels(n):
    if n == 1:
        return ["X", "Y", "Z"]
    return ["".join(p) for p in itertools.product("IXYZ", repeat=n)][1:]


def pauli(label):
    return qt.tensor([PAULI[c] for c in label])


def dims(n):
    return [[2] * n, [2] * n]


def run_case(name, n, h0, h1, times, psi0, target, durations):
    c_ops = collapse_ops(n, times)
    hs = [qt.Qobj(h0, dims=dims(n)), qt.Qobj(h1, dims=dims(n))]
    rho = qt.ket2dm(qt.Qobj(psi0, dims=[[2] * n, [1] * n]))
    tgt = qt.Qobj(target, dims=[[2] * n, [1] * n])
    labs = labels(n)
    steps = []
    worst = 0.0
    for k, a in enumerate(durations):
        h = hs[k % 2] * float(np.sign(a))
        t = abs(a)
        res = qt.mesolve(h, rho, [0.0, t], c_ops, options=OPTIONS)
        new = res.states[-1]
        # Independent check: exp(t L) on the vectorised state.
        lv = qt.liouvillian(h, c_ops).full()
        vec = qt.operator_to_vector(rho).full().ravel()
        ref = qt.vector_to_operator(
            qt.Qobj(scipy.linalg.expm(t * lv) @ vec, dims=[dims(n), [1]])
        )
        worst = max(worst, float(np.max(np.abs(new.full() - ref.full()))))
        rho = new
        steps.append(
            {
                "expectations": [float(qt.expect(pauli(l), rho)) for l in labs],
                "fidelity": float(np.real(qt.expect(qt.ket2dm(tgt), rho))),
                "purity": float(np.real((rho * rho).tr())),
            }
        )
    assert worst < 1e-9, (name, worst)

    def flat(m):
        return [[float(z.real), float(z.imag)] for z in np.asarray(m).ravel()]

    return {
        "name": name,
        "n_qubits": n,
        "h0": flat(h0),
        "h1": flat(h1),
        "times": [[t1, t2] for (t1, t2) in times],
        "durations": [float(a) for a in durations],
        "labels": labs,
        "mesolve_vs_expm": worst,
        "steps": steps,
    }


def main():
    rng = np.random.default_rng(20_614_420)
    cases = []
    # One qubit: H0 = -Z/2 + 2X, H1 = -Z/2 - 2X (eq. 9) from |0>, target (|0> + sqrt2 |1>)/sqrt3.
    h0 = -0.5 * Z.full() + 2.0 * X.full()
    h1 = -0.5 * Z.full() - 2.0 * X.full()
    psi0 = np.array([1.0, 0.0])
    target = np.array([1.0, np.sqrt(2.0)]) / np.sqrt(3.0)
    for name, times, delta, steps in [
        ("1q_T100_50_d0", [(100.0, 50.0)], 0.0, 8),
        ("1q_T20_10_d0", [(20.0, 10.0)], 0.0, 10),
        ("1q_T20_10_d0.1", [(20.0, 10.0)], 0.1, 6),
        ("1q_T100_50_d0.1", [(100.0, 50.0)], 0.1, 5),
    ]:
        durations = rng.uniform(-5.0, 5.0, steps)
        cases.append(
            run_case(
                name,
                1,
                h0 + delta * HT_1Q_0,
                h1 + delta * HT_1Q_1,
                times,
                psi0,
                target,
                durations,
            )
        )
    # Two qubits: H0 = -1/2 Z1 Z2 (eq. 15, ising_chain(2, 0.5)), H1 = -X1 - X2, from |++>,
    # target the ground state of H0 + H1 (eq. 17).
    zz = qt.tensor(Z, Z).full()
    h0 = -0.5 * zz
    h1 = -(op_on(2, 0, X) + op_on(2, 1, X)).full()
    psi0 = np.full(4, 0.5)
    w, v = np.linalg.eigh(h0 + h1)
    target = v[:, 0]
    for name, times, delta, steps in [
        ("2q_mixed_T_d0.05", [(40.0, 25.0), (None, 30.0)], 0.05, 8),
        ("2q_T20_10_d0", [(20.0, 10.0), (20.0, 10.0)], 0.0, 10),
        ("2q_T1only_d0.05", [(30.0, None), (50.0, 20.0)], 0.05, 6),
    ]:
        durations = rng.uniform(-5.0, 5.0, steps)
        cases.append(
            run_case(
                name,
                2,
                h0 + delta * HT_2Q_0,
                h1 + delta * HT_2Q_1,
                times,
                psi0,
                target,
                durations,
            )
        )
    json.dump(
        {
            "generator": "crates/qsim/tests/reference/lindblad_mesolve.py",
            "qutip": qt.__version__,
            "options": OPTIONS,
            "target_2q": [[float(z.real), float(z.imag)] for z in target],
            "cases": cases,
        },
        sys.stdout,
        indent=1,
    )
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
