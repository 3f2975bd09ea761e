"""Gymnasium's and Stable-Baselines3's tooling on the environments as they are: render
modes, ``gym.make_vec`` through the registered vector entry point, the vector info equal
to ``SyncVectorEnv``'s key by key, autoreset spellings, pickling and copying, SB3's
``make_vec_env`` with every vector class, the batched SB3 ``VecEnv``, and a loaded
policy in ``evaluate_policy``."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import robust_qrl
from conftest import require, run_qrl

ID = robust_qrl.gym_id("single_qubit_quick")


def test_render_modes():
    env = gym.make(ID, render_mode="ansi", delta=0.1)
    assert env.unwrapped.metadata["render_modes"] == ["ansi", "rgb_array"]
    env.reset(seed=3)
    text = env.render()
    assert text.startswith("t=0/") and "<" in text and "fidelity=" in text
    env.step(np.array([0.5], np.float32))
    text = env.render()
    assert text.startswith("t=1/") and "reward=" in text
    img = gym.make(ID, render_mode="rgb_array").unwrapped
    obs, info = img.reset(seed=3)
    frame = img.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[1] == 16 * len(obs)
    # The frame follows the observation: another episode, another image.
    img.reset(seed=4)
    img.step(np.array([2.0], np.float32))
    assert not np.array_equal(frame, img.render())
    assert robust_qrl.make("single_qubit_quick").render() is None
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        robust_qrl.make("single_qubit_quick", render_mode="human")


def test_make_vec_uses_the_rust_batch_and_accepts_gymnasium_spellings():
    vec = gym.make_vec(ID, num_envs=8, delta=0.1)
    assert isinstance(vec.unwrapped, robust_qrl.RobustQrlVectorEnv)
    assert vec.num_envs == 8 and vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = vec.reset(seed=1)
    assert obs.shape == (8, 2)
    for spelling in ("NEXT_STEP", "next_step", "NextStep", AutoresetMode.NEXT_STEP):
        v = robust_qrl.make_vec("single_qubit_quick", 2, autoreset_mode=spelling)
        assert v.autoreset_mode == AutoresetMode.NEXT_STEP
    v = gym.make_vec(ID, num_envs=2, autoreset_mode="SAME_STEP")
    assert v.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match="NEXT_STEP"):
        robust_qrl.make_vec("single_qubit_quick", 2, autoreset_mode="sometimes")
    with pytest.warns(DeprecationWarning, match="use `threads`"):
        robust_qrl.make_vec("single_qubit_quick", 2, num_threads=1)


def assert_infos_equal(got: dict, want: dict, where: str) -> None:
    assert sorted(got) == sorted(want), (where, sorted(got), sorted(want))
    for key, w in want.items():
        g = got[key]
        if isinstance(w, dict):
            assert_infos_equal(g, w, f"{where}/{key}")
        elif key == "final_obs":
            for a, b in zip(g, w):
                assert (a is None and b is None) or a.tobytes() == b.tobytes(), where
        else:
            assert g.dtype == w.dtype and g.shape == w.shape, (where, key, g.dtype, w.dtype)
            assert g.tobytes() == w.tobytes(), (where, key, g, w)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "preset, settings",
    [("single_qubit_quick", {"delta": 0.5}), ("qaoa6_quick", {"shots": 16, "open_method": "trajectories"})],
)
def test_vector_info_is_sync_vector_envs_key_by_key(mode, preset, settings):
    """The info the extension builds as arrays equals what Gymnasium's SyncVectorEnv
    assembles from single environments: keys, masks, dtypes and values, through an
    autoreset and a partial reset."""
    n = 3
    if preset == "qaoa6_quick":
        settings = {**settings, "t1": 50.0, "t2": 50.0, "quantum_trajectories": 4}
    ours = robust_qrl.make_vec(preset, n, autoreset_mode=mode, **settings)
    theirs = SyncVectorEnv(
        [lambda: robust_qrl.make(preset, **settings) for _ in range(n)], autoreset_mode=mode
    )
    h = ours.horizon
    rng = np.random.default_rng(2)
    low, high = ours.single_action_space.low, ours.single_action_space.high
    o1, i1 = ours.reset(seed=40)
    o2, i2 = theirs.reset(seed=[40, 41, 42])
    assert o1.tobytes() == o2.tobytes()
    assert_infos_equal(i1, i2, "reset")
    for t in range(2 * h + 2):
        if t == 2:
            mask = np.array([False, True, False])
            o1, i1 = ours.reset(seed=[0, 9, 0], options={"reset_mask": mask})
            o2, i2 = theirs.reset(seed=[0, 9, 0], options={"reset_mask": mask})
            assert o1.tobytes() == o2.tobytes()
            assert_infos_equal(i1, i2, "partial reset")
        a = rng.uniform(low, high, size=(n, 1)).astype(np.float32)
        r1 = ours.step(a)
        r2 = theirs.step(a)
        for x, y, what in zip(r1[:4], r2[:4], ("obs", "reward", "terminated", "truncated")):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (t, what)
        assert_infos_equal(r1[4], r2[4], f"step {t}")


def test_an_environment_pickles_and_copies_mid_episode():
    env = gym.make(ID, delta=0.3, shots=64)
    env.reset(seed=11)
    for a in (0.5, 1.5):
        env.step(np.array([a], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    deep = copy.deepcopy(env)
    shallow = copy.copy(env.unwrapped)
    # Every copy continues exactly where the original is, and stepping one moves no other.
    want = env.step(np.array([2.0], np.float32))
    for other in (clone, deep, shallow):
        got = other.step(np.array([2.0], np.float32))
        assert got[0].tobytes() == want[0].tobytes() and got[1] == want[1]
        assert got[4]["fidelity"] == want[4]["fidelity"] and got[4]["shots"] == want[4]["shots"]
    # The seed generator travels too: the next unseeded episode is the same.
    env.reset()
    clone.reset()
    assert env.unwrapped._episode_seed == clone.unwrapped._episode_seed
    # A fresh environment (no episode yet) pickles as well.
    fresh = pickle.loads(pickle.dumps(robust_qrl.make("two_qubit_quick")))
    assert fresh.reset(seed=1)[0].tobytes() == robust_qrl.make("two_qubit_quick").reset(seed=1)[0].tobytes()


def test_a_drifting_mismatch_pickles_with_its_walk():
    """The drift walks once per episode: a copy made after several episodes continues the
    walk exactly (an environment that only replayed its current episode would start it
    again from zero)."""
    drifting = robust_qrl.make("single_qubit_quick", **{"env.mismatch.detuning_drift": 0.05})
    for seed in (1, 2, 3):
        drifting.reset(seed=seed)
    drifting.step(np.array([0.7], np.float32))
    clone = pickle.loads(pickle.dumps(drifting))
    fresh = robust_qrl.make("single_qubit_quick", **{"env.mismatch.detuning_drift": 0.05})
    fresh.reset(seed=3)
    fresh.step(np.array([0.7], np.float32))
    a = np.array([1.3], np.float32)
    want, got, lost = drifting.step(a), clone.step(a), fresh.step(a)
    assert got[0].tobytes() == want[0].tobytes() and got[4]["fidelity"] == want[4]["fidelity"]
    assert lost[4]["fidelity"] != want[4]["fidelity"]  # the walk matters here
    for env in (drifting, clone):
        env.reset(seed=9)
    assert clone.step(a)[4]["fidelity"] == drifting.step(a)[4]["fidelity"]


def test_environments_that_cannot_pickle_say_why():
    closed = robust_qrl.make("single_qubit_quick")
    closed.close()
    with pytest.raises(TypeError, match="closed"):
        pickle.dumps(closed)


def sb3_modules():
    sb3 = require("stable_baselines3", "QRL_REQUIRE_SB3")
    torch = require("torch", "QRL_REQUIRE_SB3")
    # One thread: PyTorch's default pool oversubscribes a small machine's cores.
    torch.set_num_threads(1)
    return sb3, torch


@pytest.mark.parametrize("vec_cls", ["DummyVecEnv", "SubprocVecEnv"])
def test_sb3_make_vec_env_with_the_registered_ids(vec_cls):
    sb3, _ = sb3_modules()
    from stable_baselines3.common import vec_env
    from stable_baselines3.common.env_util import make_vec_env

    kwargs = {"start_method": "spawn"} if vec_cls == "SubprocVecEnv" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)  # no render_mode complaint
        # A spawned worker is a fresh interpreter: the id that imports the package.
        env_id = robust_qrl.gym_id("single_qubit_quick", importing=vec_cls == "SubprocVecEnv")
        venv = make_vec_env(
            env_id, n_envs=2, seed=3, env_kwargs={"delta": 0.1},
            vec_env_cls=getattr(vec_env, vec_cls), vec_env_kwargs=kwargs,
        )
    try:
        obs = venv.reset()
        assert obs.shape == (2, 2)
        for _ in range(venv.get_attr("horizon")[0]):
            obs, rewards, dones, infos = venv.step(np.full((2, 1), 0.5, np.float32))
        assert dones.all() and "terminal_observation" in infos[0] and "episode" in infos[0]
        model = sb3.PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=1, device="cpu")
        model.learn(64)
    finally:
        venv.close()


def test_the_batched_sb3_vec_env_follows_sb3s_conventions():
    sb3, _ = sb3_modules()
    from stable_baselines3.common.vec_env import DummyVecEnv

    from robust_qrl.sb3 import RobustQrlSb3VecEnv

    n = 3
    ours = RobustQrlSb3VecEnv("single_qubit_quick", n, delta=0.2)
    theirs = DummyVecEnv([lambda: robust_qrl.make("single_qubit_quick", delta=0.2) for _ in range(n)])
    ours.seed(5)
    theirs.seed(5)
    o1, o2 = ours.reset(), theirs.reset()
    assert o1.tobytes() == o2.tobytes()
    h = ours.problem["horizon"]
    rng = np.random.default_rng(0)
    returns = np.zeros(n)
    for t in range(h + 2):
        a = rng.uniform(0, 5, size=(n, 1)).astype(np.float32)
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = theirs.step(a)
        returns += r2
        assert o1.tobytes() == o2.tobytes() and r1.tobytes() == r2.tobytes()
        assert (d1 == d2).all()
        for k in range(n):
            assert i1[k]["fidelity"] == i2[k]["fidelity"]
            if d1[k]:
                assert i1[k]["terminal_observation"].tobytes() == i2[k]["terminal_observation"].tobytes()
                assert i1[k]["TimeLimit.truncated"] is False
                ep = i1[k]["episode"]
                assert ep["l"] == h and ep["r"] == pytest.approx(returns[k], abs=1e-4)
        returns[d2] = 0.0
    assert t >= h  # an autoreset happened


def test_ppo_and_td3_train_on_the_batched_sb3_vec_env():
    sb3, _ = sb3_modules()
    from robust_qrl.sb3 import RobustQrlSb3VecEnv

    venv = RobustQrlSb3VecEnv("single_qubit_quick", 8, delta=0.1, observables="X, Y, Z")
    ppo = sb3.PPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=2, seed=1, device="cpu")
    ppo.learn(512)
    # The episode statistics reach SB3's buffer without a VecMonitor.
    assert len(ppo.ep_info_buffer) > 0 and {"r", "l", "t"} <= set(ppo.ep_info_buffer[0])
    td3 = sb3.TD3("MlpPolicy", venv, learning_starts=64, seed=1, device="cpu", train_freq=1)
    td3.learn(256)
    assert len(td3.ep_info_buffer) > 0


@pytest.fixture(scope="module")
def policy_file(qrl_bin, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run") / "run"
    sets = [
        "train.trajectories=6", "train.epoch_trajectories=3", "train.start_steps=40",
        "train.update_after=40", "train.update_every=20", "seed=5",
    ]
    run_qrl(
        qrl_bin, "train", "--preset", "single_qubit_quick",
        *[a for s in sets for a in ("--set", s)], "--run-dir", str(run_dir), "--no-eval", "--quiet",
    )
    return run_dir / "policy.safetensors"


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_a_loaded_policy_drops_into_evaluate_policy(policy_file, backend):
    sb3, _ = sb3_modules()
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    policy = robust_qrl.load_policy(policy_file, backend=backend)
    n = 2
    venv = DummyVecEnv([lambda: robust_qrl.make("single_qubit_quick") for _ in range(n)])
    venv.seed(100)
    rewards, lengths = evaluate_policy(
        policy, venv, n_eval_episodes=4, deterministic=True, return_episode_rewards=True, warn=False
    )
    # The same episodes stepped by hand with PolicyEpisode: the same returns.
    env = robust_qrl.make("single_qubit_quick")
    returns = []
    for seed in (100, 101):
        obs, _ = env.reset(seed=seed)
        ep, total, done = policy.episode(), 0.0, False
        while not done:
            obs, r, done, _, _ = env.step(ep.act(obs))
            total += r
        returns.append(total)
    # evaluate_policy's first two episodes are those seeds (one per sub-environment, ending
    # together), its recurrent state carried by predict.
    assert lengths == [env.horizon] * 4
    np.testing.assert_allclose(rewards[:2], returns, rtol=0, atol=1e-4)
    state = None
    starts = np.ones(n, bool)
    venv.seed(100)
    obs = venv.reset()
    got = np.zeros(n)
    for _ in range(env.horizon):
        a, state = policy.predict(obs, state, starts)
        obs, r, _, _ = venv.step(a)
        got += r
        starts = np.zeros(n, bool)
    np.testing.assert_allclose(got, returns, rtol=0, atol=1e-4)


def test_the_two_backends_agree_in_closed_loop(policy_file):
    """Closed loop feeds each action back through the dynamics, so float32 rounding
    differences between PyTorch's and NumPy's kernels could grow; over whole episodes of
    the preset they stay at rounding level."""
    require("torch", "QRL_REQUIRE_SB3")
    torch_policy = robust_qrl.load_policy(policy_file, backend="torch")
    numpy_policy = robust_qrl.load_policy(policy_file, backend="numpy")
    envs = [robust_qrl.make("single_qubit_quick"), robust_qrl.make("single_qubit_quick")]
    worst = 0.0
    for seed in range(10):
        obs = [e.reset(seed=seed)[0] for e in envs]
        eps = [torch_policy.episode(), numpy_policy.episode()]
        for _ in range(envs[0].horizon):
            a = [ep.act(o) for ep, o in zip(eps, obs)]
            worst = max(worst, float(np.abs(a[0] - a[1]).max()))
            obs = [e.step(x)[0] for e, x in zip(envs, a)]
    print(f"largest action gap between the backends: {worst:.2e}")
    assert worst < 1e-4, worst
