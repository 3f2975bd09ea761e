"""Replays a 1-qubit agent's mean actions at d = 0 in NumPy/SciPy (a cross-check, not part of
the library): fidelity after every step and the final Bloch vector against the target's.

Usage: python3 docs/scripts/single_qubit_final_state.py RUN_DIR_OR_RECORD
(reads summary.json's eval.agent.mean_actions; at d = 0 every evaluation trajectory is the
same, so the mean actions are the policy's actions). Model: eq. 8-9 of the paper,
H0 = -sz/2 + 2 sx on odd steps, H1 = -sz/2 - 2 sx on even steps, |0> -> (|0> + sqrt2 |1>)/sqrt3.
"""
import json
import sys

import numpy as np
import scipy.linalg as sl

X = np.array([[0, 1], [1, 0]], complex)
Y = np.array([[0, -1j], [1j, 0]])
Z = np.diag([1.0, -1.0]).astype(complex)
H = [-0.5 * Z + 2 * X, -0.5 * Z - 2 * X]
target = np.array([1, np.sqrt(2)], complex) / np.sqrt(3)


def bloch(psi):
    return np.real([psi.conj() @ P @ psi for P in (X, Y, Z)])


actions = json.load(open(sys.argv[1] + "/summary.json"))["eval"]["agent"]["mean_actions"]
psi = np.array([1, 0], complex)
fids = []
for t, a in enumerate(actions):
    psi = sl.expm(-1j * H[t % 2] * a) @ psi
    fids.append(abs(target.conj() @ psi) ** 2)
r, rt = bloch(psi), bloch(target)
print("fidelity per step:", " ".join(f"{f:.4f}" for f in fids))
print("final Bloch (x, y, z):", np.round(r, 4), "target:", np.round(rt, 4))
print(f"distance: full {np.linalg.norm(r - rt):.4f}, observed (x, z) "
      f"{np.linalg.norm((r - rt)[[0, 2]]):.4f}")
