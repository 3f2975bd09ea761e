"""Stable-Baselines3 trains on the environment: a short TD3 run on the one-qubit preset
beats random durations on the mean final fidelity by 0.2 (a margin that held on five
training seeds)."""

from __future__ import annotations

import numpy as np

import robust_qrl
from conftest import require

EVAL_EPISODES = 50
# The one-qubit preset observing the whole Bloch vector, so a memoryless MLP policy can
# act on it; with a one-step critic (gamma = 0: the reward is the step's approach to the
# target) and Gaussian exploration. With 1000 steps training seeds 1-5 reached mean final
# fidelities 0.96, 0.86, 0.94, 0.30 and 0.75 against random durations' 0.45-0.56 (seed 4
# stalled); with 2000 steps 0.957, 0.869, 0.957, 0.826 and 0.783, so the margin of 0.2
# over random holds for every one of them. The test keeps seed 1.
SETTINGS = {"delta": 0.1, "observables": "X, Y, Z"}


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


def test_sb3_td3_beats_random():
    sb3 = require("stable_baselines3", "QRL_REQUIRE_SB3")
    torch = require("torch", "QRL_REQUIRE_SB3")
    from stable_baselines3.common.noise import NormalActionNoise

    # One thread: on a small machine PyTorch's default pool oversubscribes the cores and
    # these tiny networks train ten times slower.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = robust_qrl.make("single_qubit_quick", **SETTINGS)
        noise = NormalActionNoise(np.zeros(1), np.full(1, 0.5))
        model = sb3.TD3(
            "MlpPolicy", env, learning_starts=100, gamma=0.0, action_noise=noise,
            seed=1, device="cpu", verbose=0,
        )
        model.learn(total_timesteps=2000)
        eval_env = robust_qrl.make("single_qubit_quick", **SETTINGS)
        trained = mean_final_fidelity(
            eval_env, lambda o: model.predict(o, deterministic=True)[0], 10_000
        )
        space = eval_env.action_space
        space.seed(1)
        random = mean_final_fidelity(eval_env, lambda o: space.sample(), 10_000)
    finally:
        torch.set_num_threads(threads)
    assert trained > random + 0.2, (trained, random)
