"""One environment of a ``qrl`` configuration as a Gymnasium environment."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native
from ._config import build_overrides, resolve_source

#: Episode seeds drawn by ``reset()`` without a seed lie in ``[0, 2**63)``.
SEED_RANGE = 2**63


def decode_obs(raw: bytes, rows: int | None = None) -> np.ndarray:
    """Observation bytes from the extension (little-endian ``f32``) as a float32 array, a
    writable copy with the very bits the Rust environment produced."""
    obs = np.frombuffer(raw, dtype="<f4").astype(np.float32)
    return obs if rows is None else obs.reshape(rows, -1)


def observation_space(problem: dict[str, Any]) -> spaces.Box:
    """Every observed coordinate is a Pauli expectation (or its estimate, or masking
    noise from ``U(-1, 1)``), so observations lie in ``[-1, 1]``."""
    return spaces.Box(-1.0, 1.0, shape=(problem["obs_dim"],), dtype=np.float32)


def action_space(problem: dict[str, Any]) -> spaces.Box:
    """The problem's duration bounds, as float32."""
    low = np.asarray(problem["action_low"], dtype=np.float32)
    high = np.asarray(problem["action_high"], dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class RobustQrlEnv(gym.Env[np.ndarray, np.ndarray]):
    """A ``qrl`` problem (preset or TOML file, with overrides) as a Gymnasium environment.

    Observations are the agent's partial observations, float32 in ``[-1, 1]``; actions
    are durations within the problem's bounds (out-of-bounds actions are clipped, as in
    training). The reward is computed from observations only. Each episode lasts
    ``horizon`` steps and ends with ``terminated=True``; ``truncated`` is always False.

    ``info`` carries what the agent must not see, for evaluation and logging: ``t``,
    ``shots`` and ``circuits`` (this episode so far, the first observation included),
    ``shots_this_step``, ``circuits_this_step`` and, where the task has them,
    ``fidelity``, ``energy``, ``approximation_ratio``, ``purity`` (with decoherence),
    ``metric`` (the headline one) and ``strength`` (the perturbation strength drawn); on
    quantum trajectories also ``fidelity_se``, ``energy_se`` and
    ``approximation_ratio_se``, the standard errors of those means.

    Seeding: ``reset(seed=s)`` plays episode seed ``s``, the one ``qrl rollout --seed s``
    plays, and seeds the generator from which later ``reset()`` calls draw their episode
    seeds; ``options={"episode_seed": s}`` plays seed ``s`` without reseeding it.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        source: str | os.PathLike[str],
        overrides: Iterable[str] | str | None = None,
        **settings: Any,
    ) -> None:
        text, is_file = resolve_source(source)
        self._native = _native.Env(text, is_file, build_overrides(overrides, settings))
        #: The problem: ``name``, ``obs_dim``, ``act_dim``, ``action_low``, ``action_high``,
        #: ``horizon``, ``n_qubits``, ``observables``, ``metric``, ``device`` and
        #: ``config_toml`` (the resolved configuration, as ``qrl show-config`` prints it).
        self.problem: dict[str, Any] = dict(self._native.spec())
        self.observation_space = observation_space(self.problem)
        self.action_space = action_space(self.problem)
        self.horizon: int = self.problem["horizon"]
        self.render_mode = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        episode_seed = options.pop("episode_seed", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['episode_seed']")
        if episode_seed is None:
            episode_seed = seed if seed is not None else self.np_random.integers(0, SEED_RANGE)
        episode_seed = int(episode_seed)
        if episode_seed < 0:
            raise ValueError(f"episode seed {episode_seed} must be >= 0")
        raw, info = self._native.reset(episode_seed)
        info["episode_seed"] = episode_seed
        return decode_obs(raw), info

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"action of shape {np.shape(action)}, the action space is {self.action_space.shape}"
            )
        raw, reward, terminated, truncated, info = self._native.step(a.tolist())
        return decode_obs(raw), float(reward), bool(terminated), bool(truncated), info

    def close(self) -> None:
        # Dropping the native environment ends its device process, if it has one.
        self._native = None  # type: ignore[assignment]
        super().close()
