"""The batched environments as a Stable-Baselines3 ``VecEnv``.

>>> from stable_baselines3 import PPO
>>> from robust_qrl.sb3 import RobustQrlSb3VecEnv
>>> venv = RobustQrlSb3VecEnv("single_qubit_quick", num_envs=16, delta=0.1)
>>> model = PPO("MlpPolicy", venv, n_steps=32, seed=1).learn(1024)

SB3's own vector environments (``make_vec_env("robust_qrl/NAME-v0")``, ``DummyVecEnv``,
``SubprocVecEnv``) work with the registered single environments as they are; this class
steps all ``num_envs`` in one native call instead (``RobustQrlVectorEnv``), with SB3's
conventions: ``step_wait`` autoresets, a finished episode's last observation is in
``info["terminal_observation"]`` and its return, length and wall time in
``info["episode"]`` (as SB3's ``Monitor`` writes them, so ``ep_info_buffer`` and the
``rollout/ep_rew_mean`` log fill without a ``VecMonitor``), and
``info["TimeLimit.truncated"]`` says whether it was cut short.

Needs stable-baselines3 (``pip install stable-baselines3``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from .vector import RobustQrlVectorEnv

__all__ = ["RobustQrlSb3VecEnv"]


class RobustQrlSb3VecEnv(VecEnv):
    """``num_envs`` environments of one ``qrl`` configuration (arguments as for
    ``robust_qrl.make_vec``) as an SB3 ``VecEnv``, stepped together in Rust.

    Seeding follows SB3: ``seed(s)`` makes the next ``reset()`` give sub-environment ``i``
    episode seed ``s + i`` (and seed its generator of later episode seeds, as for
    ``RobustQrlVectorEnv``); without it, seeds come from those generators. The numbers
    depend on the seeds only, never on ``threads``. Reset options (``set_options``) are
    refused at the next ``reset()``; the environments take none.
    """

    def __init__(
        self,
        source: str | os.PathLike[str],
        num_envs: int,
        overrides: Iterable[str] | str | None = None,
        threads: int | None = None,
        **settings: Any,
    ) -> None:
        self.vector = RobustQrlVectorEnv(
            source, num_envs, overrides, threads, AutoresetMode.SAME_STEP, **settings
        )
        #: The problem, as for a single environment.
        self.problem = self.vector.problem
        self.render_mode = None
        super().__init__(
            self.vector.num_envs,
            self.vector.single_observation_space,
            self.vector.single_action_space,
        )
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._t0 = time.time()

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else [int(s) for s in self._seeds]  # type: ignore[arg-type]
        if any(self._options):
            options, self._options = self._options, [{} for _ in range(self.num_envs)]
            raise ValueError(f"reset options are not supported (set_options), got {options}")
        obs, info = self.vector.reset(seed=seeds)
        self.reset_infos = _rows(info, self.num_envs)
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.vector.action_space.shape)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait called without step_async")
        obs, rewards, terminated, truncated, info = self.vector.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        self._returns += rewards
        self._lengths += 1
        ended = np.flatnonzero(dones)
        # The ended ones' own step info (the top level holds their reset's), as SB3 expects.
        top = _rows({k: v for k, v in info.items() if not k.startswith(("final", "_final"))}, self.num_envs)
        infos = list(top)
        # As SB3's DummyVecEnv: on every step, true only where a time limit cut it.
        cut = (truncated & ~terminated).tolist()
        for row, c in zip(infos, cut):
            row["TimeLimit.truncated"] = c
        if len(ended):
            final = _rows(info["final_info"], self.num_envs)
            elapsed = round(time.time() - self._t0, 6)
            for i in ended:
                self.reset_infos[i] = top[i]
                row = final[i]
                row["terminal_observation"] = info["final_obs"][i]
                row["TimeLimit.truncated"] = cut[i]
                row["episode"] = {"r": round(float(self._returns[i]), 6), "l": int(self._lengths[i]), "t": elapsed}
                infos[i] = row
        self._returns[ended] = 0.0
        self._lengths[ended] = 0
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.vector.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the vector environment (every sub-environment shares the
        configuration), once per index."""
        if attr_name == "render_mode":
            value: Any = None
        else:
            value = getattr(self.vector, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"cannot set `{attr_name}`: the sub-environments share one native batch; build a "
            "new RobustQrlSb3VecEnv with the setting instead"
        )

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        raise AttributeError(
            f"cannot call `{method_name}` on single sub-environments: they are stepped together "
            "in Rust; use make_vec_env with the registered ids for per-environment access"
        )

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """True for SB3's ``Monitor`` (this class writes its ``info["episode"]``), False
        for every other wrapper."""
        from stable_baselines3.common.monitor import Monitor

        wrapped = isinstance(wrapper_class, type) and issubclass(Monitor, wrapper_class)
        return [wrapped for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def _rows(info: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Gymnasium's vector info (arrays with ``_key`` masks) as one dict per
    sub-environment, Python numbers where the arrays hold numbers."""
    rows: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get(f"_{key}")
        if isinstance(value, dict):
            sub = _rows(value, n)
            for i in range(n):
                if mask is None or mask[i]:
                    rows[i][key] = sub[i]
            continue
        for i in np.flatnonzero(mask) if mask is not None else range(n):
            v = value[i]
            rows[i][key] = v.item() if isinstance(v, np.generic) else v
    return rows
