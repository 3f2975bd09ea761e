#!/usr/bin/env python3
"""QuTiP mcsolve on the problem of `cargo run -p qenv --example open_cost`: N qubits, an
Ising chain (-Z_j Z_j+1), a transverse field (-X_j) and a YY chain (0.5 Y_j Y_j+1) applied
in turn for 3N steps of durations a_t = 0.6 sin(1.3 (t + 1)) (a negative duration runs -H
for |a|), T1 = 40, T2 = 30 on every qubit (sqrt(1/T1) sigma^-, sqrt(gamma_phi / 2) Z), from
|+>^N, the expectations of every Z_j and Z_j Z_j+1 after each step. Prints the wall time
per trajectory (one process, serial map) and the final expectations with their standard
errors, as JSON.

    python3 docs/scripts/mcsolve_cost.py [--n 6] [--ntraj 100] [--seed 1]
"""

import argparse
import json
import time

import numpy as np
import qutip as qt


def op_on(ops, n):
    """Tensor product with the given {qubit: operator}, identity elsewhere (qubit 1 first)."""
    return qt.tensor([ops.get(q, qt.qeye(2)) for q in range(n)])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--ntraj", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    n = a.n
    x, y, z = qt.sigmax(), qt.sigmay(), qt.sigmaz()
    controls = [
        sum(-1.0 * op_on({j: z, j + 1: z}, n) for j in range(n - 1)),
        sum(-1.0 * op_on({j: x}, n) for j in range(n)),
        sum(0.5 * op_on({j: y, j + 1: y}, n) for j in range(n - 1)),
    ]
    steps = 3 * n
    durations = [0.6 * np.sin(1.3 * (t + 1)) for t in range(steps)]
    t1, t2 = 40.0, 30.0
    g1 = 1 / t1
    gphi = 1 / t2 - 0.5 / t1
    c_ops = []
    for q in range(n):
        c_ops.append(np.sqrt(g1) * op_on({q: qt.destroy(2)}, n))
        c_ops.append(np.sqrt(gphi / 2) * op_on({q: z}, n))
    e_ops = [op_on({j: z}, n) for j in range(n)] + [op_on({j: z, j + 1: z}, n) for j in range(n - 1)]
    # Piecewise-constant H(t): segment t runs sign(a_t) H_{t mod 3} for |a_t|.
    bounds = np.concatenate([[0.0], np.cumsum(np.abs(durations))])
    grid = np.linspace(0.0, bounds[-1], 4001)
    terms = []
    for k, h in enumerate(controls):
        coeff = np.zeros_like(grid)
        for t, d in enumerate(durations):
            if t % 3 == k:
                inside = (grid >= bounds[t]) & (grid < bounds[t + 1])
                coeff[inside] = np.sign(d)
        terms.append([h, qt.coefficient(coeff, tlist=grid, order=0)])
    hamiltonian = qt.QobjEvo(terms)
    plus = (qt.basis(2, 0) + qt.basis(2, 1)).unit()
    psi0 = qt.tensor([plus] * n)
    start = time.perf_counter()
    result = qt.mcsolve(
        hamiltonian, psi0, bounds, c_ops=c_ops, e_ops=e_ops, ntraj=a.ntraj, seeds=a.seed,
        options={"map": "serial", "progress_bar": False, "store_states": False,
                 "keep_runs_results": True, "atol": 1e-10, "rtol": 1e-8, "max_step": 0.05},
    )
    wall = time.perf_counter() - start
    runs = np.asarray(result.runs_expect)  # (e_ops, ntraj, times)
    final = runs[:, :, -1]
    print(json.dumps({
        "qutip": qt.__version__,
        "n": n, "ntraj": a.ntraj, "steps": steps,
        "wall_s": wall, "ms_per_trajectory": 1e3 * wall / a.ntraj,
        "final_mean": final.mean(axis=1).tolist(),
        "final_se": (final.std(axis=1, ddof=1) / np.sqrt(a.ntraj)).tolist(),
    }))


if __name__ == "__main__":
    main()
