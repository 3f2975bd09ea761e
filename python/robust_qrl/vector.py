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

    Partial resets (Gymnasium's ``options={"reset_mask": mask}``, a boolean array of
    shape ``(num_envs,)``): only the sub-environments where ``mask`` is true restart, with
    the seeds of ``seed`` at their indices or, without ``seed``, the next seeds of their
    own generators; the others keep their episodes, and the returned observations hold
    their latest ones. After a partial reset the sub-environments' episodes end on
    different steps; each autoresets on its own.

    Autoreset (``autoreset_mode``, as Gymnasium's ``SyncVectorEnv``):

    - ``AutoresetMode.NEXT_STEP`` (the default): the ``step`` after the one that ended a
      sub-environment's episode resets that sub-environment instead of stepping it,
      ignores its action, and returns its first observation with reward 0 and
      ``terminated = truncated = False``.
    - ``AutoresetMode.SAME_STEP``: a sub-environment whose episode ends resets within the
      same ``step``; its last observation and info are in ``info["final_obs"]`` and
      ``info["final_info"]`` (masked by ``info["_final_obs"]``), the returned observation
      is the next episode's first.
    - ``AutoresetMode.DISABLED``: nothing resets by itself; stepping a sub-environment
      whose episode has ended raises ``RuntimeError`` (reset it with ``reset_mask``).

    ``info`` holds the single environments' keys as arrays, each with its ``_key`` mask
    (Gymnasium's layout); after a partial reset or an autoreset only the sub-environments
    it concerns have entries.
    """

    def __init__(
        self,
        source: str | os.PathLike[str],
        num_envs: int,
        overrides: Iterable[str] | str | None = None,
        num_threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **settings: Any,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            names = ", ".join(m.value for m in AutoresetMode)
            raise ValueError(f"autoreset_mode must be one of {names}, got {autoreset_mode!r}") from None
        text, is_file = resolve_source(source)
        self._native = _native.VecEnv(
            text, is_file, build_overrides(overrides, settings), int(num_envs), num_threads
        )
        #: The problem, as for a single environment (see ``RobustQrlEnv.problem``).
        self.problem: dict[str, Any] = dict(self._native.spec())
        self.num_envs = int(num_envs)
        self.horizon: int = self.problem["horizon"]
        self.autoreset_mode = mode
        self.metadata = {"autoreset_mode": mode}
        self.single_observation_space = observation_space(self.problem)
        self.single_action_space = action_space(self.problem)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._rngs: list[np.random.Generator] | None = None
        self._obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        # Sub-environments whose episode has ended and not yet restarted.
        self._ended = np.zeros(self.num_envs, dtype=bool)

    def _episode_seeds(self, seed: int | Sequence[int] | None, mask: np.ndarray) -> list[int | None]:
        """The episode seed of every sub-environment in ``mask`` (``None`` elsewhere), and
        their seed generators reseeded where ``seed`` is given."""
        if seed is None:
            if self._rngs is None:
                self._rngs = [
                    seeding.np_random(int(self.np_random.integers(0, SEED_RANGE)))[0]
                    for _ in range(self.num_envs)
                ]
            rngs = self._rngs
            return [int(rngs[i].integers(0, SEED_RANGE)) if m else None for i, m in enumerate(mask)]
        seeds = (
            [int(seed) + i for i in range(self.num_envs)]
            if isinstance(seed, (int, np.integer))
            else [int(s) for s in seed]
        )
        if len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} environments")
        if any(s < 0 for s in seeds):
            raise ValueError(f"episode seeds must be >= 0, got {seeds}")
        if self._rngs is None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        else:
            for i in np.flatnonzero(mask):
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        return [s if m else None for s, m in zip(seeds, mask)]

    def _reset_some(self, seeds: list[int | None], infos: dict[str, Any]) -> dict[str, Any]:
        """Resets the sub-environments with a seed; their observations go to ``_obs`` and
        their infos into ``infos``."""
        ks = [i for i, s in enumerate(seeds) if s is not None]
        raw, reset_infos = self._native.reset(seeds)
        self._obs[ks] = decode_obs(raw, len(ks))
        self._ended[ks] = False
        for k, info in zip(ks, reset_infos):
            info["episode_seed"] = seeds[k]
            infos = self._add_info(infos, info, k)
        return infos

    @staticmethod
    def _reset_mask(options: dict[str, Any] | None, num_envs: int) -> np.ndarray | None:
        if not options:
            return None
        unknown = sorted(set(options) - {"reset_mask"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; the only one is reset_mask")
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray):
            raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(mask).__name__}")
        if mask.shape != (num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({num_envs},), got {mask.shape}")
        if mask.dtype != np.bool_:
            raise TypeError(f"options['reset_mask'] must have dtype bool, got {mask.dtype}")
        if not mask.any():
            raise ValueError("options['reset_mask'] resets nothing: it has no True entry")
        return mask

    def reset(
        self,
        *,
        seed: int | Sequence[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        mask = self._reset_mask(options, self.num_envs)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        elif self._rngs is None:
            raise RuntimeError("a partial reset (reset_mask) needs a full reset first")
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        infos = self._reset_some(self._episode_seeds(seed, mask), {})
        return self._obs.copy(), infos

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._rngs is None:
            raise RuntimeError("step called before reset")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions of shape {a.shape}, the action space is {self.action_space.shape}")
        n = self.num_envs
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        infos: dict[str, Any] = {}
        stepping = np.ones(n, dtype=bool)
        step_info: dict[int, dict[str, Any]] = {}
        if self._ended.any():
            if self.autoreset_mode == AutoresetMode.DISABLED:
                raise RuntimeError(
                    f"sub-environments {np.flatnonzero(self._ended).tolist()} have ended their "
                    "episodes and autoreset is disabled: reset them with "
                    "reset(options={'reset_mask': mask}) before stepping"
                )
            # NEXT_STEP: the ended ones reset instead of stepping.
            stepping = ~self._ended
            infos = self._reset_some(self._episode_seeds(None, self._ended), infos)
        if stepping.any():
            ks = np.flatnonzero(stepping)
            raw, r, term, trunc, step_infos = self._native.step(a.reshape(-1).tolist(), stepping.tolist())
            self._obs[ks] = decode_obs(raw, len(ks))
            rewards[ks], terminated[ks], truncated[ks] = r, term, trunc
            for k, info in zip(ks, step_infos):
                step_info[int(k)] = dict(info)
                infos = self._add_info(infos, info, int(k))
            self._ended[ks] = terminated[ks] | truncated[ks]
        if self.autoreset_mode == AutoresetMode.SAME_STEP and self._ended.any():
            for k in np.flatnonzero(self._ended):
                final = {"final_obs": self._obs[k].copy(), "final_info": step_info[int(k)]}
                infos = self._add_info(infos, final, int(k))
            infos = self._reset_some(self._episode_seeds(None, self._ended), infos)
        return self._obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        self._native = None  # type: ignore[assignment]

