"""The Python environment plays exactly what ``qrl rollout`` plays: the same seed and
actions give bit-identical observations, identical rewards and final metrics."""

from __future__ import annotations

import numpy as np
import pytest

import robust_qrl
from robust_qrl._config import build_overrides
from conftest import qrl_json

CASES = [
    ("single_qubit_quick", {"delta": 0.1}),
    ("single_qubit_quick", {"delta": 1.0, "observables": "X, Y, Z", "shots": 64}),
    ("single_qubit_quick", {"t1": 20.0, "t2": 15.0}),
    ("two_qubit_quick", {"delta": 0.05, "observables": "O2"}),
    ("qaoa6_quick", {}),
    ("qaoa6", {"shots": 200, "readout_error": 0.02}),
    ("ghz3", {"delta": 0.02}),
]


@pytest.mark.parametrize("seed", [0, 11])
@pytest.mark.parametrize("preset, settings", CASES)
def test_python_env_matches_qrl_rollout(qrl_bin, preset, settings, seed):
    env = robust_qrl.make(preset, **settings)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(env.horizon)]
    obs0, _ = env.reset(seed=seed)
    observations, rewards, info = [], [], {}
    for a in actions:
        obs, reward, terminated, _, info = env.step(a)
        observations.append(obs)
        rewards.append(reward)
    assert terminated

    sets = [arg for ov in build_overrides(None, settings) for arg in ("--set", ov)]
    text = ",".join(repr(float(a[0])) for a in actions)
    report = qrl_json(
        qrl_bin, "rollout", "--preset", preset, *sets, "--actions", text, "--seed", str(seed)
    )

    def f32(rows):
        return np.asarray(rows, dtype=np.float64).astype(np.float32)

    # Bit for bit: the JSON's shortest decimals read back to the same float32 values.
    assert f32(report["initial_observation"]).tobytes() == obs0.tobytes()
    assert f32(report["observations"]).tobytes() == np.stack(observations).tobytes()
    assert report["rewards"] == rewards
    for key in ("fidelity", "energy", "approximation_ratio", "purity"):
        assert report["final"].get(key) == info.get(key), key
    assert report["shots"] == info["shots"]
    assert report["circuits"] == info["circuits"]
