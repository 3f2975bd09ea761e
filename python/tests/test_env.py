"""The Gymnasium environment: every preset passes Gymnasium's checker; configuration
errors are Python exceptions with qrl's message."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import robust_qrl
from conftest import run_qrl

PRESETS = sorted(robust_qrl.presets())

# The checker recommends actions in [-1, 1]; the problems' durations have their own bounds.
pytestmark = pytest.mark.filterwarnings("ignore:.*symmetric and normalized")


def test_presets_are_listed():
    names = robust_qrl.presets()
    assert len(names) >= 20
    assert {"single_qubit_quick", "two_qubit_quick", "qaoa6_quick", "ghz3"} <= set(names)


@pytest.mark.parametrize("name", PRESETS)
def test_check_env_passes_for_every_preset(name):
    env = robust_qrl.make(name)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert env.action_space.dtype == np.float32
    assert info["t"] == 0 and "metric" in info
    env.close()


def test_a_toml_file_with_a_custom_problem(tmp_path):
    # The file qrl show-config writes for the custom-problem preset, read back as a file.
    path = tmp_path / "mine.toml"
    path.write_text(robust_qrl.show_config("ghz3"))
    assert 'preset = "custom"' in path.read_text()
    env = robust_qrl.make(path, delta=0.05)
    check_env(env, skip_render_check=True)
    assert env.problem["n_qubits"] == 3
    # A str path works too, and the overrides reach the file's configuration.
    env2 = robust_qrl.make(str(path), delta=0.05)
    assert env2.reset(seed=1)[0].tolist() == env.reset(seed=1)[0].tolist()


def test_a_cost_beside_the_target_rewards_its_observed_energy():
    # The GHZ stabiliser witness as the reward; the fidelity stays the metric.
    env = robust_qrl.make("ghz3", delta=0.0, cost="-1 Z1 Z2 - 1 Z2 Z3 - 1 X1 X2 X3")
    assert env.problem["metric"] == "fidelity"
    obs, _ = env.reset(seed=1)
    # sigma (E_obs(t) - E_obs(t + 1)), E_obs = -(<Z1 Z2> + <Z2 Z3> + <X1 X2 X3>), the
    # preset's sigma = 3.5; observations are float32, rewards come from the exact values.
    def energy(o):
        return -float(o[0] + o[1] + o[2])

    for a in [0.7, -0.4, 1.1, 0.3]:
        after, reward, _, _, info = env.step(np.array([a], np.float32))
        assert abs(reward - 3.5 * (energy(obs) - energy(after))) < 1e-5
        assert info["metric"] == info["fidelity"] and "energy" in info
        assert abs(info["energy"] - energy(after)) < 1e-6
        obs = after
    # Not the default reward (the drop of the distance to the target's coordinates).
    # The first step (the ZZ couplings) leaves |000> alone; the second (the X field) does not.
    second = []
    witness = robust_qrl.make("ghz3", delta=0.0, cost="-1 Z1 Z2 - 1 Z2 Z3 - 1 X1 X2 X3")
    for e in (witness, robust_qrl.make("ghz3", delta=0.0)):
        e.reset(seed=1)
        e.step(np.array([0.7], np.float32))
        second.append(e.step(np.array([1.1], np.float32))[1])
    assert abs(second[0] - second[1]) > 1e-3, second


def test_an_episode_and_its_info():
    env = robust_qrl.make("single_qubit_quick", delta=0.1)
    obs, info = env.reset(seed=7)
    assert obs.shape == (2,) and info["episode_seed"] == 7
    for t in range(1, env.horizon + 1):
        obs, reward, terminated, truncated, info = env.step(np.array([0.5], np.float32))
        assert isinstance(reward, float) and not truncated
        assert terminated == (t == env.horizon) and info["t"] == t
        assert 0.0 <= info["fidelity"] <= 1.0 and info["metric"] == info["fidelity"]
        assert "energy" not in info and info["shots"] == 0
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(np.array([0.5], np.float32))
    # Later resets without a seed draw reproducible episode seeds.
    seeds = [env.reset()[1]["episode_seed"] for _ in range(3)]
    env.reset(seed=7)
    assert [env.reset()[1]["episode_seed"] for _ in range(3)] == seeds
    # An episode seed without reseeding.
    assert env.reset(options={"episode_seed": 7})[0].tolist() == env.reset(seed=7)[0].tolist()


def test_overrides_by_bare_and_full_keys():
    env = robust_qrl.make("single_qubit_quick", observables="X, Y, Z")
    assert env.observation_space.shape == (3,) and env.problem["observables"] == ["X", "Y", "Z"]
    full = robust_qrl.make("single_qubit_quick", **{"env.observables": "X, Y, Z"})
    assert full.problem["config_toml"] == env.problem["config_toml"]
    raw = robust_qrl.make("single_qubit_quick", ['env.observables="X, Y, Z"'])
    assert raw.problem["config_toml"] == env.problem["config_toml"]
    shots = robust_qrl.make("qaoa6", shots=100, action_bound=2.0)
    assert shots.action_space.high.tolist() == [2.0]
    _, info = shots.reset(seed=1)
    assert info["shots"] > 0 and info["circuits"] > 0
    _, _, _, _, info = shots.step(np.zeros(1, np.float32))
    assert "approximation_ratio" in info and "energy" in info and info["shots_this_step"] > 0
    noisy = robust_qrl.make("single_qubit_quick", t1=100.0, t2=50.0)
    noisy.reset(seed=1)
    assert noisy.step(np.ones(1, np.float32))[4]["purity"] < 1.0


def qrl_error(qrl_bin, *sets):
    done = run_qrl(
        qrl_bin, "show-config", "--preset", "single_qubit_quick",
        *[a for s in sets for a in ("--set", s)], check=False,
    )
    assert done.returncode != 0
    # `error: MESSAGE` (which may span lines), then any `  caused by:` lines.
    text = done.stderr.removeprefix("error: ").split("\n  caused by: ")[0]
    return text.removesuffix("\n")


@pytest.mark.parametrize(
    "settings, sets",
    [
        ({"deltaa": 0.1}, ["env.deltaa=0.1"]),
        ({"delta": -1.0}, ["env.delta=-1.0"]),
        ({"observables": "X, Q"}, ['env.observables="X, Q"']),
        ({"n_qubits": 3}, ["env.n_qubits=3"]),
        ({"agent.hidden": 0}, ["agent.hidden=0"]),
    ],
)
def test_bad_configuration_is_a_value_error_with_qrls_message(qrl_bin, settings, sets):
    with pytest.raises(ValueError) as e:
        robust_qrl.make("single_qubit_quick", **settings)
    assert str(e.value) == qrl_error(qrl_bin, *sets)


def test_other_errors_are_exceptions_not_crashes(tmp_path):
    with pytest.raises(ValueError, match="unknown preset `nope`"):
        robust_qrl.make("nope")
    with pytest.raises(OSError, match="missing.toml"):
        robust_qrl.make(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("this is not toml")
    with pytest.raises(ValueError, match="invalid configuration"):
        robust_qrl.make(bad)
    with pytest.raises(TypeError):
        robust_qrl.make("single_qubit_quick", delta=object())
    env = robust_qrl.make("single_qubit_quick")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan], np.float32))
    # A failed step changed nothing: the episode goes on from t = 0.
    assert env.step(np.zeros(1, np.float32))[4]["t"] == 1
    with pytest.raises(ValueError, match="device.command"):
        robust_qrl.make("single_qubit_quick", device="")
    with pytest.raises(ValueError, match="device"):
        robust_qrl.make_vec("single_qubit_quick", 2, device="python3 devices/none.py")
    # A device that cannot be started is the device's error, naming it.
    with pytest.raises(RuntimeError, match="could not be started"):
        robust_qrl.make("single_qubit_quick", device="not-a-command-of-this-name", device_timeout=5.0)


def test_gymnasium_make_builds_every_preset_as_make_does():
    import gymnasium

    for name in PRESETS:
        assert robust_qrl.gym_id(name) in gymnasium.registry, name
    env = gymnasium.make("robust_qrl/single_qubit_quick-v0", delta=0.2)
    direct = robust_qrl.make("single_qubit_quick", delta=0.2)
    assert env.unwrapped.problem == direct.problem
    obs, info = env.reset(seed=5)
    obs_direct, info_direct = direct.reset(seed=5)
    assert np.array_equal(obs, obs_direct) and info["metric"] == info_direct["metric"]
    action = np.full(env.action_space.shape, 0.3, dtype=np.float32)
    step, step_direct = env.step(action), direct.step(action)
    assert np.array_equal(step[0], step_direct[0]) and step[1] == step_direct[1]
    with pytest.raises(ValueError, match="env.delta"):
        gymnasium.make("robust_qrl/single_qubit_quick-v0", delta=-1.0)
