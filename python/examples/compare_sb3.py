"""Stable-Baselines3 agents on robust_qrl's environments, for the comparison with our td3.

Trains Stable-Baselines3 TD3 (an MLP on a frame-stacked history of the last `l`
(observation, previous action) pairs) or sb3-contrib RecurrentPPO (an LSTM policy) on the
same number of environment steps as the td3 preset (trajectories x horizon), then scores
the policy, deterministic, on fresh perturbations. Writes one JSON record, with every
hyperparameter that differs from the library's defaults.

Two settings per agent (`--setting`):

- `default`: the library's defaults (TD3 with Gaussian exploration noise of standard
  deviation 0.1 in SB3's normalised action units, [-1, 1]: SB3 adds the noise there).
- `tuned`: TD3 with the levers of our td3 preset that SB3 also has (an undiscounted
  return, gamma = 1: the rewards telescope; batch 64; 2 000 uniform warm-up steps;
  noise 0.05; a cosine learning-rate decay from 1e-3 to 1e-4; 256-256 networks).
  RecurrentPPO with the RL Zoo's hyperparameters for a partially observed control task
  (ppo_lstm on CartPoleNoVel-v1: 8 environments, 32 steps each per rollout, batch 256,
  20 epochs, gae_lambda 0.8, linear decays of the learning rate from 1e-3 and of the clip
  range from 0.2, no entropy bonus, rewards normalised) with gamma = 1 instead of 0.98.

    python python/examples/compare_sb3.py --algo td3 --setting tuned \
        --preset single_qubit_quick --set env.delta=0.1 --trajectories 4000 --seed 1 \
        --output FILE.json
"""

from __future__ import annotations

import argparse
import json
import math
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
        # The previous action enters the stack in [-1, 1], the observations' scale.
        self.act_mid = (env.action_space.high + env.action_space.low) / 2
        self.act_half = (env.action_space.high - env.action_space.low) / 2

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
        scaled = (np.asarray(action, np.float32) - self.act_mid) / self.act_half
        return self._push(obs, scaled), reward, terminated, truncated, info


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


def cosine(start: float, end: float):
    """A cosine decay from `start` to `end` over training (SB3 schedules take the
    remaining fraction of training, 1 -> 0)."""
    return lambda remaining: end + (start - end) * 0.5 * (1 + math.cos(math.pi * (1 - remaining)))


def linear(start: float):
    """The RL Zoo's `lin_X`: a linear decay from X to 0."""
    return lambda remaining: remaining * start


def build(a, env, env_):
    """The model of `a.algo` and `a.setting`, and the hyperparameters that differ from the
    library's defaults (for the record)."""
    n = env.action_space.shape[0]
    if a.algo == "td3":
        from stable_baselines3 import TD3
        from stable_baselines3.common.noise import NormalActionNoise

        if a.setting == "default":
            hyper = {"action_noise_std": 0.1}
            kw = {}
        else:
            hyper = {
                "action_noise_std": 0.05,
                "gamma": 1.0,
                "batch_size": 64,
                "learning_starts": 2000,
                "learning_rate": "cosine 1e-3 -> 1e-4",
                "net_arch": [256, 256],
            }
            kw = {
                "gamma": 1.0,
                "batch_size": 64,
                "learning_starts": 2000,
                "learning_rate": cosine(1e-3, 1e-4),
                "policy_kwargs": {"net_arch": [256, 256]},
            }
        # SB3 adds the noise to the action in its normalised units, [-1, 1].
        noise = NormalActionNoise(np.zeros(n), hyper["action_noise_std"] * np.ones(n))
        model = TD3("MlpPolicy", env, action_noise=noise, seed=a.seed, device="cpu", verbose=0, **kw)
        return hyper, model

    from sb3_contrib import RecurrentPPO

    if a.setting == "default":
        return {}, RecurrentPPO("MlpLstmPolicy", env, seed=a.seed, device="cpu", verbose=0)
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    n_envs = 8
    # Each environment its own stream of fresh episode seeds, apart from the others'.
    venv = DummyVecEnv([lambda k=k: env_(1_000_000 * a.seed + 100_000 * k) for k in range(n_envs)])
    venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=1.0)
    hyper = {
        "n_envs": n_envs,
        "n_steps": 32,
        "batch_size": 256,
        "n_epochs": 20,
        "gamma": 1.0,
        "gae_lambda": 0.8,
        "learning_rate": "linear 1e-3 -> 0",
        "clip_range": "linear 0.2 -> 0",
        "ent_coef": 0.0,
        "normalize_reward": True,
    }
    model = RecurrentPPO(
        "MlpLstmPolicy",
        venv,
        n_steps=32,
        batch_size=256,
        n_epochs=20,
        gamma=1.0,
        gae_lambda=0.8,
        learning_rate=linear(1e-3),
        clip_range=linear(0.2),
        ent_coef=0.0,
        seed=a.seed,
        device="cpu",
        verbose=0,
    )
    return hyper, model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", choices=["td3", "recurrent-ppo"], required=True)
    p.add_argument("--setting", choices=["default", "tuned"], default="default")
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
    hyper, model = build(a, env, env_)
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
        "setting": a.setting,
        "hyperparameters": hyper,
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
        "versions": {
            "stable_baselines3": __import__("stable_baselines3").__version__,
            "sb3_contrib": __import__("sb3_contrib").__version__ if a.algo == "recurrent-ppo" else None,
            "torch": torch.__version__,
        },
    }
    with open(a.output, "w") as f:
        json.dump(record, f, indent=2, default=float)
    print(json.dumps(record["eval"], default=float), f"{wall:.0f} s wall, {cpu:.0f} s CPU")


if __name__ == "__main__":
    main()
