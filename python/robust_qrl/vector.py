"""Many environments of one configuration, stepped together in Rust, as a Gymnasium
vector environment."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from ._config import build_overrides, resolve_source
from .env import SEED_RANGE, action_space, decode_obs, observation_space


class RobustQrlVectorEnv(VectorEnv):
    """``num_envs`` environments of one ``qrl`` configuration, reset and stepped together
    in Rust on rayon's threads (qenv's batched environments).

    Results depend on the seeds only, never on ``num_threads``: sub-environment ``i``
    behaves exactly as ``make(...)`` would, reset with its seed. ``reset(seed=s)`` gives
    sub-environment ``i`` seed ``s + i`` (a list gives each its own); like a single
    environment, it plays that episode seed and seeds the generator that draws sub-
    environment ``i``'s later episode seeds.

    Autoreset (``AutoresetMode.NEXT_STEP``, Gymnasium's default): the ``step`` after the
    one that ended an episode resets instead of stepping, ignores its actions, and returns
    the first observations with reward 0 and ``terminated = truncated = False``. Every
    episode of a configuration lasts ``horizon`` steps, so the sub-environments always end,
    and reset, on the same step.

    ``info`` holds the single environments' keys as arrays, each with its ``_key`` mask
    (Gymnasium's layout).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        source: str | os.PathLike[str],
        num_envs: int,
        overrides: Iterable[str] | str | None = None,
        num_threads: int | None = None,
        **settings: Any,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        text, is_file = resolve_source(source)
        self._native = _native.VecEnv(
            text, is_file, build_overrides(overrides, settings), int(num_envs), num_threads
        )
        #: The problem, as for a single environment (see ``RobustQrlEnv.problem``).
        self.problem: dict[str, Any] = dict(self._native.spec())
        self.num_envs = int(num_envs)
        self.horizon: int = self.problem["horizon"]
        self.single_observation_space = observation_space(self.problem)
        self.single_action_space = action_space(self.problem)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._rngs: list[np.random.Generator] | None = None
        self._autoreset = False

    def _episode_seeds(self, seed: int | Sequence[int] | None) -> list[int]:
        if seed is None:
            if self._rngs is None:
                self._rngs = [
                    seeding.np_random(int(self.np_random.integers(0, SEED_RANGE)))[0]
                    for _ in range(self.num_envs)
                ]
            return [int(r.integers(0, SEED_RANGE)) for r in self._rngs]
        seeds = (
            [int(seed) + i for i in range(self.num_envs)]
            if isinstance(seed, (int, np.integer))
            else [int(s) for s in seed]
        )
        if len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} environments")
        if any(s < 0 for s in seeds):
            raise ValueError(f"episode seeds must be >= 0, got {seeds}")
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        return seeds

    def _reset_all(self, seeds: list[int]) -> tuple[np.ndarray, dict[str, Any]]:
        raw, infos = self._native.reset(seeds)
        self._autoreset = False
        merged: dict[str, Any] = {}
        for i, (info, s) in enumerate(zip(infos, seeds)):
            info["episode_seed"] = s
            merged = self._add_info(merged, info, i)
        return decode_obs(raw, self.num_envs), merged

    def reset(
        self,
        *,
        seed: int | Sequence[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; there are none")
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        return self._reset_all(self._episode_seeds(seed))

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._rngs is None:
            raise RuntimeError("step called before reset")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions of shape {a.shape}, the action space is {self.action_space.shape}")
        if self._autoreset:
            obs, info = self._reset_all(self._episode_seeds(None))
            zeros = np.zeros(self.num_envs, dtype=bool)
            return obs, np.zeros(self.num_envs), zeros, zeros.copy(), info
        raw, rewards, terminated, truncated, infos = self._native.step(a.reshape(-1).tolist())
        merged: dict[str, Any] = {}
        for i, info in enumerate(infos):
            merged = self._add_info(merged, info, i)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        done = terminated | truncated
        # One configuration, one episode length: the sub-environments end together.
        self._autoreset = bool(done.all())
        return decode_obs(raw, self.num_envs), np.asarray(rewards, dtype=np.float64), terminated, truncated, merged

    def close_extras(self, **kwargs: Any) -> None:
        self._native = None  # type: ignore[assignment]
