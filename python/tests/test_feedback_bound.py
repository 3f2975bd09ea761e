"""The PyTorch copy of the ghz3 dynamics in python/examples/ghz3_feedback_bound.py is our
environment's: at d = 0 (no perturbation drawn, qsim's propagators) the same durations
give the same observation after every step and the same final fidelity; and the script
runs end to end on a tiny budget."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import require

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "ghz3_feedback_bound.py"


def load_script():
    require("torch", "QRL_REQUIRE_SB3")
    spec = importlib.util.spec_from_file_location("ghz3_feedback_bound", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    # Registered first, as the import system does: its dataclass looks itself up there.
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("observables", ["five", "stabilisers"])
def test_torch_copy_matches_the_environment_at_zero_perturbation(observables):
    fb = load_script()
    import torch

    env = fb.make_env(observables, delta=0.0)
    problem = fb.Problem.of(env)
    rng = np.random.default_rng(7)
    durations = rng.uniform(-2, 2, problem.horizon).tolist()
    policy = fb.LinearFeedback(durations, problem)  # zero weights: plays the durations
    fid, history = fb.rollout(policy, problem, torch.zeros(1, 3, fb.DIM, fb.DIM, dtype=fb.DT))

    env.reset(seed=3)
    seen = []
    for a in durations:
        obs, _, terminated, _, info = env.step(np.array([a], np.float32))
        seen.append(obs)
    assert terminated
    # float32 durations and observations on the environment's side.
    np.testing.assert_allclose(np.concatenate(seen), history[0].detach().numpy(), atol=2e-6)
    assert abs(info["fidelity"] - fid.item()) < 1e-5
    # Not a trivial match: these durations leave the state far from the target.
    assert fid.item() < 0.9


def test_script_writes_a_record(tmp_path, monkeypatch):
    fb = load_script()
    out = tmp_path / "record.json"
    monkeypatch.setattr(
        "sys.argv",
        [str(SCRIPT), "--iterations", "2", "--batch", "8", "--eval-episodes", "3", "--output", str(out)],
    )
    fb.main()
    record = json.loads(out.read_text())
    assert record["iterations"] == 2 and record["eval"]["feedback"]["n"] == 3
    assert [p["iteration"] for p in record["curve"]] == [0, 2]
    assert 0.9 < record["eval"]["robust_grape"]["mean"] <= 1.0
