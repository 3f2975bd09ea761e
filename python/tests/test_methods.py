"""Methods as data from Python: ``robust_qrl.train`` writes the run directory of any
method, ``robust_qrl.compare`` scores methods and runs on the same test episodes."""

from __future__ import annotations

import json
import math

import pytest

import robust_qrl


def test_a_method_mapping_trains_into_a_run_directory_that_compare_scores(tmp_path):
    run = tmp_path / "rg"
    summary = robust_qrl.train(
        "single_qubit_d0.1",
        run,
        ["eval.trajectories=30"],
        method={"kind": "robust-grape", "runs": 3, "members": 6},
    )
    assert summary["budget"]["method"] == "robust-grape"
    assert summary["budget"]["access"]["model"] is True
    assert json.loads((run / "policy.json").read_text())["kind"] == "sequence"
    # The saved configuration holds the method and no TD3 tables.
    config = (run / "config.toml").read_text()
    assert 'kind = "robust-grape"' in config and "[agent]" not in config

    report = robust_qrl.compare(
        "single_qubit_d0.1",
        methods=["do-nothing"],
        runs=[run],
        test_seed=7,
        trajectories=50,
    )
    assert [r["method"] for r in report["rows"]] == ["do-nothing", "robust-grape"]
    assert report["reference"] == "rg"
    nothing, rg = report["rows"]
    # Doing nothing keeps the initial state, at fidelity 1/3 to the target on every draw.
    assert math.isclose(nothing["mean"], 1 / 3, abs_tol=1e-9)
    assert nothing["paired"]["verdict"] == "loss"
    assert rg["paired"] is None and rg["mean"] > 0.99


def test_bad_methods_and_seeds_are_value_errors_naming_them(tmp_path):
    with pytest.raises(ValueError, match="method"):
        robust_qrl.train("single_qubit_d0.1", tmp_path / "x", method="dqn")
    with pytest.raises(TypeError, match="kind"):
        robust_qrl.train("single_qubit_d0.1", tmp_path / "y", method={"runs": 3})
    run = tmp_path / "g"
    robust_qrl.train("single_qubit_d0.1", run, ["eval.trajectories=5"], method={"kind": "grape", "runs": 1})
    with pytest.raises(ValueError, match="--test-seed"):
        robust_qrl.compare("single_qubit_d0.1", methods=[], runs=[run], test_seed=424242, trajectories=5)
