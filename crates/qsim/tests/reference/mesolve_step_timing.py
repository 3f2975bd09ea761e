#!/usr/bin/env python3
"""QuTiP's side of `cargo bench -p qsim --bench lindblad`: one open-system step of the
one- and two-qubit tasks with QuTiP 5 mesolve, plus the observed Pauli expectations.

    python3 crates/qsim/tests/reference/mesolve_step_timing.py

Same model and settings as the Rust bench: T1/T2 = (100, 50) on every qubit, one qubit
H0 = -Z/2 + 2X from |0> observing X, Z; two qubits H0 = -Z1 Z2 / 2 from |++> observing
XI, ZI, IX, IZ, XX, ZZ; durations drawn in [-5, 5] (a step evolves under sign(a) H for
|a|). Tolerances: atol = rtol = 1e-12 (the accuracy of the reference values, comparable
to the Rust eigenmode step's ~1e-14), and QuTiP's defaults for comparison. Prints
microseconds per step (best of 5 repeats of 200 steps each).
"""

import timeit

import numpy as np
import qutip as qt

TIGHT = {"atol": 1e-12, "rtol": 1e-12, "nsteps": 1_000_000}
DEFAULT = {}

I2, X, Y, Z = qt.qeye(2), qt.sigmax(), qt.sigmay(), qt.sigmaz()
PAULI = {"I": I2, "X": X, "Y": Y, "Z": Z}


def op_on(n, j, op):
    return qt.tensor([op if k == j else I2 for k in range(n)])


def c_ops(n, t1=100.0, t2=50.0):
    gphi = 1.0 / t2 - 0.5 / t1
    out = []
    for j in range(n):
        out.append(np.sqrt(1.0 / t1) * op_on(n, j, qt.destroy(2)))
        out.append(np.sqrt(gphi / 2) * op_on(n, j, Z))
    return out


def case(n):
    if n == 1:
        h = -0.5 * Z + 2.0 * X
        psi = qt.basis(2, 0)
        labels = ["X", "Z"]
    else:
        h = -0.5 * qt.tensor(Z, Z)
        psi = qt.tensor((qt.basis(2, 0) + qt.basis(2, 1)).unit(), (qt.basis(2, 0) + qt.basis(2, 1)).unit())
        labels = ["XI", "ZI", "IX", "IZ", "XX", "ZZ"]
    obs = [qt.tensor([PAULI[c] for c in l]) if n > 1 else PAULI[l] for l in labels]
    return h, qt.ket2dm(psi), obs


def main():
    rng = np.random.default_rng(29)
    a = rng.uniform(-5.0, 5.0, 64)
    print(f"qutip {qt.__version__}, numpy {np.__version__}")
    for n in (1, 2):
        h, rho0, obs = case(n)
        cs = c_ops(n)
        for name, opts in (("atol=rtol=1e-12", TIGHT), ("defaults", DEFAULT)):
            state = {"rho": rho0, "k": 0}

            def step(with_obs):
                k = state["k"]
                ak = a[k % 64]
                res = qt.mesolve(h * float(np.sign(ak)), state["rho"], [0.0, abs(ak)], cs, options=opts)
                state["rho"] = res.states[-1]
                state["k"] = k + 1
                if with_obs:
                    return [qt.expect(o, state["rho"]) for o in obs]
                return None

            for with_obs in (False, True):
                reps = 200
                best = min(timeit.repeat(lambda: step(with_obs), number=reps, repeat=5)) / reps
                label = "mesolve + expectations" if with_obs else "mesolve alone"
                print(f"{n} qubit(s), {name}: {label}: {best * 1e6:.1f} us/step")


if __name__ == "__main__":
    main()
