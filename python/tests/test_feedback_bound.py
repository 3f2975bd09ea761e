"""The PyTorch copy of the ghz3 dynamics in python/examples/ghz3_feedback_bound.py is our
environment's: at d = 0 (no perturbation drawn, qsim's propagators) the same durations
give the same observation after every step and the same final fidelity; its two propagators
agree; and the script runs end to end on a tiny budget."""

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


def test_eigh_propagator_gives_the_same_fidelities_and_gradients_as_expm():
    fb = load_script()
    import torch

    env = fb.make_env("five")
    problem = fb.Problem.of(env)
    schedule = json.loads((fb.ROOT / "docs/data/baselines/robust-grape_ghz3.json").read_text())["controls_of_best"]
    torch.manual_seed(5)
    policy = fb.MlpFeedback(schedule, problem, hidden=8, depth=1)
    with torch.no_grad():
        # Away from the zero start, so that the history, and the network, matter.
        for w in policy.weights:
            w.normal_(0, 0.05)
        policy.net[-1].weight.normal_(0, 0.1)
    pert = fb.perturbations(6, torch.Generator().manual_seed(11))
    results = {}
    for propagator in ["expm", "eigh"]:
        policy.zero_grad()
        fid = fb.rollout(policy, problem, pert, propagator)[0]
        fid.sum().backward()
        grads = torch.cat([p.grad.flatten() for p in policy.parameters()])
        results[propagator] = (fid.detach(), grads)
    np.testing.assert_allclose(results["eigh"][0], results["expm"][0], atol=1e-12)
    np.testing.assert_allclose(results["eigh"][1], results["expm"][1], atol=1e-10)
    # Not a trivial match: the gradients are far from zero.
    assert results["expm"][1].abs().max() > 1e-3


def test_mlp_law_starts_as_the_schedule():
    fb = load_script()
    import torch

    problem = fb.Problem.of(fb.make_env("five"))
    schedule = np.linspace(-1.5, 1.5, problem.horizon).tolist()
    pert = fb.perturbations(4, torch.Generator().manual_seed(2))
    with torch.no_grad():
        linear = fb.rollout(fb.LinearFeedback(schedule, problem), problem, pert)[0]
        mlp = fb.rollout(fb.MlpFeedback(schedule, problem, hidden=16, depth=2), problem, pert)[0]
    np.testing.assert_allclose(mlp, linear, atol=1e-14)


@pytest.mark.parametrize("law", [[], ["--law", "mlp", "--hidden", "8", "--depth", "1", "--propagator", "eigh"]])
def test_script_writes_a_record(tmp_path, monkeypatch, law):
    fb = load_script()
    out = tmp_path / "record.json"
    monkeypatch.setattr(
        "sys.argv",
        [str(SCRIPT), "--iterations", "2", "--batch", "8", "--eval-episodes", "3", "--output", str(out)] + law,
    )
    fb.main()
    record = json.loads(out.read_text())
    assert record["iterations"] == 2 and record["eval"]["feedback"]["n"] == 3
    assert record["law"].startswith("mlp" if law else "linear")
    assert [p["iteration"] for p in record["curve"]] == [0, 2]
    assert 0.9 < record["eval"]["robust_grape"]["mean"] <= 1.0


def test_script_refuses_a_schedule_of_another_horizon(monkeypatch, tmp_path):
    fb = load_script()
    monkeypatch.setattr("sys.argv", [str(SCRIPT), "--steps", "27", "--output", str(tmp_path / "r.json")])
    with pytest.raises(SystemExit, match="18 durations, the horizon is 27"):
        fb.main()
