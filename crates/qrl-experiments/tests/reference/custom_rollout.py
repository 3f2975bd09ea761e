"""Reference values for `qrl rollout` on custom problems, computed independently with
NumPy/SciPy (dense matrices, scipy.linalg.expm), at d = 0.

Run: python3 crates/qrl-experiments/tests/reference/custom_rollout.py
It prints a JSON object; tests/rollout.rs holds the numbers it printed.
"""
import json

import numpy as np
from scipy.linalg import expm

I = np.eye(2)
X = np.array([[0, 1], [1, 0]], dtype=complex)
Y = np.array([[0, -1j], [1j, 0]], dtype=complex)
Z = np.diag([1.0, -1.0]).astype(complex)
P = {"I": I, "X": X, "Y": Y, "Z": Z}


def pauli(sparse, n):
    """A sparse 1-based label such as 'Z1 Z2'; qubit 1 is the leftmost factor."""
    ops = ["I"] * n
    for word in sparse.split():
        ops[int(word[1:]) - 1] = word[0]
    m = np.array([[1.0 + 0j]])
    for o in ops:
        m = np.kron(m, P[o])
    return m


def ham(terms, n):
    return sum(c * pauli(l, n) for c, l in terms)


def rollout(n, controls, psi, actions, observables, target=None, cost=None, sigma=1.0):
    obs_ops = [pauli(o, n) for o in observables]

    def observe(s):
        return np.array([np.real(np.vdot(s, o @ s)) for o in obs_ops])

    o_star = observe(target) if target is not None else None
    weights = None
    if cost is not None:
        weights = [sum(c for c, l in cost if l == o) for o in observables]
    o = observe(psi)
    first = o.copy()
    observations, rewards = [], []
    for t, a in enumerate(actions):
        h = controls[t % len(controls)]
        psi = expm(-1j * a * h) @ psi
        o_next = observe(psi)
        if target is not None:
            r = sigma * (np.linalg.norm(o - o_star) - np.linalg.norm(o_next - o_star))
        else:
            e = lambda v: float(np.dot(weights, v))
            r = sigma * (e(o) - e(o_next))
        observations.append(o_next.tolist())
        rewards.append(float(r))
        o = o_next
    out = {"initial_observation": first.tolist(), "observations": observations, "rewards": rewards}
    if target is not None:
        out["fidelity"] = float(abs(np.vdot(target, psi)) ** 2)
    if cost is not None:
        hc = ham(cost, n)
        ev = np.linalg.eigvalsh(hc)
        e = float(np.real(np.vdot(psi, hc @ psi)))
        out["energy"] = e
        out["approximation_ratio"] = 1 - (e - ev.min()) / (ev.max() - ev.min())
    return out


n = 3
controls = [
    ham([(-1, "Z1 Z2"), (-1, "Z2 Z3")], n),
    ham([(-1, "X1"), (-1, "X2"), (-1, "X3")], n),
    ham([(0.5, "Y1 Y2"), (0.25, "Z3")], n),
]
zero = np.zeros(8, dtype=complex)
zero[0] = 1
ghz = np.zeros(8, dtype=complex)
ghz[0] = ghz[7] = 1 / np.sqrt(2)
actions = [0.3, 0.5, 0.1, 0.2, -0.4, 0.1, 0.3, 0.2, -1.7]
ghz_case = rollout(
    n, controls, zero, actions, ["Z1 Z2", "Z2 Z3", "X1 X2 X3", "Y1", "Z1"], target=ghz, sigma=3.5
)

# An energy task on two qubits: controls "X1 + X2" and "Z1 Z2 + 0.3 Z1", start |+->,
# cost "Z1 Z2 - 0.5 X1", observed through its two terms (the default).
n2 = 2
plus_minus = np.kron(np.array([1, 1]) / np.sqrt(2), np.array([1, -1]) / np.sqrt(2)).astype(complex)
controls2 = [ham([(1, "X1"), (1, "X2")], n2), ham([(1, "Z1 Z2"), (0.3, "Z1")], n2)]
cost = [(1.0, "Z1 Z2"), (-0.5, "X1")]
energy_case = rollout(
    n2, controls2, plus_minus, [0.4, -0.7, 1.1, 0.25], ["Z1 Z2", "X1"], cost=cost, sigma=2.0
)
print(json.dumps({"ghz3": ghz_case, "energy": energy_case}, indent=1))
