"""Replays 2-qubit agents' nominal durations open loop under perturbations (a cross-check and
diagnostic, not part of the library) and splits the loss into the perturbation's mean and its
fluctuation.

Usage: python3 docs/scripts/two_qubit_open_loop_replay.py EVAL_JSON [SAMPLES]
EVAL_JSON is the output of `qrl eval RUN... --delta 0 --delta ... --output EVAL_JSON`; each
run's d = 0 result holds `first_actions`, which at d = 0 are the policy's actions for every
trajectory (fixed initial state, deterministic policy). For every d_test of the file it prints
the closed-loop mean fidelity (from the file) beside the open-loop replay of those nominal
durations on SAMPLES fresh perturbations (default 300; NumPy's generator, not qenv's, so the
samples differ from the closed-loop ones), and at d = 0.1 the replay with the perturbation
replaced by its mean E[H~] alone and by its fluctuation H~ - E[H~] alone.

Model: eq. 12-14 of the paper at N = 2, J = 1/2: H0 = -J z1 z2 on odd steps, H1 = -(x1 + x2)
on even steps, |++> -> the ground state of H0 + H1; H~ has U(0,1) diagonal and U(0,1) real and
imaginary upper-triangle parts, so E[H~] = I/2 + (1 + i)/2 above the diagonal (Hermitian).
"""
import json
import sys

import numpy as np
from scipy.linalg import expm

I2 = np.eye(2)
X = np.array([[0, 1], [1, 0]], complex)
Z = np.diag([1.0, -1.0]).astype(complex)
H0 = -0.5 * np.kron(Z, Z)
H1 = -(np.kron(X, I2) + np.kron(I2, X))
TARGET = np.linalg.eigh(H0 + H1)[1][:, 0]
PSI0 = np.ones(4, complex) / 2
MEAN = np.triu(np.full((4, 4), 0.5 + 0.5j), 1)
MEAN = MEAN + MEAN.conj().T + 0.5 * np.eye(4)


def perturbation(rng):
    m = np.diag(rng.random(4)).astype(complex)
    for i in range(4):
        for j in range(i + 1, 4):
            re, im = rng.random(), rng.random()
            m[i, j] = re + 1j * im
            m[j, i] = re - 1j * im
    return m


def fidelity(actions, d, p0, p1):
    psi = PSI0.copy()
    for t, a in enumerate(actions):
        a = min(5.0, max(-5.0, a))
        h = H0 + d * p0 if t % 2 == 0 else H1 + d * p1
        psi = expm(-1j * a * h) @ psi
    return abs(np.vdot(TARGET, psi)) ** 2


def main():
    data = json.load(open(sys.argv[1]))
    samples = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    rng = np.random.default_rng(7)
    pairs = [(perturbation(rng), perturbation(rng)) for _ in range(samples)]
    for run in data:
        results = run["results"]
        nominal = [r for r in results if r["agent"]["delta"] == 0.0][0]["agent"]["first_actions"]
        print(f"{run['run_dir']}: nominal durations {' '.join(f'{a:.2f}' for a in nominal)}")
        for r in results:
            d = r["agent"]["delta"]
            replay = np.mean([fidelity(nominal, d, p0, p1) for p0, p1 in pairs])
            print(f"  d_test {d:<5} closed loop {r['agent']['mean']:.4f}  open-loop replay {replay:.4f}")
        d = 0.1
        mean_only = fidelity(nominal, d, MEAN, MEAN)
        fluct = np.mean([fidelity(nominal, d, p0 - MEAN, p1 - MEAN) for p0, p1 in pairs])
        print(f"  d = {d}: mean E[H~] alone {mean_only:.4f}  fluctuation alone {fluct:.4f}")


if __name__ == "__main__":
    main()
