"""robust_qrl.linear_pg: the Rust model-free linear feedback agent through Python; a short
run on the residual GHZ problem writes the record ``qrl linear-pg`` writes, the thread count
does not change it, and bad input is a ValueError with qrl's message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import robust_qrl

# Corrections in [-0.3, 0.3] to robust GRAPE's 18-step sequence, as the run recorded it.
CONFIG = Path(__file__).resolve().parents[2] / "docs/data/ghz3/residual-s1/config.toml"
SHORT = dict(iterations=20, pairs=8, validation=16, validate_every=10, **{"eval.trajectories": 24})


def test_a_short_run_writes_the_record_and_threads_do_not_change_it():
    r = robust_qrl.linear_pg(CONFIG, **SHORT)
    assert r["kind"] == "linear_pg" and r["residual"] is True
    assert r["parameters"] == 18 + 5 * 18 * 19 // 2
    assert r["trajectories"] == 20 * 2 * 8 and r["shots_used"] == 0
    assert [p["iteration"] for p in r["curve"]] == [0, 10, 20]
    assert r["observables"] == ["Z1 Z2", "Z2 Z3", "X1 X2 X3", "Y1", "Z1"]
    e = r["eval"]
    assert all(e[k]["n"] == 24 for k in ("agent", "do_nothing", "random"))
    assert e["do_nothing"]["mean"] > 0.95 > e["random"]["mean"]
    # The law as recorded: one matrix per step, 1 + 5 (t + 1) columns, and centres.
    law = r["policy"]
    assert [len(w) for w in law["weights"]] == [1 + 5 * (t + 1) for t in range(18)]
    assert len(law["centres"]) == 18 * 5 and np.any(np.asarray(law["centres"]) != 0)
    again = robust_qrl.linear_pg(CONFIG, threads=1, **SHORT)
    assert again["eval"] == e and again["policy"] == law


def test_finite_shots_are_counted():
    r = robust_qrl.linear_pg(CONFIG, shots=100, **{**SHORT, "iterations": 2})
    # Every training episode measures the five observables after reset and each step.
    assert r["shots_used"] > 0 and r["eval"]["agent"]["shots"] > 0


def test_bad_input_names_the_problem():
    with pytest.raises(ValueError, match="pairs"):
        robust_qrl.linear_pg(CONFIG, pairs=0)
    with pytest.raises(ValueError, match="sigma"):
        robust_qrl.linear_pg(CONFIG, sigma=float("nan"))
    with pytest.raises(ValueError, match="env.delta"):
        robust_qrl.linear_pg(CONFIG, delta=-1.0)


def test_keywords_are_the_cli_flags_and_the_old_ones_warn():
    short = {**SHORT, "iterations": 2}
    new = robust_qrl.linear_pg(CONFIG, fresh_draws=True, uncentred=True, **short)
    with pytest.warns(DeprecationWarning, match="use `fresh_draws=True`"):
        with pytest.warns(DeprecationWarning, match="use `uncentred=True`"):
            old = robust_qrl.linear_pg(CONFIG, common_draws=False, centre=False, **short)
    assert old["params"] == new["params"] and old["policy"] == new["policy"]
    assert new["params"]["common_draws"] is False and new["params"]["centre"] is False


def test_it_learns_ghz_from_scratch_beyond_doing_nothing_and_random():
    """The CLI's learning test (crates/qrl-experiments/tests/linear_pg.rs) through Python:
    27 steps from zero durations, the stabiliser witness as the reward, 64 000 episodes;
    seeds 1-3 reached 0.595-0.775 against doing nothing's 0.5 and random's 0.12."""
    r = robust_qrl.linear_pg(
        "ghz3",
        steps=27,
        action_low=-2.0,
        action_high=2.0,
        cost="-1 Z1 Z2 - 1 Z2 Z3 - 1 X1 X2 X3",
        sigma=0.1,
        iterations=500,
        pairs=64,
        validation=50,
        validate_every=100,
        **{"agent.history_len": 27, "eval.trajectories": 200},
    )
    e = r["eval"]
    assert e["do_nothing"]["mean"] == pytest.approx(0.5, abs=1e-9)
    assert e["agent"]["mean"] > e["do_nothing"]["mean"] + 0.05
    assert e["agent"]["mean"] > e["random"]["mean"] + 0.3
