"""The vector environment: reproducible for any thread count and equal to K single
environments, through an autoreset."""

from __future__ import annotations

import numpy as np
import pytest

import robust_qrl

K = 5


def play(env, seed, steps, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards, done, fid = [], [], []
    for t in range(steps):
        obs, r, term, trunc, info = env.step(actions[t])
        out.append(obs)
        rewards.append(r)
        done.append(term | trunc)
        fid.append(info.get("fidelity"))
    return np.stack(out), np.stack(rewards), np.stack(done), fid


@pytest.mark.parametrize("preset, settings", [("single_qubit_quick", {"delta": 0.5}), ("two_qubit_quick", {"shots": 32})])
def test_vector_env_is_k_single_envs_for_any_thread_count(preset, settings):
    single = robust_qrl.make(preset, **settings)
    steps = 2 * single.horizon + 3  # through one autoreset into the second episode
    rng = np.random.default_rng(0)
    low, high = single.action_space.low, single.action_space.high
    actions = rng.uniform(low, high, size=(steps, K, 1)).astype(np.float32)

    runs = []
    for threads in (1, 2):
        vec = robust_qrl.make_vec(preset, K, num_threads=threads, **settings)
        assert vec.single_observation_space == single.observation_space
        runs.append(play(vec, 100, steps, actions))
    obs1, rew1, done1, _ = runs[0]
    obs2, rew2, done2, _ = runs[1]
    assert obs1.tobytes() == obs2.tobytes() and rew1.tobytes() == rew2.tobytes()
    assert (done1 == done2).all()

    # Sub-environment i is a single environment reset with seed 100 + i, then reset
    # without a seed when its episode ends (the step after the end plays the reset).
    for i in range(K):
        obs, _ = single.reset(seed=100 + i)
        expect_obs, expect_rew = [obs], []
        ended = False
        for t in range(steps):
            if ended:
                obs, _ = single.reset()
                r, ended = 0.0, False
            else:
                obs, r, term, trunc, _ = single.step(actions[t, i])
                ended = term or trunc
            expect_obs.append(obs)
            expect_rew.append(r)
        assert np.stack(expect_obs).tobytes() == obs1[:, i].tobytes(), i
        assert expect_rew == rew1[:, i].tolist(), i
    # The episodes end together on the last step and the next step resets.
    h = single.horizon
    assert done1[h - 1].all() and not done1[h].any() and not done1[: h - 1].any()


def test_vector_info_and_errors():
    vec = robust_qrl.make_vec("single_qubit_quick", 3)
    with pytest.raises(RuntimeError, match="before reset"):
        vec.step(np.zeros((3, 1), np.float32))
    obs, info = vec.reset(seed=[5, 6, 7])
    assert obs.shape == (3, 2) and info["episode_seed"].tolist() == [5, 6, 7]
    _, _, _, _, info = vec.step(np.zeros((3, 1), np.float32))
    assert info["fidelity"].shape == (3,) and info["_fidelity"].all()
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match="seeds"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="num_envs"):
        robust_qrl.make_vec("single_qubit_quick", 0)
    with pytest.raises(ValueError, match="num_threads"):
        robust_qrl.make_vec("single_qubit_quick", 2, num_threads=0)
