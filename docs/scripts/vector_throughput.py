"""Environment steps per second of the Python package, side by side in one process: one
environment, the Rust-batched vector environment (``make_vec``) on one and two threads,
Gymnasium's ``SyncVectorEnv`` of the same single environments, and a NumPy environment of
the same one-qubit physics written for the comparison (batched over its environments with
``einsum``, one episode's eigendecompositions at reset, as qsim does).

    python docs/scripts/vector_throughput.py [--preset NAME] [--envs 64] [--steps 20000] [--output FILE.json]

The NumPy environment is the one-qubit task's, so it runs with the default preset only.

Every figure counts environment steps (an autoreset step counts as one), with random
actions drawn before timing, over at least ``--steps`` steps, best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
from gymnasium.vector import SyncVectorEnv

import robust_qrl

PRESET = "single_qubit_quick"


class NumpyOneQubit:
    """The paper's one-qubit task in NumPy for ``k`` environments at once: ``H0 = -Z/2 +
    2X``, ``H1 = -Z/2 - 2X`` alternating, each plus ``delta`` times a random Hermitian
    perturbation (entries from U(0, 1), new each episode), durations as actions,
    observations ``<X>, <Z>``, reward from the distance to the target's coordinates."""

    X = np.array([[0, 1], [1, 0]], complex)
    Z = np.array([[1, 0], [0, -1]], complex)

    def __init__(self, k: int, delta: float = 0.1, horizon: int = 20, seed: int = 0) -> None:
        self.k, self.delta, self.horizon = k, delta, horizon
        self.rng = np.random.default_rng(seed)
        self.h = np.stack([-0.5 * self.Z + 2 * self.X, -0.5 * self.Z - 2 * self.X])
        self.target = np.array([0.0, -1.0])

    def _perturbed(self) -> np.ndarray:
        r = self.rng.uniform(0, 1, (self.k, 2, 2, 2))
        m = np.zeros((self.k, 2, 2, 2), complex)
        m[..., 0, 0], m[..., 1, 1] = r[..., 0, 0], r[..., 1, 1]
        m[..., 0, 1] = r[..., 0, 1] + 1j * r[..., 1, 0]
        m[..., 1, 0] = np.conj(m[..., 0, 1])
        return self.h[None] + self.delta * m

    def reset(self) -> np.ndarray:
        self.w, self.v = np.linalg.eigh(self._perturbed())  # [k, 2 controls, 2], [k, 2, 2, 2]
        self.psi = np.zeros((self.k, 2), complex)
        self.psi[:, 0] = 1.0
        self.t = 0
        return self._observe()

    def _observe(self) -> np.ndarray:
        x = 2 * np.real(np.conj(self.psi[:, 0]) * self.psi[:, 1])
        z = np.abs(self.psi[:, 0]) ** 2 - np.abs(self.psi[:, 1]) ** 2
        return np.stack([x, z], axis=1).astype(np.float32)

    def step(self, a: np.ndarray):
        c = self.t % 2
        v, w = self.v[:, c], self.w[:, c]
        phase = np.exp(-1j * w * a.reshape(-1, 1))
        coeff = np.einsum("kji,kj->ki", np.conj(v), self.psi)
        self.psi = np.einsum("kij,kj->ki", v, phase * coeff)
        self.t += 1
        obs = self._observe()
        reward = -np.linalg.norm(obs - self.target, axis=1)
        done = self.t >= self.horizon
        if done:
            obs = self.reset()
        return obs, reward, np.full(self.k, done), np.zeros(self.k, bool), {}


def rate(run, steps_per_call: int, calls: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(calls)
        best = min(best, time.perf_counter() - t0)
    return steps_per_call * calls / best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default=PRESET)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--output")
    args = p.parse_args()
    k = args.envs
    rng = np.random.default_rng(1)
    out: dict[str, object] = {
        "preset": args.preset,
        "envs": k,
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "rates": {},
    }
    rates: dict[str, float] = out["rates"]  # type: ignore[assignment]

    preset = args.preset
    single = robust_qrl.make(preset)
    single.reset(seed=0)
    low, high = single.action_space.low, single.action_space.high
    acts1 = rng.uniform(low, high, (args.steps, 1)).astype(np.float32)

    def run_single(calls: int) -> None:
        for i in range(calls):
            _, _, term, trunc, _ = single.step(acts1[i % len(acts1)])
            if term or trunc:
                single.reset()

    rates["single environment"] = rate(run_single, 1, args.steps, args.repeats)

    calls = max(args.steps // k, 50)
    actsk = rng.uniform(low, high, (calls, k, 1)).astype(np.float32)
    for threads in (1, 2):
        vec = robust_qrl.make_vec(preset, k, threads=threads)
        vec.reset(seed=0)

        def run_vec(n: int, vec=vec) -> None:
            for i in range(n):
                vec.step(actsk[i])

        rates[f"make_vec, {k} environments, {threads} thread(s)"] = rate(run_vec, k, calls, args.repeats)

    sync = SyncVectorEnv([lambda: robust_qrl.make(preset) for _ in range(k)])
    sync.reset(seed=0)

    def run_sync(n: int) -> None:
        for i in range(n):
            sync.step(actsk[i])

    rates[f"SyncVectorEnv of {k} single environments"] = rate(run_sync, k, max(calls // 4, 20), args.repeats)

    for envs in (1, k) if preset == PRESET else ():
        npenv = NumpyOneQubit(envs)
        npenv.reset()
        n = max(args.steps // envs, 50) if envs > 1 else args.steps // 4
        acts = rng.uniform(-5, 5, (n, envs)).astype(np.float64)

        def run_np(m: int, npenv=npenv, acts=acts) -> None:
            for i in range(m):
                npenv.step(acts[i])

        rates[f"NumPy environment, {envs} environment(s) batched"] = rate(run_np, envs, n, args.repeats)

    base = rates["single environment"]
    for name, r in rates.items():
        print(f"{name:52s} {r:12,.0f} steps/s  {r / base:6.2f}x one environment")
    if args.output:
        with open(args.output, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
