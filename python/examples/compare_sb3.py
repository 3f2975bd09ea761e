"""Stable-Baselines3 agents on robust_qrl's environments, for the comparison with our td3.

Trains Stable-Baselines3 TD3 (an MLP on a frame-stacked history of the last `l`
(observation, previous action) pairs) or sb3-contrib RecurrentPPO (an LSTM policy) with
their default hyperparameters, on the same number of environment steps as the td3 preset
(trajectories x horizon), then scores the policy, deterministic, on fresh perturbations.
Writes one JSON record.

    python python/examples/compare_sb3.py --algo td3 --preset single_qubit_quick \
        --set env.delta=0.1 --trajectories 4000 --seed 1 --output FILE.json
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch

import robust_qrl


class HistoryStack(gym.Wrapper):
    """Observations become the last `l` (observation, previous action) pairs, zero-padded:
    the memory an MLP agent gets instead of a recurrent encoder."""

    def __init__(self, env: gym.Env, l: int):
        super().__init__(env)
        self.l = l
        self.obs_dim = env.observation_space.shape[0]
        self.act_dim = env.action_space.shape[0]
        width = self.obs_dim + self.act_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (l * width,), np.float32)
        self.frames = np.zeros((l, width), np.float32)

    def _push(self, obs, action):
        self.frames = np.roll(self.frames, -1, axis=0)
        self.frames[-1, : self.obs_dim] = obs
        self.frames[-1, self.obs_dim :] = action
        return self.frames.reshape(-1).copy()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.frames[:] = 0.0
        return self._push(obs, np.zeros(self.act_dim, np.float32)), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._push(obs, np.asarray(action, np.float32)), reward, terminated, truncated, info


class FreshEpisodes(gym.Wrapper):
    """Every reset draws the next episode seed of a fixed stream, so training sees a fresh
    perturbation per trajectory, reproducibly."""

    def __init__(self, env: gym.Env, first_seed: int):
        super().__init__(env)
        self.next_seed = first_seed

    def reset(self, **kwargs):
        kwargs["seed"] = self.next_seed
        self.next_seed += 1
        return self.env.reset(**kwargs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", choices=["td3", "recurrent-ppo"], required=True)
    p.add_argument("--preset", required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--trajectories", type=int, required=True)
    p.add_argument("--history", type=int, default=20, help="frame stack of TD3 (l)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eval-episodes", type=int, default=1000)
    p.add_argument("--output", required=True)
    a = p.parse_args()
    torch.set_num_threads(1)

    def env_(first_seed):
        e = FreshEpisodes(robust_qrl.make(a.preset, list(a.set)), first_seed)
        return HistoryStack(e, a.history) if a.algo == "td3" else e

    env = env_(1_000_000 * a.seed)
    horizon = env.unwrapped.horizon if hasattr(env.unwrapped, "horizon") else None
    steps = a.trajectories * (horizon or 20)
    t0, c0 = time.perf_counter(), time.process_time()
    if a.algo == "td3":
        from stable_baselines3 import TD3
        from stable_baselines3.common.noise import NormalActionNoise

        n = env.action_space.shape[0]
        scale = 0.1 * (env.action_space.high - env.action_space.low) / 2
        model = TD3(
            "MlpPolicy",
            env,
            action_noise=NormalActionNoise(np.zeros(n), scale * np.ones(n)),
            seed=a.seed,
            device="cpu",
            verbose=0,
        )
    else:
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO("MlpLstmPolicy", env, seed=a.seed, device="cpu", verbose=0)
    model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0

    # Deterministic policy on fresh perturbations (episode seeds no training run used).
    ev = env_(900_000_000)
    scores = []
    for _ in range(a.eval_episodes):
        obs, info = ev.reset()
        state, start = None, np.ones((1,), bool)
        done = False
        while not done:
            if a.algo == "td3":
                action, _ = model.predict(obs, deterministic=True)
            else:
                action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
                start = np.zeros((1,), bool)
            obs, _, terminated, truncated, info = ev.step(action)
            done = terminated or truncated
        scores.append(float(info["metric"]))
    s = np.asarray(scores)
    record = {
        "algo": a.algo,
        "preset": a.preset,
        "overrides": a.set,
        "seed": a.seed,
        "trajectories": a.trajectories,
        "env_steps": steps,
        "history": a.history if a.algo == "td3" else None,
        "wall_s": wall,
        # CPU seconds of the training (one torch thread): what it costs on a free core,
        # whatever else shared the machine.
        "cpu_s": cpu,
        "eval": {"n": len(s), "mean": s.mean(), "std": s.std(), "min": s.min(), "above_0_95": int((s > 0.95).sum())},
        "versions": {"stable_baselines3": __import__("stable_baselines3").__version__, "torch": torch.__version__},
    }
    with open(a.output, "w") as f:
        json.dump(record, f, indent=2, default=float)
    print(json.dumps(record["eval"], default=float), f"{wall:.0f} s wall, {cpu:.0f} s CPU")


if __name__ == "__main__":
    main()
