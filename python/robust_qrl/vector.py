"""Many environments of one configuration, stepped together in Rust, as a Gymnasium
vector environment."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from ._config import _deprecated_alias, build_overrides, resolve_source
from .env import SEED_RANGE, action_space, decode_obs, observation_space

#: The info keys of a vector step, in the order of the extension's integer and float blocks.
_INT_KEYS, _FLOAT_KEYS = _native.VecEnv.info_keys()
_INT_NAMES = [(key, f"_{key}") for key in _INT_KEYS]
_FLOAT_NAMES = [(key, f"_{key}") for key in _FLOAT_KEYS]
#: Episode seeds drawn ahead per sub-environment.
_SEED_BLOCK = 32


def autoreset_mode_of(value: AutoresetMode | str) -> AutoresetMode:
    """Gymnasium's ``AutoresetMode`` from the enum, its value (``"NextStep"``) or its
    name in any case (``"NEXT_STEP"``, ``"next_step"``)."""
    if isinstance(value, AutoresetMode):
        return value
    if isinstance(value, str):
        for mode in AutoresetMode:
            if value in (mode.value, mode.name) or value.upper() == mode.name:
                return mode
    names = ", ".join(f"{m.name} ({m.value!r})" for m in AutoresetMode)
    raise ValueError(f"autoreset_mode must be one of {names}, got {value!r}")


def _masked(infos: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """``infos`` restricted to the sub-environments in ``rows``: each key's values
    copied, its mask and-ed with ``rows``; keys no row has are dropped."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos[f"_{key}"] & rows
        if mask.any():
            out[key] = np.where(mask, value, np.zeros_like(value))
            out[f"_{key}"] = mask
    return out


def _merge(base: dict[str, Any], new: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """``base`` with the entries of ``rows`` replaced by ``new``'s (absent where ``new``
    has no value for them)."""
    out: dict[str, Any] = {}
    for key in [k for k in base if not k.startswith("_")] + [
        k for k in new if not k.startswith("_") and k not in base
    ]:
        bv, bm = base.get(key), base.get(f"_{key}")
        nv, nm = new.get(key), new.get(f"_{key}")
        ref = bv if bv is not None else nv
        value = np.zeros_like(ref) if bv is None else bv.copy()
        mask = np.zeros(len(rows), dtype=bool) if bm is None else bm & ~rows
        if nv is not None:
            value[rows] = nv[rows]
            mask = mask | (nm & rows)
        else:
            # As SyncVectorEnv, whose reset info replaces the ended rows' whole entry.
            value[rows] = 0
        out[key], out[f"_{key}"] = value, mask
    return out


class RobustQrlVectorEnv(VectorEnv):
    """``num_envs`` environments of one ``qrl`` configuration, reset and stepped together
    in Rust on rayon's threads (qenv's batched environments).

    Results depend on the seeds only, never on ``threads``: sub-environment ``i``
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
        threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        **settings: Any,
    ) -> None:
        threads = _deprecated_alias(settings, "num_threads", "threads", threads)
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        mode = autoreset_mode_of(autoreset_mode)
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r}: the vector environment does not render; "
                "render a single environment (make(..., render_mode='ansi'))"
            )
        text, is_file = resolve_source(source)
        self._native = _native.VecEnv(
            text, is_file, build_overrides(overrides, settings), int(num_envs), threads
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
        # Each sub-environment's next episode seeds, drawn ahead from its generator.
        self._blocks: list[list[int]] = []
        self._obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        # Sub-environments whose episode has ended and not yet restarted.
        self._ended = np.zeros(self.num_envs, dtype=bool)
        # Constant arguments of the native call, built once.
        self._none = np.zeros(self.num_envs, dtype=bool)
        self._all = np.ones(self.num_envs, dtype=bool)
        self._zero_seeds = np.zeros(self.num_envs, dtype="<u8")
        self._zero_actions = np.zeros(self.num_envs, dtype="<f8").tobytes()

    def _episode_seeds(
        self, seed: int | Sequence[int | None] | None, mask: np.ndarray
    ) -> list[int | None]:
        """The episode seed of every sub-environment in ``mask`` (``None`` elsewhere): the
        given one, which also reseeds that sub-environment's generator, or, where none is
        given (``seed=None`` or a ``None`` entry), the next draw of its generator."""
        n = self.num_envs
        if seed is None:
            given: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            given = [int(seed) + i for i in range(n)]
        else:
            given = [None if s is None else int(s) for s in seed]
            if len(given) != n:
                raise ValueError(f"{len(given)} seeds for {n} environments")
        if any(s is not None and s < 0 for s in given):
            raise ValueError(f"episode seeds must be >= 0, got {given}")
        created = self._rngs is None
        if self._rngs is None:
            self._rngs = [
                seeding.np_random(s if s is not None else int(self.np_random.integers(0, SEED_RANGE)))[0]
                for s in given
            ]
            self._blocks = [[] for _ in range(n)]
        out: list[int | None] = [None] * n
        for i in np.flatnonzero(mask):
            s = given[i]
            if s is None:
                out[i] = self._draw_seed(int(i))
            else:
                if not created:
                    self._rngs[i] = seeding.np_random(s)[0]
                    self._blocks[i] = []
                out[i] = s
        return out

    def _draw_seed(self, i: int) -> int:
        """The next episode seed of sub-environment ``i``'s generator. A block of draws is
        the same sequence as one draw at a time (NumPy's bounded integers draw element by
        element), for a fraction of the calls."""
        block = self._blocks[i]
        if not block:
            assert self._rngs is not None
            block.extend(reversed(self._rngs[i].integers(0, SEED_RANGE, size=_SEED_BLOCK).tolist()))
        return block.pop()

    def _undraw(self, seeds: list[int | None] | None) -> None:
        """Puts back seeds ``_draw_seed`` gave for a step that then failed, so the
        sub-environments' seed streams stay those of single environments."""
        for i, s in enumerate(seeds or []):
            if s is not None:
                self._blocks[i].append(s)

    def _advance(
        self,
        actions: np.ndarray | None,
        stepping: np.ndarray,
        seeds: list[int | None] | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One native call: the sub-environments with a seed restart, those in
        ``stepping`` step; their observations go to ``_obs``. Returns the rewards,
        terminations, truncations and the info of the touched ones in Gymnasium's layout,
        every array built from the blocks the extension returns (no per-environment
        dicts). ``seeds=None``: nothing restarts."""
        n = self.num_envs
        if seeds is None:
            resetting, seed_arr = self._none, self._zero_seeds
        else:
            resetting = np.array([s is not None for s in seeds], dtype=bool)
            seed_arr = np.array([0 if s is None else s for s in seeds], dtype="<u8")
        raw = self._zero_actions if actions is None else actions.astype("<f8", copy=False).tobytes()
        buf = np.frombuffer(
            self._native.advance(raw, stepping.tobytes(), resetting.tobytes(), seed_arr.tobytes()),
            dtype=np.uint8,
        )
        full = stepping is self._all
        touched = self._all if full else stepping | resetting
        m = n if full else int(touched.sum())
        # Views of the one writable buffer (layout: the extension's `advance`).
        ni, nf, d = len(_INT_KEYS), len(_FLOAT_KEYS), self.single_observation_space.shape[0]
        at_ints, at_floats = 8 * n, 8 * n + 8 * ni * n
        at_obs = at_floats + 8 * nf * n
        at_term = at_obs + 4 * d * m
        rewards = buf[:at_ints].view("<f8")
        iv = buf[at_ints:at_floats].view("<i8").reshape(ni, n)
        fv = buf[at_floats:at_obs].view("<f8").reshape(nf, n)
        obs = buf[at_obs:at_term].view("<f4").reshape(m, d)
        flags = buf[at_term:].view(np.bool_)
        terminated, truncated = flags[:n], flags[n : 2 * n]
        pm = flags[2 * n :].reshape(nf, n)
        if full:
            self._obs = obs
        else:
            self._obs[touched] = obs
        masks = np.ones((ni, n), dtype=bool) if full else np.tile(touched, (ni, 1))
        infos: dict[str, Any] = {}
        for k, (key, mask_key) in enumerate(_INT_NAMES):
            infos[key] = iv[k]
            infos[mask_key] = masks[k]
        for k in np.flatnonzero(pm.any(axis=1)):
            key, mask_key = _FLOAT_NAMES[k]
            infos[key] = fv[k]
            infos[mask_key] = pm[k]
        if seeds is not None:
            infos["episode_seed"] = seed_arr.astype(np.int64)
            infos["_episode_seed"] = resetting
            self._ended[resetting] = False
        if full:
            self._ended = terminated | truncated
        else:
            self._ended[stepping] = terminated[stepping] | truncated[stepping]
        return rewards, terminated, truncated, infos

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
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Starts the episodes of every sub-environment (or of those in
        ``options["reset_mask"]``); returns the observations ``[num_envs, obs_dim]`` and the
        info in Gymnasium's vector layout. ``seed``: an int (sub-environment ``i`` gets
        ``seed + i``) or one per sub-environment (``None`` entries draw from that
        sub-environment's generator)."""
        mask = self._reset_mask(options, self.num_envs)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        elif self._rngs is None:
            raise RuntimeError("a partial reset (reset_mask) needs a full reset first")
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        none = np.zeros(self.num_envs, dtype=bool)
        _, _, _, infos = self._advance(None, none, self._episode_seeds(seed, mask))
        return self._obs.copy(), infos

    def step(
        self, actions: NDArray[np.floating[Any]]
    ) -> tuple[
        NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        """Steps every sub-environment with its row of ``actions`` ``[num_envs, 1]`` (or
        resets those whose episode ended, as ``autoreset_mode`` says); returns
        ``(observations, rewards, terminated, truncated, info)`` as arrays, the info in
        Gymnasium's layout (each key with its ``_key`` mask)."""
        if self._rngs is None:
            raise RuntimeError("step called before reset")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions of shape {a.shape}, the action space is {self.action_space.shape}")
        stepping = self._all
        seeds: list[int | None] | None = None
        if self._ended.any():
            if self.autoreset_mode == AutoresetMode.DISABLED:
                raise RuntimeError(
                    f"sub-environments {np.flatnonzero(self._ended).tolist()} have ended their "
                    "episodes and autoreset is disabled: reset them with "
                    "reset(options={'reset_mask': mask}) before stepping"
                )
            # NEXT_STEP: the ended ones reset instead of stepping, in the same native call.
            stepping = ~self._ended
            seeds = self._episode_seeds(None, self._ended)
        try:
            rewards, terminated, truncated, infos = self._advance(a.reshape(-1), stepping, seeds)
        except Exception:
            # The extension checked the actions before moving anything: nothing happened.
            self._undraw(seeds)
            raise
        if self.autoreset_mode == AutoresetMode.SAME_STEP and self._ended.any():
            # As SyncVectorEnv: the ended ones' step goes to final_obs/final_info, their
            # entries of the info become the reset's.
            ended = self._ended.copy()
            final_obs = np.full(self.num_envs, fill_value=None, dtype=object)
            for k in np.flatnonzero(ended):
                final_obs[k] = self._obs[k].copy()
            final_info = _masked(infos, ended)
            none = np.zeros(self.num_envs, dtype=bool)
            _, _, _, reset_infos = self._advance(None, none, self._episode_seeds(None, ended))
            infos = _merge(infos, reset_infos, ended)
            infos["final_obs"], infos["_final_obs"] = final_obs, ended
            infos["final_info"], infos["_final_info"] = final_info, ended.copy()
        return self._obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        self._native = None  # type: ignore[assignment]

