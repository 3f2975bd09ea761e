"""robust_qrl.feedback_grape: the Rust feedback GRAPE on a preset, through Python; a short
run on ghz3 improves on robust GRAPE's sequence through the environment, and bad input is
a ValueError with qrl's message."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import robust_qrl

RECORD = Path(__file__).resolve().parents[2] / "docs/data/baselines/robust-grape_ghz3.json"


def schedule() -> list[float]:
    return json.loads(RECORD.read_text())["controls_of_best"]


def test_a_short_run_improves_on_the_sequence():
    r = robust_qrl.feedback_grape(
        "ghz3",
        schedule(),
        iterations=60,
        batch=32,
        learning_rate=1e-3,
        validation=40,
        **{"eval.trajectories": 40},
    )
    assert r["kind"] == "feedback_grape" and r["parameters"] == 18 + 5 * 18 * 17 // 2
    assert r["observables"] == ["Z1 Z2", "Z2 Z3", "X1 X2 X3", "Y1", "Z1"]
    e = r["eval"]
    assert all(e[k]["n"] == 40 for k in ("feedback", "schedule", "do_nothing", "random"))
    assert e["feedback"]["mean"] > e["schedule"]["mean"] > 0.95
    assert r["curve"][-1]["value"] > r["curve"][0]["value"]
    # The same numbers on one thread as on every core.
    again = robust_qrl.feedback_grape(
        "ghz3", schedule(), iterations=60, batch=32, learning_rate=1e-3, validation=40,
        threads=1, **{"eval.trajectories": 40},
    )
    assert again["eval"] == e and again["law"] == r["law"]


def test_bad_input_names_the_problem():
    with pytest.raises(ValueError, match="18 steps"):
        robust_qrl.feedback_grape("ghz3", schedule()[:9], iterations=1)
    with pytest.raises(ValueError, match="learning_rate"):
        robust_qrl.feedback_grape("ghz3", schedule(), learning_rate=-1.0)
    with pytest.raises(ValueError, match="env.delta"):
        robust_qrl.feedback_grape("ghz3", schedule(), delta=-1.0)


def test_finite_shots_train_on_their_noise_unless_exact_training():
    short = dict(iterations=5, batch=32, validation=40, **{"eval.trajectories": 8})
    noisy = robust_qrl.feedback_grape("ghz3", schedule(), shots=200, **short)
    exact = robust_qrl.feedback_grape("ghz3", schedule(), shots=200, exact_training=True, **short)
    assert noisy["params"]["shots"] == 200 and exact["params"]["shots"] is None
    assert noisy["eval"]["feedback"]["shots"] > 0 and noisy["law"] != exact["law"]
