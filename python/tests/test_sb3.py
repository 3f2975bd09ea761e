"""Stable-Baselines3 trains on the environment: a short TD3 run on the one-qubit preset
beats random durations on the final fidelity."""

from __future__ import annotations

import numpy as np
import pytest

import robust_qrl
from conftest import require

EVAL_EPISODES = 50


def mean_final_fidelity(env, act, seed):
    total = 0.0
    for k in range(EVAL_EPISODES):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        total += info["fidelity"]
    return total / EVAL_EPISODES


@pytest.mark.parametrize("seed", [1])
def test_sb3_td3_beats_random(seed):
    sb3 = require("stable_baselines3", "QRL_REQUIRE_SB3")
    require("torch", "QRL_REQUIRE_SB3")
    env = robust_qrl.make("single_qubit_quick", delta=0.1)
    model = sb3.TD3("MlpPolicy", env, learning_starts=200, seed=seed, verbose=0)
    model.learn(total_timesteps=1000)
    eval_env = robust_qrl.make("single_qubit_quick", delta=0.1)
    trained = mean_final_fidelity(eval_env, lambda o: model.predict(o, deterministic=True)[0], 10_000)
    space = eval_env.action_space
    space.seed(seed)
    random = mean_final_fidelity(eval_env, lambda o: space.sample(), 10_000)
    assert trained > random + 0.1, (trained, random)
